"""Compiled frame kernels: the batch kinds' moments, solves and predictions, the ideal's stencil,
and the spectral screens' fixed-order products.

Functions of the library :mod:`.ckernel` builds (``_rls_kernel.c``). The frame kernels give the
bits of their torch paths in :mod:`.lagmoments` or :mod:`.regressors` — every product rounded
before its add, sums in a stated order — so a missing compiler changes their speed, never
numbers. The products (:func:`gemm`, :func:`gemm_complex`) follow the same rule, but no fast
torch path has their order: without a compiler the screens fall back to ``torch.bmm``, the same
frames to float32 rounding (:mod:`mcengine.turbulence.spectral`). Each returns None (or False)
where it does not apply (another device or dtype, no compiler); the caller then takes the torch
path. Work is shared out to torch's CPU threads in slices whose arithmetic does
not depend on them (:func:`.ckernel._over_slices`).
"""
from __future__ import annotations

import ctypes
import subprocess

from .._torch import torch

from . import ckernel
from .ckernel import _over_slices

__all__ = ["lag_sums", "edge_planes", "psd_solve", "psd_solve_planes", "apply_frames",
           "stencil", "apply_points", "gemm", "gemm_complex", "SOLVE_LANES"]

_CACHE: dict = {}           # (symbol, n, dtype) -> ctypes function or None
_P, _L, _D = ctypes.c_void_p, ctypes.c_long, ctypes.c_double
_ARGS = {"mce_lag_sums": [_P] * 2 + [_L] * 6 + [_P] * 3 + [_L] * 2,
         "mce_psd_solve": [_P] * 5 + [_L, _L, _D, _L, _L],
         "mce_psd_solve_planes": [_P] * 6 + [_L, _L, _L, _D, _L, _L],
         "mce_edge_planes": [_P] * 4 + [_L] * 5 + [_P] * 3 + [_L] * 2,
         "mce_apply_frames": [_P] * 3 + [_L] * 9,
         "mce_stencil": [_P] * 3 + [_L] * 9,
         "mce_apply_points": [_P] * 5 + [_L] * 11,
         "mce_gemm": [_P] * 3 + [_L] * 8,
         "mce_gemm_complex": [_P] * 3 + [_L] * 7}


def _function(symbol, n, dtype):
    """The library's ``symbol`` for n regressors in ``dtype``, or None (no compiler, a size
    or type the library is not built for)."""
    key = (symbol, int(n), dtype)
    if key not in _CACHE:
        with ckernel._LOCK:
            if key not in _CACHE:
                fn = None
                if ckernel._type_name(dtype) in ckernel._TYPES and 1 <= key[1] <= ckernel.MAX_N:
                    try:
                        fn = getattr(ctypes.CDLL(str(ckernel._build(key[1], dtype))), symbol)
                        fn.argtypes = _ARGS[symbol]
                        fn.restype = ctypes.c_int
                    except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
                        fn = None
                _CACHE[key] = fn
    return _CACHE[key]


def _shared(fn, count, args, error):
    """``fn(*args, start, stop)`` over ``[0, count)``, one slice per torch thread; ``error()``
    (an exception) is raised where it returns nonzero."""
    def work(sl):
        if fn(*args, sl.start, sl.stop) != 0:
            raise error()

    if count:
        _over_slices(work, count, -(-count // torch.get_num_threads()))


def _columns(combos):
    """The (dy, dx, lag) columns of a sum layout as the three contiguous long arrays the
    lag kernels read."""
    return [c.contiguous() for c in combos.to(torch.long).unbind(1)]


def lag_sums(F: torch.Tensor, acc: torch.Tensor, pad: int, u0: int, u1: int,
             combos: torch.Tensor, n_reg: int):
    """Add the lagged frame products of frames u0 … u1 − 1 to ``acc``, compiled; False where
    it does not apply (another device or dtype, no compiler): use the torch path
    (:func:`mcengine.predictors.lagmoments.lag_sums`, the same bits).

    Parameters
    ----------
    F : Tensor (R, T, m, m)
        Frames zero-padded by ``pad`` on every side, m = n + 2 pad; contiguous.
    acc : Tensor (R, K, n, n)
        Contiguous; ``acc[r, c] += Σ_u F[r, u] F[r, u − lag_c]`` shifted by (dy_c, dx_c),
        each product rounded, then added, u in order.
    combos : Tensor (K, 3) long
        (dy, dx, lag) of each plane.
    n_reg : int
        Which compiled library to use (the predictor's; every one carries this function).

    Returns
    -------
    bool
    """
    if F.device.type != "cpu" or acc.dtype != F.dtype or not (F.is_contiguous()
                                                               and acc.is_contiguous()):
        return False
    fn = _function("mce_lag_sums", n_reg, F.dtype)
    if fn is None:
        return False
    R, T, m, _ = F.shape
    K, n = acc.shape[1], acc.shape[-1]
    cols = _columns(combos)
    _shared(fn, R * n, (F.data_ptr(), acc.data_ptr(), T, n, pad, u0, u1, K, cols[0].data_ptr(),
                        cols[1].data_ptr(), cols[2].data_ptr()),
            lambda: ValueError(f"lag kernel: frames {u0}-{u1} with lags up to "
                               f"{int(cols[2].max())} or shifts beyond the padding {pad}"))
    return True


def edge_planes(G: torch.Tensor, start: torch.Tensor, end: torch.Tensor, out: torch.Tensor,
                pad: int, d: int, combos: torch.Tensor, n_reg: int):
    """Fill ``out`` with a window's planes, compiled (the bits of
    :func:`mcengine.predictors.lagmoments.window_planes`' torch path); False where it does not
    apply.

    Parameters
    ----------
    G : Tensor (K_C, n, n)
        One realisation's sums of the C part.
    start, end : Tensor (D, m, m)
        The padded frames before the window's two edges.
    out : Tensor (Q, K_C, m, m)
        Written whole (border zeros included).
    pad, d : int
    combos : Tensor (K_C, 3) long
    n_reg : int

    Returns
    -------
    bool
    """
    tensors = (G, start, end, out)
    if any(t.device.type != "cpu" or t.dtype != G.dtype or not t.is_contiguous()
           for t in tensors):
        return False
    fn = _function("mce_edge_planes", n_reg, G.dtype)
    if fn is None:
        return False
    Q, K, m, _ = out.shape
    D, n = start.shape[0], G.shape[-1]
    if G.shape[0] != K or combos.shape[0] != K or end.shape != start.shape or m != n + 2 * pad:
        raise ValueError(f"edge planes: sums {tuple(G.shape)}, frames {tuple(start.shape)}, "
                         f"planes {tuple(out.shape)} and {combos.shape[0]} sums do not fit")
    cols = _columns(combos)
    _shared(fn, Q * K, (G.data_ptr(), start.data_ptr(), end.data_ptr(), out.data_ptr(), D, n,
                        pad, K, d, cols[0].data_ptr(), cols[1].data_ptr(), cols[2].data_ptr()),
            lambda: ValueError(f"edge planes: lags up to {int(cols[2].max())} and shifts "
                               f"e ≤ {d + Q - 1} need more than {D} frames or pad {pad}"))
    return True


#: filters per call unit of the compiled solve (GROUP in the C source; it runs them as vectors of
#: 4 or 8 lanes, the CPU's width, with the same bits)
SOLVE_LANES = 8


def psd_solve(C: torch.Tensor, c: torch.Tensor, active: torch.Tensor, rcond: float):
    """The certified solves of :func:`mcengine.predictors.lagmoments.psd_solve`, compiled
    (the same bits); None where it does not apply (another device, no compiler).

    Parameters
    ----------
    C : Tensor (n, n, S) float64
        Tap-major: the S filters' entry (i, j) side by side.
    c, active : Tensor (n, S) float64
    rcond : float

    Returns
    -------
    (Tensor (n, S) float64, Tensor (S,) bool) or None
        The solutions and which filters were solved (the others are zero).
    """
    if C.device.type != "cpu" or C.dtype != torch.float64:
        return None
    n, _, S = C.shape
    fn = _function("mce_psd_solve", n, torch.float64)
    if fn is None:
        return None
    C, c, active = C.contiguous(), c.contiguous(), active.contiguous()
    a = torch.empty((n, S), dtype=torch.float64)
    ok = torch.empty(S, dtype=torch.uint8)
    _shared(fn, -(-S // SOLVE_LANES), (C.data_ptr(), c.data_ptr(), active.data_ptr(),
                                       a.data_ptr(), ok.data_ptr(), n, S, float(rcond)),
            lambda: MemoryError("solve kernel: could not allocate its work buffer"))
    return a, ok.bool()


def psd_solve_planes(P: torch.Tensor, off: torch.Tensor, c: torch.Tensor, active: torch.Tensor,
                     rcond: float):
    """:func:`psd_solve` with the moments read from the planes they are gathered from
    (:func:`mcengine.predictors.lagmoments.window_planes`) instead of an assembled (n, n, S)
    block: the same bits; None where it does not apply.

    Parameters
    ----------
    P : Tensor (..., m, m) float64
        Contiguous planes of side m; entry (i, j) of the point (y, x) of the side × side grid
        (S = side², row-major) is ``P.flatten()[off[i, j] + y m + x]``.
    off : Tensor (n, n) long
        Symmetric; only its lower triangle is read.
    c, active : Tensor (n, S) float64

    Returns
    -------
    (Tensor (n, S) float64, Tensor (S,) bool) or None
    """
    if P.device.type != "cpu" or P.dtype != torch.float64:
        return None
    n, S = c.shape
    m = P.shape[-1]
    side = int(round(S ** 0.5))
    if side * side != S or m < side or off.shape != (n, n):
        raise ValueError(f"solve kernel: {S} points are not a square grid inside planes of "
                         f"side {m}, or offsets {tuple(off.shape)} are not ({n}, {n})")
    lo, hi = int(off.min()), int(off.max()) + (side - 1) * (m + 1)
    if lo < 0 or hi >= P.numel():
        raise ValueError(f"solve kernel: offsets {lo}..{hi} outside the planes' "
                         f"{P.numel()} values")
    fn = _function("mce_psd_solve_planes", n, torch.float64)
    if fn is None:
        return None
    P, off = P.contiguous(), off.to(torch.long).contiguous()
    c, active = c.contiguous(), active.contiguous()
    a = torch.empty((n, S), dtype=torch.float64)
    ok = torch.empty(S, dtype=torch.uint8)
    _shared(fn, -(-S // SOLVE_LANES), (P.data_ptr(), off.data_ptr(), c.data_ptr(),
                                       active.data_ptr(), a.data_ptr(), ok.data_ptr(), n, side,
                                       m, float(rcond)),
            lambda: MemoryError("solve kernel: could not allocate its work buffer"))
    return a, ok.bool()


def apply_frames(F: torch.Tensor, A: torch.Tensor, pad: int, s: int, Q: int, j0: int, k: int):
    """Predictions aᵀ w(t) of every point from the padded frames, compiled, with the bits of
    :func:`~.base.apply_coefficients` on the gathered regressors; None where it does not apply
    (another device or dtype, no compiler): gather and use that.

    Parameters
    ----------
    F : Tensor (R, T, m, m)
        Masked frames padded by ``pad`` ≥ s // 2, contiguous; frame ``j0 + j`` is the newest
        of prediction j's regressor.
    A : Tensor (R, Q·s², n, n)
        Coefficients, tap-major, contiguous.
    s, Q, j0, k : int

    Returns
    -------
    Tensor (R, k, n, n) or None
    """
    return _over_rows("mce_apply_frames", F, A, A.shape[1], pad, s, Q, j0, k)


def stencil(F: torch.Tensor, a: torch.Tensor, pad: int, s: int, Q: int, j0: int, k: int):
    """Shift-invariant predictions from the padded frames, compiled, with the bits of
    :func:`mcengine.predictors.regressors.frame_stencil`'s torch path; None where it does not
    apply (another device or dtype, no compiler).

    Parameters
    ----------
    F : Tensor (R, T, m, m)
        As for :func:`apply_frames`.
    a : Tensor (R, k, Q·s²)
        One coefficient vector per realisation and frame, contiguous.
    pad, s, Q, j0, k : int

    Returns
    -------
    Tensor (R, k, n, n) or None
    """
    return _over_rows("mce_stencil", F, a, a.shape[-1], pad, s, Q, j0, k)


def apply_points(F: torch.Tensor, A: torch.Tensor, points: torch.Tensor,
                 classes: torch.Tensor, pad: int, s: int, Q: int, j0: int, k: int):
    """Predictions of a few points from the padded frames with per-class coefficients,
    compiled, with the bits of the einsum over their gathered regressors (the ideal's edge
    classes: :func:`~.regressors.tap_points` and ``einsum("rekn,rken->rek")``, whose sums
    run in tap order, each product rounded, under :mod:`mcengine._reproducible`); None where
    it does not apply (another device or dtype, no compiler).

    Parameters
    ----------
    F : Tensor (R, T, m, m)
        As for :func:`apply_frames`.
    A : Tensor (R, k, P, Q·s²)
        Coefficients of the P classes for each frame.
    points, classes : Tensor (E,) long
        Flattened point indices ``y n + x`` and each point's class.
    pad, s, Q, j0, k : int

    Returns
    -------
    Tensor (R, E, k) or None
    """
    if F.device.type != "cpu" or A.dtype != F.dtype or A.requires_grad:
        return None
    N = A.shape[-1]
    fn = _function("mce_apply_points", N, F.dtype)
    if fn is None:
        return None
    F, A = F.contiguous(), A.contiguous()
    pts = points.to(torch.long).contiguous()
    cls = classes.to(torch.long).contiguous()
    R, T, m = F.shape[0], F.shape[1], F.shape[-1]
    n, E, P = m - 2 * pad, pts.numel(), A.shape[2]
    out = torch.empty((R, E, k), dtype=F.dtype)
    _shared(fn, R * E, (F.data_ptr(), A.data_ptr(), pts.data_ptr(), cls.data_ptr(),
                        out.data_ptr(), T, n, pad, s, Q, j0, k, P, E),
            lambda: ValueError(f"mce_apply_points: s = {s}, Q = {Q}, pad {pad}, frames "
                               f"{j0}+{k} of {T}, {E} points of {n}^2 in {P} classes"))
    return out


def _over_rows(symbol, F, coef, N, pad, s, Q, j0, k):
    """Run the predictions-from-frames kernel ``symbol`` (coefficients ``coef`` for N taps)
    over the R·n (realisation, grid row) pairs on torch's threads; None where it does not
    apply."""
    if F.device.type != "cpu" or coef.dtype != F.dtype or coef.requires_grad:
        return None
    fn = _function(symbol, N, F.dtype)
    if fn is None:
        return None
    F, coef = F.contiguous(), coef.contiguous()
    R, T, m = F.shape[0], F.shape[1], F.shape[-1]
    n = m - 2 * pad
    out = torch.empty((R, k, n, n), dtype=F.dtype)
    _shared(fn, R * n, (F.data_ptr(), coef.data_ptr(), out.data_ptr(), T, n, pad, s, Q, j0, k),
            lambda: ValueError(f"{symbol}: s = {s}, Q = {Q}, pad {pad}, frames {j0}+{k} of {T}"))
    return out


def gemm(A: torch.Tensor, B: torch.Tensor):
    """Batched float32 products ``A @ B`` in a fixed order, compiled; None where it does not
    apply (another device or dtype, autograd, no compiler).

    Every entry is summed over the inner index in order, the first product the start of the
    sum, each product rounded before its add: the same bits on every CPU, vector width and
    thread count, and from one product per frame as from one per block of frames (the
    spectral screens' frozen and boiling paths). There is no torch path with these bits (a
    BLAS sums in blocks that follow its code path); the caller's fallback is ``torch.bmm``.

    Parameters
    ----------
    A : Tensor (E, M, P) or (1, M, P)
        float32; a batch of one is shared by every entry of ``B``.
    B : Tensor (E, P, N)
        float32.

    Returns
    -------
    Tensor (E, M, N) or None
    """
    if (A.device.type != "cpu" or B.device.type != "cpu" or A.dtype != torch.float32
            or B.dtype != torch.float32 or A.requires_grad or B.requires_grad
            or A.dim() != 3 or B.dim() != 3 or A.shape[2] != B.shape[1]
            or A.shape[0] not in (1, B.shape[0])):
        return None
    fn = _function("mce_gemm", 1, torch.float32)
    if fn is None:
        return None
    A, B = A.contiguous(), B.contiguous()
    E, P, N = B.shape
    M = A.shape[1]
    if P == 0:
        return torch.zeros((E, M, N), dtype=torch.float32)
    C = torch.empty((E, M, N), dtype=torch.float32)
    sA = 0 if A.shape[0] == 1 else M * P
    _shared(fn, E * M, (A.data_ptr(), B.data_ptr(), C.data_ptr(), M, N, P, sA, P * N, M * N),
            lambda: MemoryError(f"gemm: no memory for the kernel's work buffer "
                                f"({tuple(A.shape)} @ {tuple(B.shape)})"))
    return C


def gemm_complex(Z: torch.Tensor, B: torch.Tensor):
    """:func:`gemm` with A = [[Re Z, −Im Z], [Im Z, Re Z]] for complex Z, read in place (never
    written out), so ``[Re M; Im M]`` of M = Z X from ``B = [Re X; Im X]``; None where it does
    not apply.

    Parameters
    ----------
    Z : Tensor (E, K, K) complex64
    B : Tensor (E, 2K, N) float32

    Returns
    -------
    Tensor (E, 2K, N) float32 or None
        The bits of :func:`gemm` of the written-out A.
    """
    if (Z.device.type != "cpu" or B.device.type != "cpu" or Z.dtype != torch.complex64
            or B.dtype != torch.float32 or Z.requires_grad or B.requires_grad
            or Z.dim() != 3 or B.dim() != 3 or Z.shape[1] != Z.shape[2]
            or B.shape[1] != 2 * Z.shape[1] or Z.shape[0] != B.shape[0]):
        return None
    fn = _function("mce_gemm_complex", 1, torch.float32)
    if fn is None:
        return None
    Z, B = Z.contiguous(), B.contiguous()
    E, K, N = B.shape[0], Z.shape[1], B.shape[2]
    C = torch.empty((E, 2 * K, N), dtype=torch.float32)
    _shared(fn, E * 2 * K, (Z.data_ptr(), B.data_ptr(), C.data_ptr(), K, N, 2 * K * K,
                            2 * K * N, 2 * K * N),
            lambda: MemoryError(f"gemm_complex: no memory for the kernel's work buffer "
                                f"({tuple(Z.shape)}, {tuple(B.shape)})"))
    return C

