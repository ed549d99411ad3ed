"""sNtM regressors for every phase point and realisation at once.

Layout
------
A predictor of spatial order ``s`` (odd) and temporal order ``Q`` uses, for the phase point at
grid position (i, j) and frame t, the measurements on the s × s neighbourhood centred on (i, j)
at frames t, t − 1, …, t − Q + 1. The regressor vector has ``n_reg = Q · s²`` entries with

    index = q · s² + a · s + b,

where q = 0 is the newest frame m(t), ``a`` runs over rows (axis 0, y) with row offset a − s//2
and ``b`` over columns (axis 1, x) with column offset b − s//2. So for s = 3 the own point of the
newest frame is index 4, its −x (left) neighbour index 3 and its +x (right) neighbour index 5.
Points are flattened row-major, ``p = i · n + j``, so S = n² points.

Neighbours that fall outside the grid, or outside the aperture mask, are **zero**: the filter
simply has no information there. :func:`availability` reports which regressor entries are
structurally available for each point, so that edge filters can be matched with the analytic
predictor for their truncated neighbourhood.

The history is a sliding buffer of the last ``Q − 1 + d`` masked frames for all realisations
and points, and regressors for a block of k frames are produced by Q·s² whole-frame shifted
copies and one transpose (no loop over points or realisations). Shift-invariant kinds, whose
products run over the points axis, use :func:`spatial_taps` instead: each frame's s² shifted
copies once, the Q lags of a regressor being views of consecutive frames.
"""
from __future__ import annotations

import numpy as np
from .._torch import torch

from . import framekernels
from .ckernel import _over_slices, regressor_kernel

__all__ = ["regressor_index", "own_index", "regressor_block", "tap_block", "spatial_taps",
           "frame_stencil",
           "band_columns", "stack_lags", "tap_points", "availability", "FrameHistory"]


def regressor_index(q: int, a: int, b: int, s: int) -> int:
    """Position of tap (q, a, b) in the regressor vector: ``q · s² + a · s + b``.

    Parameters
    ----------
    q : int
        Frame lag, 0 = newest measurement m(t).
    a, b : int
        Row (axis 0, y) and column (axis 1, x) index inside the s × s neighbourhood,
        0 … s − 1; the centre is (s // 2, s // 2).
    s : int
        Spatial order (odd).
    """
    return q * s * s + a * s + b


def own_index(s: int) -> int:
    """Index of the point's own newest measurement (q = 0, centre of the neighbourhood)."""
    return regressor_index(0, s // 2, s // 2, s)


def _padded(frames: torch.Tensor, s: int, Q: int = 1) -> torch.Tensor:
    """Frames (R, T, n, n) checked and zero-padded by s // 2 on every side (the out-of-grid
    neighbours are zero)."""
    if s % 2 != 1 or s < 1:
        raise ValueError(f"spatial order must be odd and >= 1, got {s}")
    R, T, n, n2 = frames.shape
    if n != n2:
        raise ValueError(f"frames must be square, got {tuple(frames.shape)}")
    if T < Q:
        raise ValueError(f"need at least Q = {Q} frames, got {T}")
    h = s // 2
    return torch.nn.functional.pad(frames, (h, h, h, h)) if h else frames


def tap_block(frames: torch.Tensor, s: int, Q: int) -> torch.Tensor:
    """Tap-major regressors: for every output frame and tap, the shifted frame over all points.

    Parameters
    ----------
    frames : Tensor (R, T, n, n)
        As for :func:`regressor_block`.
    s, Q : int

    Returns
    -------
    Tensor (R, K, Q·s², S)
        ``[r, j, i, p]`` is entry i of point p's regressor at frame j (the transpose of
        :func:`regressor_block`'s last two axes). Sums over points are then GEMMs with a long
        contiguous inner dimension, which is what shift-invariant (pooled) kinds need.
    """
    padded = _padded(frames, s, Q)
    R, T, n, _ = frames.shape
    K = T - Q + 1
    taps = torch.empty((R, K, Q, s, s, n, n), dtype=frames.dtype, device=frames.device)
    for q in range(Q):
        # Frames j + Q − 1 − q for j = 0 … K − 1: the q-th lag of each output time.
        lag = padded[:, Q - 1 - q:Q - 1 - q + K]
        for a in range(s):
            for b in range(s):
                taps[:, :, q, a, b] = lag[:, :, a:a + n, b:b + n]
    return taps.reshape(R, K, Q * s * s, n * n)


def spatial_taps(frames: torch.Tensor, s: int) -> torch.Tensor:
    """The s² shifted copies of every frame: lags are then views, not copies.

    Tap-major regressors (:func:`tap_block`) repeat each frame's taps Q times, once per lag;
    shift-invariant kinds can instead run their products over these per-frame taps, lag q of
    output frame j being frame j + Q − 1 − q.

    Parameters
    ----------
    frames : Tensor (R, T, n, n)
        As for :func:`regressor_block`.
    s : int
        Spatial order (odd).

    Returns
    -------
    Tensor (R, T, s², S)
        ``[r, t, a · s + b, p]`` is the measurement of frame t at row offset a − s//2 and column
        offset b − s//2 from point p (zero outside the grid). Any run of frames of one
        realisation, ``[r, t0:t1]``, is then one (t1 − t0) s² × S matrix without a copy
        (:func:`band_columns`).
    """
    padded = _padded(frames, s).contiguous()
    R, T, n, _ = frames.shape
    m = padded.shape[-1]
    # all s² shifted windows as one strided view, then one copy: one pass over memory instead
    # of one per shift
    view = padded.as_strided((R, T, s, s, n, n), (T * m * m, m * m, m, 1, m, 1),
                             padded.storage_offset())
    return view.reshape(R, T, s * s, n * n)


def band_columns(k: int, Q: int, s2: int, device=None) -> torch.Tensor:
    """Where each regressor entry of k consecutive output frames sits in their frames' taps.

    The regressors of output frames j0 … j0 + k − 1 use the k + Q − 1 frames from j0 − Q + 1
    on; flattened frame-major (``spatial_taps(...)[r, t0:t1].reshape(-1, S)``), lag q, tap b of
    local output frame j is row ``(j + Q − 1 − q) · s² + b`` of that window. Products over
    the points axis then run as one GEMM per group of frames against the window, whose
    columns these pick out (or scatter coefficients into).

    Returns
    -------
    Tensor (k, Q·s²) long
    """
    j = torch.arange(k, device=device)[:, None, None]
    q = torch.arange(Q, device=device)[None, :, None]
    b = torch.arange(s2, device=device)[None, None, :]
    return ((j + Q - 1 - q) * s2 + b).reshape(k, Q * s2)


def tap_points(frames: torch.Tensor, s: int, Q: int, points: torch.Tensor) -> torch.Tensor:
    """:func:`tap_block` for a few points only (e.g. the edge points of a pattern class).

    Gathers from the padded frames directly, so it costs what the points need rather than a
    pass over the regressors of every point.

    Parameters
    ----------
    frames : Tensor (R, T, n, n)
    s, Q : int
    points : Tensor (S_sel,) long
        Flattened point indices ``i · n + j``.

    Returns
    -------
    Tensor (R, K, Q·s², S_sel)
        Equal to ``tap_block(frames, s, Q)[..., points]``.
    """
    padded = _padded(frames, s, Q)
    R, T, n, _ = frames.shape
    m = n + 2 * (s // 2)
    rows, cols = points.div(n, rounding_mode="floor"), points.remainder(n)
    off = torch.arange(s, device=points.device)
    a, b = off.repeat_interleave(s), off.repeat(s)                  # tap i = a · s + b
    idx = (rows[None] + a[:, None]) * m + cols[None] + b[:, None]    # (s², S_sel)
    spatial = padded.reshape(R, T, m * m).index_select(2, idx.reshape(-1))
    return stack_lags(spatial.reshape(R, T, s * s, points.numel()), Q)


def stack_lags(taps: torch.Tensor, Q: int, K: int = None) -> torch.Tensor:
    """Tap-major regressors from per-frame taps (a copy: meant for a few points).

    Parameters
    ----------
    taps : Tensor (R, T, s², P)
        Per-frame spatial taps of P points (:func:`spatial_taps`, or a selection of its points).
    Q : int
    K : int, optional
        Output frames 0 … K − 1; default all, T − Q + 1.

    Returns
    -------
    Tensor (R, K, Q·s², P)
        Lag q of output frame j is frame j + Q − 1 − q.
    """
    R, T, s2, P = taps.shape
    K = T - Q + 1 if K is None else K
    out = torch.empty((R, K, Q, s2, P), dtype=taps.dtype, device=taps.device)
    for q in range(Q):
        out[:, :, q] = taps[:, Q - 1 - q:Q - 1 - q + K]
    return out.reshape(R, K, Q * s2, P)


def regressor_block(frames: torch.Tensor, s: int, Q: int) -> torch.Tensor:
    """Regressors of all points for every frame of a time-ordered stack that has Q − 1 frames of history.

    Parameters
    ----------
    frames : Tensor (R, T, n, n)
        Measurements in time order (index T − 1 newest), already multiplied by the aperture
        mask. Needs T ≥ Q.
    s : int
        Spatial order, odd.
    Q : int
        Temporal order.

    Returns
    -------
    Tensor (R, S, K, Q·s²)
        With K = T − Q + 1: entry ``[r, p, j]`` is the regressor of point p at the time of
        ``frames[:, j + Q − 1]``, in the order documented in the module (zeros outside the grid).
        The (R, S, K, ·) layout puts each filter's frames next to each other, as the block
        solvers want them.
    """
    fast = _gathered_block(frames, s, Q)
    if fast is not None:
        return fast
    taps = tap_block(frames, s, Q)                                  # (R, K, n_reg, S)
    R, K, n_reg, S = taps.shape
    # Tap-major first (whole-frame shifted copies, long contiguous rows), then one transpose to
    # point-major: writing point-major directly from unfolded views copies runs of only s
    # elements at a time.
    return taps.reshape(R, K * n_reg, S).transpose(1, 2).contiguous().reshape(R, S, K, n_reg)


def _gathered_block(frames, s, Q):
    """:func:`regressor_block` by the compiled gather (:func:`~.ckernel.regressor_kernel`) on
    CPU, the grid rows shared out to torch's threads; None where it does not apply (another
    device, dtype, autograd, no compiler). Its values are the torch path's: both are copies.
    The torch path writes the block twice (tap-major, then a strided transpose that misses
    the cache on every element); the gather writes it once, in order."""
    if frames.device.type != "cpu" or frames.requires_grad:
        return None
    fn = regressor_kernel(Q * s * s, frames.dtype)
    if fn is None:
        return None
    padded = _padded(frames, s, Q).contiguous()
    R, T, n, _ = frames.shape
    K = T - Q + 1
    out = torch.empty((R, n * n, K, Q * s * s), dtype=frames.dtype)
    rows = R * n
    _over_slices(lambda sl: fn(padded, out, s, Q, sl.start, sl.stop), rows,
                 -(-rows // torch.get_num_threads()))
    return out


def availability(mask, s: int, Q: int) -> torch.Tensor:
    """Which regressor entries of each point carry data (inside grid and aperture).

    Parameters
    ----------
    mask : ndarray or Tensor (n, n) bool
        Aperture mask.
    s, Q : int
        sNtM orders.

    Returns
    -------
    Tensor (S, Q·s²) bool
        The same for every lag q, since the neighbourhood does not move in time.
    """
    m = torch.tensor(np.asarray(mask), dtype=torch.float64)   # a copy: the mask is read-only
    frames = m.expand(1, Q, *m.shape).contiguous()
    return regressor_block(frames, s, Q)[0, :, 0] > 0.5


class FrameHistory:
    """Sliding buffer of the most recent masked frames of all realisations.

    Parameters
    ----------
    realisations : int
    n : int
        Points across.
    length : int
        Frames kept (Q − 1 + d for a predictor that updates with w(t − d)).
    mask : Tensor (n, n)
        Aperture mask as 0/1 in the working dtype; frames are multiplied by it on entry.
    dtype, device
        Working precision and device.

    Notes
    -----
    Before any frame has arrived the buffer holds zeros; the predictors do not learn from
    regressors that reach into that zero history (see :class:`~mcengine.predictors.base.Predictor`).
    """

    def __init__(self, realisations, n, length, mask, dtype, device):
        self.length = int(length)
        self.mask = mask
        self._buf = torch.zeros((realisations, self.length, n, n), dtype=dtype, device=device)

    def reset(self):
        """Forget all frames (zeros)."""
        self._buf.zero_()

    def extend(self, block: torch.Tensor, advance: bool = True) -> torch.Tensor:
        """Append a block of frames and return history + block.

        Parameters
        ----------
        block : Tensor (R, k, n, n)
        advance : bool
            Keep the newest ``length`` frames as the new history (False: look ahead only).

        Returns
        -------
        Tensor (R, length + k, n, n)
            Time-ordered, masked.
        """
        frames = torch.cat([self._buf, block * self.mask], dim=1)
        if self.length and advance:
            self._buf = frames[:, frames.shape[1] - self.length:].clone()
        return frames


def frame_stencil(F: torch.Tensor, a: torch.Tensor, pad: int, s: int, Q: int, j0: int,
                  k: int) -> torch.Tensor:
    """Predictions aᵀ w_p(t) of every point with one coefficient vector per realisation and
    frame (shift-invariant kinds' main class), straight from the frames: no regressor block.

    Parameters
    ----------
    F : Tensor (R, T, m, m)
        Masked frames zero-padded by ``pad`` ≥ s // 2; prediction j's newest frame is
        ``F[:, j0 + j]``.
    a : Tensor (R, k, Q·s²)
    pad, s, Q, j0, k : int

    Returns
    -------
    Tensor (R, k, n, n)
        Σ_i a_i m(p + o_i, t − q_i), taps in index order, each product rounded before its add
        (compiled: :func:`~.framekernels.stencil`, the same bits).
    """
    out = framekernels.stencil(F, a, pad, s, Q, j0, k)
    if out is not None:
        return out
    n, h = F.shape[-1] - 2 * pad, s // 2
    for i in range(Q * s * s):
        q, dy, dx = i // (s * s), (i // s) % s - h, i % s - h
        f = F[:, j0 - q:j0 - q + k, pad + dy:pad + dy + n, pad + dx:pad + dx + n]
        p = f * a[:, :, i, None, None]
        out = p if out is None else out + p
    return out
