"""Analytic (theoretical-covariance) LMMSE predictors under frozen flow, with measurement noise.

For a regressor of measurements m = φ + n at (x_i, t − q_i) and the target φ(x_0, t + d), frozen
flow φ(x, t) = φ0(x − s(t) ê) at constant speed v gives (docs/physics.md)

    cov(w_i, w_j) = C(|x_i − x_j + v·dt·(q_i − q_j) ê|) + σ_n² δ_ij,
    cov(w_i, y)   = C(|x_i − x_0 + v·dt·(q_i + d) ê|),

with C the von Kármán covariance; the optimal coefficients are a = (C_ww + σ_n² I)⁻¹ c_wy and
the residual variance of the true phase is C(0) − c_wyᵀ a. The point upwind of the target,
x_0 − v·dt·(q + d) ê, is the best-correlated one. ê = (cos θ, sin θ) in the grid's (x, y), x
along axis 1; θ = 0 is wind toward +x.

Edge points: entries flagged unavailable (neighbours outside grid/aperture, which the
regressors fill with zeros) are removed from the problem exactly — their rows/columns are
decoupled and their coefficients are zero — so the result is the optimal predictor for the
truncated neighbourhood.

The covariance depends on a pair of regressor entries only through the offset (Δa, Δb, Δq), so
C(r) is evaluated on the (2s − 1)² (2Q − 1) distinct offsets per speed and then gathered; tables
over hundreds of speeds cost well under a second.
"""
from __future__ import annotations


import numpy as np
from .._torch import torch

from .._reproducible import one_mkl_thread
from ..turbulence.spectral import space_time_covariance
from ..turbulence.von_karman import von_karman_covariance, von_karman_variance
from ._batched import bmm
from .ckernel import matvec
from .regressors import band_columns, stack_lags

__all__ = ["PatternClasses", "analytic_covariances", "analytic_predictor", "solve_patterns",
           "solve_psd", "eigen_solve"]


def _offsets(s, Q):
    q, a, b = np.meshgrid(np.arange(Q), np.arange(s), np.arange(s), indexing="ij")
    h = s // 2
    return q.ravel(), (a.ravel() - h), (b.ravel() - h)   # lag, row offset (y), column offset (x)


def _space_time(ox, oy, lag, r0, L0, dt, boiling):
    """C(|(ox, oy)|) times the boiling decorrelation at ``lag`` frames (docs/physics.md,
    "Boiling"): e^{−lag dt / T} for p = 0, the quadrature over the spectral cells for p ≠ 0.
    ox, oy (V, m) m and lag (m,) frames >= 0."""
    lag = np.broadcast_to(np.abs(np.asarray(lag, dtype=float)), ox.shape)
    if boiling is None:
        return von_karman_covariance(np.hypot(ox, oy), r0, L0)
    T, p, _ = boiling
    if p == 0:
        return np.exp(-lag * dt / T) * von_karman_covariance(np.hypot(ox, oy), r0, L0)
    sep = np.stack([ox.ravel(), oy.ravel()], 1)
    return space_time_covariance(sep, lag.ravel(), r0, L0, dt, boiling,
                                 order=3).reshape(ox.shape)


def analytic_covariances(s, Q, pitch, r0, L0, speeds, dt, delay, direction=0.0,
                         noise_variance=0.0, fractions=None, boiling=None):
    """Theoretical C_ww (with noise) and c_wy of an sNtM predictor for a list of wind speeds.

    Parameters
    ----------
    s, Q : int
        Spatial (odd) and temporal order; regressor order ``q·s² + a·s + b`` as in
        :mod:`mcengine.predictors.regressors`.
    pitch : float
        Point spacing, m.
    r0, L0 : float
        Fried parameter at the sensing wavelength (the total) and outer scale, m; with
        ``fractions``, ``L0`` may be one per layer (L,).
    speeds : array_like (V,), or (V, L) / (L,) with ``fractions``
        Wind speeds, m/s.
    dt : float
        Frame interval, s.
    delay : int
        Prediction horizon d in frames.
    direction : float, array_like (V,), or (V, L) / (L,) with ``fractions``
        Wind direction θ in degrees (0: toward +x, along axis 1), any angle.
    noise_variance : float
        σ_n², rad² per measurement (white in space and time).
    fractions : array_like (L,), optional
        Cn² fractions of independent frozen-flow layers: C = Σₗ C(|δ + vₗ dt Δq êₗ|; r0ₗ, L0ₗ)
        with r0ₗ = r0 fₗ^(−3/5) (physics.md, "Wind vectors and layers").
    boiling : tuple (T, p, κ0) or None; with ``fractions`` a sequence of L of them
        Boiling screens' exact space-time covariance (each covariance at a lag of ℓ frames
        times the modes' α^ℓ; docs/physics.md, "Boiling"); None: frozen flow.

    Returns
    -------
    C_ww : ndarray (V, n_reg, n_reg)
    c_wy : ndarray (V, n_reg)
    c00 : float
        C(0), the phase variance.
    """
    if fractions is not None:
        f = np.asarray(fractions, dtype=float).reshape(-1)
        L = f.size
        v = np.asarray(speeds, dtype=float)
        v = v[None, :] if v.ndim == 1 else v                       # (L,): one combination
        if v.ndim != 2 or v.shape[1] != L:
            raise ValueError(f"speeds: expected (V, L={L}) layer speeds, got shape {v.shape}")
        th = np.broadcast_to(np.asarray(direction, dtype=float), v.shape)
        L0s = np.broadcast_to(np.asarray(L0, dtype=float), (L,))
        boils = list(boiling) if boiling is not None else [None] * L
        parts = [analytic_covariances(s, Q, pitch, r0 * f[l] ** -0.6, float(L0s[l]), v[:, l], dt,
                                      delay, th[:, l], 0.0, boiling=boils[l]) for l in range(L)]
        C_ww = sum(p[0] for p in parts) + noise_variance * np.eye(parts[0][0].shape[-1])[None]
        return C_ww, sum(p[1] for p in parts), float(sum(p[2] for p in parts))
    speeds = np.atleast_1d(np.asarray(speeds, dtype=float))
    q, a, b = _offsets(s, Q)
    th = np.radians(np.asarray(direction, dtype=float))
    th = th if th.ndim == 0 else th.reshape(-1, 1)                 # () or (V, 1)
    ex, ey = np.cos(th), np.sin(th)
    shift = speeds[:, None] * dt                                   # (V, 1): metres per frame
    # Cross-covariance with the target: separation x_i − x_0 + v dt (q_i + d) ê.
    dx = b[None] * pitch + shift * (q[None] + delay) * ex
    dy = a[None] * pitch + shift * (q[None] + delay) * ey
    c_wy = _space_time(dx, dy, q + delay, r0, L0, dt, boiling)
    # Auto-covariance on distinct offsets (Δq, Δa, Δb), then gathered.
    dq = np.arange(-(Q - 1), Q)
    da = np.arange(-(s - 1), s)
    dq3, da3, db3 = np.meshgrid(dq, da, da, indexing="ij")
    ox = db3.ravel()[None] * pitch + shift * dq3.ravel()[None] * ex
    oy = da3.ravel()[None] * pitch + shift * dq3.ravel()[None] * ey
    table = _space_time(ox, oy, dq3.ravel(), r0, L0, dt, boiling)  # (V, n_off)
    nd = 2 * s - 1
    idx = (((q[:, None] - q[None]) + Q - 1) * nd + (a[:, None] - a[None] + s - 1)) * nd \
        + (b[:, None] - b[None] + s - 1)
    C_ww = table[:, idx]
    C_ww = C_ww + noise_variance * np.eye(len(q))[None]
    return C_ww, c_wy, float(von_karman_variance(r0, L0))


def _matvec(A, v):
    """A v for a batch: A (B, n, n), v (B, n) -> (B, n), rounded alike whatever B is
    (:func:`mcengine.predictors._batched.bmm`): a filter solved alone — one new velocity of the
    ideal, the one uncertified filter of a chunk — gets the bits it gets beside others.
    On CPU the compiled :func:`~.ckernel.matvec` gives those bits (for a transposed view it
    reads the matrix below it, without a copy)."""
    fast = None
    if A.ndim == 3:
        fast = (matvec(A.mT, v, transpose=True) if A.stride(-2) == 1 and A.stride(-1) != 1
                else matvec(A, v))
    return bmm(A, v.unsqueeze(-1))[..., 0] if fast is None else fast


def solve_psd(C, c, rcond=1e-13):
    """Solve C a = c for symmetric positive semi-definite C by an eigen-pseudo-inverse.

    Parameters
    ----------
    C : Tensor (..., n, n)
    c : Tensor (..., n)
    rcond : float
        Eigenvalues below ``rcond · max eigenvalue`` (per matrix) are discarded: the
        documented cut-off of the batch and analytic solvers.

    Returns
    -------
    Tensor (..., n)
        In the dtype of ``C``; computed in float64 whatever the input precision.

    Notes
    -----
    The result is the pseudo-inverse solution, but the eigen-decomposition is only done where
    it can differ from the plain inverse. With C = L Lᵀ, ‖L⁻¹‖_F² = trace C⁻¹ = Σ 1/λ_i, so
    λ_min ≥ 1 / ‖L⁻¹‖_F², and λ_max ≤ trace C: a matrix whose Cholesky factor exists and for
    which ``1 / ‖L⁻¹‖_F² > rcond · trace C`` has every eigenvalue above the cut, and its
    Cholesky solve *is* the pseudo-inverse solution. The others (singular ones, e.g. edge
    points' structurally empty taps, or condition numbers within n² of 1/rcond) go through
    ``eigh``. For 5476 × 6 batch filters of 45 regressors that is about 4× faster than
    ``eigh`` on all of them.
    """
    dtype = C.dtype
    C64, c64 = C.to(torch.float64), c.to(torch.float64)
    n = C64.shape[-1]
    L, info = torch.linalg.cholesky_ex(C64)
    ok = info == 0
    a = torch.zeros_like(c64)
    if bool(ok.any()):
        every = bool(ok.all())      # the usual case: no (B, n, n) copies by the mask
        eye = torch.eye(n, dtype=torch.float64, device=C64.device)
        with one_mkl_thread():      # an inverse: its rounding would follow the threads
            Linv = torch.linalg.solve_triangular(L.contiguous() if every else L[ok],
                                                 eye.expand(int(ok.sum()), n, n), upper=False)
        trace_inv = torch.linalg.matrix_norm(Linv).square()
        trace = torch.diagonal(C64, dim1=-2, dim2=-1).sum(-1)[ok]
        certified = 1.0 / trace_inv > rcond * trace
        solved = _matvec(Linv.mT, _matvec(Linv, c64 if every else c64[ok]))
        if every:
            a = solved
        else:
            a[ok] = solved
        ok[ok.clone()] = certified                     # the uncertified are redone below
    rest = ~ok
    if bool(rest.any()):
        a[rest] = eigen_solve(C64[rest], c64[rest], rcond)
    return a.to(dtype)


def eigen_solve(C, c, rcond):
    """The eigen-pseudo-inverse solution of C a = c (C (B, n, n) symmetric PSD, float64):
    eigenvalues below ``rcond`` × the largest are discarded."""
    evals, evecs = torch.linalg.eigh(C)
    cut = rcond * evals[..., -1:].clamp_min(0)
    inv = torch.where(evals > cut,
                      1.0 / torch.where(evals > cut, evals, torch.ones_like(evals)),
                      torch.zeros_like(evals))
    return _matvec(evecs, inv * _matvec(evecs.mT, c))


def analytic_predictor(s, Q, pitch, r0, L0, speeds, dt, delay, direction=0.0,
                       noise_variance=0.0, available=None, rcond=1e-13, fractions=None,
                       boiling=None):
    """Optimal stationary sNtM predictors and their residual variances.

    Parameters
    ----------
    s, Q, pitch, r0, L0, speeds, dt, delay, direction, noise_variance, fractions, boiling
        As in :func:`analytic_covariances` (``fractions``: layered frozen flow).
    available : array_like (P, n_reg) bool, optional
        Availability patterns (e.g. the distinct rows of
        :func:`~mcengine.predictors.regressors.availability`); default one full pattern.
    rcond : float
        Cut-off of :func:`solve_psd`.

    Returns
    -------
    a : Tensor (V, P, n_reg) float64
        Coefficients; zero on unavailable entries.
    residual : Tensor (V, P) float64
        Predicted residual variance of the true phase, C(0) − c_wyᵀ a, rad².
    """
    C_ww, c_wy, c00 = analytic_covariances(s, Q, pitch, r0, L0, speeds, dt, delay, direction,
                                           noise_variance, fractions, boiling)
    return solve_patterns(C_ww, c_wy, c00, available, rcond)


def solve_patterns(C_ww, c_wy, c00, available=None, rcond=1e-13):
    """LMMSE coefficients and residual variances from covariances, per availability pattern.

    Parameters
    ----------
    C_ww : array_like (V, n_reg, n_reg)
        Regressor covariance with noise, rad².
    c_wy : array_like (V, n_reg)
        Regressor-target covariance, rad².
    c00 : float
        Target variance, rad².
    available : array_like (P, n_reg) bool, optional
        Availability patterns; default one full pattern.
    rcond : float
        Cut-off of :func:`solve_psd`.

    Returns
    -------
    a : Tensor (V, P, n_reg) float64
    residual : Tensor (V, P) float64
        c00 − c_wyᵀ a, rad².
    """
    C_ww = torch.as_tensor(C_ww, dtype=torch.float64)
    c_wy = torch.as_tensor(c_wy, dtype=torch.float64)
    n_reg = c_wy.shape[-1]
    if available is None:
        available = torch.ones((1, n_reg), dtype=torch.bool)
    m = torch.as_tensor(np.asarray(available), dtype=torch.float64)
    out_a, out_res = [], []
    for p in range(m.shape[0]):                  # patterns: a handful, built once
        mp = m[p]
        Cp = C_ww * (mp[:, None] * mp[None]) + torch.diag(1.0 - mp)
        cp = c_wy * mp
        ap = solve_psd(Cp, cp, rcond) * mp
        out_a.append(ap)
        out_res.append(c00 - torch.linalg.vecdot(cp, ap))
    return torch.stack(out_a, 1), torch.stack(out_res, 1)


def pattern_index(available):
    """Distinct availability patterns and each point's pattern.

    Parameters
    ----------
    available : Tensor (S, n_reg) bool

    Returns
    -------
    patterns : Tensor (P, n_reg) bool
    index : Tensor (S,) long
        ``patterns[index[p]] == available[p]``.
    """
    patterns, index = torch.unique(available.cpu(), dim=0, return_inverse=True)
    return patterns, index.to(available.device)


class PatternClasses:
    """Points grouped by availability pattern, for kinds with one coefficient set per class.

    Frozen flow is homogeneous, so a shift-invariant kind (``ideal``, ``pooled``,
    ``scheduled``) has one coefficient vector per pattern class rather than per point. Most
    points are interior (the *main* class); the edge classes are small. Applying per-class
    coefficients therefore reads the regressors once for the main class and only the edge
    points' again, instead of spreading the coefficients over every point first.

    Parameters
    ----------
    point_pattern : Tensor (S,) long
        Class of every point (as :func:`pattern_index` returns).
    n_pat : int
        Number of classes P.

    Attributes
    ----------
    main : int
        The largest class.
    others : Tensor (S_edge,) long
        The points not in ``main``, sorted by class (stable).
    bounds : list of int
        Class c's points are ``others[bounds[c]:bounds[c + 1]]``.
    """

    def __init__(self, point_pattern, n_pat):
        self.point_pattern = point_pattern
        self.P = int(n_pat)
        pp = point_pattern.cpu()
        counts = torch.bincount(pp, minlength=self.P)
        self.main = int(torch.argmax(counts))
        others = torch.nonzero(pp != self.main)[:, 0]
        others = others[torch.argsort(pp[others], stable=True)]
        self.others = others.to(point_pattern.device)
        self._others_class = point_pattern.index_select(0, self.others)
        sizes = torch.bincount(pp[others], minlength=self.P)
        self.bounds = [0, *torch.cumsum(sizes, 0).tolist()]

    def apply(self, w, A):
        """Predictions a_{class(p)}(t)ᵀ w_p(t) of every point.

        Parameters
        ----------
        w : Tensor (R, S, k, n_reg)
            Regressors.
        A : Tensor (R, k, P, n_reg)
            Coefficients of every class at every frame.

        Returns
        -------
        Tensor (R, S, k)
        """
        # vecdot (multiply, then sum): einsum would make this a batch of (1 × n)(n × 1) GEMMs
        out = torch.linalg.vecdot(w, A[:, :, self.main].unsqueeze(1))
        if self.others.numel():
            out[:, self.others] = torch.einsum("rekn,rken->rek", w[:, self.others],
                                               A[:, :, self._others_class])
        return out

    def apply_taps(self, taps, A, xo=None):
        """:meth:`apply` for per-frame spatial taps.

        Parameters
        ----------
        taps : Tensor (R, T, s², S)
            :func:`~mcengine.predictors.regressors.spatial_taps`; the coefficients apply to
            the regressors of its last k output frames (lag q of output frame j is frame
            j + Q − 1 − q), as a block's predictions need.
        A : Tensor (R, k, P, n_reg)
        xo : Tensor (R, K, n_reg, S_edge), optional
            The edge points' tap-major regressors (their last k frames are used). Default:
            gathered from ``taps``.

        Returns
        -------
        Tensor (R, k, S)
        """
        R, T, s2, S = taps.shape
        k, n = A.shape[1], A.shape[3]
        Q = n // s2
        a = A[:, :, self.main]                                             # (R, k, n)
        # One GEMM against the window of the last k + Q − 1 frames (a view), the coefficients
        # scattered into their lags' columns: the taps are read once instead of once per lag.
        C = torch.zeros((R, k, (k + Q - 1) * s2), dtype=taps.dtype, device=taps.device)
        C.scatter_(2, band_columns(k, Q, s2, taps.device)[None].expand(R, k, n), a)
        out = bmm(C, taps[:, T - k - Q + 1:].reshape(R, (k + Q - 1) * s2, S))
        if self.others.numel():
            xo = (stack_lags(taps[:, T - k - Q + 1:].index_select(3, self.others), Q)
                  if xo is None else xo[:, -k:])
            out[..., self.others] = torch.linalg.vecdot(xo.transpose(2, 3),
                                                        A[:, :, self._others_class])
        return out


# (the kind builds on the functions above)
from ..schema import nonnegative  # noqa: E402
from .base import Predictor, apply_coefficients, register  # noqa: E402


@register("analytic")
class AnalyticPredictor(Predictor):
    """The optimal stationary predictor for a design speed, with its predicted residual variance.

    Coefficients from :func:`analytic_predictor` with the context's r0, L0, noise variance and
    wind direction, per availability pattern (edge points get the optimum for their truncated
    neighbourhood). Static; it never learns.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    speed : float, optional
        Design speed, m/s. ``None``: each realisation is designed at the true speed of the
        first frame it sees (``wind_speed`` must then be passed to the first ``step``).

    Attributes
    ----------
    residual_variance : Tensor (R, S)
        C(0) − c_wyᵀ a of each point's filter, rad² (true-phase residual at t + d).
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    uses_statistics = True
    warmup = "fill"
    colour = "tab:purple"
    parameters = {
        "speed": nonnegative("a non-negative design speed in m/s", None, nullable=True,
                             unit="m/s", doc="Design speed of the fixed optimal filter; null: "
                             "each realisation's speed at its first frame."),
    }

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, **_):
        """The designed coefficients (once) and each realisation's copy."""
        return (1 + int(realisations)) * int(points) * n_reg * int(itemsize)

    def __init__(self, name, spatial, temporal, context, speed=None):
        super().__init__(name, spatial, temporal, context)
        self.speed = None if speed is None else float(speed)
        self.patterns, self.point_pattern = pattern_index(self.available)
        self._reset_state()

    def design(self, speeds):
        """Coefficients for per-realisation speeds.

        Parameters
        ----------
        speeds : array_like (R,) or scalar

        Returns
        -------
        a : Tensor (R, S, n_reg)
        residual : Tensor (R, S)
        """
        v = torch.as_tensor(speeds, dtype=torch.float64).reshape(-1).expand(self.R).cpu()
        uniq, inv = torch.unique(v, return_inverse=True)
        c = self.ctx
        if c.statistics is None:
            a, res = analytic_predictor(self.s, self.Q, c.grid.pitch, c.r0, c.L0, uniq.numpy(),
                                        c.dt, self.d, c.wind_direction, c.noise_variance,
                                        self.patterns)
        else:
            C_ww, c_wy, c00 = c.statistics.covariances(self.s, self.Q, uniq.numpy(), self.d,
                                                       c.noise_variance)
            a, res = solve_patterns(C_ww, c_wy, c00, self.patterns)
        a = a.to(self.device, self.dtype)[inv][:, self.point_pattern]
        res = res.to(self.device, self.dtype)[inv][:, self.point_pattern]
        return a, res

    def _reset_state(self):
        if self.speed is not None:
            a, self.residual_variance = self.design(self.speed)
            self.a = a.reshape(self.R * self.S, self.n_reg)
        else:
            self.a, self.residual_variance = None, None

    def _coefficients(self):
        if self.a is None:
            raise RuntimeError(f"{self.name}: no design speed yet (speed: null and no wind_speed seen)")
        return self.a

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        if self.a is None:
            if wind_speed is None:
                raise ValueError(f"{self.name}: analytic predictor with speed null needs "
                                 "wind_speed on its first step")
            a, self.residual_variance = self.design(wind_speed[:, 0])
            self.a = a.reshape(self.R * self.S, self.n_reg)
        return apply_coefficients(w_predict, self.a)
