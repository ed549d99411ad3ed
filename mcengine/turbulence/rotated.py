"""Frozen flow along one constant oblique direction: the spectral sum in the wind's frame.

Method
------
:class:`~mcengine.turbulence.spectral.SpectralScreens` lays its wavevector grid on the grid's
axes, so a displacement c changes the phase of every one of its K² modes and a frame costs
8 K² n + 4 K n² flops. When the wind keeps one direction ê = (cos θ, sin θ) (θ any angle), the
same construction with the grid of wavevectors **rotated into the wind's frame**,
κ = k_a ê + l_b ê⊥ (ê⊥ = (−sin θ, cos θ)), moves only through its along-wind components:
with u = x·ê and w = x·ê⊥ at each phase point,

    φ(x, t) = Re Σ_a exp(−2πi k_a s_t) M_a(x),   M_a(x) = exp(2πi k_a u) Σ_b Z_ab exp(2πi l_b w)

where s_t is the distance travelled. M (K complex fields of n² points) is computed once per
realisation, K² n² complex multiply-adds; a frame is then a real product of the frame's
[cos, sin] row (2K) with [Re M; Im M] (2K × n²): **4 K n² flops** (2.9 Mflop at 74², K = 133,
against the axis grid's 13.4), with no ramp on the n × n points.

A realisation here is the axis-aligned spectral sum of the same key at 0° (the same jittered
cells, Gaussian amplitudes and draws, k_a along and l_b across the wind), turned by θ: every
exactness statement of the spectral sum holds with its axes turned. The ensemble covariance is
∫ W(κ) cos(2π κ·r) d²κ over the square |k|, |l| <= ``k_max`` of the wind's frame — C(r)
minus the power outside it (5e-4 of D at a 5 mm shift, less at larger ones), and the frozen-flow
geometry is exact to float64 phase precision at any angle and any speed history, sub-
millimetre shifts included. ``sampling='subaperture'`` multiplies each mode by the box average
sinc(Δ κx) sinc(Δ κy) of its grid-axis components (the box is the grid's, not the wind's).

The product is :func:`mcengine.predictors.framekernels.gemm` (every entry summed over its
inner index in order, each product rounded before its add), so a frame's bits depend on its
s_t and the realisation's key only: not on the block, the ensemble, the threads or the CPU.
The fields M come from the fixed-order complex product
:func:`~mcengine.predictors.framekernels.gemm_complex` the same way. Without a C compiler, or
on another device, both are ``torch`` products: the same frames to float32 rounding, other
bits (the code fingerprint records the compiler).

Memory and cost
---------------
The state is [Re M; Im M] transposed, 8 K n² bytes per realisation (5.8 MB at 74², K = 133:
15 times the axis grid's), plus K × n² temporaries while one realisation's M is computed; a
block of k frames needs 8 k n² + 8 K k bytes per realisation of temporaries beyond the
output (:func:`rotated_memory`). Constructing a realisation costs 8 K² n² flops, as many as
about 270 of its frames.

What it cannot do: a direction that changes (the rotation is fixed) and boiling (the modes'
amplitudes would change every frame, and M with them) — those go to the axis grid, which the
one place that picks a generator (:func:`~mcengine.turbulence.screens.screen_generator`)
knows from this generator's declaration.
"""
from __future__ import annotations

import math

import numpy as np
from .._torch import torch

from ..seeding import realisation_keys, torch_generator
from .spectral import (along_wind_path, axis_cells, check_constant_direction,
                       check_speeds, check_sum_arguments)
from .von_karman import von_karman_psd_constant

__all__ = ["RotatedScreens", "rotated_memory", "rotated_seconds"]

#: Seconds per flop of a frame's product on the 2-core reference machine, two threads (the
#: plan's time model): on an AVX2 host this product took 1.06 times the axis grid's seconds per
#: flop in the same run (0.089 against 0.443 ms per realisation-frame at 74², one thread), so
#: :data:`mcengine.turbulence.spectral.SEC_PER_FLOP` times that (``benchmarks/bench_screens.py``)
SEC_PER_FLOP = 1.3e-11


def rotated_seconds(n, L0, k_max=2000.0, modes_per_octave=4) -> float:
    """Seconds per realisation-frame of one :class:`RotatedScreens` layer beyond the frame
    loop's own (the plan's time model): its product's 4 K n² flops."""
    K = axis_cells(L0, k_max, modes_per_octave).size - 1
    return 4 * K * n * n * SEC_PER_FLOP


def rotated_memory(n, L0, realisations, block=32, k_max=2000.0, modes_per_octave=4,
                   layers=1):
    """Bytes held by :class:`RotatedScreens`: ``(fixed, state plus one block)``.

    ``fixed`` bounds one realisation's construction, ``40 K n²`` (Q = Z Pw and the [cos; sin]
    of the along-wind phases in float32 beside one K × n² array of phases in float64 and its
    float32 copy, and the products' two temporaries); the rest is
    ``8 L R K n²`` of state and ``R k (8 n² + 8 K)`` of one block's temporaries.
    """
    K = axis_cells(L0, k_max, modes_per_octave).size - 1
    R, k = int(realisations), int(block)
    fixed = 40 * K * n * n
    return int(fixed), int(8 * layers * R * K * n * n + R * k * (8 * n * n + 8 * K))


class RotatedScreens:
    """R independent frozen-flow screens moving along one constant direction (module
    docstring).

    Parameters
    ----------
    n, pitch, r0, L0, dt, realisations, seed, wind_direction, dtype, device, sampling
        As :class:`~mcengine.turbulence.screens.PhaseScreens` (any angle, degrees, constant).
    duration, max_speed, resolution, backend
        Accepted for the common interface; unused (nothing to size).
    modes_per_octave : int
        Log-spaced cells per octave per axis (accuracy of one realisation's statistics).
    k_max : float
        Highest wavevector component along and across the wind, cycles/m.
    boiling_timescale, boiling_exponent, boiling_reference
        Accepted for the common interface; a boiling timescale is refused (use
        :class:`~mcengine.turbulence.spectral.SpectralScreens`).

    Attributes
    ----------
    k_along, k_across : Tensor (R, K) float64
        Each realisation's jittered wavevector components along ê and ê⊥, cycles/m.
    modes : int
        K² modes per realisation.
    displacement : Tensor (R,) float64
        Distance travelled along ê at the last frame, m.
    """

    def __init__(self, n=74, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, realisations=1, seed=0,
                 wind_direction=0.0, dtype=None, device="cpu", duration=None,
                 max_speed=None, sampling="point", backend="torch", resolution=None,
                 modes_per_octave=4, k_max=2000.0, boiling_timescale=None, boiling_exponent=0.0,
                 boiling_reference=1.0):
        if boiling_timescale is not None:
            raise ValueError(f"boiling_timescale: the rotated spectral sum cannot boil "
                             f"(expected None; method 'spectral' boils), got "
                             f"{boiling_timescale!r}")
        check_sum_arguments(pitch, r0, L0, dt, k_max, wind_direction, sampling)
        self.n, self.pitch, self.r0, self.L0, self.dt = int(n), float(pitch), float(r0), float(L0), float(dt)
        self.realisations = R = int(realisations)
        self.keys = realisation_keys(seed, R)
        self.wind_direction = float(wind_direction)
        self.dtype, self.device = torch.float64 if dtype is None else dtype, torch.device(device)
        self.sampling, self.boiling = sampling, None
        self.modes_per_octave, self.k_max = int(modes_per_octave), float(k_max)
        edges = axis_cells(self.L0, self.k_max, self.modes_per_octave)
        lo, width = edges[:-1], np.diff(edges)
        K = lo.size
        self.modes = K * K
        A = von_karman_psd_constant * self.r0 ** (-5.0 / 3.0)
        th = math.radians(self.wind_direction)
        cos, sin = math.cos(th), math.sin(th)
        x = (np.arange(self.n) - (self.n - 1) / 2.0) * self.pitch
        X, Y = np.meshgrid(x, x)                     # (rows, cols): X the column's x, Y the row's y
        u = torch.from_numpy((X * cos + Y * sin).ravel())        # along the wind, (n²,)
        w = torch.from_numpy((-X * sin + Y * cos).ravel())       # across it
        ka, kb = np.empty((R, K)), np.empty((R, K))
        self._G = torch.empty((R, self.n * self.n, 2 * K), dtype=torch.float32)
        for r, key in enumerate(self.keys):
            # the draws of SpectralScreens for this key, in its order: (along, across) for
            # its (x, y), so this realisation is that sum's at 0°, turned by θ
            g = torch_generator(*key, stream="screen")
            jit = torch.rand((2, K), generator=g, dtype=torch.float64).numpy()
            ka[r] = lo + jit[0] * width
            kb[r] = lo + jit[1] * width
            var = A * (ka[r][None, :] ** 2 + kb[r][:, None] ** 2 + self.L0 ** -2) ** (-11.0 / 6.0) \
                * width[None, :] * width[:, None]                       # (across b, along a)
            if sampling == "subaperture":
                kx = ka[r][None, :] * cos - kb[r][:, None] * sin
                ky = ka[r][None, :] * sin + kb[r][:, None] * cos
                var = var * (np.sinc(self.pitch * kx) * np.sinc(self.pitch * ky)) ** 2
            z = torch.randn((K, K), generator=g, dtype=torch.complex64)
            Z = z * torch.from_numpy(np.sqrt(2.0 * var).astype(np.float32))
            self._fields(Z.transpose(0, 1).contiguous(), torch.from_numpy(ka[r]),
                         torch.from_numpy(kb[r]), u, w, out=self._G[r])
        self.k_along = torch.from_numpy(ka).to(self.device)
        self.k_across = torch.from_numpy(kb).to(self.device)
        self._G = self._G.to(self.device)
        self.reset()

    @staticmethod
    def _fields(Zt, ka, kb, u, w, out):
        """One realisation's [Re M, Im M] into ``out`` (n², 2K) float32 from its amplitudes Zt
        (along a, across b) complex64, wavevector components ka, kb (K,) and the points' u, w
        (n²,) float64: the phases reduced modulo one cycle in float64 (k u reaches 10⁵
        cycles), one K × n² array of them at a time."""
        K = Zt.shape[0]

        def phases(k, x):
            ph = k[:, None] * x[None, :]
            return ph.frac_().mul_(2.0 * math.pi).to(torch.float32)          # (K, n²)

        ph = phases(kb, w)
        P = torch.empty((1, 2 * K, ph.shape[1]), dtype=torch.float32)
        torch.cos(ph, out=P[0, :K])
        torch.sin(ph, out=P[0, K:])                                          # [Re; Im] Pw
        del ph
        Q = _complex_product(Zt[None], P)[0]                                 # [Re; Im] Z Pw
        del P
        ph = phases(ka, u)
        cu, su = torch.cos(ph), torch.sin(ph)
        del ph
        torch.sub(Q[:K] * cu, Q[K:] * su, out=out[:, :K].T)
        torch.add(Q[:K] * su, Q[K:] * cu, out=out[:, K:].T)

    def reset(self):
        """Return every realisation to frame 0, s = 0."""
        self.frame = 0
        self.displacement = torch.zeros(self.realisations, dtype=torch.float64,
                                        device=self.device)
        self._last_speed = None

    @property
    def time(self) -> float:
        """Time of the next frame, seconds."""
        return self.frame * self.dt

    def frames_at(self, s):
        """Frames at given distances travelled along the wind.

        Parameters
        ----------
        s : Tensor (R, k) float64
            Distances in metres.

        Returns
        -------
        Tensor (R, k, n, n)
            φ0(x − s ê) at the phase points, rad.
        """
        R, k, n = s.shape[0], s.shape[1], self.n
        ph = (-2.0 * math.pi * torch.frac(self.k_along[:, :, None] * s[:, None, :])
              ).to(torch.float32)                                           # (R, K, k)
        # the frame's ramp e as the rows [Re e; −Im e]: Re(e M) = Re e Re M − Im e Im M
        E = torch.cat([torch.cos(ph), -torch.sin(ph)], 1)                     # (R, 2K, k)
        out = _product(self._G, E)                                            # (R, n², k)
        # written out frame-major: a strided view's sums downstream would follow the block
        frames = torch.empty((R, k, n * n), dtype=self.dtype, device=out.device)
        return frames.copy_(out.transpose(1, 2)).reshape(R, k, n, n)

    def steps(self, wind_speed, wind_direction=None):
        """Advance k frames.

        Parameters
        ----------
        wind_speed : Tensor (R, k)
            m/s (>= 0).
        wind_direction : Tensor (R, k) or None
            Degrees; only the constructor's constant direction (anything else is an error:
            method 'spectral' follows a changing direction).

        Returns
        -------
        Tensor (R, k, n, n)
            Phase in rad.
        """
        v = check_speeds(wind_speed, self.realisations)
        check_constant_direction(wind_direction, v.shape, self.wind_direction, "the screens'")
        v = v.to(self.device)
        if v.shape[1] == 0:                      # no frames: nothing moves
            return torch.empty((self.realisations, 0, self.n, self.n), dtype=self.dtype,
                               device=self.device)
        s = along_wind_path(self.displacement, self._last_speed, v, self.dt)
        self.displacement = s[:, -1].clone()
        self._last_speed = v[:, -1].clone()
        self.frame += v.shape[1]
        return self.frames_at(s)

    def step(self, wind_speed, wind_direction=None):
        """Advance one frame: ``wind_speed`` (R,), ``wind_direction`` (R,) or None -> (R, n, n)."""
        v = torch.as_tensor(wind_speed, dtype=torch.float64).reshape(-1, 1)
        th = None if wind_direction is None else \
            torch.as_tensor(wind_direction, dtype=torch.float64).reshape(-1, 1)
        return self.steps(v, th)[:, 0]


def _product(A, B):
    """Fixed-order float32 ``A @ B`` (:func:`mcengine.predictors.framekernels.gemm`) on the
    CPU with a compiler, else ``torch.bmm``."""
    from ..predictors import framekernels

    out = framekernels.gemm(A, B) if A.device.type == "cpu" else None
    return torch.bmm(A, B) if out is None else out


def _complex_product(Z, P):
    """[Re; Im] of Z X from P = [Re X; Im X] (:func:`mcengine.predictors.framekernels.
    gemm_complex`), else through torch's complex product."""
    from ..predictors import framekernels

    out = framekernels.gemm_complex(Z, P) if Z.device.type == "cpu" else None
    if out is None:
        K = Z.shape[1]
        X = torch.complex(P[:, :K], P[:, K:])
        M = torch.bmm(Z, X)
        out = torch.cat([M.real, M.imag], 1)
    return out
