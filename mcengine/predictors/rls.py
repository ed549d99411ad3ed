"""Batched recursive least squares (paper Eqs. 10–12), frame by frame and in exact blocks.

One :class:`RLS` holds B independent filters of n regressors: coefficients ``a`` (B, n) and
inverse-covariance-like matrices ``P`` (B, n, n). With forgetting factor λ the recursion is

    k = P w / (λ + wᵀ P w),   a ← a + k (y − aᵀ w),   P ← (P − k wᵀ P) / λ,

which is exactly the exponentially weighted least-squares solution with prior (a(0), P(0) = δI):

    a(t) = argmin  λ^t (a − a0)ᵀ P0⁻¹ (a − a0) + Σ_{i ≤ t} λ^{t−i} (y_i − w_iᵀ a)².

Implementation notes (why the code looks the way it does)
---------------------------------------------------------
* **Memory traffic.** For n = 45 the P matrices dominate everything (5476 × 6 filters in float64
  are 0.53 GB); each frame must read P once (P w) and read + write it once (rank-1 update).
  The division by λ would be a third pass, so P is stored as ``P = scale · P_s`` with a scalar
  ``scale`` that absorbs λ⁻¹; it is folded back into ``P_s`` only every few thousand frames.
* **Bordered state.** The coefficients ride along P in one symmetric (n + 1) × (n + 1) matrix per
  filter, S = [[P_s, a], [aᵀ, ·]]: the GEMM that reads P for P w also gives aᵀ w (the a priori
  prediction), and the update of P moves a too, S ← S − g gᵀ with g = [h, −err c] (frame) or
  S ← S − scale Yᵀ Y (block). Read separately, a is a column strided across all of P and costs
  a pass of its own; the row copy keeps reads of a contiguous. The corner is never read.
* **Symmetry.** The rank-1 update is written as ``S ← S − g gᵀ`` with ``h = u · √(scale/den)``,
  which is bitwise symmetric (g_i g_j = g_j g_i), so float32 P stays symmetric without an extra
  pass; block updates (a GEMM) are re-symmetrised at every fold.
* **Blocks.** For k buffered frames with regressors W (k × n) the same result follows from one
  pass over P: with U = P0 Wᵀ, G = W U and Λ = diag(λ¹ … λᵏ) (forgetting folded in as the
  observation variances λ^i), L Lᵀ = Λ + G,

      a_j = a0 + P0 W_jᵀ (Λ_j + G_j)⁻¹ r_j     (the leading j × j blocks; r = y − W a0),
      P_k = λ⁻ᵏ (P0 − (U L⁻ᵀ)(U L⁻ᵀ)ᵀ).

  The leading blocks of L are the Cholesky factors of the leading blocks of Λ + G, so all k
  sequential predictions come from one L⁻¹ (one GEMM with [W P_s | W a0]), V = U L⁻ᵀ and
  z = L⁻¹ r giving a_j = a0 + V[:, :j] z[:j] (see :meth:`RLS.run_block`).
* **Slices and threads.** On CPU the block update walks the batch in slices of about 12 MB of
  state (:attr:`RLS.SLICE_BYTES`), its temporaries then stay near the cache, and hands the slices
  to as many Python threads as torch has intra-op threads, each running its operators on one
  thread. torch's batched Cholesky and triangular solve loop over matrices in the calling
  thread, so splitting each operator instead left them on one core; two threads run the block
  update nearly twice as fast as one (benchmarks/bench_rls.py). Bit-identical for any slicing and thread count (tested).
* **Compiled kernel.** On CPU, :meth:`RLS.update` and :meth:`RLS.run_block` run by default
  (``kernel="auto"``) the frame recursion compiled from C (:mod:`.ckernel`): one filter at a
  time, its bordered state copied into a padded buffer that stays in L1 for all k frames, each
  update S ← S − g gᵀ fused with the product that gives the next frame's g, the next filter's
  state prefetched meanwhile. S then crosses memory once per block, as in the block update,
  but without its k × k factorisation and the trips to memory between operators
  (``benchmarks/bench_rls.py`` compares the two against the P-copy roofline). In the engine
  the kernel also gathers each filter's d + k regressor rows from the padded frames itself
  (:meth:`RLS.run_block_frames`): the point-major block, 2 MB per realisation-frame at 74²
  s3t5, was written and read back through memory every block (a Table 2 frame on an AVX2
  host is 29 % faster without it; its page faults were most of the run's system time).
  Without a C compiler the torch path below runs (a warning says so); ``kernel="torch"``
  asks for it. Same algebra, agreement to rounding (1e-10 in float64, tested both ways).
* **float32 start-up.** The first updates shrink P from δ I to about (Σ w wᵀ)⁻¹, many orders
  of magnitude, by subtraction: in float32 that cancellation loses P's definiteness at phase
  amplitudes (δ |w|² ~ 10⁶). So a float32 filter runs its first ``warmup`` frames (default
  10 n) in float64 and then continues in float32, where each update changes P by a small
  relative amount and float32 is stable (tested over 10⁵ forgetting steps).
* **Where the torch path's time goes** (``benchmarks/bench_rls.py`` measures it against the
  P-copy roofline): a k × k Cholesky plus inverse per filter in LAPACK, and each operator's
  temporaries going out to memory between operators — what the compiled kernel avoids. Blocks
  of k = 16 frames (``runtime.block``) were the best size there.
* **Unexcited directions.** With λ < 1 a regressor entry that is always zero (a neighbour
  outside the grid) has P growing like δ λ^{−t}; it never influences anything, but would
  overflow float32. Pass ``active`` and such entries are held at δ at every fold.
"""
from __future__ import annotations

import math

from .._torch import torch

from .._reproducible import one_mkl_thread
from .ckernel import _over_slices, rls_frames_kernel, rls_kernel, unavailable

__all__ = ["RLS", "KERNELS"]

#: ways to run the recursion on CPU (see :class:`RLS`)
KERNELS = ("auto", "compiled", "torch")


class RLS:
    """B independent recursive least-squares filters of n regressors.

    Parameters
    ----------
    batch : int
        Number of filters B (e.g. points × realisations).
    n : int
        Regressors per filter.
    forgetting : float
        λ in (0, 1]; 1 is the recursive LMMSE, < 1 the forgetting LMMSE (memory ≈ 1/(1 − λ)).
    delta : float
        P(0) = δ I.
    dtype : torch.dtype
    device : torch.device or str, optional
    initial : Tensor (B, n), optional
        a(0); zeros by default.
    warmup : int, optional
        Frames computed in float64 before a float32 filter switches to float32 (module
        notes); default 10 n for float32, 0 otherwise.
    active : Tensor (B, n) bool, optional
        Regressor entries that can be non-zero; the others are kept decoupled at δ (see the
        module notes). Default: all active.
    kernel : {"auto", "compiled", "torch"}
        How :meth:`update` and :meth:`run_block` run on CPU: the compiled frame recursion
        (:mod:`mcengine.predictors.ckernel`; "auto" uses it when a C compiler builds it) or
        pure torch (the frame update and the exact block update below). The same algebra;
        results agree to rounding (tested). CUDA always runs torch.
    """

    #: fold ``scale`` into P_s when it leaves [1/FOLD, FOLD], or after FOLD_EVERY frames
    FOLD = 1e3
    FOLD_EVERY = 4096

    def __init__(self, batch, n, forgetting=1.0, delta=1e3, dtype=None, device=None,
                 initial=None, active=None, warmup=None, kernel="auto"):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting: expected a factor in (0, 1], got {forgetting!r}")
        if not delta > 0:
            raise ValueError(f"delta: expected a positive initial P scale, got {delta!r}")
        self.batch, self.n = int(batch), int(n)
        self.forgetting, self.delta = float(forgetting), float(delta)
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self._initial = None if initial is None else torch.as_tensor(
            initial, dtype=dtype, device=self.device).expand(self.batch, self.n).clone()
        self._inactive = None if active is None else ~torch.as_tensor(
            active, dtype=torch.bool, device=self.device).expand(self.batch, self.n)
        if warmup is None:
            warmup = 10 * self.n if dtype == torch.float32 else 0
        self.warmup = int(warmup)
        if kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {', '.join(KERNELS)}, got {kernel!r}")
        self.kernel = kernel
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self):
        """Back to a = a(0), P = δ I."""
        B, n = self.batch, self.n
        work = torch.float64 if self.warmup > 0 else self.dtype
        # The bordered state S = [[P_s, a], [aᵀ, ·]] (module notes).
        self._S = torch.zeros((B, n + 1, n + 1), dtype=work, device=self.device)
        self._P.diagonal(0, 1, 2).fill_(self.delta)
        if self._initial is not None:
            self._S[:, :n, n] = self._initial
            self._S[:, n, :n] = self._initial
        self._scale = 1.0
        self._since_fold = 0
        self.frames = 0

    @property
    def _P(self) -> torch.Tensor:
        """Tensor (B, n, n): the stored (scaled) P_s, a view."""
        return self._S[:, :self.n, :self.n]

    @property
    def a(self) -> torch.Tensor:
        """Tensor (B, n): the coefficients in the working precision, a view of the state."""
        return self._S[:, self.n, :self.n]

    @property
    def coefficients(self) -> torch.Tensor:
        """Tensor (B, n): the current coefficients a (in the filter's dtype)."""
        return self.a.to(self.dtype)

    @property
    def P(self) -> torch.Tensor:
        """Tensor (B, n, n): the current P (a new tensor; the stored one is scaled)."""
        return self._P * self._scale

    def _fold(self, symmetrise):
        S, P = self._S, self._P
        if self._scale != 1.0:
            P.mul_(self._scale)
            self._scale = 1.0
        if symmetrise:
            # by slices of filters: the temporary stays a slice's (the whole state's would
            # be another copy of it, held by whichever thread's heap took it)
            step = max(1, self._slice_size())
            for lo in range(0, S.shape[0], step):
                part = S[lo:lo + step]
                part.copy_((part + part.mT).mul_(0.5))
        if self._inactive is not None:
            P.diagonal(0, 1, 2).masked_fill_(self._inactive, self.delta)
        S[:, self.n, self.n] = 0.0      # the corner collects −Σ (err c)², read by nothing
        self._since_fold = 0

    def _after(self, k, symmetrise):
        self.frames += k
        self._since_fold += k
        if (self._scale > self.FOLD or self._scale < 1.0 / self.FOLD
                or self._since_fold >= self.FOLD_EVERY):
            self._fold(symmetrise)
        if self._S.dtype != self.dtype and self.frames >= self.warmup:
            self._fold(True)
            self._S = self._S.to(self.dtype)

    def _work(self, *tensors):
        """Inputs in the working precision (float64 during a float32 filter's warm-up)."""
        return [t.to(self._S.dtype) for t in tensors]

    def _compiled(self):
        """The compiled recursion for the working precision, or None (torch path)."""
        if self.kernel == "torch" or self.device.type != "cpu":
            return None
        # "compiled" turns the absence into an error: one line, no warning before it
        fn = rls_kernel(self.n, self._S.dtype, warn=self.kernel == "auto")
        if fn is None and self.kernel == "compiled":
            raise RuntimeError(unavailable(self.n, self._S.dtype))
        return fn

    @property
    def uses_compiled(self) -> bool:
        """Whether :meth:`update` and :meth:`run_block` run the compiled kernel."""
        return self._compiled() is not None

    def _slice_size(self):
        return self.SLICE or self.SLICE_BYTES // (self._S[0].numel() * self._S.element_size())

    # -- frame by frame --------------------------------------------------------------------
    def predict(self, w: torch.Tensor) -> torch.Tensor:
        """Prediction aᵀ w.

        Parameters
        ----------
        w : Tensor (B, n)

        Returns
        -------
        Tensor (B,)
        """
        return torch.linalg.vecdot(self.a, w.to(self._S.dtype)).to(self.dtype)

    def update(self, w: torch.Tensor, y: torch.Tensor) -> None:
        """One RLS step (Eqs. 10–12) with regressor w and target y.

        Parameters
        ----------
        w : Tensor (B, n)
        y : Tensor (B,)
        """
        w, y = self._work(w, y)
        fn = self._compiled()
        if fn is None:
            _frame_update(self._S, self._scale, self.forgetting, w, y)
        else:
            S, lam = self._S, self.forgetting
            scales = torch.tensor([self._scale], dtype=torch.float64)      # once, not per slice
            _over_slices(lambda sl: fn(S[sl], w[sl].unsqueeze(1), y[sl].unsqueeze(1), None,
                                       scales, lam), self.batch, self._slice_size())
        self._scale /= self.forgetting
        self._after(1, symmetrise=False)

    def run_frames(self, w_update, y, w_predict):
        """k frames as k calls of :meth:`update` then :meth:`predict` (the reference path).

        Parameters
        ----------
        w_update : Tensor (B, k, n)
        y : Tensor (B, k)
        w_predict : Tensor (B, k, n)

        Returns
        -------
        Tensor (B, k)
        """
        out = torch.empty(y.shape, dtype=self.dtype, device=self.device)
        for j in range(y.shape[1]):
            self.update(w_update[:, j], y[:, j])
            out[:, j] = self.predict(w_predict[:, j])
        return out

    # -- block -------------------------------------------------------------------------------
    #: filters per slice of the block update (None: as many as hold SLICE_BYTES of state).
    #: The slice's state and temporaries then stay near the cache, and the slices are what
    #: the CPU threads share out (about 700 float64 filters of n = 45; benchmarks/bench_rls.py
    #: chose the size).
    SLICE = None
    SLICE_BYTES = 12 * 2 ** 20

    def run_block(self, w_update, y, w_predict):
        """k frames in one exact block update; each prediction is made after that frame's update.

        Parameters
        ----------
        w_update : Tensor (B, k, n)
            Regressors of the k updates, in time order.
        y : Tensor (B, k)
            Their targets.
        w_predict : Tensor (B, k, n)
            Regressor for the prediction after each update.

        Returns
        -------
        Tensor (B, k)
            The same as :meth:`run_frames` up to rounding, and the state afterwards equal too.

        Notes
        -----
        On CPU the batch is cut into slices (:attr:`SLICE`, :attr:`SLICE_BYTES`), run by as many
        Python threads as torch has intra-op threads, each slice's operators single-threaded
        (torch's intra-op thread count is set to 1 for the duration and restored after): the
        slices' small GEMMs and LAPACK calls then run side by side instead of each being split.
        A filter's arithmetic does not depend on the slicing or the thread count.
        """
        B, k, n = w_update.shape
        w_update, y, w_predict = self._work(w_update, y, w_predict)
        lam, scale = self.forgetting, self._scale
        out = torch.empty((B, k), dtype=self._S.dtype, device=self.device)

        fn = self._compiled()
        scales = self._frame_scales(k)
        scales_t = torch.tensor(scales, dtype=torch.float64) if fn is not None else None

        def work(sl):
            S, wu, yy, wp = self._S[sl], w_update[sl], y[sl], w_predict[sl]
            if fn is not None:
                out[sl] = fn(S, wu, yy, wp, scales_t, lam)
                return
            pred = _block_update(S, scale, lam, wu, yy, wp)
            if pred is None:
                # Λ + G is SPD in exact arithmetic; only float32 with k > n (rank-deficient G
                # at a huge δ) can round it indefinite. Frame by frame is the same algebra.
                for j in range(k):
                    _frame_update(S, scales[j], lam, wu[:, j], yy[:, j])
                    out[sl, j] = torch.linalg.vecdot(S[:, n, :n], wp[:, j])
            else:
                out[sl] = pred

        _over_slices(work, B, self._slice_size() if self.device.type == "cpu" else B)
        return self._end_block(k, out)

    def _frame_scales(self, k):
        """The P scales of a block's k frames, scale λ⁻ʲ (list of float)."""
        return [self._scale * self.forgetting ** -j for j in range(k)]

    def _end_block(self, k, out):
        """After a block's k frames: the scale moved on by λ⁻ᵏ, the state's bookkeeping
        (:meth:`_after`); ``out`` in the filter's dtype."""
        self._scale = self._scale * self.forgetting ** (-k)
        self._after(k, symmetrise=True)
        return out.to(self.dtype)

    def frames_kernel(self):
        """Whether :meth:`run_block_frames` can run (the compiled kernel, on CPU, for both
        precisions the filter works in)."""
        if self.kernel == "torch" or self.device.type != "cpu":
            return False
        dtypes = {self._S.dtype, self.dtype} if self.dtype is not None else {self._S.dtype}
        return all(rls_frames_kernel(self.n, dt) is not None for dt in dtypes)

    def run_block_frames(self, F, y, s, Q, d):
        """:meth:`run_block` with every filter's regressors read from the frames by the
        compiled kernel instead of a point-major block: the same values, so the same bits.

        Parameters
        ----------
        F : Tensor (R, Q − 1 + d + k, m, m)
            Zero-padded masked frames, m = N + s − 1: the Q − 1 + d frames before the chunk,
            then its k; the B = R·N² filters are the realisation-major points.
        y : Tensor (B, k)
        s, Q, d : int
            Spatial and temporal orders (Q s² = n) and the delay.

        Returns
        -------
        Tensor (B, k), or None where the compiled kernel does not run (:meth:`frames_kernel`):
        then gather the block and call :meth:`run_block`.
        """
        if self.kernel == "torch" or self.device.type != "cpu":
            return None
        fn = rls_frames_kernel(self.n, self._S.dtype)
        if fn is None:
            return None
        B, k = y.shape
        F = F.to(self._S.dtype).contiguous()
        (y,) = self._work(y)
        out = torch.empty((B, k), dtype=self._S.dtype)
        scales_t = torch.tensor(self._frame_scales(k), dtype=torch.float64)

        def work(sl):
            out[sl] = fn(self._S[sl], F, y[sl], sl.start, s, Q, d, scales_t, self.forgetting)

        _over_slices(work, B, self._slice_size())
        return self._end_block(k, out)


def _frame_update(S, scale, lam, w, y):
    """One RLS step on the bordered state ``S = [[P_s, a], [aᵀ, ·]]`` in place (P = scale P_s).

    Parameters
    ----------
    S : Tensor (B, n + 1, n + 1)
    scale, lam : float
    w : Tensor (B, n)
    y : Tensor (B,)
    """
    n = w.shape[1]
    # [wᵀ P_s, wᵀ a] in one row-vector GEMM over the first n rows (P_s symmetric; the row
    # form streams P contiguously, the matrix-vector form strides it): the one read of P.
    g = torch.bmm(w.unsqueeze(1), S[:, :n]).squeeze(1)                 # (B, n + 1)
    u = g[:, :n]
    den = lam + scale * torch.linalg.vecdot(w, u)
    c = torch.sqrt(scale / den)
    err = y - g[:, n]
    # With h = u c:  P_s ← P_s − h hᵀ  and  a ← a + u scale err / den = a + h (err c),
    # i.e. S ← S − g gᵀ with g = [h, −err c]: one symmetric read + write of the state.
    u.mul_(c.unsqueeze(1))
    g[:, n] = -err * c
    S.addcmul_(g.unsqueeze(2), g.unsqueeze(1), value=-1.0)


def _block_update(S, scale, lam, w_update, y, w_predict):
    """k RLS steps in one exact block on the bordered state ``S`` in place (module notes).

    Parameters
    ----------
    S : Tensor (B, n + 1, n + 1)
    scale, lam : float
    w_update : Tensor (B, k, n)
    y : Tensor (B, k)
    w_predict : Tensor (B, k, n)

    Returns
    -------
    Tensor (B, k) or None
        The predictions, each after its frame's update; None (and ``S`` untouched) where the
        k × k Cholesky factorisation failed for any filter.
    """
    B, k, n = w_update.shape
    # [W P_s | W a0] (P symmetric, row form): the one read of P.
    X = torch.bmm(w_update, S[:, :n])                                    # (B, k, n + 1)
    lam_pow = lam ** torch.arange(1, k + 1, dtype=X.dtype, device=X.device)
    G = torch.baddbmm(torch.diag(lam_pow), X[..., :n], w_update.mT, alpha=scale)  # Λ + W P0 Wᵀ
    L, info = torch.linalg.cholesky_ex(G)
    if bool((info != 0).any()):
        return None
    with one_mkl_thread():     # an inverse: its rounding would follow MKL's threads
        M = torch.linalg.solve_triangular(L, torch.eye(k, dtype=X.dtype, device=X.device)
                                          .expand_as(L), upper=False)   # L⁻¹: one GEMM below
    # Row-vector products (1 × n)(n × k) with the transposed operand: contiguous reads of the
    # state, where the matrix-vector form (k × n)(n × 1) strides it.
    pred = torch.bmm(S[:, n:, :n], w_predict.mT)                         # a0ᵀ Wpᵀ  (B, 1, k)
    # Last column −r = W a0 − y; then Y = L⁻¹ X = [Vᵀ / scale | −z], where U = P0 Wᵀ =
    # scale (W P_s)ᵀ, Vᵀ = L⁻¹ Uᵀ and z = L⁻¹ r; a_j = a0 + V[:, :j] z[:j].
    X[..., n].sub_(y)
    Y = torch.bmm(M, X)
    # Prediction j uses only updates 1 … j: with Cᵀ = (Wp V)ᵀ / scale, its upper triangle.
    # (A running sum over (B, k, n) is fewer flops but a strided cumsum, slower on CPU.)
    Ct = torch.bmm(Y[..., :n], w_predict.mT).mul_(_upper_mask(k, X.dtype, X.device))
    pred.baddbmm_(Y[..., n].unsqueeze(1), Ct, alpha=-scale)
    # P_s·scale·λ⁻ᵏ = λ⁻ᵏ (scale P_s − V Vᵀ) ⇒ P_s ← P_s − V Vᵀ / scale, and a ← a + V z:
    # both are S ← S − scale Yᵀ Y, one symmetric rank-k update of the bordered state (the
    # read + write of P).
    S.baddbmm_(Y.mT, Y, alpha=-scale)
    return pred.squeeze(1)


_MASKS = {}


def _upper_mask(k, dtype, device):
    """Tensor (k, k): ones on and above the diagonal (multiplying by it is faster than triu)."""
    key = (k, dtype, str(device))
    if key not in _MASKS:
        _MASKS[key] = torch.ones((k, k), dtype=dtype, device=device).triu_()
    return _MASKS[key]


#: The start-up tolerance of the default analysis window: it starts once a learning filter's
#: start-up adds at most this fraction to its residual RMS (:func:`startup_frames`).
STARTUP_TOLERANCE = 0.05
#: c of the start-up excess c·n_reg/t (:func:`startup_frames`), measured.
STARTUP_CONSTANT = 3.0


def startup_frames(n_reg: int, forgetting: float, tolerance: float = STARTUP_TOLERANCE) -> float:
    """Frames after which an (exponentially weighted) least-squares filter's start-up adds at
    most ``tolerance`` to its residual RMS.

    With weights λʲ on the t pairs seen, the estimation error of n_reg coefficients goes as
    n_reg Σw² / (Σw)² = M coth(t / 2L), L = 1 / (1 − λ) the memory and M = n_reg (1 − λ) /
    (1 + λ) its steady value, so the start-up's excess over the steady state is
    c M (coth(t / 2L) − 1). It falls below ε at

        t = L ln(1 + 2 c M / ε)     (→ c n_reg / ε for λ = 1, whose error never stops falling)

    — about ln(2cM/ε) memory lengths, fewer for long memories whose steady error is small.
    c = 3 (:data:`STARTUP_CONSTANT`) was measured: the ratio to the ideal over time of s3t5
    filters at λ = 0.99, 0.995, 0.999 and 1 (24², 10 m/s, 4 realisations) followed the
    model within a factor 2 from 0.3 to 3 s (the white-noise value is 1/2: the phase's
    regressors are far from white). With ε = 5 %: λ = 0.999 → 1.31 s, λ = 0.99 → 0.33 s,
    λ = 1 → 2.7 s (measured excess there 4–5 %).
    """
    lam, n, c = float(forgetting), float(n_reg), STARTUP_CONSTANT
    if lam >= 1.0:
        return c * n / tolerance
    memory = 1.0 / (1.0 - lam)
    steady = n * (1.0 - lam) / (1.0 + lam)
    return memory * math.log1p(2.0 * c * steady / tolerance)


# (the kind builds on the class above)
from ..errors import InputError  # noqa: E402
from ..schema import Field, positive  # noqa: E402
from .base import Predictor, apply_coefficients, register  # noqa: E402
from .lagmoments import FrameTail  # noqa: E402
from .regressors import regressor_block  # noqa: E402


def forgetting_reason(kind: str, params, seconds: float) -> str:
    """Why a forgetting kind's warm-up lasts ``seconds``: its start-up's share of the RMS."""
    return (f"{kind}, forgetting {params['forgetting']:g}: its start-up adds under "
            f"{100 * STARTUP_TOLERANCE:g} % to its RMS after {seconds:.3g} s")


@register("rls")
class RLSPredictor(Predictor):
    """Recursive (λ = 1) or forgetting (λ < 1) LMMSE predictor on every point.

    One :class:`RLS` filter per point and realisation (B = R·S), P(0) = δ I, a(0) = zero-order
    hold (so the first predictions are the latest measurement, and the prior pulls towards it by
    1/δ). Pairs (w(t − d), m(t)) are applied in exact blocks of the chunk size
    (:meth:`RLS.run_block`), each prediction after its frame's update.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    forgetting : float
        λ in (0, 1].
    delta : float
        δ of P(0).
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    warmup = "forgetting"
    cost_per_nreg2 = 7.8e-11
    compiled_kernel = True
    # its work is the kernel's slices of filters (or the torch block update's): it shares the
    # cores with the other kinds' turns instead of waiting for them
    runs_alongside = True
    colour = "black"
    lmmse = True

    @classmethod
    def paper_role(cls, spatial, temporal, params):
        # the paper's RLS with forgetting (Table 2); without forgetting it is none of its
        return "forgetting" if (params.get("forgetting") or 1.0) < 1.0 else None

    @classmethod
    def warmup_reason(cls, params, seconds, kind=None):
        return forgetting_reason(kind or cls.kind, params, seconds)

    parameters = {
        "forgetting": Field("float", 1.0, "a forgetting factor in (0, 1]", low=0.0, high=1.0,
                            low_open=True, sweep=True,
                            doc="Forgetting factor λ of the recursive least squares (1: "
                            "none)."),
        "delta": positive("a positive initial P scale", 1e3,
                          doc="Initial inverse-covariance scale P(0) = δ I."),
    }

    def __init__(self, name, spatial, temporal, context, forgetting=1.0, delta=1e3):
        super().__init__(name, spatial, temporal, context)
        self.forgetting, self.delta = float(forgetting), float(delta)
        self.rls = RLS(self.R * self.S, self.n_reg, self.forgetting, self.delta, self.dtype,
                       self.device, initial=self.zoh_coefficients(),
                       active=self.available.repeat(self.R, 1), kernel=context.kernel)
        if context.kernel == "compiled":
            # asked for by the configuration: say so now, in the configuration's terms
            try:
                self.rls.uses_compiled
            except RuntimeError as exc:
                raise InputError(f"runtime.kernel: expected a C compiler that builds the RLS "
                                 f"kernel for 'compiled', got: {exc}; set CC to a working C "
                                 f"compiler, or use auto (falls back to torch) or torch") \
                    from None
        # The compiled kernel reads each filter's regressors from the frames (its own padded
        # tail of them): no point-major block is gathered or shared for it. The torch path
        # (another device, no compiler) takes the block as the other kinds do.
        frames = self.rls.frames_kernel()
        self.gathers_regressors = self.shares_regressors = not frames
        self._tail = None
        if frames:
            self._tail = FrameTail(self.s // 2, self.Q - 1 + self.d, self.R, self.n,
                                   self.dtype, self.device)

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, **_):
        """The bordered state [[P, a], [aᵀ, ·]] of every filter, B (n_reg + 1)² values, and
        the coefficients read out of it."""
        B = int(points) * int(realisations)
        return B * ((int(n_reg) + 1) ** 2 + int(n_reg)) * int(itemsize)

    @classmethod
    def warmup_seconds(cls, params, dt, *, n_reg=1, delay=0, temporal=1):
        """The regressor fill plus :func:`startup_frames` of its forgetting factor."""
        fill = super().warmup_seconds(params, dt, delay=delay, temporal=temporal)
        return fill + startup_frames(n_reg, dict(params).get("forgetting", 1.0)) * float(dt)

    def _reset_state(self):
        self.rls.reset()
        if getattr(self, "_tail", None) is not None:      # set after the base class's reset
            self._tail.clear()

    def _coefficients(self):
        return self.rls.coefficients

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        if self._tail is not None:
            F = self._tail.extend(self._frames_of(y))           # (R, Q − 1 + d + k, m, m)
            if learn:
                out = self.rls.run_block_frames(F, y, self.s, self.Q, self.d)
                if out is not None:
                    return out
            h, n = self.s // 2, self.n
            W = regressor_block(F[:, :, h:h + n, h:h + n], self.s, self.Q)
            W = W.reshape(y.shape[0], W.shape[2], self.n_reg)
            w_update, w_predict = W[:, :y.shape[1]], W[:, self.d:]
        if not learn:
            return apply_coefficients(w_predict, self.rls.coefficients)
        return self.rls.run_block(w_update, y, w_predict)
