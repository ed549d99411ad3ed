"""Coronagraphic halo of residual phases, its profiles and its theory (docs/physics.md,
"Contrast behind a perfect coronagraph").

A perfect coronagraph removes the coherent part of the pupil field: E = P (e^{iε} − ⟨e^{iε}⟩_P).
Its focal-plane intensity is |FFT E|² on a grid zero-padded to N = pad · n points, in units of
the peak of the non-coronagraphic PSF of the same pupil, |FFT P|²(0) = (Σ P)². Pixel (j, i) of an
fftshift-ed N × N halo sits at spatial frequency (j − N//2, i − N//2) / (N pitch), i.e. at
(j − N//2) n / N λ/D (D = n pitch); x (the last axis) runs along the columns, so a wind at 0°
(along +x) lies along ``halo_x``.

Everything here is batched over leading axes (realisations, frames); nothing loops over points.
"""
from __future__ import annotations

import math

import numpy as np
from ._torch import torch

from .turbulence.von_karman import von_karman_covariance

#: Half-width in degrees of the wedges along and across the wind.
WEDGE_HALF_WIDTH = 15.0


def halo_axis(n: int, pad: int) -> np.ndarray:
    """Coordinates of the halo's pixels in λ/D, ndarray (N,), N = pad · n; 0 at index N//2."""
    N = int(pad) * int(n)
    return (np.arange(N) - N // 2) * (n / N)


def _pupil(pupil, n, device, dtype):
    if pupil is None:
        return torch.ones((n, n), dtype=dtype, device=device)
    if isinstance(pupil, torch.Tensor):
        return pupil.to(device=device, dtype=dtype)
    # a copy: the grid's mask, which the pupil usually is, is read-only
    return torch.tensor(np.asarray(pupil), device=device).to(dtype)


def coronagraphic_halo(e, pupil=None, pad: int = 2, small_phase: bool = False, dtype=None):
    """Perfect-coronagraph intensity of each residual frame, in units of the PSF peak.

    Parameters
    ----------
    e : Tensor (..., n, n)
        Residual phase in rad (any finite values off the pupil are ignored).
    pupil : array_like or Tensor (n, n) of bool, optional
        Valid points (the full square by default); a Tensor already on e's device is not
        copied there again.
    pad : int
        Zero-padding factor (≥ 2, so that the circular autocorrelation of the padded field is
        the linear one and the halo is sampled at 1/pad λ/D).
    small_phase : bool
        Use E ≈ i P (ε − ε̄_P): valid while the residual variance σ²_ε ≪ 1 rad² (the neglected
        terms are O(σ²_ε) relative; at σ²_ε = 0.1 the halo is ≈ 5 % above the exact one).
    dtype : torch.dtype, optional
        Real dtype to compute in (default e's). float32 is 3× faster than float64 and the
        halo's relative rounding error stays ~1e-7 (the field is O(1); the run accumulates
        its sums in float64).

    Returns
    -------
    Tensor (..., N, N)
        |FFT E|² / (Σ P)², fftshift-ed, N = pad · n, real, in ``dtype``.
    """
    if dtype is not None:
        e = e.to(dtype)
    n = e.shape[-1]
    N = int(pad) * n
    P = _pupil(pupil, n, e.device, e.dtype)
    npts = P.sum()
    e = torch.where(P > 0, e, torch.zeros((), dtype=e.dtype, device=e.device))
    if small_phase:
        mean = (e * P).sum((-2, -1), keepdim=True) / npts
        field = ((e - mean) * P).to(torch.complex128 if e.dtype == torch.float64
                                    else torch.complex64)
    else:
        u = torch.polar(torch.ones_like(e), e)
        mean = (u * P).sum((-2, -1), keepdim=True) / npts
        field = (u - mean) * P
    # The padded rows are zero: transform the pupil's n rows along x first, then the N
    # columns along y (a quarter fewer transforms than fft2 of the padded field).
    F = torch.fft.fft(torch.fft.fft(field, n=N, dim=-1), n=N, dim=-2)
    I = (F.real ** 2 + F.imag ** 2) / (npts * npts)
    return torch.fft.fftshift(I, dim=(-2, -1))


def strehl(e, pupil=None):
    """Non-coronagraphic Strehl ratio of each frame, |⟨e^{iε}⟩_P|².

    Parameters
    ----------
    e : Tensor (..., n, n)
        Residual phase in rad.

    Returns
    -------
    Tensor (...)
        The PSF peak of the aberrated pupil over that of the perfect one (Maréchal:
        ≈ exp(−σ²_ε), σ²_ε the piston-removed variance over the pupil, for small σ²_ε).
    """
    P = _pupil(pupil, e.shape[-1], e.device, e.dtype)
    u = torch.polar(torch.ones_like(e), torch.where(P > 0, e, torch.zeros_like(e)))
    m = (u * P).sum((-2, -1)) / P.sum()
    return m.real ** 2 + m.imag ** 2


def psf(pupil, pad: int = 2) -> np.ndarray:
    """The non-coronagraphic PSF of the pupil in units of its peak, ndarray (N, N),
    fftshift-ed like :func:`coronagraphic_halo`."""
    P = np.asarray(pupil, dtype=float)
    N = int(pad) * P.shape[0]
    F = np.fft.fft2(P, s=(N, N))
    return np.fft.fftshift(np.abs(F) ** 2) / P.sum() ** 2


def separations(n: int, start: float = 1.0, stop: float | None = None) -> np.ndarray:
    """Annulus centres in λ/D: start, start + 1, …, up to the control radius n/2 (or ``stop``)."""
    stop = n / 2 if stop is None else stop
    return np.arange(start, stop + 1e-9, 1.0)


def profile_weights(n: int, pad: int, seps, direction=None, wind_direction: float = 0.0,
                    half_width: float = WEDGE_HALF_WIDTH, width: float = 1.0) -> np.ndarray:
    """Averaging weights of annuli s − width/2 ≤ ρ < s + width/2 centred at ``seps``.

    Parameters
    ----------
    n, pad : int
        Grid points across and padding of the halo.
    seps : array_like (S,)
        Annulus centres in λ/D.
    direction : {None, 'along', 'across'}
        The whole annulus, or only the wedges within ``half_width`` degrees of the wind axis
        (both signs: the halo of a real phase is symmetric) or of its perpendicular.
    wind_direction : float
        Degrees from +halo_x towards +halo_y.
    width : float or array_like (S,)
        Annulus widths in λ/D.

    Returns
    -------
    ndarray (S, N * N)
        Rows summing to 1 (a row with no pixel is NaN).
    """
    x = halo_axis(n, pad)
    X, Y = np.meshgrid(x, x)          # X varies along the last axis (halo_x)
    rho = np.hypot(X, Y).reshape(-1)
    s = np.asarray(seps, dtype=float)[:, None]
    h = np.broadcast_to(np.asarray(width, dtype=float), s.shape[:1])[:, None] / 2
    w = ((rho >= s - h) & (rho < s + h)).astype(float)
    if direction is not None:
        ang = np.degrees(np.arctan2(Y, X)).reshape(-1) - wind_direction
        axis = 0.0 if direction == "along" else 90.0
        off = np.abs((ang - axis + 90.0) % 180.0 - 90.0)   # distance to the axis, mod 180°
        w = w * (off <= half_width)
    with np.errstate(invalid="ignore", divide="ignore"):
        return w / w.sum(axis=1, keepdims=True)


def profiles(halo, n: int, pad: int, seps, wind_direction: float = 0.0,
             half_width: float = WEDGE_HALF_WIDTH, width=1.0) -> dict:
    """Annulus and wedge means of halos.

    Parameters
    ----------
    halo : ndarray or Tensor (..., N, N)
    seps, wind_direction, half_width, width
        As :func:`profile_weights`.

    Returns
    -------
    dict of ndarray (..., S)
        ``contrast`` (whole annuli), ``contrast_along`` and ``contrast_across`` (wedges).
    """
    h = np.asarray(halo.cpu() if isinstance(halo, torch.Tensor) else halo, dtype=float)
    flat = h.reshape(h.shape[:-2] + (-1,))
    out = {}
    for key, direction in (("contrast", None), ("contrast_along", "along"),
                           ("contrast_across", "across")):
        W = profile_weights(n, pad, seps, direction, wind_direction, half_width, width)
        out[key] = flat @ W.T
    return out


def expected_halo(C_eps, n: int, pad: int = 2, pupil=None, piston_removed: bool = True,
                  small_phase: bool = False) -> np.ndarray:
    """Expected long-exposure halo of a stationary Gaussian residual, exactly for a finite
    pupil: I(f) = (1/(ΣP)²) Σ_Δ w(Δ) K(Δ) e^{−2πi f·Δ} (w the pupil's autocorrelation in
    points), K = C_ε in the small-phase form and the covariance of e^{iε},
    K = e^{−C_ε(0)} (e^{C_ε(Δ)} − 1), in the exact one.

    Parameters
    ----------
    C_eps : callable
        ``C_eps(dy, dx)`` the residual covariance at lags in points (ndarrays, lags in
        −(n−1)..n−1), in rad².
    n, pad : int
    pupil : array_like (n, n) of bool, optional
    small_phase : bool
        As :func:`coronagraphic_halo`.
    piston_removed : bool
        The halo of P (ε − ε̄_P), as the coronagraph sees it (:func:`coronagraphic_halo` with
        ``small_phase``): I(f) − 2 Re[X(f) FT P(f)*] + Var ε̄ |FT P(f)|², X(f) = E[FT(Pε)(f) ε̄]
        = FT(P · (C_ε ⋆ P))(f) / ΣP. False: the formula above alone (it differs only by the
        PSF's wings, below 1 % of the halo beyond 3 λ/D on the square pupil).

    Returns
    -------
    ndarray (N, N)
        fftshift-ed like :func:`coronagraphic_halo`, in units of the PSF peak.
    """
    N = int(pad) * n
    P = np.ones((n, n)) if pupil is None else np.asarray(pupil, dtype=float)
    npts = P.sum()
    Fp = np.fft.fft2(P, s=(N, N))
    w = np.fft.ifft2(np.abs(Fp) ** 2).real           # autocorrelation at lags mod N
    lag = np.fft.fftfreq(N, 1.0 / N)                 # 0, 1, …, −1 (integers)
    dy, dx = np.meshgrid(lag, lag, indexing="ij")
    keep = (np.abs(dy) <= n - 1) & (np.abs(dx) <= n - 1)
    K = np.where(keep, C_eps(dy, dx), 0.0)
    if not small_phase:
        K = np.exp(-K[0, 0]) * np.expm1(K)
    I = np.fft.fft2(K * np.where(keep, w, 0.0)).real
    if piston_removed:
        # N ≥ 2n − 1: the circular convolution is the linear one on the pupil's points
        a = np.fft.ifft2(np.fft.fft2(K) * Fp).real[:n, :n] * P
        X = np.fft.fft2(a, s=(N, N)) / npts
        var_mean = a.sum() / npts ** 2
        I = I - 2 * (X * np.conj(Fp)).real + var_mean * np.abs(Fp) ** 2
    return np.fft.fftshift(I) / npts ** 2


def hold_covariance(r0: float, L0: float, pitch: float, shift: float,
                    wind_direction: float = 0.0):
    """C_ε(Δ) = 2C(Δ) − C(Δ + vτ) − C(Δ − vτ) of the zero-order hold e(t) = φ(t) − φ(t − d)
    under frozen flow, ``shift`` = vτ in metres (τ = delay · dt), Δ in points; a callable for
    :func:`expected_halo`."""
    ux, uy = math.cos(math.radians(wind_direction)), math.sin(math.radians(wind_direction))

    def C_eps(dy, dx):
        X, Y = dx * pitch, dy * pitch
        c = lambda a, b: von_karman_covariance(np.hypot(a, b), r0, L0)  # noqa: E731
        return (2 * c(X, Y) - c(X + shift * ux, Y + shift * uy)
                - c(X - shift * ux, Y - shift * uy))

    return C_eps


def hold_halo(n: int, pad: int, r0: float, L0: float, pitch: float, speed: float,
              delay_s: float, wind_direction: float = 0.0, pupil=None,
              small_phase: bool = False) -> np.ndarray:
    """The expected noise-free hold halo, ndarray (N, N) (:func:`expected_halo` of
    :func:`hold_covariance` with vτ = speed · delay_s)."""
    return expected_halo(hold_covariance(r0, L0, pitch, speed * delay_s, wind_direction),
                         n, pad, pupil, small_phase=small_phase)


def white_halo(sigma2: float, pupil, pad: int = 2, small_phase: bool = False) -> np.ndarray:
    """Expected halo of white residual noise of variance σ² per point, ndarray (N, N).

    Flat at σ²/N_pts in PSF-peak units, less the coherent part the coronagraph removes with
    the pupil mean (a factor 1 − PSF(f), PSF the non-coronagraphic one in peak units). In the
    exact form (``small_phase`` False) σ² becomes Var e^{iε} = 1 − e^{−σ²} for Gaussian ε.
    """
    P = np.asarray(pupil, dtype=float)
    level = sigma2 if small_phase else -math.expm1(-sigma2)
    return level / P.sum() * (1.0 - psf(P, pad))


def window_frames(T: int, rate: float, window, delay: int, every: int) -> np.ndarray:
    """The frames whose halo a run accumulates, ndarray (T,) of bool: every ``every``-th frame
    of the analysis window ``(start, end, ...)`` in s (the same frames ``summarise`` averages
    the RMS over), from its first scored frame (frame ≥ ``delay``) on."""
    t = np.arange(T) / float(rate)
    inside = (t >= window[0] - 1e-12) & (t <= window[1] + 1e-12) & (np.arange(T) >= delay)
    idx = np.flatnonzero(inside)
    keep = np.zeros(T, dtype=bool)
    keep[idx[::int(every)]] = True
    return keep


class HaloAccumulator:
    """Sums of the halo of each predictor's residual over the selected frames, per
    realisation (the engine's per-chunk record of ``outputs.contrast``).

    Parameters
    ----------
    P, R : int
        Predictors and realisations of the chunk.
    n, pad : int
        Grid points across and zero padding.
    pupil : array_like (n, n) of bool
    frames : ndarray (T,) of bool
        The frames to add (:func:`window_frames`).
    device : torch.device
    """

    def __init__(self, P, R, n, pad, pupil, frames, device):
        N = int(pad) * int(n)
        self.pad, self.frames = int(pad), np.asarray(frames, dtype=bool)
        self.pupil = np.asarray(pupil, dtype=bool)
        # on the run's device once, with the selected frames' indices: on an accelerator a
        # copy per block and predictor is a wait for the device
        self._pupil = torch.tensor(self.pupil, device=device)
        self._where = np.flatnonzero(self.frames)
        self._frames = torch.as_tensor(self._where, device=device)
        self.sum = torch.zeros((P, R, N, N), dtype=torch.float64, device=device)

    def add(self, j, t0, t1, residual):
        """Add predictor j's residual frames t0..t1-1 that are selected.

        residual : Tensor (R, k, n, n) rad
        """
        a, b = np.searchsorted(self._where, (t0, t1))
        if a == b:
            return
        e = residual.index_select(1, self._frames[a:b] - t0)
        self.sum[j] += coronagraphic_halo(e, self._pupil, self.pad, dtype=torch.float32
                                          ).to(torch.float64).sum(1)

    def mean(self) -> np.ndarray:
        """The frame-mean halo, ndarray (P, R, N, N) (NaN when no frame was selected)."""
        count = int(self.frames.sum())
        if count == 0:
            return np.full(tuple(self.sum.shape), np.nan)
        return (self.sum / count).cpu().numpy()
