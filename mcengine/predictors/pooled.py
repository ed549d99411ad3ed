"""Beyond the paper: one shift-invariant predictor estimated from all points at once.

Frozen flow is homogeneous, so the optimal interior sNtM predictor is the same at every point.
``pooled`` therefore keeps, per realisation and per regressor-availability pattern (interior
points share one; each edge or corner truncation is its own pooled class), the exponentially
forgotten moments

    R_ww(t) = λ R_ww(t−1) + Σ_points w(t−d) w(t−d)ᵀ,   r_wy(t) = λ r_wy(t−1) + Σ_points w(t−d) m(t)

accumulated by one batched GEMM over points per frame (no per-point P), and solves
R_ww a = r_wy every ``solve_every`` frames. Each frame brings thousands of samples instead of
one, so the memory 1/(1 − λ) can be a few tens of frames: the predictor re-converges within
tens of milliseconds after a wind change, where the per-point forgetting RLS needs 0.5–1 s.

``scheduled`` reuses the same moments to *estimate the wind speed*: the recent mean square
prediction error of any coefficient vector a is r_yy − 2 aᵀ r_wy + aᵀ R_ww a, so evaluating
every entry of the ideal lookup table costs a few n² products. The speed whose table entry
minimises it (refined by a parabola through the neighbours) is the estimate, and the ideal
table is applied there. The estimate is recorded per frame (``estimated_speed``).

Before the first solve both output the zero-order hold, like every kind.
"""
from __future__ import annotations

from .._torch import torch

from ..schema import Field, positive
from ._batched import bmm, matmul
from .analytic import PatternClasses, eigen_solve, pattern_index
from .base import Predictor, register
from .ideal import TABLE_PARAMETERS, SpeedTable, _patterns, table_bytes
from .regressors import band_columns, own_index, spatial_taps, stack_lags, tap_points
from .rls import forgetting_reason, startup_frames

__all__ = ["PooledMoments", "PooledPredictor", "ScheduledPredictor"]


class PooledMoments:
    """Exponentially forgotten regressor moments pooled over the points of each pattern.

    Parameters
    ----------
    R : int
        Realisations.
    point_pattern : Tensor (S,) long
        Pattern class of every point.
    n_pat : int
        Number of pattern classes P.
    n_reg : int
        Regressor length.
    forgetting : float
        λ per frame.
    dtype, device

    Attributes
    ----------
    Rww : Tensor (R, P, n_reg, n_reg)
    rwy : Tensor (R, P, n_reg)
    ryy : Tensor (R, P)
    weight : float
        Σ λ^j over the frames seen (the effective number of frames).
    """

    def __init__(self, R, point_pattern, n_pat, n_reg, forgetting, dtype, device):
        self.R, self.P, self.n = int(R), int(n_pat), int(n_reg)
        self.lam = float(forgetting)
        self.dtype, self.device = dtype, device
        self.classes = PatternClasses(point_pattern.to(device), self.P)
        self.reset()

    @property
    def main(self):
        """The largest class (the interior): its sums are all points' minus the others'."""
        return self.classes.main

    @property
    def others(self):
        return self.classes.others

    @property
    def bounds(self):
        return self.classes.bounds

    def reset(self):
        z = dict(dtype=self.dtype, device=self.device)
        self.Rww = torch.zeros((self.R, self.P, self.n, self.n), **z)
        self.rwy = torch.zeros((self.R, self.P, self.n), **z)
        self.ryy = torch.zeros((self.R, self.P), **z)
        self.weight = 0.0
        self._last_total = None   # the previous frame's all-point sum (``consecutive``)

    def frame_sums(self, taps, y, xo=None, consecutive=False):
        """Per-frame sums over each pattern's points.

        The few edge classes are summed from their own (small) regressors; the sums over all
        points come from GEMMs over the points axis, and the interior's are those minus the
        edges'.

        Parameters
        ----------
        taps : Tensor (R, T, s², S)
            Per-frame spatial taps (:func:`~mcengine.predictors.regressors.spatial_taps`),
            T ≥ k + Q − 1: update frame j's regressor has lag q block ``taps[:, j + Q − 1 − q]``
            (tap-major regressors would repeat every frame Q times).
        y : Tensor (R, k, S)
            The targets.
        xo : Tensor (R, K, n_reg, S_edge), K ≥ k, optional
            The edge points' tap-major regressors
            (:func:`~mcengine.predictors.regressors.tap_points` of ``others``; its first k
            frames are used). Default: gathered from ``taps``.
        consecutive : bool
            The frames continue those of the previous call (a predictor's consecutive chunks):
            then only the lag-0 rows of each frame's all-point sum are new, since entries at
            lags q, q' ≥ 1 are the previous frame's at q − 1, q' − 1 (the same points, the
            same frames). That cuts the GEMMs by Q. False: compute every entry.

        Returns
        -------
        G : Tensor (R, k, P, n_reg, n_reg), g : Tensor (R, k, P, n_reg), e : Tensor (R, k, P)
        """
        R, k, S = y.shape
        s2, n = taps.shape[2], self.n
        Q = n // s2
        z = dict(dtype=taps.dtype, device=taps.device)
        G = torch.empty((R, k, self.P, n, n), **z)
        g = torch.empty((R, k, self.P, n), **z)
        e = torch.empty((R, k, self.P), **z)
        # the edge classes' sums, and their total (the interior's are all points' minus it)
        G_edge = torch.zeros((R, k, n, n), **z)
        g_edge = torch.zeros((R, k, n), **z)
        e_edge = torch.zeros((R, k), **z)
        if self.others.numel():
            if xo is None:
                xo = stack_lags(taps.index_select(3, self.others), Q, k)
            # points-major, so that each class is a block of rows (GEMMs on views, no copies)
            xo = xo[:, :k].transpose(2, 3).contiguous()                 # (R, k, S_edge, n)
            yo = y.index_select(2, self.others)                           # (R, k, S_edge)
        for c, (lo, hi) in enumerate(zip(self.bounds[:-1], self.bounds[1:])):
            if c == self.main:
                continue
            if hi == lo:
                G[:, :, c], g[:, :, c], e[:, :, c] = 0.0, 0.0, 0.0
                continue
            xc, yc = xo[:, :, lo:hi], yo[..., lo:hi]
            # (a one-point class, a corner, as an outer product: a K = 1 GEMM is slow)
            G[:, :, c] = (matmul(xc.mT, xc) if hi - lo > 1
                          else xc[:, :, 0, :, None] * xc[:, :, 0, None, :])
            g[:, :, c] = matmul(yc.unsqueeze(2), xc).squeeze(2)
            e[:, :, c] = (yc * yc).sum(-1)
            G_edge += G[:, :, c]
            g_edge += g[:, :, c]
            e_edge += e[:, :, c]
        if not consecutive:
            x = stack_lags(taps, Q, k).reshape(R * k, n, S)               # (R k, n, S)
            g_total = bmm(y.reshape(R * k, 1, S), x.mT).reshape(R, k, n)
            total = bmm(x, x.mT).reshape(R, k, n, n)
        else:
            rows, g_total = lag0_products(taps, y, Q)
            total = torch.empty((R, k, n, n), **z)
            prev = self._last_total
            for j in range(k):
                if prev is None:                          # the very first frame: all of it
                    x0 = stack_lags(taps[:, :Q], Q, 1)[:, 0]                  # (R, n, S)
                    total[:, j] = bmm(x0, x0.mT)
                else:
                    total[:, j, s2:, s2:] = prev[:, :n - s2, :n - s2]
                    total[:, j, :s2] = rows[:, j]
                    total[:, j, s2:, :s2] = rows[:, j, :, s2:].mT
                prev = total[:, j]
            self._last_total = prev.clone()
        G[:, :, self.main] = total - G_edge
        g[:, :, self.main] = g_total - g_edge
        e[:, :, self.main] = (y * y).sum(-1) - e_edge
        return G, g, e

    def add(self, G, g, e):
        """Fold in one frame: G (R, P, n, n), g (R, P, n), e (R, P)."""
        self.Rww.mul_(self.lam).add_(G)
        self.rwy.mul_(self.lam).add_(g)
        self.ryy.mul_(self.lam).add_(e)
        self.weight = self.lam * self.weight + 1.0


#: output frames per GEMM of :func:`lag0_products` (more: fewer, larger GEMMs that compute
#: more products nobody needs; benchmarks/bench_pooled.py chose it at s3t5)
GROUP = 4


def lag0_products(taps, y, Q):
    """The lag-0 rows of every update frame's all-point sums, by GEMMs over frame groups.

    Frame j's regressor x_j stacks frames j + Q − 1 … j (:func:`stack_lags`); its new
    products are its lag-0 taps and its target against all of x_j. For a group of frames
    these are one GEMM of their lag-0 taps (and one of their targets) against the group's
    window of frames, both views of ``taps`` (:func:`band_columns`): the taps are read once
    per group instead of once per lag, at a few times the (cheap) flops.

    Parameters
    ----------
    taps : Tensor (R, T, s², S)
    y : Tensor (R, k, S)
    Q : int

    Returns
    -------
    rows : Tensor (R, k, s², Q·s²)
        Σ_p x_j[lag 0] x_jᵀ over all points.
    g : Tensor (R, k, Q·s²)
        Σ_p y_j x_jᵀ.
    """
    R, _, s2, S = taps.shape
    k, n = y.shape[1], Q * s2
    rows = torch.empty((R, k, s2, n), dtype=taps.dtype, device=taps.device)
    g = torch.empty((R, k, n), dtype=taps.dtype, device=taps.device)
    for j0 in range(0, k, GROUP):
        gl = min(GROUP, k - j0)
        cols = band_columns(gl, Q, s2, taps.device)                         # (gl, n)
        window = taps[:, j0:j0 + gl + Q - 1].reshape(R, (gl + Q - 1) * s2, S).mT
        head = taps[:, j0 + Q - 1:j0 + Q - 1 + gl].reshape(R, gl * s2, S)
        prod = bmm(head, window).view(R, gl, s2, -1)
        rows[:, j0:j0 + gl] = prod.gather(3, cols[None, :, None].expand(R, gl, s2, n))
        prod = bmm(y[:, j0:j0 + gl], window)
        g[:, j0:j0 + gl] = prod.gather(2, cols[None].expand(R, gl, n))
    return rows, g


def _solve(Rww, rwy, rcond, failed=None):
    """Ridge-stabilised SPD solve; unexcited (edge-truncated) entries get a unit diagonal.

    Where a factorisation fails (a ridge too small for the precision) every system of the
    call is solved by its eigen-pseudo-inverse instead (:func:`~.analytic.eigen_solve`).
    With ``failed`` (a list) the failure is not read back: a bool Tensor () saying whether
    it happened is appended, the Cholesky solution returned, and the caller redoes the work
    with ``failed=None`` if any did — on an accelerator each read is a wait for the device."""
    diag = torch.diagonal(Rww, dim1=-2, dim2=-1)
    scale = diag.amax(-1, keepdim=True).clamp_min(torch.finfo(Rww.dtype).tiny)
    dead = diag <= rcond * scale
    A = Rww + torch.diag_embed(torch.where(dead, scale, rcond * scale))
    L, info = torch.linalg.cholesky_ex(A)
    # two triangular solves: torch's cholesky_solve has a large fixed cost per small system
    z = torch.linalg.solve_triangular(L, rwy.unsqueeze(-1), upper=False)
    a = torch.linalg.solve_triangular(L.mT, z, upper=True).squeeze(-1)
    if failed is not None:
        failed.append((info != 0).any())
    elif bool((info != 0).any()):
        # eigh, not lstsq: torch's default CPU least squares (gelsy) rounds differently
        # from call to call, and CUDA's needs full rank
        n = A.shape[-1]
        a = eigen_solve(A.reshape(-1, n, n), rwy.reshape(-1, n), rcond).reshape(rwy.shape)
    return a.masked_fill(dead, 0.0)


class _PooledBase(Predictor):
    """Shared machinery: pattern classes, pooled moments, per-frame update-then-predict."""

    shares_regressors = False

    warmup = "forgetting"
    cost_per_nreg2 = 7.8e-11

    @classmethod
    def warmup_reason(cls, params, seconds, kind=None):
        return forgetting_reason(kind or cls.kind, params, seconds)

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, *, block=32,
                     spatial=None):
        """Each realisation's pooled moments (the running ones and a block of per-frame
        ones, per pattern class) and its coefficients."""
        pat = _patterns(n_reg, spatial)
        return int(realisations) * ((int(block) + 2) * pat * n_reg * n_reg * int(itemsize)
                                    + int(points) * n_reg * int(itemsize))

    def __init__(self, name, spatial, temporal, context, forgetting):
        super().__init__(name, spatial, temporal, context)
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"{name}: forgetting must be in (0, 1], got {forgetting}")
        self.patterns, self.point_pattern = pattern_index(self.available)
        self._own = own_index(self.s)
        self.moments = PooledMoments(self.R, self.point_pattern, self.patterns.shape[0],
                                     self.n_reg, forgetting, self.dtype, self.device)

    @classmethod
    def warmup_seconds(cls, params, dt, *, n_reg=1, delay=0, temporal=1):
        """The regressor fill plus the per-point RLS bound of its forgetting factor
        (:func:`~mcengine.predictors.rls.startup_frames`): pooling over the points only
        shortens the start-up (measured: pooled at λ = 0.95 and 0.99 within 1 % of its steady
        ratio by then)."""

        fill = super().warmup_seconds(params, dt, delay=delay, temporal=temporal)
        return fill + startup_frames(n_reg, dict(params).get("forgetting", 0.95)) * float(dt)

    def _reset_state(self):
        self.moments.reset()
        self._a = None  # (R, P, n_reg) once solved

    def _coefficients(self):
        if self._a is None:
            return self.zoh_coefficients()
        return self._a[:, self.point_pattern].reshape(self.R * self.S, self.n_reg)

    def _refresh(self, t):
        """Recompute ``self._a`` after frame t's update (subclasses decide when and how)."""
        raise NotImplementedError

    def _record(self):
        """Per-frame bookkeeping after the update (nothing by default)."""

    def _frames(self, G, g, e, k, learn):
        """The block's frames, each update then ``_refresh``: the coefficients (R, P, n) in
        force at each frame, None = ZOH."""
        coefs = []
        for j in range(k):  # frames of one block: each prediction after that frame's update
            if learn:
                self.moments.add(G[:, j], g[:, j], e[:, j])
                self._refresh(self.t + j)
            self._record()
            coefs.append(self._a)
        return coefs

    def _chunk(self, M, wind_speed, W=None):
        # Per-frame spatial taps of its own (W, the point-major block other kinds share, would
        # need transposing back, and tap-major regressors repeat each frame Q times): sums over
        # points and predictions are then plain GEMMs over the points axis, lags are views.
        R, S, n, k = self.R, self.S, self.n_reg, M.shape[1]
        frames = self._history.extend(M)                                  # (R, T, n, n)
        taps = spatial_taps(frames, self.s)                               # (R, T, s², S)
        others = self.moments.others
        xo = tap_points(frames, self.s, self.Q, others) if others.numel() else None
        learn = self.t >= self.first_update
        if learn:
            y = (M * self.mask).reshape(R, k, S)
            G, g, e = self.moments.frame_sums(taps, y, xo=xo, consecutive=True)
        else:
            G = g = e = None
        coefs = self._frames(G, g, e, k, learn)
        self.t += k
        if all(a is None for a in coefs):
            out = taps[:, -k:, self.s * self.s // 2]                     # the newest frames
        else:
            zoh = torch.zeros((R, self.moments.P, n), dtype=self.dtype, device=self.device)
            zoh[..., self._own] = 1.0
            A = torch.stack([zoh if a is None else a for a in coefs], 1)   # (R, k, P, n)
            out = self.moments.classes.apply_taps(taps, A, xo=xo)          # last k frames
        return out.reshape(R, k, self.n, self.n) * self.mask


@register("pooled")
class PooledPredictor(_PooledBase):
    """Shift-invariant forgetting LMMSE pooled over all points of each pattern class.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    forgetting : float
        λ per frame; memory about 1 / (1 − λ) frames of all points.
    solve_every : int
        Frames between solves (1: every frame).
    rcond : float
        Relative ridge added to the pooled covariance before the Cholesky solve.
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    parameters = {
        "forgetting": Field("float", 0.95, "a forgetting factor in (0, 1]", low=0.0, high=1.0,
                            low_open=True, sweep=True,
                            doc="Forgetting factor λ of the moments pooled over all points."),
        "solve_every": Field("int", 1, "a positive number of frames between solves", low=1,
                             unit="frames", doc="Frames between solves of the pooled filter."),
        "rcond": positive("a positive relative ridge for the pooled solve", 1e-10,
                          doc="Relative ridge added to the pooled covariance before the solve."),
    }

    def __init__(self, name, spatial, temporal, context, forgetting=0.95, solve_every=1,
                 rcond=1e-10):
        super().__init__(name, spatial, temporal, context, forgetting)
        self.solve_every = int(solve_every)
        if self.solve_every < 1:
            raise ValueError(f"{name}: solve_every must be >= 1, got {solve_every}")
        self.rcond = float(rcond)
        self._failed = None
        self._reset_state()

    def _frames(self, G, g, e, k, learn):
        # The solves' failures are read once per block, not once per solve: the block runs
        # with them unread, and again from its start, each solve checked, if one failed.
        if not learn:
            return super()._frames(G, g, e, k, learn)
        m = self.moments
        start = (m.Rww.clone(), m.rwy.clone(), m.ryy.clone(), m.weight, self._a)
        self._failed = []
        try:
            coefs = super()._frames(G, g, e, k, learn)
            failed = self._failed
        finally:
            self._failed = None
        if failed and bool(torch.stack(failed).any()):
            m.Rww, m.rwy, m.ryy, m.weight, self._a = start
            coefs = super()._frames(G, g, e, k, learn)
        return coefs

    def _refresh(self, t):
        if (t - self.first_update) % self.solve_every == 0:
            self._a = _solve(self.moments.Rww, self.moments.rwy, self.rcond, self._failed)


@register("scheduled")
class ScheduledPredictor(_PooledBase):
    """The ideal lookup table applied at a wind speed estimated from the measurements alone.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    forgetting : float
        λ of the pooled moments the estimate minimises the prediction error over.
    estimate_every : int
        Frames between estimates.
    speed_step, max_speed : float
        The table, m/s (as for ``ideal``).
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    needs_table = True
    uses_statistics = True
    frame_records = ("estimated_speed",)
    # its speed estimate and table look-up on top of the pooled learning
    cost_per_nreg2 = 8.7e-11
    parameters = {
        "forgetting": Field("float", 0.95, "a forgetting factor in (0, 1]", low=0.0, high=1.0,
                            low_open=True, sweep=True,
                            doc="Forgetting factor λ of the pooled moments the speed estimate "
                            "fits."),
        "estimate_every": Field("int", 1, "a positive number of frames between estimates",
                                low=1, unit="frames",
                                doc="Frames between wind-speed estimates."),
        **TABLE_PARAMETERS,
    }

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, *, block=32,
                     spatial=None):
        """The pooled moments, plus the speed table and each realisation's block of it."""
        pat = _patterns(n_reg, spatial)
        return (super().memory_bytes(points, realisations, n_reg, itemsize, params,
                                     block=block, spatial=spatial)
                + table_bytes(params, pat, n_reg)
                + int(realisations) * 2 * int(block) * pat * n_reg * int(itemsize))

    def __init__(self, name, spatial, temporal, context, forgetting=0.95, estimate_every=1,
                 speed_step=0.05, max_speed=None):
        super().__init__(name, spatial, temporal, context, forgetting)
        c = context
        self.table = SpeedTable(self.s, self.Q, c.grid.pitch, c.r0, c.L0, c.dt, self.d,
                                c.wind_direction, c.noise_variance, self.patterns,
                                speed_step, max_speed, c.statistics)
        self._table = self.table.a.to(self.device, self.dtype)          # (V, P, n_reg)
        self.estimate_every = int(estimate_every)
        if self.estimate_every < 1:
            raise ValueError(f"{name}: estimate_every must be >= 1, got {estimate_every}")
        self._main = self.moments.main  # the interior class carries the speed information
        self._reset_state()

    def _reset_state(self):
        super()._reset_state()
        self.speed = None                 # Tensor (R,) current estimate
        self._speeds = []

    def estimate_speed(self):
        """Speed (R,) whose table entry minimises the pooled recent prediction error."""
        m = self._main
        Rww, rwy = self.moments.Rww[:, m], self.moments.rwy[:, m]      # (R, n, n), (R, n)
        a = self._table[:, m]                                           # (V, n)
        # Per realisation, never a GEMM whose rows are the chunk's realisations (einsum and
        # rwy @ a.T were): its rounding changed with the chunk size. a Rww is a batched
        # product of one (V, n) x (n, n) per realisation (_batched.bmm); the rest sums along n.
        quad = (bmm(a.expand(Rww.shape[0], -1, -1), Rww) * a).sum(-1)      # (R, V)
        err = quad - 2.0 * (rwy.unsqueeze(1) * a).sum(-1)               # (R, V), + r_yy
        i = torch.argmin(err, dim=1)
        V = a.shape[0]
        i0 = i.clamp(1, V - 2)
        e_m, e_0, e_p = (err.gather(1, (i0 + o)[:, None])[:, 0] for o in (-1, 0, 1))
        curv = e_m - 2 * e_0 + e_p
        frac = torch.where(curv > 0, 0.5 * (e_m - e_p) / curv.clamp_min(1e-300),
                           torch.zeros_like(curv)).clamp(-1.0, 1.0)
        edge = (i == 0) | (i == V - 1)
        pos = torch.where(edge, i.to(self.dtype), i0.to(self.dtype) + frac)
        return pos * self.table.step

    def _refresh(self, t):
        if (t - self.first_update) % self.estimate_every == 0:
            self.speed = self.estimate_speed()
            self._a = self.table.lookup(self.speed, self._table)        # (R, P, n_reg)

    def _record(self):
        nan = torch.full((self.R,), float("nan"), dtype=self.dtype, device=self.device)
        self._speeds.append(nan if self.speed is None else self.speed)

    def step_block(self, M, wind_speed=None, regressors=None):
        self._speeds = []
        return super().step_block(M, wind_speed, regressors)

    def extra_outputs(self):
        """``estimated_speed``: Tensor (R, k), m/s, the estimate in force at each frame of the
        last block (NaN before the first estimate)."""
        if not self._speeds:
            return {}
        return {"estimated_speed": torch.stack(self._speeds, 1)}
