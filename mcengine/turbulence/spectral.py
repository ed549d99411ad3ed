"""Frozen-flow screens as a stratified spectral sum: any wind direction, any path, layers.

Method
------
Each realisation's frozen screen is a sum of Fourier modes on a **tensor-product grid of
wavevectors** covering the square |kx|, |ky| <= ``k_max`` (cycles/m):

    φ0(x) = Re Σ_{a,b} Z_ab exp(2πi (kx_a x + ky_b y)),   E|Z_ab|² = 2 W(kx_a, ky_b) |I_a| |J_b|

where the axis is cut into cells I_a (and J_b, the same cuts): a central cell of width
1/(4 L0), linear cells of 1/(4 L0) up to about 1/L0, then ``modes_per_octave`` log-spaced
cells per octave up to ``k_max``. Per realisation, kx_a is drawn uniformly in I_a and ky_b
in J_b (so the mode is uniform in its cell) and Z_ab is complex Gaussian. Averaged over the
jitter, E[W(k) |cell|] cos(2πk·r) is exactly ∫_cell W cos(2πk·r) dk, so the **covariance of
the ensemble is exactly** ∫_{square} W(k) cos(2π k·r) dk = C(r) minus the power outside the
square (above ``k_max`` = 2000 m⁻¹: 5e-4 of D at a 5 mm shift, less at larger ones). Given its
wavevectors a realisation is a Gaussian field; how closely *one* realisation's spatial and
temporal statistics follow C(r) is set by the mode count (``modes_per_octave``): the tests
measure the per-realisation spread.

Frozen flow is exact for **any path**: the frame at displacement c is φ0(x − c), i.e. the
phase ramp exp(−2πi k·c) on every mode. The ramp is separable in kx and ky, so with
Ex_c[a, j] = exp(2πi kx_a (x_j − cx)) and Ey_c[b, i] = exp(2πi ky_b (y_i − cy)) a frame is
two GEMMs, φ = Re(Ey_cᵀ Z Ex_c): no interpolation, no lattice along any direction, so wind
direction, turns and sub-millimetre shifts cost nothing extra and lose no power (the pitfall
of physics.md). The ramp's phase is reduced modulo one cycle in float64 before the complex64
GEMMs (k x reaches 10⁶ cycles over a long run); float32 rounding adds ~1e-5 rad to a frame.

The path is c_k = Σ_{j<k} (v_j + v_{j+1}) dt / 2 with v = s (cos θ, sin θ), the integral of
the linearly interpolated velocity vector (θ in degrees from +x (columns) toward +y (rows)).
``sampling='subaperture'`` multiplies each mode by sinc(Δ kx) sinc(Δ ky), the exact box
average of a plane wave.

Memory and cost
---------------
With K modes per axis (:func:`axis_cells`; K = 133 at L0 = 24 m, 4 per octave, k_max =
2000 m⁻¹: 17 689 modes), the state is R K² complex64 plus the bases (complex, and the real
[Re Ey, −Im Ey] of the products below), 8 R (K² + 3 K n) bytes (0.38 MB per realisation at
74 × 74), and a block of k frames needs about
8 R k (4 K n + 2 n²) bytes of temporaries (:func:`spectral_memory` gives the total, per layer
for the state). Nothing depends on the run length or the speed: no strip, no wrap, any path.

The products are real and in a fixed order. With M = Z Ex_c, [Re M; Im M] is the real
(2K × 2K) matrix [[Re Z, −Im Z], [Im Z, Re Z]] (read in place from Z) times [Re Ex_c; Im Ex_c],
and the frame Re(Ey_cᵀ M) is [Re Ey_cᵀ, −Im Ey_cᵀ] times [Re M; Im M]: 8 K² n + 4 K n² real
flops per realisation-frame (13 Mflop at 74 × 74, K = 133; the complex product of the real
part needs 16). They run in the compiled ``mce_gemm`` / ``mce_gemm_complex``
(:func:`mcengine.predictors.framekernels.gemm`): every entry summed over its inner index in
order, each product rounded before its add, so a frame has the same bits on any CPU, vector
width, thread count and blocking, and a boiling frame's own product sums exactly as its share
of a block's. MKL's complex GEMM under ``MKL_CBWR=COMPATIBLE`` (the reproducible branch, see
:mod:`mcengine._reproducible`) ran these at 38 GF/s on one AMD EPYC core, the compiled products
at 45–90 (``benchmarks/bench_screens.py``). Without a C compiler the frames come from
``torch.bmm``: the same frames to float32 rounding (2e-5 of their RMS at most,
tests/test_fixed_order_products.py), other bits — the code fingerprint records the compiler,
so a dataset never mixes the two. On another device, ``torch.bmm``.

Boiling
-------
With ``boiling_timescale`` T the screen also evolves: each mode's amplitude is a stationary
AR(1) process per frame, Z(t+1) = α Z(t) + sqrt(1 − α²) σ W(t), W standard complex Gaussian,
σ² = E|Z|², α(κ) = exp(−dt / τ(κ)), τ(κ) = T (|κ| / κ0)^(−p) with |κ| in cycles/m (``boiling_
exponent`` p, ``boiling_reference`` κ0). Frame 0 shows Z(0), the frozen screen; frame t shows
Z(t) at its displacement c_t. The marginal statistics stay those of the frozen sum and the
space-time covariance is Σ W |cell| α^{τ/dt} cos(2πκ·(Δx − Δc)) (docs/physics.md,
"Boiling"). Innovations come from each realisation's own ``boiling`` stream, one draw per
frame, so a realisation's numbers do not depend on the block size, chunk or ensemble.
Boiling adds 24 R K² bytes of state (the frame-0 amplitudes for ``reset``, α and the
innovation scale per real and imaginary part) and 8 R k K² bytes per block (each frame's
amplitudes, drawn in the realisation-major order of the GEMMs, so never copied). A boiling
frame does the frozen frame's multiply-adds, but as its own (K × K)(K × n) GEMM instead of a
share of one (K × K)(K × k n) GEMM per realisation; the per-frame draw of 2 K² normals and the
update (2 K² multiplies, 2 K² multiply-adds) are all it adds.

What is exact and what is a parameter
-------------------------------------
Exact: the frozen-flow geometry for any path (a frame is φ0(x − c) to float64 phase
precision), the ensemble covariance ∫_{|kx|,|ky| <= k_max} W cos(2πk·r) dk (unbiased
jitter), subaperture averaging. Set by parameters: the power above ``k_max`` that is left out,
and how closely one realisation's statistics follow the ensemble (``modes_per_octave``; the
ensemble mean does not depend on it).
"""
from __future__ import annotations

import math

import numpy as np
from .._torch import torch

from ..seeding import realisation_keys, torch_generator
from .von_karman import von_karman_psd_constant

__all__ = ["SpectralScreens", "axis_cells", "boiling_alpha", "check_boiling",
           "space_time_covariance", "spectral_memory", "wind_path"]


def axis_cells(L0, k_max=2000.0, modes_per_octave=4):
    """Cell edges of one wavevector axis, cycles/m.

    Parameters
    ----------
    L0 : float
        Outer scale, m (sets the linear cells near 0: 1/(4 L0) wide up to ~1/L0).
    k_max : float
        Highest frequency, cycles/m.
    modes_per_octave : int
        Log-spaced cells per octave above 1/L0.

    Returns
    -------
    ndarray (K + 1,)
        Increasing edges, symmetric about 0, K = 2 N + 1 cells (one centred on 0).
    """
    if not (isinstance(modes_per_octave, (int, np.integer)) and modes_per_octave >= 1):
        raise ValueError(f"modes_per_octave: expected a positive integer, got {modes_per_octave!r}")
    d = 0.25 / L0
    pos = list((np.arange(5) + 0.5) * d)                      # 0.5 d .. 4.5 d ≈ 1.1 / L0
    ratio = 2.0 ** (1.0 / modes_per_octave)
    while pos[-1] < k_max:
        pos.append(pos[-1] * ratio)
    pos = np.asarray(pos)
    return np.concatenate([-pos[::-1], pos])


#: Seconds per flop of a frame's products and per boiling innovation (its normal draw and
#: update) on the 2-core reference machine, two threads, quiet host: 0.16 ms per
#: realisation-frame for 13.4 Mflop at 74², K = 133 (``benchmarks/bench_screens.py``), and
#: boiling's 0.26 ms over the frozen frame for 2 K² innovations (``benchmarks/bench_boiling.py``)
SEC_PER_FLOP = 1.2e-11
SEC_PER_INNOVATION = 7.0e-9


def spectral_seconds(n, L0, k_max=2000.0, modes_per_octave=4, boiling=False) -> float:
    """Seconds per realisation-frame of one :class:`SpectralScreens` layer beyond the frame
    loop's own (the plan's time model): its products' 8 K² n + 4 K n² flops, and with boiling
    the 2 K² innovations per frame."""
    K = axis_cells(L0, k_max, modes_per_octave).size - 1
    s = (8 * K * K * n + 4 * K * n * n) * SEC_PER_FLOP
    return s + (2 * K * K * SEC_PER_INNOVATION if boiling else 0.0)


def spectral_memory(n, L0, realisations, block=32, k_max=2000.0, modes_per_octave=4, layers=1,
                    boiling=False):
    """Bytes held by :class:`SpectralScreens` (state plus one block's temporaries).

    ``8 L R (K² + 3 K n) + 8 R k (4 K n + 2 n²)`` with K = len(axis_cells) − 1 (L layers hold
    their state; one block's temporaries are live at a time); boiling adds ``24 L R K²``
    (frame-0 amplitudes, α and the innovation scale) and ``8 R k K²`` (each frame's
    amplitudes).
    """
    K = axis_cells(L0, k_max, modes_per_octave).size - 1
    R, k = int(realisations), int(block)
    total = 8 * layers * R * (K * K + 3 * K * n) + 8 * R * k * (4 * K * n + 2 * n * n)
    if boiling:
        total += 24 * layers * R * K * K + 8 * R * k * K * K
    return int(total)


def boiling_alpha(kx, ky, dt, timescale, exponent=0.0, reference=1.0):
    """Per-frame AR(1) coefficients of the boiling modes and their innovation scales.

    Parameters
    ----------
    kx, ky : ndarray (Kx,), (Ky,)
        Wavevector components, cycles/m.
    dt : float
        Frame interval, s.
    timescale : float
        T, the correlation time at |κ| = ``reference``, s.
    exponent : float
        p in τ(κ) = T (|κ| / κ0)^(−p) (0: every mode decorrelates in T).
    reference : float
        κ0, cycles/m.

    Returns
    -------
    alpha, beta : ndarray (Ky, Kx) float64
        α = exp(−dt / τ) and sqrt(1 − α²) (from expm1: α is close to 1 for T ≫ dt).
    """
    kappa = np.hypot(kx[None, :], ky[:, None]) / reference
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        rate = (dt / timescale) * kappa ** exponent if exponent else \
            np.full(kappa.shape, dt / timescale)
    rate = np.nan_to_num(rate, nan=0.0, posinf=np.inf)
    return np.exp(-rate), np.sqrt(-np.expm1(-2.0 * rate))


def space_time_covariance(sep, lag, r0, L0, dt, boiling=None, k_max=2000.0,
                          modes_per_octave=4, order=6):
    """Ensemble space-time covariance of :class:`SpectralScreens` (point sampling).

    C(s, ℓ) = E[φ(x + Δx, t + ℓ dt) φ(x, t)] = ∫ W(κ) α(κ)^ℓ cos(2π κ·s) d²κ over the square
    |κx|, |κy| <= ``k_max``, with s = Δx − (c(t + ℓ dt) − c(t)) the separation in the frozen
    screen's coordinates and α = 1 without boiling. Integrated by Gauss–Legendre quadrature
    (``order`` points per axis) over the generator's own cells, which the jittered modes
    sample without bias, so this is exactly what the ensemble of screens has.

    Parameters
    ----------
    sep : array_like (S, 2)
        Separations (x, y), m.
    lag : array_like (S,)
        Lags in frames (>= 0).
    r0, L0, dt : float
        Fried parameter (m), outer scale (m), frame interval (s).
    boiling : tuple (T, p, κ0) or None
        As :func:`boiling_alpha`; None: frozen flow.

    Returns
    -------
    ndarray (S,)
        rad².
    """
    sep = np.atleast_2d(np.asarray(sep, dtype=float))
    lag = np.broadcast_to(np.asarray(lag, dtype=float), sep.shape[:1])
    e = axis_cells(L0, k_max, modes_per_octave)
    x, w = np.polynomial.legendre.leggauss(int(order))
    k = ((e[:-1, None] + e[1:, None]) / 2 + np.diff(e)[:, None] / 2 * x).ravel()
    wk = (np.diff(e)[:, None] / 2 * w).ravel()
    A = von_karman_psd_constant * r0 ** (-5.0 / 3.0)
    W = A * (k[None, :] ** 2 + k[:, None] ** 2 + L0 ** -2) ** (-11.0 / 6.0) \
        * wk[None, :] * wk[:, None]                                     # (ky, kx)
    alpha = boiling_alpha(k, k, dt, *boiling)[0] if boiling is not None else None
    out = np.empty(sep.shape[0])
    for ell in np.unique(lag):
        idx = np.nonzero(lag == ell)[0]
        Wl = W if alpha is None else W * alpha ** ell
        ex = np.exp(2j * np.pi * sep[idx, 0:1] * k[None, :])            # (s, kx)
        ey = np.exp(2j * np.pi * sep[idx, 1:2] * k[None, :])            # (s, ky)
        # Σ W cos(2π(kx sx + ky sy)) = Re Σ_ky ey (W ex): W is even in kx and ky
        out[idx] = np.real(np.einsum("sy,sy->s", ey, ex @ Wl.T))
    return out


def check_boiling(timescale, exponent, reference):
    """Validated boiling parameters (None timescale: frozen flow; ``inf``: boiling modes that
    never decorrelate, α = 1, the frozen screen on the boiling path); ValueError naming the
    key."""
    if timescale is None:
        return None
    for name, value, positive in (("boiling_timescale", timescale, True),
                                  ("boiling_exponent", exponent, False),
                                  ("boiling_reference", reference, True)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                or math.isnan(value) or (positive and value <= 0) \
                or (math.isinf(value) and name != "boiling_timescale"):
            what = ("a positive number or inf" if name == "boiling_timescale" else
                    "a positive number" if positive else "a finite number")
            raise ValueError(f"{name}: expected {what}, got {value!r}")
    return float(timescale), float(exponent), float(reference)


def wind_path(c0, v_prev, speed, direction, dt, first):
    """Trapezoid path of a velocity given as speed and direction.

    Parameters
    ----------
    c0 : Tensor (R, 2) float64
        Displacement (x, y) of the previous frame, m.
    v_prev : Tensor (R, 2) float64 or None
        Velocity of the previous frame, m/s (None: first call).
    speed, direction : Tensor (R, k) float64
        m/s and degrees.
    dt : float
        Frame interval, s.
    first : bool
        Whether frame 0 of this call is the run's first (it sits at c = 0).

    Returns
    -------
    c : Tensor (R, k, 2)
        Displacements of the k frames.
    v_last : Tensor (R, 2)
        Velocity of the last frame.
    """
    th = torch.deg2rad(direction)
    v = torch.stack([speed * torch.cos(th), speed * torch.sin(th)], dim=-1)   # (R, k, 2)
    prev = v[:, :1] if v_prev is None else v_prev[:, None]
    both = torch.cat([prev, v], dim=1)
    inc = 0.5 * (both[:, 1:] + both[:, :-1]) * dt
    if first:
        inc[:, 0] = 0.0
    # one running sum from c0, frame after frame: the same bits however the frames are blocked
    return torch.cumsum(torch.cat([c0[:, None], inc], dim=1), dim=1)[:, 1:], v[:, -1].clone()


#: what check_speeds refuses
SPEED_ERROR = "wind_speed: expected finite speeds >= 0 m/s"


def check_speeds(v, R, device=None, *, defer=False):
    """Validated speeds: a float64 Tensor (R, k) of finite values >= 0 m/s; ValueError naming
    ``wind_speed``.

    With ``defer`` the values are not read: returns ``(v, bad)``, ``bad`` a long Tensor ()
    on v's device counting the values that fail (raise ``ValueError(SPEED_ERROR)`` when it
    is not 0), for a caller that reads it back together with its own checks — on an
    accelerator each read is a wait for the device."""
    v = torch.as_tensor(v, dtype=torch.float64, device=device)
    if v.ndim != 2 or v.shape[0] != R:
        raise ValueError(f"wind_speed: expected a Tensor (R={R}, k), got shape {tuple(v.shape)}")
    bad = (~(v >= 0) | ~torch.isfinite(v)).sum()
    if defer:
        return v, bad
    if bool(bad):
        raise ValueError(SPEED_ERROR)
    return v


def check_wind(v, direction, R, default):
    """Validate speeds (R, k) and directions (R, k) or None; returns float64 tensors."""
    v, bad = check_speeds(v, R, defer=True)
    if direction is None:
        if bool(bad):
            raise ValueError(SPEED_ERROR)
        return v, torch.full_like(v, float(default))
    th = torch.as_tensor(direction, dtype=torch.float64, device=v.device)
    # both checks read back at once (on an accelerator each read is a wait for the device),
    # refused in the order they were always refused: speeds, the shape, the angles
    bad = torch.stack([bad, (~torch.isfinite(th)).sum()]).cpu()
    if bool(bad[0]):
        raise ValueError(SPEED_ERROR)
    if th.shape != v.shape:
        raise ValueError(f"wind_direction: expected a Tensor of the speeds' shape "
                         f"{tuple(v.shape)} (degrees), got shape {tuple(th.shape)}")
    if bool(bad[1]):
        raise ValueError("wind_direction: expected finite angles in degrees")
    return v, th


def check_sum_arguments(pitch, r0, L0, dt, k_max, wind_direction, sampling):
    """The constructor arguments the spectral sums share (this one and
    :class:`~mcengine.turbulence.rotated.RotatedScreens`); ValueError naming the key."""
    for name, value in (("pitch", pitch), ("r0", r0), ("L0", L0), ("dt", dt),
                        ("k_max", k_max)):
        if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
            raise ValueError(f"{name}: expected a positive number, got {value!r}")
    if isinstance(wind_direction, bool) or not (
            isinstance(wind_direction, (int, float)) and math.isfinite(wind_direction)):
        raise ValueError(f"wind_direction: expected an angle in degrees, got {wind_direction!r}")
    if sampling not in ("point", "subaperture"):
        raise ValueError(f"sampling: expected one of point, subaperture, got {sampling!r}")


def check_constant_direction(wind_direction, shape, constant, what):
    """Directions given to a generator that follows one constant direction only (the strip,
    the wind-frame sum): None, or a Tensor of the speeds' ``shape`` equal to ``constant``
    degrees modulo 360 (to 1e-9); anything else a ValueError saying ``what`` cannot turn."""
    if wind_direction is None:
        return
    th = torch.as_tensor(wind_direction, dtype=torch.float64)
    off = torch.remainder(th - constant + 180.0, 360.0) - 180.0
    if th.shape != shape or bool((off.abs() > 1e-9).any()):
        raise ValueError(f"wind_direction: expected {what} constant {constant:g} degrees in "
                         f"shape {tuple(shape)} (a changing direction needs "
                         f"method='spectral'), got {tuple(th.shape)} values from "
                         f"{float(th.min()):g} to {float(th.max()):g}")


def along_wind_path(s0, last_speed, speed, dt):
    """Trapezoid distances along one constant direction.

    Parameters
    ----------
    s0 : Tensor (R,) float64
        Distance of the previous frame, m.
    last_speed : Tensor (R,) or None
        Speed of the previous frame (None: the run's first call, whose frame 0 is at s = 0).
    speed : Tensor (R, k) float64
        m/s.
    dt : float
        Frame interval, s.

    Returns
    -------
    Tensor (R, k)
        Distances of the k frames. One running sum from the previous block's end, frame after
        frame (torch's CPU cumsum is sequential): the rounding, and so which way the strip's
        round() takes an exact half-step tie (constant speeds make them), do not depend on how
        the frames are blocked.
    """
    prev = speed[:, :1] if last_speed is None else last_speed[:, None]
    both = torch.cat([prev, speed], dim=1)
    increments = 0.5 * (both[:, 1:] + both[:, :-1]) * dt
    if last_speed is None:
        increments[:, 0] = 0.0
    return torch.cumsum(torch.cat([s0[:, None], increments], dim=1), dim=1)[:, 1:]


class SpectralScreens:
    """R independent frozen-flow screens following any wind path (module docstring).

    Parameters
    ----------
    n, pitch, r0, L0, dt, realisations, seed, wind_direction, dtype, device, sampling
        As :class:`~mcengine.turbulence.screens.PhaseScreens` (any angle, degrees).
    duration, max_speed, resolution, backend
        Accepted for the common interface; unused (the sum has no strip to size).
    modes_per_octave : int
        Log-spaced cells per octave per axis (accuracy of one realisation's statistics).
    k_max : float
        Highest wavevector component, cycles/m.
    stream : str
        Seed stream (layers use their own key, not a second stream).
    boiling_timescale : float or None
        T in s (module docstring, "Boiling"); None: frozen flow.
    boiling_exponent, boiling_reference : float
        p and κ0 (cycles/m) of τ(κ) = T (|κ| / κ0)^(−p).

    Attributes
    ----------
    kx, ky : Tensor (R, K) float64
        Each realisation's jittered wavevector components, cycles/m.
    modes : int
        K² modes per realisation.
    """

    def __init__(self, n=74, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, realisations=1, seed=0,
                 wind_direction=0.0, dtype=None, device="cpu", duration=None,
                 max_speed=None, sampling="point", backend="torch", resolution=None,
                 modes_per_octave=4, k_max=2000.0, boiling_timescale=None, boiling_exponent=0.0,
                 boiling_reference=1.0):
        boiling = check_boiling(boiling_timescale, boiling_exponent, boiling_reference)
        check_sum_arguments(pitch, r0, L0, dt, k_max, wind_direction, sampling)
        self.n, self.pitch, self.r0, self.L0, self.dt = int(n), float(pitch), float(r0), float(L0), float(dt)
        self.realisations = R = int(realisations)
        self.keys = realisation_keys(seed, R)
        self.wind_direction = float(wind_direction)
        self.dtype, self.device = torch.float64 if dtype is None else dtype, torch.device(device)
        self.sampling = sampling
        self.modes_per_octave, self.k_max = int(modes_per_octave), float(k_max)
        edges = axis_cells(self.L0, self.k_max, self.modes_per_octave)
        lo, width = edges[:-1], np.diff(edges)
        K = lo.size
        self.modes = K * K
        A = von_karman_psd_constant * self.r0 ** (-5.0 / 3.0)
        kx = np.empty((R, K))
        ky = np.empty((R, K))
        Z = torch.empty((R, K, K), dtype=torch.complex64)
        self.boiling = boiling
        if boiling is not None:
            alpha = np.empty((R, K, K), dtype=np.float32)
            scale = np.empty((R, K, K), dtype=np.float32)
        for r, key in enumerate(self.keys):
            g = torch_generator(*key, stream="screen")
            u = torch.rand((2, K), generator=g, dtype=torch.float64).numpy()
            kx[r] = lo + u[0] * width
            ky[r] = lo + u[1] * width
            var = A * (kx[r][None, :] ** 2 + ky[r][:, None] ** 2 + self.L0 ** -2) ** (-11.0 / 6.0) \
                * width[None, :] * width[:, None]                       # (Ky, Kx)
            if sampling == "subaperture":
                var = var * (np.sinc(self.pitch * kx[r])[None, :]
                             * np.sinc(self.pitch * ky[r])[:, None]) ** 2
            z = torch.randn((K, K), generator=g, dtype=torch.complex64)
            Z[r] = z * torch.from_numpy(np.sqrt(2.0 * var).astype(np.float32))
            if boiling is not None:
                a, b = boiling_alpha(kx[r], ky[r], self.dt, *boiling)
                alpha[r], scale[r] = a, b * np.sqrt(2.0 * var)
        self.kx = torch.from_numpy(kx).to(self.device)
        self.ky = torch.from_numpy(ky).to(self.device)
        self._Z = Z.to(self.device)
        if boiling is not None:
            self._Z0 = self._Z.clone()
            # per real and imaginary part (each innovation part has variance 1/2)
            two = lambda a: torch.from_numpy(a)[..., None].expand(R, K, K, 2).contiguous()  # noqa: E731
            self._alpha = two(alpha).to(self.device)
            self._scale = two(scale * np.float32(math.sqrt(0.5))).to(self.device)
        x = (torch.arange(self.n, dtype=torch.float64) - (self.n - 1) / 2.0) * self.pitch
        one = torch.ones((), dtype=torch.float32)
        # fixed plane-wave bases exp(2πi k x_j) of each realisation; frames only add ramps
        self._Ex = torch.polar(one, (2 * math.pi * torch.frac(torch.from_numpy(kx)[:, :, None]
                               * x)).to(torch.float32)).to(self.device)        # (R, Kx, cols)
        self._EyT = torch.polar(one, (2 * math.pi * torch.frac(torch.from_numpy(ky)[:, None, :]
                                * x[:, None])).to(torch.float32)).to(self.device)  # (R, rows, Ky)
        # [Re Ey, −Im Ey] (R, rows, 2 Ky): a frame's real part Re(Ey M) as one real product
        self._ey_real = torch.cat([self._EyT.real, -self._EyT.imag], dim=2).contiguous()
        self.reset()

    def reset(self):
        """Return every realisation to frame 0, c = 0."""
        self.frame = 0
        self.displacement = torch.zeros((self.realisations, 2), dtype=torch.float64,
                                        device=self.device)
        self._last_velocity = None
        if self.boiling is not None:
            self._Z = self._Z0.clone()
            self._boil = [torch_generator(*key, stream="boiling") for key in self.keys]

    def _evolve(self, k):
        """Each realisation's amplitudes at the next k frames, Tensor (R, k, Ky, Kx) complex64.

        One innovation draw (Ky, Kx, 2) per realisation and frame from its own generator, so
        the numbers do not depend on how the frames are split into blocks.
        """
        R, K = self.realisations, self.kx.shape[1]
        # realisation-major, the layout of the per-frame GEMMs, so the block is never copied
        W = torch.empty((R, k, K, K, 2), dtype=torch.float32)
        for r, g in enumerate(self._boil):
            for j in range(k):
                W[r, j].normal_(generator=g)
        W = W.to(self.device)
        W.mul_(self._scale[:, None])      # the innovations of every frame in one pass
        prev = torch.view_as_real(self._Z)
        for j in range(k):
            if self.frame + j > 0:         # frame 0 shows the frozen screen Z(0)
                W[:, j].addcmul_(prev, self._alpha)
            else:
                W[:, j] = prev
            prev = W[:, j]
        self._Z = torch.view_as_complex(W[:, -1].clone())
        return torch.view_as_complex(W)

    @property
    def time(self) -> float:
        """Time of the next frame, seconds."""
        return self.frame * self.dt

    def frames_at(self, c, Z=None):
        """Frames at given displacements.

        Parameters
        ----------
        c : Tensor (R, k, 2) float64
            Displacements (x, y) in metres.
        Z : Tensor (R, k, Ky, Kx) complex64 or None
            Each frame's amplitudes (boiling); None: the frozen ones.

        Returns
        -------
        Tensor (R, k, n, n)
            φ0(x − c) at the phase points, rad.
        """
        R, k, K, n = c.shape[0], c.shape[1], self.kx.shape[1], self.n
        two_pi = 2.0 * math.pi
        one = torch.ones((), dtype=torch.float32, device=self.device)
        # the ramps exp(−2πi k·c), phase reduced modulo one cycle in float64 (k·c reaches 1e6)
        rx = torch.polar(one, (-two_pi * torch.frac(self.kx[:, None, :] * c[..., 0:1]))
                         .to(torch.float32))                              # (R, k, Kx)
        ry = torch.polar(one, (-two_pi * torch.frac(self.ky[:, None, :] * c[..., 1:2]))
                         .to(torch.float32))                              # (R, k, Ky)
        kernels = _kernels() if self.device.type == "cpu" else None
        if kernels is not None:
            out = torch.empty((R, k, n, n), dtype=self.dtype)
            # the realisations side by side on torch's threads, every operation of one on one
            # thread (torch's own workers, spinning after a parallel operator, would hold the
            # cores the products need); with fewer realisations than threads the products
            # share out their rows instead
            threads = torch.get_num_threads()
            per = 1 if R >= threads else R

            def work(sl):
                if per == 1 and threads > 1:
                    torch.set_num_threads(1)     # OpenMP's count is this thread's own
                out[sl] = self._frames_real(kernels, sl, rx[sl], ry[sl],
                                            None if Z is None else Z[sl])

            kernels._over_slices(work, R, per)
            return out
        if Z is not None:
            # one amplitude matrix per frame: a batch of R k GEMMs of the same size
            Ex = (self._Ex[:, None] * rx[..., None]).reshape(R * k, K, n)
            M = torch.bmm(Z.reshape(R * k, K, K), Ex).reshape(R, k, K, n)
            # the ramp written straight into the (R, Ky, k, cols) order of the Ey GEMM
            P = torch.empty((R, K, k, n), dtype=M.dtype, device=M.device)
            torch.mul(M, ry[..., None], out=P.transpose(1, 2))
            out = torch.bmm(self._EyT, P.reshape(R, K, k * n)).real
            return out.reshape(R, n, k, n).permute(0, 2, 1, 3).to(self.dtype).contiguous()
        # ramps folded into the bases (2 K n per frame), then one GEMM of each kind per block
        Ex = (self._Ex[:, :, None, :] * rx.transpose(1, 2)[..., None]).reshape(R, K, k * n)
        M = torch.bmm(self._Z, Ex).reshape(R, K, k, n)                    # (R, Ky, k, cols)
        M = (M * ry.transpose(1, 2)[..., None]).reshape(R, K, k * n)
        out = torch.bmm(self._EyT, M).real                                # (R, rows, k cols)
        return out.reshape(R, n, k, n).permute(0, 2, 1, 3).to(self.dtype).contiguous()

    def _frames_real(self, kernels, sl, rx, ry, Z):
        """:meth:`frames_at` as real products in a fixed order (:func:`~mcengine.predictors.
        framekernels.gemm`): with M = Z Ex, [Re M; Im M] = [[Re Z, −Im Z], [Im Z, Re Z]]
        [Re Ex; Im Ex], and the frame Re(Ey M) = [Re Ey, −Im Ey] [Re M; Im M], half the
        complex product's multiply-adds. For the realisations ``sl``: rx (R, k, Kx), ry (R, k,
        Ky) complex64 and Z as for :meth:`frames_at`, of those R. Returns Tensor (R, k, n, n)
        float32."""
        gemm, gemm_complex = kernels.gemm, kernels.gemm_complex
        R, k, K, n = rx.shape[0], rx.shape[1], rx.shape[2], self.n
        Ex = self._Ex[sl]
        Exr, Exi = Ex.real[:, :, None, :], Ex.imag[:, :, None, :]       # (R, Kx, 1, cols)
        cx, sx = rx.real.transpose(1, 2)[..., None], rx.imag.transpose(1, 2)[..., None]
        B = torch.empty((R, 2, K, k, n), dtype=torch.float32)   # [Re; Im] of each frame's Ex
        torch.sub(Exr * cx, Exi * sx, out=B[:, 0])
        torch.add(Exr * sx, Exi * cx, out=B[:, 1])
        if Z is None:
            M = gemm_complex(self._Z[sl], B.reshape(R, 2 * K, k * n)).reshape(R, 2, K, k, n)
        else:
            # one amplitude matrix per frame: the same sums as one product per block
            Bf = B.permute(0, 3, 1, 2, 4).reshape(R * k, 2 * K, n)
            M = gemm_complex(Z.reshape(R * k, K, K), Bf)
            M = M.reshape(R, k, 2, K, n).permute(0, 2, 3, 1, 4)       # (R, 2, Ky, k, cols)
        cy, sy = ry.real.transpose(1, 2)[..., None], ry.imag.transpose(1, 2)[..., None]
        P = torch.empty((R, 2, K, k, n), dtype=torch.float32)
        torch.sub(M[:, 0] * cy, M[:, 1] * sy, out=P[:, 0])
        torch.add(M[:, 0] * sy, M[:, 1] * cy, out=P[:, 1])
        out = gemm(self._ey_real[sl], P.reshape(R, 2 * K, k * n))      # (R, rows, k cols)
        return out.reshape(R, n, k, n).permute(0, 2, 1, 3)

    def steps(self, wind_speed, wind_direction=None):
        """Advance k frames along the path of the given velocities.

        Parameters
        ----------
        wind_speed : Tensor (R, k)
            m/s (>= 0).
        wind_direction : Tensor (R, k) or None
            Degrees from +x toward +y; None: the constructor's ``wind_direction``.

        Returns
        -------
        Tensor (R, k, n, n)
            Phase in rad.
        """
        v, th = check_wind(wind_speed, wind_direction, self.realisations, self.wind_direction)
        v, th = v.to(self.device), th.to(self.device)
        if v.shape[1] == 0:                      # no frames: nothing moves, nothing boils
            return torch.empty((self.realisations, 0, self.n, self.n), dtype=self.dtype,
                               device=self.device)
        c, self._last_velocity = wind_path(self.displacement, self._last_velocity, v, th,
                                           self.dt, first=self.frame == 0)
        self.displacement = c[:, -1].clone()
        Z = self._evolve(v.shape[1]) if self.boiling is not None else None
        self.frame += v.shape[1]
        return self.frames_at(c, Z)

    def step(self, wind_speed, wind_direction=None):
        """Advance one frame: ``wind_speed`` (R,), ``wind_direction`` (R,) or None -> (R, n, n)."""
        v = torch.as_tensor(wind_speed, dtype=torch.float64).reshape(-1, 1)
        th = None if wind_direction is None else \
            torch.as_tensor(wind_direction, dtype=torch.float64).reshape(-1, 1)
        return self.steps(v, th)[:, 0]


def _kernels():
    """:mod:`mcengine.predictors.framekernels` where its fixed-order float32 products load,
    else None (no compiler: frames come from ``torch.bmm``, whose bits follow the BLAS's code
    path)."""
    from ..predictors import framekernels

    ok = all(framekernels._function(f, 1, torch.float32) is not None
             for f in ("mce_gemm", "mce_gemm_complex"))
    return framekernels if ok else None

