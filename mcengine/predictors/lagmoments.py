"""The batch fits' training moments from lagged products of whole frames.

An sNtM regressor holds m(p + o_i, t − q_i) for its taps i = (q_i, o_i)
(:mod:`.regressors`). Over the pairs t ∈ [t_a, t_b) of a training window, entry (i, j) of
C = Σ_t w(t − d) w(t − d)ᵀ is, for q_i ≤ q_j (the others by symmetry),

    C_ij(p) = Σ_{u ∈ [t_a − e_i, t_b − e_i)} m(x, u) m(x + δ, u − ℓ),
              x = p + o_i,  δ = o_j − o_i,  ℓ = q_j − q_i,  e_i = d + q_i,

and c_i(p) = Σ_t m(p, t) m(p + o_i, t − d − q_i) is the same product with x = p, δ = o_i,
ℓ = d + q_i over u ∈ [t_a, t_b). Every entry of every point is thus one of the sums
G(x, δ, ℓ) = Σ_u m(x, u) m(x + δ, u − ℓ), read at another point x: (2s − 1)² Q of them for C
and s² per lag of c beyond Q − 1 — 143 per point for s3t5, against the n_reg² + n_reg = 2070
entries of C and c that a product of regressor blocks accumulates. Training keeps the running
sums of G over u ∈ [t_a, t_b) (one product per point, (δ, ℓ) and frame); a row's shift e_i is
put right when the window is solved, from the frames at its two edges:
− Σ_{u ∈ [t_b − e, t_b)} + Σ_{u ∈ [t_a − e, t_a)}, e ≤ d + Q − 1 frames each, which needs the
last d + 2(Q − 1) frames before each edge and nothing else.

Rounding: the sums run frame by frame in order, each product rounded before its add (no
fused multiply-add), compiled (:func:`~.framekernels.lag_sums`) or in torch with the same bits, so
a moment does not depend on how the frames were blocked, on threads or on the path; it
differs from Σ w wᵀ summed as a matrix product by rounding only (``tests/test_lagmoments.py``).
"""
from __future__ import annotations

from .._torch import torch

from . import framekernels
from .analytic import eigen_solve

__all__ = ["LagLayout", "FrameTail", "lag_sums", "window_planes", "gather_moments",
           "window_moments", "psd_solve", "psd_solve_planes", "solve_window"]


class LagLayout:
    """Which sums G(x, δ, ℓ) the moments of one sNtM predictor need, and where each entry of
    C and c reads.

    Parameters
    ----------
    s, Q : int
        Spatial (odd) and temporal order.
    d : int
        Delay in frames (pairs (w(t − d), m(t))).

    Attributes
    ----------
    combos : Tensor (K, 3) long
        (dy, dx, ℓ) of each sum: first the C part, |dy|, |dx| ≤ s − 1 and ℓ < Q (``K_C`` of
        them, shift-major, lags ascending), then c's lags ℓ ≥ Q on the s × s stencil.
    pad : int
        s − 1: the largest shift, the frames' zero padding.
    kept : int
        d + 2(Q − 1): frames kept before each window edge for the shift corrections.
    """

    def __init__(self, s: int, Q: int, d: int):
        self.s, self.Q, self.d = int(s), int(Q), int(d)
        h = self.s // 2
        self.pad = 2 * h
        self.kept = self.d + 2 * (self.Q - 1)
        P = self.pad
        combos = [(dy, dx, l) for dy in range(-P, P + 1) for dx in range(-P, P + 1)
                  for l in range(self.Q)]
        self.K_C = len(combos)
        combos += [(dy, dx, l) for dy in range(-h, h + 1) for dx in range(-h, h + 1)
                   for l in self._c_lags(self.Q, self.d)]
        self.combos = torch.tensor(combos, dtype=torch.long)
        index = {c: k for k, c in enumerate(combos)}
        taps = [(q, a - h, b - h) for q in range(self.Q) for a in range(self.s)
                for b in range(self.s)]               # index q·s² + a·s + b
        self.taps = taps
        #: per tap i: (the taps j with q_j ≥ q_i, the sums they read at x = p + o_i)
        self.rows = []
        for q, oy, ox in taps:
            js = [j for j, (qj, _, _) in enumerate(taps) if qj >= q]
            ks = [index[(taps[j][1] - oy, taps[j][2] - ox, taps[j][0] - q)] for j in js]
            self.rows.append((torch.tensor(js), torch.tensor(ks)))
        #: the sum c_i reads at x = p
        self.c_index = torch.tensor([index[(oy, ox, self.d + q)] for q, oy, ox in taps])
        self._groups = {}
        self._offsets = {}
        self._on = {}

    def entry_offsets(self, m):
        """Tensor (n_reg, n_reg) long: where entry (i, j) of C sits in the planes of
        :func:`window_planes` (Q, K_C, m, m), relative to its point's place y m + x.

        C_ij for q_i ≤ q_j is the row-lag-q_i plane of the sum (o_j − o_i, q_j − q_i) read at
        p + o_i; for q_i = q_j both i and j give it (the same products, commuted) and the
        larger index's is used, as the rows were once written one after another."""
        if m not in self._offsets:
            N, P, K_C = self.n_reg, self.pad, self.K_C
            off = torch.empty((N, N), dtype=torch.long)
            for i, (q, oy, ox) in enumerate(self.taps):
                js, ks = self.rows[i]
                base = q * K_C * m * m + (P + oy) * m + (P + ox)
                for j, k in zip(js.tolist(), ks.tolist()):
                    if self.taps[j][0] > q or j <= i:      # row i holds (i, j) and (j, i)
                        off[i, j] = off[j, i] = base + k * m * m
            self._offsets[m] = off
        return self._offsets[m]

    @staticmethod
    def _c_lags(Q, d):
        """c's lags beyond the C part's 0 … Q − 1."""
        return range(max(Q, d), d + Q)

    @classmethod
    def count(cls, s, Q, d):
        """K, the sums per point, without building the layout (the plan's memory model)."""
        return (2 * s - 1) ** 2 * Q + s * s * len(cls._c_lags(Q, d))

    @property
    def n_reg(self):
        return len(self.taps)

    def on(self, key, index, device):
        """``index`` on ``device``, copied there once per layout and device: on an accelerator
        a copy per frame or window is a host round trip."""
        device = torch.device(device)
        if device.type == "cpu":
            return index
        if (key, device) not in self._on:
            self._on[key, device] = index.to(device)
        return self._on[key, device]

    def groups(self, K, device="cpu"):
        """The runs of the first K sums that share a shift (dy, dx): (k0, k1, dy, dx, lags),
        the lags on ``device``."""
        device = torch.device(device)
        if device.type != "cpu":
            key = (("groups", K), device)
            if key not in self._on:     # every group's lags in one copy, each a view of it
                host = self.groups(K)
                lags = torch.cat([g[4] for g in host]).to(device)
                self._on[key] = [(k0, k1, dy, dx, lags[k0:k1]) for k0, k1, dy, dx, _ in host]
            return self._on[key]
        if K not in self._groups:
            out, c = [], self.combos[:K].tolist()
            k0 = 0
            for k in range(1, K + 1):
                if k == K or c[k][:2] != c[k0][:2]:
                    out.append((k0, k, c[k0][0], c[k0][1],
                                torch.tensor([x[2] for x in c[k0:k]], dtype=torch.long)))
                    k0 = k
            self._groups[K] = out
        return self._groups[K]


def lag_sums(layout: LagLayout, F: torch.Tensor, acc: torch.Tensor, u0: int, u1: int) -> None:
    """Add Σ_{u ∈ [u0, u1)} F(x, u) F(x + δ, u − ℓ) of the first ``acc.shape[1]`` sums to ``acc``.

    Parameters
    ----------
    layout : LagLayout
    F : Tensor (R, T, m, m)
        Masked frames padded by ``layout.pad`` with zeros, m = n + 2 pad, contiguous; u indexes
        its second axis (u − ℓ ≥ 0 for every sum).
    acc : Tensor (R, K, n, n)
        Contiguous; added to in place, frame after frame.
    u0, u1 : int
    """
    K, n, P = acc.shape[1], acc.shape[-1], layout.pad
    if u1 <= u0:
        return
    if framekernels.lag_sums(F, acc, P, u0, u1, layout.combos[:K], layout.n_reg):
        return
    groups = layout.groups(K, F.device)
    for u in range(u0, u1):                     # the same order and roundings as the kernel
        a = F[:, u, P:P + n, P:P + n].unsqueeze(1)
        for k0, k1, dy, dx, lags in groups:
            b = F.index_select(1, u - lags)
            acc[:, k0:k1].add_(a * b[:, :, P + dy:P + dy + n, P + dx:P + dx + n])


class FrameTail:
    """The last ``kept`` masked frames, zero-padded by ``pad``, and each chunk's frames after
    them (the batch kinds: ``LagLayout.pad`` and ``.kept``; the ideal: s // 2 and Q − 1).

    Parameters
    ----------
    pad, kept : int
    R, n : int
    dtype, device
    """

    def __init__(self, pad, kept, R, n, dtype, device):
        self.pad, self.kept, self.n = int(pad), int(kept), int(n)
        m = self.n + 2 * self.pad
        self.frames = torch.zeros((R, self.kept, m, m), dtype=dtype, device=device)

    def clear(self) -> None:
        """Back to the zero history before the first frame (as newly made)."""
        self.frames.zero_()

    def extend(self, M: torch.Tensor) -> torch.Tensor:
        """Tensor (R, kept + k, m, m): the kept frames, then ``M`` (R, k, n, n) padded; keeps
        the newest ``kept`` of them."""
        P = self.pad
        new = torch.nn.functional.pad(M, (P, P, P, P)) if P else M
        F = torch.cat([self.frames, new], dim=1).contiguous()
        self.frames = F[:, F.shape[1] - self.kept:].clone()
        return F


def window_planes(layout, G, start, end, n):
    """The planes every entry of a window's C is read from, and its c.

    Parameters
    ----------
    layout : LagLayout
    G : Tensor (R, K, n, n)
        The sums over u ∈ [t_a, t_b).
    start, end : Tensor (R, kept, m, m)
        The padded frames [t_a − kept, t_a) and [t_b − kept, t_b).

    Returns
    -------
    planes : Tensor (R, Q, K_C, m, m)
        For each row lag q the C part's sums with the row's shift e = d + q put right at the
        two edges, zero-padded by ``layout.pad``: C_ij(p) is
        ``planes[r].flatten()[layout.entry_offsets(m)[i, j] + y m + x]``.
    c : Tensor (R, n_reg, S)
    """
    R, K_C, P, D = G.shape[0], layout.K_C, layout.pad, layout.kept
    S, N, m = n * n, layout.n_reg, n + 2 * layout.pad
    c = G[:, layout.on("c", layout.c_index, G.device)].reshape(R, N, S)
    planes = torch.empty((R, layout.Q, K_C, m, m), dtype=G.dtype, device=G.device)
    if all(framekernels.edge_planes(G[r, :K_C].contiguous(), start[r].contiguous(),
                                    end[r].contiguous(), planes[r], P, layout.d,
                                    layout.combos[:K_C], N) for r in range(R)):
        return planes, c
    planes.zero_()
    for q in range(layout.Q):
        e = layout.d + q
        shifted = G[:, :K_C].clone()
        for edge, sign in ((end, -1.0), (start, 1.0)):
            T = torch.zeros((R, K_C, n, n), dtype=G.dtype, device=G.device)
            lag_sums(layout, edge, T, D - e, D)
            shifted = shifted - T if sign < 0 else shifted + T
        planes[:, q, :, P:P + n, P:P + n] = shifted
    return planes, c


def _point_places(n, m, device):
    """Tensor (n²,) long: y m + x of each point of the n × n grid, row-major."""
    y = torch.arange(n, device=device)
    return (y[:, None] * m + y[None, :]).reshape(-1)


def gather_moments(layout, planes, n, points=None):
    """C (R, n_reg, n_reg, S') tap-major from :func:`window_planes`'s planes, for every point
    or for the flat indices ``points`` (Tensor (S',) long)."""
    R, m = planes.shape[0], planes.shape[-1]
    off = layout.on(("offsets", m), layout.entry_offsets(m), planes.device)
    places = _point_places(n, m, planes.device)
    if points is not None:
        places = places[points]
    flat = planes.reshape(R, -1)
    N = layout.n_reg
    C = torch.empty((R, N, N, places.numel()), dtype=planes.dtype, device=planes.device)
    for i in range(N):                         # a row at a time: no (N², S) index
        C[:, i] = flat[:, off[i][:, None] + places[None, :]]
    return C


def window_moments(layout, G, start, end, n):
    """C and c of a window from its sums and the frames at its edges, tap-major.

    Parameters
    ----------
    layout, G, start, end
        As for :func:`window_planes`.

    Returns
    -------
    C : Tensor (R, n_reg, n_reg, S)
    c : Tensor (R, n_reg, S)
        Entry (i, j) of every point side by side (S = n² points, row-major), the layout the
        solve reads; :func:`filter_major` gives (R·S, n_reg, n_reg).
    """
    planes, c = window_planes(layout, G, start, end, n)
    return gather_moments(layout, planes, n), c


def filter_major(C, c):
    """(R, N, N, S), (R, N, S) tap-major moments as (R·S, N, N), (R·S, N)."""
    R, N, _, S = C.shape
    return (C.permute(0, 3, 1, 2).reshape(R * S, N, N),
            c.permute(0, 2, 1).reshape(R * S, N))


def psd_solve(C, c, active, rcond):
    """The least-squares coefficients a of C a = c on the active taps, zero on the others.

    The same solution as :func:`~.analytic.solve_psd` (the eigen-pseudo-inverse with
    eigenvalues below ``rcond`` × the largest discarded), got by an LDLᵀ factorisation
    wherever it provably equals it. With A = C on the active taps and the identity on the
    structurally absent ones (whose rows and columns of C are zero: their regressors are the
    zero padding), A = L D Lᵀ and X = L⁻¹: Σ_k X_kq² / D_k over the active block is
    trace C_act⁻¹ = Σ 1/λ_i ≥ 1/λ_min and trace C_act ≥ λ_max, so 1 / that > rcond · trace C_act
    puts every eigenvalue above the cut, and then a = Xᵀ D⁻¹ X c is the pseudo-inverse
    solution (no square root: torch's is not correctly rounded, the C library's is). The
    others (not positive definite, or not so certified: condition numbers within n² of
    1/rcond) go through :func:`~.analytic.eigen_solve`. Edge points thus need no
    eigen-decomposition.

    The factorisation, inverse and sums run in a stated order, each product rounded before
    its add (compiled: :func:`~.framekernels.psd_solve`, a vector of filters side by side;
    here in torch, one column at a time over the whole batch, the same bits), so the result
    depends neither on the BLAS nor on MKL's code path, the batch or the threads.

    Parameters
    ----------
    C : Tensor (N, N, S)
        Tap-major (:func:`window_moments`).
    c, active : Tensor (N, S)
        ``active`` 0/1.
    rcond : float

    Returns
    -------
    Tensor (S, N)
        Filter-major, in the dtype of ``C``; computed in float64.
    """
    dtype = C.dtype
    C64, c64 = C.to(torch.float64).contiguous(), c.to(torch.float64).contiguous()
    act = active.to(device=C.device, dtype=torch.float64).contiguous()
    got = framekernels.psd_solve(C64, c64, act, rcond)
    a, ok = got if got is not None else _psd_solve_torch(C64, c64, act, rcond)
    return _uncertified(a, ok, lambda rest: C64[:, :, rest], c64, act, rcond).to(dtype)


def psd_solve_planes(layout, planes, c, n, active, rcond):
    """:func:`psd_solve` of ``gather_moments(layout, planes[None], n)[0]``: compiled, the
    moments are read from the planes in place and never assembled (the same bits).

    Parameters
    ----------
    layout : LagLayout
    planes : Tensor (Q, K_C, m, m)
        One realisation's (:func:`window_planes`).
    c, active : Tensor (n_reg, S)
    n : int
        The grid's side (S = n²).
    rcond : float

    Returns
    -------
    Tensor (S, n_reg)
    """
    dtype = planes.dtype
    P64 = planes.to(torch.float64).contiguous()
    c64 = c.to(torch.float64).contiguous()
    act = active.to(device=planes.device, dtype=torch.float64).contiguous()
    got = framekernels.psd_solve_planes(P64, layout.entry_offsets(planes.shape[-1]), c64, act,
                                        rcond)
    if got is None:
        return psd_solve(gather_moments(layout, P64[None], n)[0], c64, act, rcond).to(dtype)
    return _uncertified(got[0], got[1], lambda rest: gather_moments(layout, P64[None], n,
                                                                    rest)[0],
                        c64, act, rcond).to(dtype)


def _uncertified(a, ok, moments, c, act, rcond):
    """Filter-major a (S, N) from the certified solves' tap-major (N, S), the filters not
    certified (``ok`` False) solved by :func:`~.analytic.eigen_solve` on ``moments(rest)``
    (N, N, len(rest))."""
    a = a.T.contiguous()
    rest = (~ok).nonzero().squeeze(1)
    if rest.numel():
        a[rest] = eigen_solve(moments(rest).permute(2, 0, 1), c[:, rest].T, rcond) * act[:, rest].T
    return a


def _psd_solve_torch(C, c, act, rcond):
    """:func:`~.framekernels.psd_solve` in torch, operation for operation (see the C source);
    tap-major C (N, N, S), c and act (N, S)."""
    N, _, S = C.shape
    L = (act[:, None, :] * act[None, :, :]) * C
    t = torch.zeros(S, dtype=C.dtype, device=C.device)
    for i in range(N):
        t = t + L[i, i]
    idx = torch.arange(N, device=C.device)
    L[idx, idx] = L[idx, idx] + (1.0 - act)
    cv = act * c
    good = torch.ones(S, dtype=torch.bool, device=C.device)
    D = torch.empty((N, S), dtype=C.dtype, device=C.device)
    for j in range(N):                                   # right-looking L D Lᵀ
        d = L[j, j].clone()
        good &= d > 0
        D[j] = d
        w = L[j + 1:, j].clone()
        L[j + 1:, j] = w / d
        col = L[j + 1:, j]
        L[j + 1:, j + 1:] = L[j + 1:, j + 1:] - col[:, None] * w[None, :]
    X = torch.zeros_like(L)
    X[idx, idx] = 1.0
    for j in range(N):                                   # X = L⁻¹, forward substitution
        X[j + 1:, :j + 1] = X[j + 1:, :j + 1] - L[j + 1:, j, None] * X[j, None, :j + 1]
    acc = torch.zeros((N, S), dtype=C.dtype, device=C.device)
    for k in range(N):
        x = (act[k] * act) * X[k]
        acc = acc + x * x / D[k]
    tr = torch.zeros(S, dtype=C.dtype, device=C.device)
    for q in range(N):
        tr = tr + acc[q]
    ok = good & (1.0 / tr > rcond * t)
    z = torch.zeros((N, S), dtype=C.dtype, device=C.device)
    for j in range(N):                                   # z = X c, column after column
        z = z + X[:, j] * cv[j]
    z = z / D
    a = torch.zeros((N, S), dtype=C.dtype, device=C.device)
    for i in range(N):                                   # a = Xᵀ z, row after row
        a = a + X[i] * z[i]
    a = act * a
    return torch.where(ok, a, torch.zeros_like(a)), ok


def solve_window(layout, G, start, end, n, rcond, active, pool=None, keep=False):
    """The least-squares coefficients of a window, one realisation at a time.

    Parameters
    ----------
    layout, G, start, end, n
        As for :func:`window_moments`.
    rcond : float
        Cut-off of the pseudo-inverse (:func:`psd_solve`).
    active : Tensor (R·S, n_reg)
        0/1: the structurally available taps; the others get exactly zero.
    pool : callable, optional
        ``pool(C, c) -> (C, c)`` applied to one realisation's tap-major moments
        (N, N, S), (N, S) before the solve.
    keep : bool
        Also return the moments, filter-major (R·S, N, N), (R·S, N).

    Returns
    -------
    Tensor (R·S, n_reg), or (a, (C, c)) with ``keep``
        Solved a realisation at a time, so the moments of one, not of all, are ever assembled.
    """
    R, S = G.shape[0], n * n
    out, kept = [], []
    for r in range(R):
        if pool is None and not keep:           # the moments read in place, never assembled
            planes, c = window_planes(layout, G[r:r + 1], start[r:r + 1], end[r:r + 1], n)
            out.append(psd_solve_planes(layout, planes[0], c[0], n,
                                        active[r * S:(r + 1) * S].T, rcond))
            continue
        C, c = window_moments(layout, G[r:r + 1], start[r:r + 1], end[r:r + 1], n)
        C, c = C[0], c[0]
        if pool is not None:
            C, c = pool(C, c)
        out.append(psd_solve(C, c, active[r * S:(r + 1) * S].T, rcond))
        if keep:
            kept.append(filter_major(C[None], c[None]))
    a = torch.cat(out)
    if keep:
        return a, (torch.cat([k[0] for k in kept]), torch.cat([k[1] for k in kept]))
    return a
