"""The baselines high-contrast users publish against: no prediction and the integrator.

``hold`` is the zero-order hold, ŷ(t + d) = m(t): the latest measurement, what a loop without
prediction applies.

``integrator`` is the leaky integrator in this engine's pseudo-open-loop measurement model
(``docs/physics.md``, "Baselines"). A closed loop with a perfect DM and a linear sensor sees the
residual measurement r(t) = φ(t) − ŷ(t) + n(t) = m(t) − ŷ(t), with ŷ(t) the DM shape at frame t
(commanded at t − d), and updates

    ŷ(t + d) = (1 − l) ŷ(t + d − 1) + g (m(t) − ŷ(t)),

so G(z) = g z^(−d) / (1 − (1 − l) z^(−1)) is its loop transfer, e = φ/(1 + G) − n G/(1 + G)
its residual. The state is the d pending outputs ŷ(t), …, ŷ(t + d − 1), per point. The loop
starts bumpless: the pending outputs are set to the first measurement m(0), so its first
output is (1 − l) m(0), the hold's for l = 0.

``gain: auto`` runs a bank of :data:`AUTO_CANDIDATES` candidate loops side by side (batched,
gains log-spaced over the stable range, :func:`candidate_gains`) on the same measurements —
the pseudo-open-loop form needs no loop closed on the output — and scores each by what a real
system has: the piston-removed variance of its residual measurement m(t) − ŷ_g(t) over the
valid points, summed over the second half of the training, frames [T/2, T), T = round(train /
dt) (the first half lets the candidates' start-ups decay). E[(m − ŷ_g)²] = E[e_g²] + σ_n²
(n(t) is independent of ŷ_g(t), made at t − d), so the minimum is the true residual's. Each
realisation picks its own gain from its own data; until then the output is the hold, and from
the prediction made at frame T − 1 on it is the chosen candidate's, whose state has run since
frame 0.
"""
from __future__ import annotations

import math

import numpy as np
from .._torch import torch

from ..errors import InputError
from ..schema import Field, fail, positive
from .base import Predictor, register

__all__ = ["HoldPredictor", "IntegratorPredictor", "AUTO_CANDIDATES", "stable_gain_limit",
           "candidate_gains", "loop_radius", "SETTLE_FACTOR"]

#: candidate gains of ``gain: auto``, log-spaced over [g_max/100, 0.97 g_max]: 7.6 % apart,
#: which costs under 0.2 % of residual variance at a quadratic minimum as wide as the gain
AUTO_CANDIDATES = 64
#: The plan's time model: seconds of the gain search per candidate loop and point-frame of
#: its training on the reference machine (``benchmarks/bench_kinds.py``).
SEC_PER_CANDIDATE = 2.5e-9

#: a fixed-gain loop's warm-up: the frames after which its slowest closed-loop mode has
#: decayed to this fraction of its start (amplitude)
SETTLE_FACTOR = 1e-3


def loop_radius(gain: float, leak: float, delay: int) -> float:
    """Largest |pole| of the closed loop: the roots of z^d − (1 − l) z^(d − 1) + g."""
    coeffs = np.zeros(int(delay) + 1)
    coeffs[0], coeffs[1] = 1.0, -(1.0 - float(leak))
    coeffs[-1] += float(gain)
    return float(np.abs(np.roots(coeffs)).max())


def stable_gain_limit(leak: float, delay: int) -> float:
    """The gain at which the loop of ``delay`` frames and ``leak`` becomes unstable.

    Bisection on :func:`loop_radius` (which grows with g on (0, g_max)): 1 for d = 2, l = 0;
    2 − l for d = 1.
    """
    lo, hi = 0.0, 2.0 + 1e-12
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if loop_radius(mid, leak, delay) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def candidate_gains(leak: float, delay: int) -> np.ndarray:
    """ndarray (AUTO_CANDIDATES,): the gains ``gain: auto`` scores, log-spaced over
    [g_max/100, 0.97 g_max] (the top 3 % rings for long)."""
    gmax = stable_gain_limit(leak, delay)
    return np.geomspace(0.01 * gmax, 0.97 * gmax, AUTO_CANDIDATES)


def check_gain(gain, leak, delay, path):
    """Refuse (one line) a fixed gain whose loop is unstable at this delay and leak."""
    if gain == "auto":
        return
    gmax = stable_gain_limit(leak, delay)
    if not float(gain) < gmax:
        raise InputError(f"{path}: expected a gain below {gmax:.4g}, the stability limit of "
                         f"the loop at delay {delay} frames and leak {leak:g} (or auto), got "
                         f"{float(gain):g}")


def _one_order(which):
    """The spatial or temporal order of a point-wise kind: 1, the only value allowed."""
    return Field("int", 1, "1 (the kind uses each point's own newest measurement only)",
                 low=1, high=1, unit="frames" if which == "temporal" else "",
                 doc="Always 1: the kind uses each point's own newest measurement only.")


def _check_gain(value, path):
    """``gain``: auto or a positive finite number (the stability limit needs system.delay,
    so :func:`check_gain` applies it when the run is planned)."""
    if value == "auto":
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 \
            or not math.isfinite(value):
        fail(path, "auto or a positive loop gain", value)
    return float(value)


@register("hold")
class HoldPredictor(Predictor):
    """No prediction: the zero-order hold ŷ(t + d) = m(t), the point's latest measurement.

    Always s = 1, Q = 1: the point's own newest measurement.
    """

    # point-wise, so its orders are fixed
    warmup = "fill"
    colour = "tab:gray"
    parameters = {
        "spatial": _one_order("spatial"),
        "temporal": _one_order("temporal"),
    }

    def __init__(self, name, spatial, temporal, context):
        super().__init__(name, 1, 1, context)
        self._reset_state()

    def _reset_state(self):
        self.a = self.zoh_coefficients()

    def _coefficients(self):
        return self.a

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        return y.clone()


def _step(state, m, gain, keep, t, d):
    """One frame of the loop, in place: returns ŷ(t + d) and the residual measurement.

    state : Tensor (d, ...), slot j holding the pending output ŷ(t') with t' ≡ j (mod d)
    (slot-major, so each slot is contiguous); m : Tensor broadcasting to state[0], m(t);
    gain : broadcasting likewise; keep : 1 − l.
    """
    now = state[t % d]                      # ŷ(t), commanded at t − d
    r = m - now
    new = torch.addcmul(keep * state[(t - 1) % d], gain, r) if torch.is_tensor(gain) \
        else keep * state[(t - 1) % d] + gain * r
    state[t % d] = new                      # ŷ(t + d) takes ŷ(t)'s slot
    return new, r


@register("integrator")
class IntegratorPredictor(Predictor):
    """The leaky integrator, ŷ(t + d) = (1 − l) ŷ(t + d − 1) + g (m(t) − ŷ(t)) (closed loop).

    Always s = 1, Q = 1: each point's loop sees its own measurement only.

    Parameters
    ----------
    name : str
    spatial, temporal : int
        Ignored (1).
    context : PredictorContext
    gain : float or "auto"
        Loop gain g, below the stability limit :func:`stable_gain_limit`; ``auto``: picked per
        realisation on the training (module docstring).
    leak : float
        l in [0, 1).
    train : float
        Seconds of the ``auto`` search.
    """

    colour = "tab:orange"

    @classmethod
    def trains(cls, params):
        return params["gain"] == "auto"          # the gain search is its training

    @classmethod
    def warmup_reason(cls, params, seconds, kind=None):
        if params["gain"] == "auto":
            return f"integrator: its gain search ({seconds:.3g} s)"
        return f"integrator, gain {params['gain']:g}: its loop's start-up"

    @classmethod
    def check_case(cls, params, *, delay, path):
        check_gain(params["gain"], params["leak"], delay, path)

    @classmethod
    def extra_seconds(cls, params, frames, loop_rate):
        if params["gain"] != "auto":
            return 0.0
        searched = min(frames, round(params["train"] * loop_rate))
        return searched * AUTO_CANDIDATES * SEC_PER_CANDIDATE

    parameters = {
        "spatial": _one_order("spatial"),
        "temporal": _one_order("temporal"),
        # the stability limit depends on system.delay: mcengine.plan refuses a gain above it
        "gain": Field("any", "auto", "auto or a positive loop gain", check=_check_gain,
                      doc="Loop gain g (below the loop's stability limit, 1 at "
                      "a 2-frame delay without leak); auto: each realisation's gain "
                      "minimising its piston-removed residual measurement over the second "
                      "half of the training."),
        "leak": Field("float", 0.0, "a leak in [0, 1)", low=0.0, high=1.0, high_open=True,
                      doc="Leak l: each frame the command keeps 1 − l of its value."),
        "train": positive("a positive search length in seconds", 0.5, unit="s", time_like=True,
                          doc="Length of the gain: auto search (the hold is applied until it "
                          "ends)."),
    }

    def __init__(self, name, spatial, temporal, context, gain="auto", leak=0.0, train=0.5):
        super().__init__(name, 1, 1, context)
        self.auto = gain == "auto"
        self.leak = float(leak)
        self.train = float(train)
        self.train_frames = max(2, int(round(self.train / context.dt)))
        self.score_from = self.train_frames // 2
        self.fixed_gain = None if self.auto else float(gain)
        self._cands = torch.as_tensor(candidate_gains(self.leak, self.d), dtype=self.dtype,
                                      device=self.device)
        self._nvalid = float(self.mask.sum())
        self._reset_state()

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, *, delay=2,
                     **_):
        """The d pending outputs and the gain per filter; with ``auto`` the candidates'
        states and a frame's (B, G) temporaries (5 sets) during the training."""
        B, d = int(points) * int(realisations), int(delay)
        size = B * (d + 2) * int(itemsize)
        if (params or {}).get("gain", "auto") == "auto":
            size += B * AUTO_CANDIDATES * (d + 5) * int(itemsize)
        return size

    @classmethod
    def warmup_seconds(cls, params, dt, *, delay=2, **_):
        """``auto``: its training. A fixed gain: d frames plus the frames its slowest
        closed-loop mode takes to decay by :data:`SETTLE_FACTOR`."""
        params = dict(params)
        if params.get("gain", "auto") == "auto":
            return float(params.get("train", 0.5))
        rho = loop_radius(float(params["gain"]), float(params.get("leak", 0.0)), delay)
        settle = math.ceil(math.log(SETTLE_FACTOR) / math.log(rho)) if rho > 0 else 0
        return (int(delay) + settle) * float(dt)

    def _reset_state(self):
        self._state = None                                # (d, B), or (d, B, G) while auto
        self._score = None                                # (R, G)
        B = self.R * self.S
        g = math.nan if self.auto else self.fixed_gain
        self.gain = torch.full((B,), g, dtype=self.dtype, device=self.device)
        self.searching = self.auto

    def _coefficients(self):
        """Tensor (B, 1): each point's loop gain (NaN while ``auto`` is still searching)."""
        return self.gain.unsqueeze(1)

    @property
    def chosen_gain(self) -> torch.Tensor:
        """Tensor (R,): each realisation's gain (NaN while ``auto`` is still searching)."""
        return self.gain.reshape(self.R, self.S)[:, 0]

    def _boundaries(self, t0, t1):
        return (self.train_frames,) if self.auto else ()

    def _score_frame(self, r):
        """Add the piston-removed squared residual measurements r (B, G) of one frame.

        Off-aperture points have r = 0 (their measurements and outputs are 0), so sums over
        all points are sums over the valid ones: Σ (r − r̄)² = Σ r² − N r̄².
        """
        r = r.reshape(self.R, self.S, -1)
        mean = r.sum(1) / self._nvalid
        self._score += (r * r).sum(1) - self._nvalid * mean * mean

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        B, k = y.shape
        keep = 1.0 - self.leak
        if self._state is None:                        # bumpless start at m(0)
            shape = (self.d, B, len(self._cands)) if self.searching else (self.d, B)
            first = y[:, 0].reshape(1, B, *([1] * (len(shape) - 2)))
            self._state = first.expand(shape).clone()
            if self.searching:
                self._score = torch.zeros((self.R, len(self._cands)), dtype=self.dtype,
                                          device=self.device)
        if not self.searching:
            out = torch.empty_like(y)
            for j in range(k):
                out[:, j], _ = _step(self._state, y[:, j], self.gain, keep, t0 + j, self.d)
            return out
        last = None
        for j in range(k):
            last, r = _step(self._state, y[:, j:j + 1], self._cands, keep, t0 + j, self.d)
            if t0 + j >= self.score_from:
                self._score_frame(r)
        yhat = y.clone()                               # the hold until a gain is chosen
        if t0 + k == self.train_frames:
            best = self._score.argmin(1).repeat_interleave(self.S)            # (B,)
            rows = torch.arange(B, device=self.device)
            yhat[:, -1] = last[rows, best]
            self._state = self._state[:, rows, best].clone()                  # (d, B)
            self.gain = self._cands[best].clone()
            self._score = None
            self.searching = False
        return yhat
