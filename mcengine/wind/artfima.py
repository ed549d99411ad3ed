"""The ARTFIMA(p, d, λ, q) wind-speed model of the paper's Eq. 3.

Conventions follow the R package ``artfima`` (McLeod, Meerschaert & Sabzikar), Box–Jenkins
minus signs::

    φ(B) (1 − e^(−λ) B)^d X_t = θ(B) ε_t,   φ(z) = 1 − Σ φ_j z^j,  θ(z) = 1 − Σ θ_j z^j,
    Var ε_t = σ².

With z = e^(−ik) the spectral shape is Φ(k) = |θ(z)|² / |φ(z)|² · |1 − e^(−λ−ik)|^(−2d) and the
spectral density on [−π, π] is σ²/(2π) Φ(k); the one-sided PSD in physical units is
S(f) = (2σ²/fs) Φ(2πf/fs), which integrates over [0, fs/2] to γ(0).

The known flaws of the R package are deliberately not copied (see
``docs/physics.md``): no 0.99 cap on e^(−2λ), no truncation of the autocovariance
at 2·max(128, maxlag) lags, and the simulator scales by σ, not σ².
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np
from scipy import special

# scipy.signal and scipy.optimize cost more to import than the whole plan takes to build; they
# are imported where used (a fit, a filter), so planning a run does not pay for them.

__all__ = ["ARTFIMA", "PAPER_PARAMETERS", "EmbeddingError", "tempered_acvf", "arma_acvf",
           "whittle_periodogram"]

#: The paper's Eq. 3 fit (Mauna Kea ground-layer wind speed, fs = 20 Hz).
PAPER_PARAMETERS = dict(phi=(0.999,), theta=(1.0047,), d=0.91, lam=0.016, sigma2=1.0, fs=20.0)

#: Relative size below which a neglected autocovariance tail is considered exactly zero.
_TAIL_TOL = 1e-20
#: The largest circulant embedding tried before giving up (samples).
_MAX_EMBED = 1 << 24
#: Negative circulant eigenvalues smaller than this times the largest are rounding and are
#: set to zero (their effect on any covariance is below this relative size).
_EIG_TOL = 1e-12


class EmbeddingError(ValueError):
    """The circulant embedding is not non-negative up to the largest size tried."""


def _poly(coefs, z):
    """1 − Σ c_j z^j for an array of complex z."""
    out = np.ones_like(z)
    zp = np.ones_like(z)
    for c in coefs:
        zp = zp * z
        out = out - c * zp
    return out


def _root_radius(coefs) -> float:
    """Largest |1/root| of 1 − Σ c_j z^j (the decay rate of the matching recursion); 0 if none."""
    coefs = np.asarray(coefs, float)
    if coefs.size == 0 or not np.any(coefs):
        return 0.0
    # z^p − Σ c_j z^(p−j): its roots are the inverse roots of 1 − Σ c_j z^j
    return float(np.max(np.abs(np.roots(np.r_[1.0, -coefs]))))


def tempered_acvf(d: float, lam: float, maxlag: int, sigma2: float = 1.0) -> np.ndarray:
    """Exact autocovariance of the tempered fractional part (1 − e^(−λ)B)^(−d) ε.

    γ(k) = σ² e^(−λk) Γ(d+k) / (Γ(d) k!) · ₂F₁(d, d+k; k+1; e^(−2λ)), with no cap on e^(−2λ).

    Parameters
    ----------
    d, lam : float
        Fractional order and tempering (λ > 0; λ = 0 only for d < 1/2, where it is ARFIMA).
    maxlag : int
        Last lag.
    sigma2 : float
        Innovation variance σ².

    Returns
    -------
    gamma : ndarray (maxlag + 1,)
    """
    k = np.arange(maxlag + 1, dtype=float)
    if lam == 0.0:
        if d >= 0.5:
            raise ValueError(f"lam: expected > 0 for d >= 0.5 (non-stationary), got {lam}")
        # ARFIMA(0, d, 0): γ(0) = Γ(1−2d)/Γ(1−d)², γ(k+1) = γ(k)(k+d)/(k+1−d)
        g0 = math.exp(special.gammaln(1 - 2 * d) - 2 * special.gammaln(1 - d))
        ratio = np.r_[1.0, np.cumprod((k[:-1] + d) / (k[:-1] + 1 - d))]
        return sigma2 * g0 * ratio
    # Γ(d+k)/(Γ(d) k!) by the stable product ∏ (j−1+d)/j, valid for negative d too
    coef = np.r_[1.0, np.cumprod((k[1:] - 1 + d) / k[1:])]
    out = np.full(k.size, np.nan)
    z = math.exp(-2 * lam)
    with np.errstate(under="ignore", divide="ignore", invalid="ignore", over="ignore"):
        # in blocks: once scipy's ₂F₁ fails it is also slow, so stop at the first failure
        for a in range(0, k.size, 1024):
            kk = k[a:a + 1024]
            out[a:a + 1024] = coef[a:a + 1024] * np.exp(-lam * kk) * special.hyp2f1(
                d, d + kk, kk + 1, z)
            if not np.all(np.isfinite(out[a:a + 1024])):
                break
    bad = ~np.isfinite(out)
    if bad.any():
        # scipy's ₂F₁ fails (NaN) at large k when e^(−2λ) is near 1 and d is large; continue
        # with the exact recurrence instead of dropping those lags
        m0 = int(np.argmax(bad))
        if m0 < 2:
            raise FloatingPointError(f"hyp2f1 failed at lag {m0} for d={d}, lam={lam}")
        out[m0:] = _tempered_tail(d, lam, out[m0 - 2], out[m0 - 1], m0, maxlag)
    return sigma2 * out


def _tempered_tail(d, lam, g_a, g_b, m0, maxlag):
    """γ(m0..maxlag) of (1 − ρB)^(−d) ε (σ² = 1, ρ = e^(−λ)) from γ(m0−2), γ(m0−1).

    The generating function g(z) = (1 − ρz)^(−d) (1 − ρ/z)^(−d) satisfies
    (1 − ρz)(z − ρ) z g' = dρ (z² − 1) g, whose coefficients give the exact recurrence
    ρ(m − d) γ(m) = (1 + ρ²)(m − 1) γ(m−1) − ρ(m − 2 + d) γ(m−2).
    γ is its minimal (decaying as ρ^m) solution, so the recursion runs *backwards* (Miller's
    algorithm, stable) from far beyond maxlag and is scaled to match γ(m0−1); γ(m0−2) checks
    the result.
    """
    rho = math.exp(-lam)
    N = maxlag + int(math.ceil(25.0 / lam)) + 2      # the dominant solution dies as ρ^(2(N−m))
    hi, lo = 1 + rho * rho, rho
    # plain floats: this loop is sequential, and numpy scalars cost far more per operation
    rev = [0.0, 1e-300]                               # γ(N+1), γ(N), then downwards
    gm, gm1 = 0.0, 1e-300
    for m in range(N + 1, m0 - 1, -1):               # γ(m − 2) from γ(m−1), γ(m)
        g2 = (hi * (m - 1) * gm1 - lo * (m - d) * gm) / (lo * (m - 2 + d))
        if abs(g2) > 1e250:
            rev = [v * 1e-250 for v in rev]
            gm1 *= 1e-250
            g2 *= 1e-250
        rev.append(g2)
        gm, gm1 = gm1, g2
    vals = np.array(rev[::-1])                        # index i <-> lag m0 − 2 + i
    scale = g_b / vals[1]
    check = vals[0] * scale
    if not math.isclose(check, g_a, rel_tol=1e-9):
        raise FloatingPointError(f"tempered autocovariance recurrence for d={d}, lam={lam}: "
                                 f"expected {g_a:g} at lag {m0 - 2}, got {check:g}")
    return vals[2:2 + maxlag + 1 - m0] * scale


def arma_acvf(phi: Sequence[float], theta: Sequence[float], maxlag: int) -> np.ndarray:
    """Exact autocovariance of the ARMA(p, q) part with unit innovation variance.

    Solves the p + 1 linear equations for γ(0..p) (Brockwell & Davis, method 2) and continues
    with the exact recursion γ(k) = Σ φ_j γ(k−j) + Σ_{j≥k} c_j ψ_(j−k), c_0 = 1, c_j = −θ_j.

    Returns
    -------
    gamma : ndarray (maxlag + 1,)
    """
    phi = np.asarray(phi, float)
    c = np.r_[1.0, -np.asarray(theta, float)]
    p, q = phi.size, c.size - 1
    if _root_radius(phi) >= 1.0:
        raise ValueError(f"phi: expected a stationary AR polynomial (roots outside the unit "
                         f"circle), got {tuple(phi)}")
    psi = np.zeros(q + 1)
    for j in range(q + 1):
        psi[j] = c[j] + sum(phi[i - 1] * psi[j - i] for i in range(1, min(j, p) + 1))
    rhs_full = np.array([sum(c[j] * psi[j - k] for j in range(k, q + 1)) for k in range(q + 1)])
    n = max(p, q) + 1
    rhs = np.zeros(n)
    rhs[:min(n, q + 1)] = rhs_full[:min(n, q + 1)]
    # equations for k = 0..n−1 in unknowns γ(0..n−1)
    a = np.eye(n)
    for k in range(n):
        for j in range(1, p + 1):
            a[k, abs(k - j)] -= phi[j - 1]
    g = np.zeros(max(maxlag + 1, n))
    g[:n] = np.linalg.solve(a, rhs)
    if maxlag >= n:
        if p == 0:
            g[n:] = 0.0
        elif p == 1:
            # geometric continuation, exact and vectorised
            g[n:] = g[n - 1] * phi[0] ** np.arange(1, maxlag + 2 - n)
        else:
            # the homogeneous AR recursion γ(k) = Σ φ_j γ(k−j), run as a zero-input IIR filter
            from scipy import signal

            a_poly = np.r_[1.0, -phi]
            zi = signal.lfiltic([1.0], a_poly, g[n - 1:n - 1 - p:-1] if n - 1 - p >= 0
                                else g[n - 1::-1])
            g[n:] = signal.lfilter([1.0], a_poly, np.zeros(maxlag + 1 - n), zi=zi)[0]
    return g[:maxlag + 1]


def _tail_length(rate: float, power: float, scale: float = 1.0) -> int:
    """Lag L beyond which a sequence ~ scale·L^power·rate^L is below _TAIL_TOL."""
    if rate <= 0.0:
        return 0
    if rate >= 1.0:
        raise ValueError("the autocovariance does not decay (unit root)")
    lo = -math.log(rate)
    L = 1.0
    for _ in range(60):   # fixed point of L = (log(scale/tol) + power·log L)/(−log rate)
        L = max(1.0, (math.log(max(scale, 1.0) / _TAIL_TOL) + max(power, 0.0) * math.log(L)) / lo)
    return int(math.ceil(L)) + 8


def whittle_periodogram(x: np.ndarray, taper: float = 0.0):
    """Fourier frequencies k_j = 2πj/n, 0 < j < n/2, and the periodogram I(k_j) of ``x``.

    I(k) = |Σ x_t e^(−ikt)|² / (2π Σ h_t²) with taper h (a split cosine bell over the fraction
    ``taper`` of the series; 0 = none); E I(k) ≈ σ²Φ(k)/(2π).

    Returns
    -------
    k, I : ndarray (m,)
    """
    x = np.asarray(x, float)
    n = x.size
    x = x - x.mean()
    if taper > 0:
        from scipy.signal import windows

        h = windows.tukey(n, taper)
    else:
        h = np.ones(n)
    X = np.fft.rfft(x * h)
    j = np.arange(1, (n - 1) // 2 + 1)
    return 2 * np.pi * j / n, np.abs(X[j]) ** 2 / (2 * np.pi * np.sum(h * h))


def _pacf_to_coefs(r):
    """Partial autocorrelations in (−1, 1) -> coefficients c of 1 − Σ c_j z^j.

    Every such c has all its roots outside the unit circle (Durbin–Levinson), so an
    unconstrained search over arctanh(r) stays stationary / invertible.
    """
    c = np.zeros(0)
    for rk in r:
        c = np.r_[c - rk * c[::-1], rk]
    return c


def _coefs_to_pacf(c):
    """Inverse of :func:`_pacf_to_coefs` (Durbin–Levinson run backwards)."""
    c = np.asarray(c, float).copy()
    r = np.zeros(c.size)
    for k in range(c.size - 1, -1, -1):
        rk = c[k]
        r[k] = rk
        if k:
            c = (c[:k] + rk * c[:k][::-1]) / (1 - rk * rk)
    return r


def _invert_ma(theta):
    """Flip MA roots inside the unit circle to outside; returns (theta', variance factor)."""
    theta = np.asarray(theta, float)
    if theta.size == 0:
        return theta, 1.0
    inv_roots = np.roots(np.r_[1.0, -theta])       # roots of z^q − Σθ_j z^(q−j)
    factor = 1.0
    flipped = []
    for r in inv_roots:
        if abs(r) > 1.0:
            factor *= abs(r) ** 2
            r = 1.0 / np.conj(r)
        flipped.append(r)
    poly = np.real(np.poly(flipped))               # z^q + a_1 z^(q−1) + ...
    return -poly[1:], factor


@dataclass(frozen=True)
class ARTFIMA:
    """ARTFIMA(p, d, λ, q) process with the R ``artfima`` sign conventions.

    Parameters
    ----------
    d : float
        Fractional order (paper: 0.91).
    lam : float
        Tempering λ ≥ 0 in 1/sample (paper: 0.016).
    phi : tuple of float
        AR coefficients φ_j of φ(z) = 1 − Σ φ_j z^j (paper: (0.999,)).
    theta : tuple of float
        MA coefficients θ_j of θ(z) = 1 − Σ θ_j z^j (paper: (1.0047,), non-invertible).
    sigma2 : float
        Innovation variance σ² (the PSD gain; unit for the paper's normalised shape).
    fs : float
        Sampling rate in Hz that the lags refer to (paper: 20 Hz).
    stderr : dict
        Standard errors of a fit (empty for a model built by hand).
    cov : ndarray (2 + p + q + 1, 2 + p + q + 1) or None
        Covariance of a fit's (d, lam, phi..., theta..., sigma2), from the Whittle Hessian.
    """

    d: float = PAPER_PARAMETERS["d"]
    lam: float = PAPER_PARAMETERS["lam"]
    phi: tuple = PAPER_PARAMETERS["phi"]
    theta: tuple = PAPER_PARAMETERS["theta"]
    sigma2: float = PAPER_PARAMETERS["sigma2"]
    fs: float = PAPER_PARAMETERS["fs"]
    stderr: dict = field(default_factory=dict, compare=False, repr=False)
    cov: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "phi", tuple(float(v) for v in np.atleast_1d(self.phi)))
        object.__setattr__(self, "theta", tuple(float(v) for v in np.atleast_1d(self.theta)))
        for name in ("d", "lam", "sigma2", "fs"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.lam < 0:
            raise ValueError(f"lam: expected a non-negative tempering parameter, got {self.lam}")
        if self.sigma2 <= 0 or self.fs <= 0:
            raise ValueError(f"sigma2, fs: expected positive numbers, got {self.sigma2}, {self.fs}")
        if _root_radius(self.phi) >= 1.0:
            raise ValueError(f"phi: expected a stationary AR polynomial, got {self.phi}")
        if self.lam == 0.0 and self.d >= 0.5:
            raise ValueError("lam: expected > 0 when d >= 0.5 (non-stationary), got 0")

    # ------------------------------------------------------------------ spectra
    def spectral_shape(self, k) -> np.ndarray:
        """Φ(k) = |θ(e^(−ik))|²/|φ(e^(−ik))|² · |1 − e^(−λ−ik)|^(−2d), without σ² or 1/(2π).

        Parameters
        ----------
        k : array_like
            Angular frequency in rad/sample.

        Returns
        -------
        Phi : ndarray, shape of ``k``
        """
        k = np.asarray(k, float)
        z = np.exp(-1j * k)
        arma = np.abs(_poly(self.theta, z)) ** 2 / np.abs(_poly(self.phi, z)) ** 2
        # |1 − e^(−λ) z|² written to keep precision when λ and k are both small
        temp = (1 - math.exp(-self.lam)) ** 2 + 4 * math.exp(-self.lam) * np.sin(k / 2) ** 2
        return arma * temp ** (-self.d)

    def psd(self, f) -> np.ndarray:
        """One-sided PSD S(f) = (2σ²/fs)·Φ(2πf/fs) in (m/s)²/Hz.

        Parameters
        ----------
        f : array_like
            Frequency in Hz, 0 ≤ f ≤ fs/2.

        Returns
        -------
        S : ndarray, shape of ``f``
        """
        f = np.asarray(f, float)
        return 2 * self.sigma2 / self.fs * self.spectral_shape(2 * np.pi * f / self.fs)

    def shape_log_stderr(self, k) -> np.ndarray:
        """Standard error of log Φ(k) of a fitted model (delta method on ``cov``).

        Parameters
        ----------
        k : array_like (K,)
            rad/sample.

        Returns
        -------
        se : ndarray (K,)
            ≈ the relative standard error of Φ(k); NaN without ``cov``.
        """
        k = np.atleast_1d(np.asarray(k, float))
        if self.cov is None:
            return np.full(k.shape, np.nan)
        p = len(self.phi)
        x = np.r_[self.d, self.lam, self.phi, self.theta]
        G = np.empty((x.size, k.size))
        for i in range(x.size):
            h = 1e-6 * max(abs(x[i]), 1e-3)
            if i >= 2:
                h = 1e-6 * max(abs(1 - abs(x[i])), 1e-6)
            lo, hi = x.copy(), x.copy()
            lo[i] -= h
            hi[i] += h
            f = [np.log(_shape(k, v[0], v[1], v[2:2 + p], v[2 + p:])) for v in (hi, lo)]
            G[i] = (f[0] - f[1]) / (2 * h)
        C = self.cov[:x.size, :x.size]
        return np.sqrt(np.clip(np.einsum("ik,ij,jk->k", G, C, G), 0, None))

    @property
    def variance(self) -> float:
        """γ(0), the process variance."""
        return float(self.autocovariance(0)[0])

    # --------------------------------------------------------- autocovariance
    def autocovariance(self, maxlag: int) -> np.ndarray:
        """Exact γ(0..maxlag), including σ².

        γ_X = γ_ARMA ⋆ γ_TF: the closed-form tempered autocovariance (₂F₁, uncapped) convolved
        with the exact ARMA autocovariance. The sum over the faster-decaying factor is cut where
        its tail is below 1e-20 of its peak (exact in double precision); the ARMA factor of a
        pure MA has finite support and is not cut at all.

        Parameters
        ----------
        maxlag : int

        Returns
        -------
        gamma : ndarray (maxlag + 1,)
        """
        return _acvf_cached(self.d, self.lam, self.phi, self.theta, int(maxlag)) * self.sigma2

    # ------------------------------------------------------------- simulation
    def embedding_sqrt_eigs(self, n: int) -> np.ndarray:
        """√(eigenvalues / 1) of the smallest non-negative circulant embedding for length n.

        The embedding size starts at the next fast FFT length ≥ 2(n − 1) and doubles until the
        eigenvalues are ≥ −1e-12·max (those tiny negatives are rounding and set to zero).

        Returns
        -------
        sqrt_eigs : ndarray (M/2 + 1,)
            For an embedding of even size M, including σ².

        Raises
        ------
        EmbeddingError
            When no size up to 2^24 gives a non-negative embedding.
        """
        return _embedding_cached(self.d, self.lam, self.phi, self.theta, int(n)) * math.sqrt(
            self.sigma2)

    def simulate(self, n: int, realisations: int = 1, seed=0) -> np.ndarray:
        """Exact Gaussian ARTFIMA samples by circulant embedding (Davies & Harte), batched.

        Parameters
        ----------
        n : int
            Samples per realisation (at rate ``fs``).
        realisations : int
            R, the number of independent series.
        seed : int, numpy Generator, or sequence of R Generators / SeedSequences / ints
            One generator per realisation is used, so realisation r depends only on its own
            generator, never on R or the batch.

        Returns
        -------
        x : ndarray (R, n)
            Zero-mean series with autocovariance γ(0..n−1), O(R·M log M) for an embedding of
            size M ≥ 2(n − 1).
        """
        if n < 1:
            raise ValueError(f"n: expected a positive number of samples, got {n}")
        gens = _generators(seed, realisations)
        s = self.embedding_sqrt_eigs(n)
        return _circulant_draw(s, n, gens)

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, series, fs: float = 20.0, p: int = 1, q: int = 1, start: "ARTFIMA | None" = None,
            noninvertible: bool = True, taper: float = 0.0) -> "ARTFIMA":
        """Whittle maximum-likelihood fit of (d, λ, φ, θ, σ²) to an evenly sampled series.

        Minimises Σ_j [log f(k_j) + I(k_j)/f(k_j)] over the Fourier frequencies 0 < k_j < π,
        f = σ²Φ/(2π). The Σ log Φ term is kept: it is not zero when θ(z) has a root inside the
        unit circle (θ1 > 1, as in the paper), so the usual simplification would be wrong.
        σ² is profiled out, the search runs over the invertible MA branch (θ and 1/θ give the
        same Gaussian process, with σ² scaled by θ1²), and the result is mapped to the
        non-invertible branch when ``noninvertible`` (the paper's convention).

        Parameters
        ----------
        series : array_like (n,)
            Wind speed at rate ``fs`` (the mean is removed).
        fs : float
            Sampling rate in Hz.
        p, q : int
            AR and MA orders.
        start : ARTFIMA, optional
            An extra starting point; the paper's model and a near-unit-root point (for
            p = q = 1) and a generic point are always tried too.
        noninvertible : bool
            Report MA roots inside the unit circle (θ1 > 1) like the paper.
        taper : float
            Tukey taper fraction for the periodogram (reduces leakage; 0 = plain).

        Returns
        -------
        ARTFIMA
            With ``stderr``: dict of standard errors for ``d``, ``lam``, ``phi1``.., ``theta1``..,
            ``sigma2`` from the inverse Whittle Hessian.
        """
        x = np.asarray(series, float).ravel()
        if x.size < 64 or not np.all(np.isfinite(x)):
            raise ValueError(f"series: expected >= 64 finite samples, got {x.size}")
        k, I = whittle_periodogram(x, taper)
        return _whittle_fit(k, I, np.ones_like(k), fs, p, q, start, noninvertible)

    @classmethod
    def fit_psd(cls, f, S, fs: float, dof: float | np.ndarray = 2.0, p: int = 1, q: int = 1,
                start: "ARTFIMA | None" = None, noninvertible: bool = True) -> "ARTFIMA":
        """Whittle fit to a segment-averaged one-sided PSD estimate.

        An average of K periodograms is ≈ S·χ²_(2K)/(2K); the Whittle contrast of each
        frequency is weighted by K = dof/2.

        Parameters
        ----------
        f, S : array_like (m,)
            Frequencies in Hz (0 < f < fs/2) and the PSD estimate in (m/s)²/Hz.
        fs : float
            Model sampling rate in Hz.
        dof : float or array (m,)
            Degrees of freedom per frequency (2 × number of averaged segments).
        """
        f = np.asarray(f, float)
        S = np.asarray(S, float)
        ok = (f > 0) & (f < fs / 2) & np.isfinite(S) & (S > 0)
        k = 2 * np.pi * f[ok] / fs
        # S = (2σ²/fs)Φ and I = σ²Φ/(2π)  =>  I = S·fs/(4π)
        I = S[ok] * fs / (4 * np.pi)
        w = np.broadcast_to(np.asarray(dof, float) / 2.0, f.shape)[ok]
        return _whittle_fit(k, I, w, fs, p, q, start, noninvertible)

    def describe(self, multiline: bool = False) -> str:
        """The parameters with ± standard errors when fitted: one line (for legends) or one
        parameter per line (``multiline``, for the CLI)."""
        rows = [("d", self.d, self.stderr.get("d")), ("lam", self.lam, self.stderr.get("lam"))]
        rows += [(f"phi{j + 1}", v, self.stderr.get(f"phi{j + 1}")) for j, v in enumerate(self.phi)]
        rows += [(f"theta{j + 1}", v, self.stderr.get(f"theta{j + 1}"))
                 for j, v in enumerate(self.theta)]
        rows += [("sigma2", self.sigma2, self.stderr.get("sigma2"))]
        if not multiline:
            return ", ".join(f"{n}={v:.5g}" + (f"±{e:.2g}" if e is not None else "")
                             for n, v, e in rows) + f", fs={self.fs:g} Hz"
        out = []
        for name, v, e in rows:
            out.append(f"{name:>7} = {v:.6g}" + (f" ± {e:.2g}" if e is not None else ""))
        return "\n".join(out) + f"\n     fs = {self.fs:g} Hz"

    def to_attrs(self) -> dict:
        """Model parameters as flat netCDF-friendly attributes."""
        return {"model": "ARTFIMA", "d": self.d, "lam": self.lam, "phi": list(self.phi),
                "theta": list(self.theta), "sigma2": self.sigma2, "fs_model": self.fs}


# ------------------------------------------------------------------------- helpers
@lru_cache(maxsize=16)
def _acvf_cached(d, lam, phi, theta, maxlag):
    r_arma = _root_radius(phi)
    r_tf = math.exp(-lam)
    if r_arma < r_tf:
        # ARMA part decays faster (or has finite support): cut it, keep the TF part exact
        L = len(theta) if r_arma == 0.0 else _tail_length(r_arma, len(phi) + len(theta), 1e3)
        ga = arma_acvf(phi, theta, L)
        gt = tempered_acvf(d, lam, maxlag + L)
        short, long_ = ga, gt
    else:
        scale = 1.0 / (1 - math.exp(-2 * lam)) if lam > 0 else 1.0
        L = _tail_length(r_tf, abs(2 * d - 1) + 1, scale)
        gt = tempered_acvf(d, lam, L)
        ga = arma_acvf(phi, theta, maxlag + L)
        short, long_ = gt, ga
    # γ(h) = Σ_{|m|≤L} short(|m|)·long(|h−m|), h = 0..maxlag
    sym_short = np.r_[short[:0:-1], short]                # m = −L..L
    L = short.size - 1
    idx = np.abs(np.arange(-L, maxlag + L + 1))           # h − m spans −L..maxlag+L
    seq = long_[idx]
    if sym_short.size * (maxlag + 1) <= 2e7:
        out = np.convolve(seq, sym_short, mode="valid")[: maxlag + 1]
    else:
        out = _fftconvolve_valid(seq, sym_short)[: maxlag + 1]
    out.setflags(write=False)
    return out


def _fftconvolve_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``scipy.signal.fftconvolve(a, b, mode="valid")`` for real 1-D ``a``, ``b`` with
    ``a.size >= b.size``, by the same scipy.fft calls in the same order (so the same bits),
    without importing scipy.signal.

    a : ndarray (N,), b : ndarray (M,) -> ndarray (N - M + 1,)
    """
    from scipy import fft as sp_fft   # here: its import is a fifth of `mcengine validate`

    full = a.size + b.size - 1
    n = sp_fft.next_fast_len(full, True)
    spectrum = sp_fft.rfftn(a, [n], axes=[0]) * sp_fft.rfftn(b, [n], axes=[0])
    out = sp_fft.irfftn(spectrum, [n], axes=[0])[:full]
    valid = a.size - b.size + 1
    start = (full - valid) // 2
    return out[start:start + valid].copy()


@lru_cache(maxsize=8)
def _embedding_cached(d, lam, phi, theta, n):
    from scipy.fft import next_fast_len

    M = max(2, next_fast_len(max(2 * (n - 1), 2), real=True))
    M += M % 2
    have, g_all = -1, None
    while M <= _MAX_EMBED:
        if M // 2 > have:
            # after a first failure, compute far ahead once instead of once per doubling
            have = M // 2 if g_all is None else min(8 * (M // 2), _MAX_EMBED // 2)
            g_all = _acvf_cached(d, lam, phi, theta, have)
        g = g_all[:M // 2 + 1]
        row = np.r_[g, g[M // 2 - 1:0:-1]]
        eig = np.fft.rfft(row).real
        if eig.min() >= -_EIG_TOL * eig.max():
            out = np.sqrt(np.clip(eig, 0.0, None))
            out.setflags(write=False)
            return out
        M *= 2
    raise EmbeddingError(
        f"circulant embedding of ARTFIMA(d={d}, lam={lam}, phi={phi}, theta={theta}) for "
        f"n={n}: expected non-negative eigenvalues up to size {_MAX_EMBED}, got a negative one")


def _generators(seed, R):
    if isinstance(seed, np.random.Generator):
        if R != 1:
            # one shared generator would make realisation r depend on R; spawn children instead
            return [np.random.default_rng(s) for s in seed.bit_generator.seed_seq.spawn(R)]
        return [seed]
    if isinstance(seed, (int, np.integer)):
        ss = np.random.SeedSequence(int(seed))
        return [np.random.default_rng(s) for s in ss.spawn(R)]
    gens = []
    for s in seed:
        gens.append(s if isinstance(s, np.random.Generator) else np.random.default_rng(s))
    if len(gens) != R:
        raise ValueError(f"seed: expected {R} generators, got {len(gens)}")
    return gens


def _circulant_draw(sqrt_eigs, n, gens):
    """Draw (R, n) from √eigenvalues (M/2+1,) of an even-size-M circulant embedding."""
    h = sqrt_eigs.size
    M = 2 * (h - 1)
    W = np.empty((len(gens), h), complex)
    for r, g in enumerate(gens):
        # M real normals per realisation: real end points, complex interior with var 1/2 each
        z = g.standard_normal(M)
        W[r].real = z[:h]
        W[r, 1:h - 1].imag = z[h:]
        W[r, 0] = z[0]
        W[r, h - 1] = z[h - 1]
    W[:, 1:h - 1] *= math.sqrt(0.5)
    W *= sqrt_eigs
    x = np.fft.irfft(W, n=M, axis=-1)[:, :n]
    x *= math.sqrt(M)
    return x


def _unpack(u, p, q):
    d = u[0]
    lam = math.exp(u[1])
    phi = _pacf_to_coefs(np.tanh(u[2:2 + p]))
    theta = _pacf_to_coefs(np.tanh(u[2 + p:2 + p + q]))
    return d, lam, phi, theta


def _shape(k, d, lam, phi, theta):
    z = np.exp(-1j * k)
    arma = np.abs(_poly(theta, z)) ** 2 / np.abs(_poly(phi, z)) ** 2
    temp = (1 - math.exp(-lam)) ** 2 + 4 * math.exp(-lam) * np.sin(k / 2) ** 2
    return arma * temp ** (-d)


def _whittle_fit(k, I, w, fs, p, q, start, noninvertible):
    W = w.sum()

    def profile(u):
        d, lam, phi, theta = _unpack(u, p, q)
        Phi = _shape(k, d, lam, phi, theta)
        s2 = 2 * np.pi * np.sum(w * I / Phi) / W
        # Σ w [log(σ²Φ/2π) + I/f] with σ² at its optimum
        return float(W * math.log(s2 / (2 * np.pi)) + np.sum(w * np.log(Phi)) + W)

    def pack(d, lam, phi, theta):
        theta_i, _ = _invert_ma(theta)
        phi = np.asarray(phi, float)
        return np.r_[d, math.log(max(lam, 1e-8)),
                     np.arctanh(np.clip(_coefs_to_pacf(phi), -1 + 1e-12, 1 - 1e-12)),
                     np.arctanh(np.clip(_coefs_to_pacf(theta_i), -1 + 1e-12, 1 - 1e-12))]

    # the likelihood is multimodal (a near-cancelling AR pole / MA zero pair is one mode), so
    # several starts are searched and only the best is polished
    starts = []
    if start is not None:
        starts.append(pack(start.d, start.lam, start.phi, start.theta))
    if p == 1 and q == 1:
        pp = PAPER_PARAMETERS                                           # the paper's fit
        starts.append(pack(pp["d"], pp["lam"], pp["phi"], pp["theta"]))
        starts.append(pack(0.8, 0.02, (0.99,), (0.95,)))
    starts.append(pack(0.5, 0.05, np.full(p, 0.5 / max(p, 1)) if p else (),
                       np.full(q, 0.3 / max(q, 1)) if q else ()))
    bounds = [(-0.99, 1.99), (math.log(1e-6), math.log(3.0))] + [(-12, 12)] * (p + q)
    from scipy import optimize

    best = min((optimize.minimize(profile, u0, method="L-BFGS-B", bounds=bounds)
                for u0 in starts), key=lambda r: r.fun)
    polished = optimize.minimize(profile, best.x, method="Nelder-Mead",
                                 options=dict(xatol=1e-8, fatol=1e-9, maxiter=4000))
    if polished.fun <= best.fun:
        best = polished
    d, lam, phi, theta = _unpack(best.x, p, q)
    Phi = _shape(k, d, lam, phi, theta)
    s2 = 2 * np.pi * np.sum(w * I / Phi) / W

    # standard errors from the full (unprofiled) Whittle Hessian in natural parameters
    theta0 = np.asarray(theta, float)
    nat = np.r_[d, lam, phi, theta0, s2]

    def full(v):
        dd, ll, ph, th, ss = v[0], v[1], v[2:2 + p], v[2 + p:2 + p + q], v[-1]
        if ll <= 0 or ss <= 0:
            return np.inf
        f = ss * _shape(k, dd, ll, ph, th) / (2 * np.pi)
        return float(np.sum(w * (np.log(f) + I / f)))

    steps = np.r_[1e-4, 1e-4 * lam, [1e-4 * max(1 - abs(v), 1e-4) for v in phi],
                  [1e-4 * max(1 - abs(v), 1e-4) for v in theta0], 1e-4 * s2]
    H = _hessian(full, nat, steps)
    try:
        cov = np.linalg.inv(H)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        cov = np.full(H.shape, np.nan)
        se = np.full(nat.size, np.nan)
    se_theta = se[2 + p:2 + p + q].copy()
    se_s2 = se[-1]
    if noninvertible and q == 1 and 0 < abs(theta0[0]) < 1:
        # θ' = 1/θ, σ'² = θ²σ² (same spectrum); delta method for the errors
        t = theta0[0]
        J = np.eye(nat.size)
        J[2 + p, 2 + p] = -1 / t ** 2
        J[-1, 2 + p] = 2 * t * s2
        J[-1, -1] = t * t
        cov2 = J @ cov @ J.T
        se2 = np.sqrt(np.clip(np.diag(cov2), 0, None))
        se_theta, se_s2 = se2[2 + p:2 + p + q], se2[-1]
        cov = cov2
        theta = np.array([1 / t])
        s2 = s2 * t * t
    stderr = {"d": float(se[0]), "lam": float(se[1]), "sigma2": float(se_s2)}
    stderr.update({f"phi{j + 1}": float(se[2 + j]) for j in range(p)})
    stderr.update({f"theta{j + 1}": float(se_theta[j]) for j in range(q)})
    return ARTFIMA(d=float(d), lam=float(lam), phi=tuple(phi), theta=tuple(theta),
                   sigma2=float(s2), fs=fs, stderr=stderr, cov=cov)


def _hessian(fun, x, h):
    n = x.size
    H = np.empty((n, n))
    f0 = fun(x)
    for i in range(n):
        ei = np.zeros(n)
        ei[i] = h[i]
        H[i, i] = (fun(x + ei) - 2 * f0 + fun(x - ei)) / h[i] ** 2
        for j in range(i):
            ej = np.zeros(n)
            ej[j] = h[j]
            H[i, j] = H[j, i] = (fun(x + ei + ej) - fun(x + ei - ej) - fun(x - ei + ej)
                                 + fun(x - ei - ej)) / (4 * h[i] * h[j])
    return H
