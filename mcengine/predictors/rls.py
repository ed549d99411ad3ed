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
* **Symmetry.** The rank-1 update is written as ``P_s ← P_s − h hᵀ`` with ``h = u · √(scale/den)``,
  which is bitwise symmetric (h_i h_j = h_j h_i), so float32 P stays symmetric without an extra
  pass; block updates (a GEMM) are re-symmetrised at every fold.
* **Blocks.** For k buffered frames with regressors W (k × n) the same result follows from one
  pass over P: with U = P0 Wᵀ, G = W U and Λ = diag(λ¹ … λᵏ) (forgetting folded in as the
  observation variances λ^i), L Lᵀ = Λ + G,

      a_j = a0 + P0 W_jᵀ (Λ_j + G_j)⁻¹ r_j     (the leading j × j blocks; r = y − W a0),
      P_k = λ⁻ᵏ (P0 − (U L⁻ᵀ)(U L⁻ᵀ)ᵀ).

  The leading blocks of L are the Cholesky factors of the leading blocks of Λ + G, so all k
  sequential predictions come from one triangular solve, V = U L⁻ᵀ and z = L⁻¹ r giving
  a_j = a0 + V[:, :j] z[:j] (see :meth:`RLS.run_block`).
* **float32 start-up.** The first updates shrink P from δ I to about (Σ w wᵀ)⁻¹, many orders
  of magnitude, by subtraction: in float32 that cancellation loses P's definiteness at phase
  amplitudes (δ |w|² ~ 10⁶). So a float32 filter runs its first ``warmup`` frames (default
  10 n) in float64 and then continues in float32, where each update changes P by a small
  relative amount and float32 is stable (tested over 10⁵ forgetting steps).
* **Measured** (``benchmarks/bench_rls.py``, the idle 2-core machine, one torch thread,
  B = 5476 × R, n = 45, freed blocks kept in the heap as the engine does): frame by frame
  60–72 % of the P-copy roofline; blocks of k = 16 at 1.9–2.2× the roofline per frame (R = 1:
  3.2 ms/frame float32, 6.1 ms float64; R = 6: 20 and 36 ms); 21–40× padasip's FilterRLS
  (23 µs per filter-frame). Without the allocator setting the block path paid page faults on
  its (B, k, n) temporaries every block (1.4–1.6×). k = 32 measured slower than 16. The block
  path is bound by per-matrix overheads of batched small GEMMs / LAPACK calls on CPU, not by
  P traffic; one k × k triangular inverse instead of the two solves measured no faster.
* **Unexcited directions.** With λ < 1 a regressor entry that is always zero (a neighbour
  outside the grid) has P growing like δ λ^{−t}; it never influences anything, but would
  overflow float32. Pass ``active`` and such entries are held at δ at every fold.
"""
from __future__ import annotations


import torch

__all__ = ["RLS"]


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
    """

    #: fold ``scale`` into P_s when it leaves [1/FOLD, FOLD], or after FOLD_EVERY frames
    FOLD = 1e3
    FOLD_EVERY = 4096

    def __init__(self, batch, n, forgetting=1.0, delta=1e3, dtype=torch.float64, device=None,
                 initial=None, active=None, warmup=None):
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
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self):
        """Back to a = a(0), P = δ I."""
        B, n = self.batch, self.n
        work = torch.float64 if self.warmup > 0 else self.dtype
        self.a = (torch.zeros((B, n), dtype=work, device=self.device)
                  if self._initial is None else self._initial.to(work).clone())
        self._P = torch.zeros((B, n, n), dtype=work, device=self.device)
        self._P.diagonal(0, 1, 2).fill_(self.delta)
        self._scale = 1.0
        self._since_fold = 0
        self.frames = 0

    @property
    def coefficients(self) -> torch.Tensor:
        """Tensor (B, n): the current coefficients a (in the filter's dtype)."""
        return self.a.to(self.dtype)

    @property
    def P(self) -> torch.Tensor:
        """Tensor (B, n, n): the current P (a new tensor; the stored one is scaled)."""
        return self._P * self._scale

    def _fold(self, symmetrise):
        if self._scale != 1.0:
            self._P.mul_(self._scale)
            self._scale = 1.0
        if symmetrise:
            self._P = (self._P + self._P.mT).mul_(0.5)
        if self._inactive is not None:
            self._P.diagonal(0, 1, 2).masked_fill_(self._inactive, self.delta)
        self._since_fold = 0

    def _after(self, k, symmetrise):
        self.frames += k
        self._since_fold += k
        if (self._scale > self.FOLD or self._scale < 1.0 / self.FOLD
                or self._since_fold >= self.FOLD_EVERY):
            self._fold(symmetrise)
        if self._P.dtype != self.dtype and self.frames >= self.warmup:
            self._fold(True)
            self._P = self._P.to(self.dtype)
            self.a = self.a.to(self.dtype)

    def _work(self, *tensors):
        """Inputs in the working precision (float64 during a float32 filter's warm-up)."""
        return [t.to(self._P.dtype) for t in tensors]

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
        return torch.linalg.vecdot(self.a, w.to(self.a.dtype)).to(self.dtype)

    def update(self, w: torch.Tensor, y: torch.Tensor) -> None:
        """One RLS step (Eqs. 10–12) with regressor w and target y.

        Parameters
        ----------
        w : Tensor (B, n)
        y : Tensor (B,)
        """
        w, y = self._work(w, y)
        lam, scale = self.forgetting, self._scale
        # P_s w as wᵀ P_s (P_s is symmetric): the row-vector GEMM streams P about 2× faster
        # than the matrix-vector form on CPU. This is the one read of P.
        u = torch.bmm(w.unsqueeze(1), self._P).squeeze(1)
        den = lam + scale * torch.linalg.vecdot(w, u)
        err = y - torch.linalg.vecdot(self.a, w)
        self.a.addcmul_(u, (scale * err / den).unsqueeze(1))
        h = u * torch.sqrt(scale / den).unsqueeze(1)
        self._P.addcmul_(h.unsqueeze(2), h.unsqueeze(1), value=-1.0)  # the read + write of P
        self._scale = scale / lam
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
        """
        B, k, n = w_update.shape
        w_update, y, w_predict = self._work(w_update, y, w_predict)
        lam, scale = self.forgetting, self._scale
        # (P0 Wᵀ)ᵀ = W P0 (P symmetric), computed in row form: the one read of P.
        Ut = torch.bmm(w_update, self._P).mul_(scale)                 # (B, k, n), true scale
        G = torch.bmm(Ut, w_update.mT)                                # W P0 Wᵀ  (B, k, k)
        lam_pow = lam ** torch.arange(1, k + 1, dtype=G.dtype, device=self.device)
        G.diagonal(0, 1, 2).add_(lam_pow)
        L, info = torch.linalg.cholesky_ex(G)
        if bool((info != 0).any()):
            # Λ + G is SPD in exact arithmetic; only float32 with k > n (rank-deficient G at a
            # huge δ) can round it indefinite. The frame-by-frame path is the same algebra.
            return self.run_frames(w_update, y, w_predict)
        r = y - torch.bmm(w_update, self.a.unsqueeze(2)).squeeze(2)
        # Vᵀ = L⁻¹ (P0 Wᵀ)ᵀ and z = L⁻¹ r; then a_j = a0 + V[:, :j] z[:j] exactly.
        Vt = torch.linalg.solve_triangular(L, Ut, upper=False)       # (B, k, n)
        z = torch.linalg.solve_triangular(L, r.unsqueeze(2), upper=False)   # (B, k, 1)
        # Prediction j uses a_j = a0 + Σ_{c ≤ j} V_c z_c, i.e. only updates 1 … j: the lower
        # triangle of Wp V. (A running sum over (B, k, n) is fewer flops but a strided cumsum
        # that measured 3× slower on CPU.)
        pred = torch.bmm(w_predict, self.a.unsqueeze(2)).squeeze(2)
        pred.unsqueeze(2).baddbmm_(torch.tril(torch.bmm(w_predict, Vt.mT)), z)
        self.a.unsqueeze(2).baddbmm_(Vt.mT, z)
        # P_s·scale·λ⁻ᵏ = λ⁻ᵏ (scale P_s − V Vᵀ)  ⇒  P_s ← P_s − V Vᵀ / scale: read + write of P
        self._P.baddbmm_(Vt.mT, Vt, alpha=-1.0 / scale)
        self._scale = scale * lam ** (-k)
        self._after(k, symmetrise=True)
        return pred.to(self.dtype)


# (the kind builds on the class above)
from .base import Predictor, apply_coefficients, register  # noqa: E402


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

    def __init__(self, name, spatial, temporal, context, forgetting=1.0, delta=1e3):
        super().__init__(name, spatial, temporal, context)
        self.forgetting, self.delta = float(forgetting), float(delta)
        self.rls = RLS(self.R * self.S, self.n_reg, self.forgetting, self.delta, self.dtype,
                       self.device, initial=self.zoh_coefficients(),
                       active=self.available.repeat(self.R, 1))

    def _reset_state(self):
        self.rls.reset()

    def _coefficients(self):
        return self.rls.coefficients

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        if not learn:
            return apply_coefficients(w_predict, self.rls.coefficients)
        return self.rls.run_block(w_update, y, w_predict)
