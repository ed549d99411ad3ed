"""Batched frozen-flow von Kármán phase screens whose wind speed changes every frame.

Method, and why it is exact enough
----------------------------------
Frozen flow means φ(x, t) = φ0(x − s(t) ê): the phase points only ever see φ0 on lines along
the wind ê through their positions. With the wind along a grid axis those lines are the grid's
rows (or columns), spaced by the pitch Δ. So each realisation draws one *strip*: φ0 sampled on a
lattice that is **fine along the wind** (step ``resolution`` h, 1 mm by default) and **at the
pitch across it**, long enough for the whole run. A frame is a gather from the strip at the
lattice step nearest to the travelled distance s(t) — a whole-step shift, with no interpolation
that would remove small-scale power (docs/physics.md: the pitfall that decides the paper's
conclusions). The displacement error is at most h/2 = 0.5 mm, exactly the same for every point.

The strip is a Gaussian random field with the **exact point-sampled statistics of the lattice**:
its spectrum is the von Kármán W(κ) folded (aliased) over the lattice's frequency period,
``S(ku, kc) = Σ_p Σ_q W(ku + p/h, kc + q/Δ)``. Across the wind the fold sum runs over |q| ≤ 8
with the rest added in closed form (an incomplete-beta integral of the κ^(-11/3) tail); along
the wind the p ≠ 0 terms (κ ≥ 500 m⁻¹ for h = 1 mm) are added in the continuum limit. By the
Poisson summation formula a periodic field with this spectrum sampled on the discrete
frequencies has covariance Σ_n C(r + n L) on the lattice, i.e. the exact C(r) plus wrapped
copies; the strip is made longer than the run plus 2 L0 along the wind and wider than the grid
plus 2 L0 across it, so the wrapped copies add less than 1e-5 C(0) at any separation used.
``sampling='subaperture'`` multiplies W by the squared transfer function of the 0.5 m box,
sinc²(Δ kx) sinc²(Δ ky), before folding: box averages of a frozen field are again a frozen
field, so the same construction is exact for them.

Time-varying wind: the strip never moves by itself; frame k sits at the travelled distance
s_k = Σ_{j<k} (v_j + v_{j+1}) dt / 2, the integral of the linearly interpolated speed (the
paper interpolates measured speeds linearly to the loop rate). A run longer than the strip
raises an error rather than wrapping; the strip is sized from ``duration`` and ``max_speed``.

Realisation invariance: ``max_speed`` may be given per realisation, and each realisation's
strip (its FFT length, hence its random field) is sized from its own value only. The engine
passes each realisation's own highest speed rounded up on a fixed ladder
(:func:`speed_bound`), so a realisation's screen never depends on which other realisations share
its chunk, on the ensemble size or on the worker that draws it; the ladder keeps the number of
distinct strip lengths (one spectrum each) small.

Memory: the strip of R realisations is R · n · (duration · max_speed + n Δ + 2 L0) / h float32
values: R = 10, n = 74, 30 s at up to 25 m/s, L0 = 24 m is 2.5 GB (float32 is ample: its rounding
error, 1e-7 of the phase, is far below D at one lattice step). Generation costs one FFT of the
strip per realisation; frames are then a gather, a few microseconds per realisation-frame.

The strip covers wind directions that are multiples of 90° and a constant direction. Any other
constant angle gives a :class:`~mcengine.turbulence.rotated.RotatedScreens` (the spectral sum
with its wavevector grid turned into the wind's frame, a quarter of the axis grid's flops per
frame), a direction that changes in time, boiling, or ``method='spectral'`` a
:class:`~mcengine.turbulence.spectral.SpectralScreens` (a stratified spectral sum, exact in
displacement for any path; its docstring states what is exact and what its mode count
controls). Axis-aligned constant-direction screens stay on the strip, bit for bit. The choice
is made in one place, :func:`screen_generator`, from the generators of ``atmosphere.backend``
(:data:`mcengine.registry.screen_backends`: the built-in ``torch`` and ``hcipy``, or a plugin
class that declares what it can do; docs/extending.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
from .._torch import torch
from scipy import special

from ..registry import PluginError, declared_parameters, resolve, screen_backends
from ..seeding import realisation_keys, torch_generator
from .hcipy_backend import HcipyScreens
from .rotated import RotatedScreens, rotated_memory, rotated_seconds
from .spectral import (SPEED_ERROR, SpectralScreens, along_wind_path,
                       check_constant_direction, check_speeds, spectral_memory,
                       spectral_seconds)
from .von_karman import von_karman_psd_constant

__all__ = ["PhaseScreens", "SCREEN_GENERATORS", "ScreenBackend", "ScreenGenerator",
           "folded_spectrum", "screen_backend", "screen_generator", "screen_options",
           "strip_shape", "speed_bound"]

_FOLDS = 8  # explicit cross-wind fold terms each side; the rest is a closed-form tail


def _tail(a2, u0, p=11.0 / 6.0):
    """∫_{u0}^{∞} (a² + u²)^(-p) du for u0 >= 0, elementwise."""
    a = np.sqrt(a2)
    x = a2 / (a2 + u0 ** 2)
    return 0.5 * a ** (1.0 - 2.0 * p) * special.beta(0.5, p - 0.5) * special.betainc(p - 0.5, 0.5, x)


def folded_spectrum(ku, kc, r0, L0, h, pitch, sampling="point"):
    """Lattice power spectrum of φ0 sampled at (h along, Δ across) the wind.

    Parameters
    ----------
    ku : ndarray (U,)
        Along-wind frequencies in cycles/m, within the lattice period (|ku| <= 1/(2h)).
    kc : ndarray (C,)
        Cross-wind frequencies in cycles/m (|kc| <= 1/(2Δ)).
    r0, L0 : float
        Fried parameter (at the phase's wavelength) and outer scale, metres.
    h, pitch : float
        Lattice steps along and across the wind, metres.
    sampling : {'point', 'subaperture'}
        Point samples, or box averages over pitch × pitch.

    Returns
    -------
    ndarray (C, U)
        S(ku, kc) in rad² m²; its integral over one lattice period of frequencies is C(0).

    Notes
    -----
    Where |ku| >= K the cross-wind fold Σ_q W(ku, kc + q/Δ) equals Δ ∫ W dky up to terms of
    order exp(-2π K Δ) (Poisson summation; W is analytic with width |ku| in ky), so it is
    computed once per ku: K = 5 m⁻¹ (error e^-15.7) for points. For the box, whose cross-wind
    sinc² folds to exactly 1, the sum is W(ku, 0) sinc²(Δ ku) beyond K = 50 m⁻¹ to about
    2/(π² Δ K) ≈ 1 % of a term the along-wind sinc² has already cut by 1e-4.
    """
    ku = np.asarray(ku, dtype=float)
    kc = np.asarray(kc, dtype=float)
    A = von_karman_psd_constant * r0 ** (-5.0 / 3.0)
    inv = L0 ** -2.0
    box = sampling == "subaperture"
    full = special.beta(0.5, 4.0 / 3.0) * pitch  # Δ ∫ (a² + u²)^(-11/6) du = Δ a^(-8/3) B(1/2, 4/3)

    def continuum(k):
        if box:
            # Σ_q sinc²(x + q) = 1 and W is flat in ky across the sinc's width: W(k, 0) sinc²(Δk)
            return (k ** 2 + inv) ** (-11.0 / 6.0) * np.sinc(pitch * k) ** 2
        return full * (k ** 2 + inv) ** (-4.0 / 3.0)

    # Along-wind aliases at |ku + p/h| >= 1/(2h), always in the continuum regime.
    # Σ_{|p|<=32} of a p^(-8/3) tail leaves < 1e-4 of D at one lattice step.
    s1 = sum(continuum(ku + p / h) for p in range(-32, 33) if p != 0)
    S = np.broadcast_to(continuum(ku) + s1, (kc.size, ku.size)).copy()
    near = np.abs(ku) < (50.0 if box else 5.0)
    if near.any():
        KU, KC = np.meshgrid(ku[near], kc)
        folds = 3 * _FOLDS if box else _FOLDS
        T = np.zeros_like(KU)
        for q in range(-folds, folds + 1):
            ky = KC + q / pitch
            term = (KU ** 2 + ky ** 2 + inv) ** (-11.0 / 6.0)
            if box:
                term = term * np.sinc(pitch * KU) ** 2 * np.sinc(pitch * ky) ** 2
            T += term
        if not box:
            a2 = KU ** 2 + inv
            # Σ_{q>Q} f(q) ≈ ∫_{Q+1/2}^∞ f dq (midpoint rule; f ∝ q^(-11/3) is smooth there).
            T += (_tail(a2, np.abs(KC + (folds + 0.5) / pitch))
                  + _tail(a2, np.abs(KC - (folds + 0.5) / pitch))) * pitch
        S[:, near] = T + s1[near]
    return A * S


def _axis_aligned(theta):
    """Whether an angle in degrees is a multiple of 90."""
    q = float(theta) / 90.0
    return math.isclose(q, round(q), abs_tol=1e-9)


def _fast_len(n):
    """Smallest 2^a 3^b 5^c >= n (FFT-friendly)."""
    best = 1 << max(0, int(n - 1).bit_length())
    f5 = 1
    while f5 < best:
        f35 = f5
        while f35 < best:
            f = f35
            while f < n:
                f *= 2
            best = min(best, f)
            f35 *= 3
        f5 *= 5
    return best


def strip_shape(n, pitch, L0, resolution, duration, max_speed):
    """Lattice sizes of a strip: (cross rows C, along steps U, steps per pitch m, start offset).

    The strip is periodic over C · pitch across and U · h along the wind; both exceed what the
    grid sees by 2 L0 so wrapped covariance copies are negligible (module docstring).
    """
    m = max(1, int(round(pitch / resolution)))
    h = pitch / m
    margin = max(2.0 * L0, 8.0 * pitch)
    C = _fast_len(int(math.ceil(n + margin / pitch)))
    start = int(math.ceil(duration * max_speed / h)) + 2
    U = _fast_len(int(math.ceil(start + (n - 1) * m + 1 + margin / h)))
    return C, U, m, start


#: Steps per octave of the ladder :func:`speed_bound` rounds up to (at most 9 % longer strips).
_LADDER = 8


def speed_bound(v, floor=0.5):
    """Round speeds up to the fixed ladder ``floor · 2^(j/8)``: a strip size that depends only
    on the value itself (realisation invariance) with few distinct sizes per ensemble.

    Parameters
    ----------
    v : array_like (R,)
        Highest speed of each realisation in m/s (>= 0).
    floor : float
        Lowest bound in m/s (a static screen still gets a valid strip).

    Returns
    -------
    ndarray (R,)
        Bounds >= max(v, floor), in m/s.
    """
    v = np.maximum(np.asarray(v, dtype=float), floor)
    j = np.ceil(_LADDER * np.log2(v / floor) - 1e-9)
    return floor * np.exp2(np.maximum(j, 0.0) / _LADDER)


#: Values per block of the cross-wind transform (:meth:`PhaseScreens._draw`).
_COLUMN_BLOCK = 1 << 22


@lru_cache(maxsize=2)
def _amplitude(C, U, h, pitch, r0, L0, sampling):
    """sqrt(S Δku Δkc) on the rfft half plane, float32 Tensor (C, U//2 + 1); cached per geometry."""
    ku = np.fft.rfftfreq(U, d=h)
    kc = np.fft.fftfreq(C, d=pitch)
    amp = np.empty((C, ku.size), dtype=np.float32)
    chunk = max(1, 4_000_000 // C)
    for lo in range(0, ku.size, chunk):  # bounded temporaries for long strips
        s = folded_spectrum(ku[lo:lo + chunk], kc, r0, L0, h, pitch, sampling)
        amp[:, lo:lo + chunk] = np.sqrt(s / (U * h * C * pitch))
    # irfft keeps only the real part of the ku = 0 (and Nyquist) bins: give it all the power.
    amp[:, 0] *= math.sqrt(2.0)
    if U % 2 == 0:
        amp[:, -1] *= math.sqrt(2.0)
    return torch.from_numpy(amp)


class PhaseScreens:
    """R independent time-variant frozen-flow phase screens at an n × n phase-point grid.

    Parameters
    ----------
    n : int
        Phase points across (74).
    pitch : float
        Point spacing in metres (0.5).
    r0 : float
        Fried parameter in metres at the wavefront-sensor wavelength (0.769 m at 2.2 µm).
    L0 : float
        Outer scale in metres.
    dt : float
        Frame interval in seconds (1e-3).
    realisations : int
        R, the number of independent screens.
    seed : int or sequence of tuple
        An int (realisation r uses key (seed, r)) or one key per realisation, e.g.
        (experiment seed, case, realisation). A realisation's frames depend only on its key.
    wind_direction : float
        Direction the screen moves to, in degrees from +x (axis 1, columns) towards +y
        (axis 0, rows); a multiple of 90.
    dtype : torch.dtype
        Output dtype.
    device : str or torch.device
        Where frames are produced.
    duration : float
        Longest run in seconds; with ``max_speed`` it sizes the strip (default 10 s).
    max_speed : float or sequence of R floats
        Highest wind speed in m/s the run may use (default 25 m/s), for all realisations or
        one per realisation; a realisation's screen depends only on its own value.
    sampling : {'point', 'subaperture'}
        Point samples or subaperture averages.
    method : {'auto', 'strip', 'rotated', 'spectral'}
        ``auto``: the strip for multiples of 90°, the spectral sum in the wind's frame
        (``rotated``) for any other angle. Screens whose direction will change
        (``steps(..., wind_direction=...)``) need ``spectral``.
    modes_per_octave, k_max
        Mode grid of the spectral sum (:class:`~mcengine.turbulence.spectral.SpectralScreens`).
    boiling_timescale, boiling_exponent, boiling_reference
        Boiling (:class:`~mcengine.turbulence.spectral.SpectralScreens`): T in s or None
        (frozen flow), p, κ0 in cycles/m. Boiling screens are always the spectral sum (the strip
        cannot evolve); hcipy refuses them.
    backend : str
        ``'torch'``; ``'hcipy'`` returns :class:`~mcengine.turbulence.hcipy_backend.HcipyScreens`,
        hcipy's infinite layer behind this interface (a reference; less faithful on this grid);
        a plugin backend (:func:`screen_backend`) returns its class.
    resolution : float
        Along-wind lattice step in metres (1 mm); rounded so that pitch / resolution is whole.

    Examples
    --------
    >>> screens = PhaseScreens(n=74, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, realisations=8,
    ...                        seed=0, wind_direction=0.0, dtype=torch.float64)  # doctest: +SKIP
    >>> phi = screens.step(torch.full((8,), 12.0))  # Tensor (8, 74, 74), rad  # doctest: +SKIP
    """

    def __new__(cls, *args, backend="torch", method="auto", **kwargs):
        theta = kwargs.get("wind_direction", args[7] if len(args) > 7 else 0.0)
        boiling = kwargs.get("boiling_timescale") is not None
        gen = screen_generator(backend, theta, constant=method != "spectral", boiling=boiling,
                               method=None if method == "auto" else method)
        if gen.make is not PhaseScreens:
            return gen.make(*args, **kwargs)
        return super().__new__(cls)

    def __init__(self, n=74, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, realisations=1, seed=0,
                 wind_direction=0.0, dtype=None, device="cpu", duration=10.0,
                 max_speed=25.0, sampling="point", backend="torch", resolution=1e-3,
                 method="auto", modes_per_octave=4, k_max=2000.0, boiling_timescale=None,
                 boiling_exponent=0.0, boiling_reference=1.0):
        # boiling_* only reach the strip as None: screen_generator sends boiling elsewhere
        self.boiling = None
        for name, value in (("pitch", pitch), ("r0", r0), ("L0", L0), ("dt", dt),
                            ("duration", duration), ("resolution", resolution)):
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        speeds = np.broadcast_to(np.asarray(max_speed, dtype=float), (int(realisations),))
        if not np.all(np.isfinite(speeds) & (speeds >= 0)):
            raise ValueError(f"max_speed: expected speeds >= 0 m/s (one, or one per "
                             f"realisation), got {max_speed!r}")
        if not _axis_aligned(wind_direction):
            raise ValueError(f"wind_direction: expected a multiple of 90 degrees for the strip "
                             f"(method 'spectral' takes any angle), got {wind_direction!r}")
        q = wind_direction / 90.0
        if sampling not in ("point", "subaperture"):
            raise ValueError(f"sampling: expected one of point, subaperture, got {sampling!r}")
        self.n, self.pitch, self.r0, self.L0, self.dt = int(n), float(pitch), float(r0), float(L0), float(dt)
        self.realisations = int(realisations)
        self.keys = realisation_keys(seed, self.realisations)
        self.wind_direction = float(wind_direction)
        self._quadrant = int(round(q)) % 4
        self.dtype, self.device = torch.float64 if dtype is None else dtype, torch.device(device)
        self.duration, self.sampling = float(duration), sampling
        self.max_speed = float(speeds.max()) if speeds.size else 0.0
        shapes = [strip_shape(self.n, self.pitch, self.L0, resolution, self.duration, float(v))
                  for v in speeds]
        m = shapes[0][2] if shapes else max(1, int(round(self.pitch / resolution)))
        self._m = m
        self.resolution = self.pitch / m
        starts = [sh[3] for sh in shapes]
        self._start = torch.as_tensor(starts, dtype=torch.long)
        length = max(starts, default=2) + (self.n - 1) * m + 1
        self._strip = torch.zeros((self.realisations, self.n, length), dtype=torch.float32)
        # One spectrum per distinct strip size; each realisation drawn from its own key.
        for C, U in sorted({sh[:2] for sh in shapes}):
            amp = _amplitude(C, U, self.resolution, self.pitch, self.r0, self.L0, sampling)
            for r, key in enumerate(self.keys):
                if shapes[r][:2] == (C, U):
                    used = starts[r] + (self.n - 1) * m + 1
                    self._strip[r, :, :used] = self._draw(amp, key, U, used)
            del amp
        self._strip = self._strip.to(self.device)
        self._base = (torch.arange(self.n)[None, :] * m + self._start[:, None]).to(self.device)
        self.reset()

    def _draw(self, amp, key, U, used):
        """One realisation's strip rows (n, used) from its own generator."""
        g = torch_generator(*key, stream="screen")
        spec = torch.randn(amp.shape, generator=g, dtype=torch.complex64)
        # scaled through the real view: complex.mul_(real) would first promote the amplitude
        # to a complex copy as large as the spectrum
        torch.view_as_real(spec).mul_(amp.unsqueeze(-1))
        # Cross-wind transform first, then the along-wind one only for the n rows the grid
        # sees: the same numbers as a full irfft2, at about half the cost. The cross-wind
        # columns are independent, so they go in blocks: a whole C x (U/2 + 1) transform would
        # be a second spectrum-sized array (2.2 GB for 60 s at L0 = 80 m). The rows are laid
        # out column-major, as a whole transform along dim 0 leaves them: the irfft rounds
        # differently on row-major input, and a realisation's screens must not change with it.
        C, H = spec.shape
        rows = torch.empty((H, self.n), dtype=spec.dtype).t()
        step = max(1, _COLUMN_BLOCK // C)
        for lo in range(0, H, step):
            rows[:, lo:lo + step] = torch.fft.ifft(spec[:, lo:lo + step], dim=0,
                                                   norm="forward")[: self.n]
        del spec
        field = torch.fft.irfft(rows, n=U, dim=1, norm="forward")
        return field[:, :used]

    def reset(self):
        """Return every realisation to its starting position (frame 0, s = 0)."""
        self.frame = 0
        self.displacement = torch.zeros(self.realisations, dtype=torch.float64, device=self.device)
        self._last_speed = None

    @property
    def time(self) -> float:
        """Time of the next frame, seconds."""
        return self.frame * self.dt

    def steps(self, wind_speed, wind_direction=None):
        """Advance k frames.

        Parameters
        ----------
        wind_speed : Tensor (R, k)
            Speed in m/s for each realisation and frame (>= 0).
        wind_direction : Tensor (R, k) or None
            Degrees; the strip follows only its own constant direction (anything else is an
            error: use ``method='spectral'``).

        Returns
        -------
        Tensor (R, k, n, n)
            Phase in rad at the phase points, frames t..t+k-1.
        """
        v = torch.as_tensor(wind_speed, dtype=torch.float64, device=self.device)
        check_constant_direction(wind_direction, v.shape, self.wind_direction, "the strip's")
        v, bad = check_speeds(v, self.realisations, self.device, defer=True)
        if v.shape[1] == 0:                      # no frames: nothing moves
            if bool(bad):
                raise ValueError(SPEED_ERROR)
            return torch.empty((self.realisations, 0, self.n, self.n), dtype=self.dtype,
                               device=self.device)
        s = along_wind_path(self.displacement, self._last_speed, v, self.dt)     # (R, k)
        steps = torch.round(s / self.resolution).to(torch.long)
        # the speeds' check and each realisation's farthest step read back together
        look = torch.cat([steps.max(dim=1).values, bad.reshape(1)]).cpu()
        if bool(look[-1]):
            raise ValueError(SPEED_ERROR)
        over = look[:-1] > self._start
        if bool(over.any()):
            r = int(torch.nonzero(over)[0])
            raise RuntimeError(
                f"PhaseScreens: realisation {r} travelled {float(s[r].max()):.2f} m, beyond its "
                f"strip's {int(self._start[r]) * self.resolution:.2f} m (duration "
                f"{self.duration} s x its max_speed); create the screens with a larger duration "
                f"or max_speed")
        self.displacement = s[:, -1].clone()
        self._last_speed = v[:, -1].clone()
        self.frame += v.shape[1]
        R, k, n = self.realisations, v.shape[1], self.n
        idx = self._base[:, None, :] - steps[:, :, None]  # (R, k, n) along-wind index
        idx = idx[:, None, :, :].expand(R, n, k, n).reshape(R, n, k * n)
        rows = torch.gather(self._strip, 2, idx).reshape(R, n, k, n).permute(0, 2, 1, 3)
        return self._orient(rows).to(self.dtype)

    def _orient(self, a):
        """Map wind-frame frames (R, k, cross, along) to grid axes (rows, columns)."""
        if self._quadrant == 0:
            out = a
        elif self._quadrant == 1:      # towards +y: along the rows axis
            out = a.transpose(-1, -2)
        elif self._quadrant == 2:      # towards -x
            out = a.flip(-1)
        else:                          # towards -y
            out = a.transpose(-1, -2).flip(-2)
        return out.contiguous()

    def step(self, wind_speed, wind_direction=None):
        """Advance one frame.

        Parameters
        ----------
        wind_speed : Tensor (R,)
            Speed in m/s for this frame.
        wind_direction : Tensor (R,) or None
            Degrees (as :meth:`steps`).

        Returns
        -------
        Tensor (R, n, n)
            Phase in rad.
        """
        v = torch.as_tensor(wind_speed, dtype=torch.float64, device=self.device).reshape(-1, 1)
        th = None if wind_direction is None else \
            torch.as_tensor(wind_direction, dtype=torch.float64).reshape(-1, 1)
        return self.steps(v, th)[:, 0]


def _strip_memory(n, pitch, L0, duration, max_speed, block, resolution=1e-3,
                  modes_per_octave=4, boiling=None):
    """(fixed, per-realisation) bytes of the strip of the fastest realisation (its speed
    rounded up the ladder): the strip itself per realisation; one periodic strip's amplitude
    (cached), spectrum, rows and field at a time."""
    v = float(speed_bound([max_speed])[0])
    C, U, m, start = strip_shape(n, pitch, L0, resolution, duration, v)
    half = U // 2 + 1
    return C * half * 4 + C * half * 8 + n * half * 8 + n * U * 4, n * (start + (n - 1) * m + 1) * 4


def _spectral_memory(n, pitch, L0, duration, max_speed, block, resolution=1e-3,
                     modes_per_octave=4, boiling=None):
    """(fixed, per-realisation) bytes of the spectral sum (:func:`spectral_memory`)."""
    return 0, spectral_memory(n, L0, 1, block=block, modes_per_octave=int(modes_per_octave),
                              boiling=boiling is not None)


def _rotated_memory(n, pitch, L0, duration, max_speed, block, resolution=1e-3,
                    modes_per_octave=4, boiling=None):
    """(fixed, per-realisation) bytes of the rotated spectral sum (:func:`rotated_memory`)."""
    return rotated_memory(n, L0, 1, block=block, modes_per_octave=int(modes_per_octave))


@dataclass(frozen=True)
class ScreenGenerator:
    """What a screen generator can do, for the one place that picks it (:func:`screen_generator`).

    A plugin generator (``atmosphere.backend: "module:Class"``, or an entry point of the group
    ``mcengine.screens``) declares the same on its class (:meth:`of` reads them).

    Attributes
    ----------
    name : str
        ``strip``, ``rotated``, ``spectral``, ``hcipy``; a plugin's is its backend name.
    backend : str
        ``atmosphere.backend`` it belongs to.
    make : type
        The class built (same constructor arguments as :class:`PhaseScreens`, and ``options``).
    can_boil, can_turn : bool
        Whether it evolves the screen (boiling) and follows a changing direction.
    exact_for : callable (direction in degrees, constant: bool) -> bool
        Whether its frozen-flow geometry is exact for that wind.
    memory : callable (n, pitch, L0, duration, max_speed, block, resolution,
        modes_per_octave, boiling) -> (fixed bytes, bytes per realisation)
        Its share of the plan's memory model.
    seconds : callable (n, L0, modes_per_octave, boiling: bool) -> float, or None
        Its seconds per realisation-frame beyond the frame loop's own, in the plan's time
        model (two threads on the reference machine); None: counted in the loop's (the strip).
    options : tuple of str
        The ``atmosphere`` keys it is also constructed with (hcipy's ``oversampling``, a
        plugin's own ``parameters``).
    layered : bool
        Whether it can be one layer of ``atmosphere.layers`` (its ``steps`` takes directions).
    statistics : {'theory', 'generator'}
        What ``atmosphere.statistics: auto`` means for it: the von Kármán theory (its screens
        have those statistics) or a measurement on the generator itself.
    """

    name: str
    backend: str
    make: type
    can_boil: bool
    can_turn: bool
    exact_for: Callable
    memory: Callable
    options: tuple = ()
    layered: bool = True
    statistics: str = "theory"
    seconds: Callable | None = None

    @classmethod
    def of(cls, make: type, backend: str) -> "ScreenGenerator":
        """The generator a plugin class declares: ``can_boil``, ``can_turn``, ``exact_for``,
        ``memory``, optionally ``parameters`` (its own ``atmosphere`` keys, passed to it),
        ``layered`` (default True), ``statistics`` (default ``'generator'``: its
        statistics are measured unless it says they are von Kármán's) and ``seconds``."""
        return cls(backend, backend, make, bool(make.can_boil), bool(make.can_turn),
                   make.exact_for, make.memory, tuple(declared_parameters(make)),
                   bool(getattr(make, "layered", True)),
                   getattr(make, "statistics", "generator"), getattr(make, "seconds", None))


class ScreenBackend(tuple):
    """An ``atmosphere.backend``: its :class:`ScreenGenerator` entries in order of preference
    (the first that can do what the run needs and is exact for its wind, else the first that
    can do it, is used)."""


#: Screen generators per backend: the built-in entries of
#: :data:`mcengine.registry.screen_backends` (backend -> :class:`ScreenBackend`). A plugin
#: joins by ``atmosphere.backend: "module:Class"`` or an entry point of ``mcengine.screens``
#: (docs/extending.md); a Python session may also register a backend here.
SCREEN_GENERATORS = screen_backends.entries
screen_backends.register("torch", ScreenBackend((
    ScreenGenerator("strip", "torch", PhaseScreens, can_boil=False, can_turn=False,
                    exact_for=lambda theta, constant: constant and _axis_aligned(theta),
                    memory=_strip_memory),
    ScreenGenerator("rotated", "torch", RotatedScreens, can_boil=False, can_turn=False,
                    exact_for=lambda theta, constant: constant, memory=_rotated_memory,
                    seconds=lambda n, L0, modes_per_octave, boiling: rotated_seconds(
                        n, L0, modes_per_octave=int(modes_per_octave))),
    ScreenGenerator("spectral", "torch", SpectralScreens, can_boil=True, can_turn=True,
                    exact_for=lambda theta, constant: True, memory=_spectral_memory,
                    seconds=lambda n, L0, modes_per_octave, boiling: spectral_seconds(
                        n, L0, modes_per_octave=int(modes_per_octave), boiling=boiling)),
)))
# hcipy's layer: bounded by the strip's model in the plan (an upper bound at the pitch); its
# statistics are measured (the layer lacks the von Kármán statistics at the pitch)
screen_backends.register("hcipy", ScreenBackend((
    ScreenGenerator("hcipy", "hcipy", HcipyScreens, can_boil=False, can_turn=False,
                    exact_for=lambda theta, constant: False, memory=_strip_memory,
                    options=("oversampling",), layered=False, statistics="generator"),
)))


def screen_backend(backend: str = "torch", search_dir: str | None = None) -> tuple:
    """The generators of ``atmosphere.backend`` in order of preference: a built-in backend's
    entries, or the one generator of a plugin (:meth:`ScreenGenerator.of`).

    Parameters
    ----------
    backend : str
        A registered name, a ``'module:Class'`` path or an installed plugin's name.
    search_dir : str, optional
        Where a ``module.py`` named by ``module:Class`` may lie (the experiment's folder).

    Raises
    ------
    ValueError
        One line, ``backend: ...``, when the name is neither (with a suggestion).
    """
    try:
        entry = resolve(screen_backends, backend, search_dir)
    except PluginError as exc:
        raise ValueError(f"backend: {exc}") from None
    return tuple(entry) if isinstance(entry, tuple) else (ScreenGenerator.of(entry, backend),)


def screen_options(generator: ScreenGenerator, atmosphere) -> dict:
    """The constructor arguments a generator takes from the ``atmosphere`` section beside the
    common ones (:attr:`ScreenGenerator.options`)."""
    return {k: getattr(atmosphere, k) for k in generator.options}


def screen_generator(backend="torch", direction=0.0, constant=True, boiling=False, method=None,
                     search_dir=None):
    """The screen generator a run uses: the one place that decides it.

    Parameters
    ----------
    backend : str
        ``atmosphere.backend`` (:func:`screen_backend`).
    direction : float
        The (initial) wind direction, degrees.
    constant : bool
        Whether the direction stays constant.
    boiling : bool
        Whether the screen boils.
    method : str or None
        A generator asked for by name (``PhaseScreens(method=...)``); None: the choice above.
    search_dir : str, optional
        Where a plugin backend's ``module.py`` may lie.

    Returns
    -------
    ScreenGenerator

    Raises
    ------
    ValueError
        One line, when no generator of the backend can do what is asked.
    """
    gens = screen_backend(backend, search_dir)
    if method is not None and backend != "hcipy":
        allowed = gens
        gens = tuple(g for g in gens if g.name == method)
        if not gens:
            names = ", ".join(g.name for g in allowed)
            raise ValueError(f"method: expected one of auto, {names}, got {method!r}")
    able = [g for g in gens if (g.can_boil or not boiling) and (g.can_turn or constant)]
    if not able:
        need = "boil" if boiling and not any(g.can_boil for g in gens) else \
            "follow a changing direction"
        key = "boiling" if need == "boil" else "wind_direction"
        if method is not None and backend == "torch":
            raise ValueError(f"{key}: the screens of method {method!r} cannot {need}; "
                             f"expected method auto or spectral")
        others = [b for b, gs in SCREEN_GENERATORS.items()
                  if any((g.can_boil or not boiling) and (g.can_turn or constant) for g in gs)]
        raise ValueError(f"{key}: the screens of backend {backend!r} cannot {need}; expected "
                         f"backend {', '.join(others)}")
    exact = [g for g in able if g.exact_for(float(direction), bool(constant))]
    return (exact or able)[0]
