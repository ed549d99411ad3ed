"""Wind-speed PSD estimation the paper's way, and Whittle fits to it.

The paper splits each night into 10-minute segments, detrends each, estimates a Lomb–Scargle
periodogram (the anemometer rate varies between 10 and 60 Hz) and averages the segments, then
the nights. All estimates here are one-sided PSDs in (m/s)²/Hz, so that ∫ S df over
[0, fs/2] is the variance and they compare directly with :meth:`ARTFIMA.psd`.

Normalisation: the classic (Scargle 1982) periodogram without floating mean,
P(f) = ½[(Σ y cos ω(t−τ))²/Σ cos² ω(t−τ) + (Σ y sin ω(t−τ))²/Σ sin² ω(t−τ)], equals
|Σ y e^(−iωt)|²/N on even samples at Fourier frequencies, so S(f) = 2 P(f) T / N for a
window of length T holding N samples (2P/fs on even data, the same as Welch with a boxcar
window and no overlap).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .artfima import ARTFIMA

__all__ = ["lomb_scargle", "segment_psd", "average_psds", "welch_psd", "PSDEstimate",
           "whittle_fit_psd"]

_CHUNK = 4_000_000   # entries of the (frequency × sample) trig block held at once


def lomb_scargle(t, y, f) -> np.ndarray:
    """Classic Lomb–Scargle periodogram P(f) (no floating mean, no centring), exact sums.

    Parameters
    ----------
    t, y : array_like (N,)
        Sample times in s (any order, uneven) and values.
    f : array_like (F,)
        Frequencies in Hz, > 0.

    Returns
    -------
    P : ndarray (F,)
        In units of y²; S = 2 P T / N is the one-sided PSD for a window of length T.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    f = np.asarray(f, float)
    # shift time to the window centre: same periodogram, smaller trig arguments
    t = t - 0.5 * (t.min() + t.max())
    out = np.empty(f.size)
    step = max(1, _CHUNK // max(t.size, 1))
    for i in range(0, f.size, step):
        w = 2 * np.pi * f[i:i + step, None]
        arg = w * t[None, :]
        cos, sin = np.cos(arg), np.sin(arg)
        C, S = cos @ y, sin @ y
        CC = np.einsum("ij,ij->i", cos, cos)
        SS = t.size - CC
        CS = np.einsum("ij,ij->i", cos, sin)
        out[i:i + step] = _ls_power(C, S, CC, SS, CS, t.size)
    return out


def _ls_power(C, S, CC, SS, CS, N):
    """Lomb–Scargle power from the sums Σy cos, Σy sin, Σcos², Σsin², Σcos·sin.

    Rotates by ωτ, tan 2ωτ = 2 CS / (CC − SS), instead of recomputing the sums.
    """
    wt = 0.5 * np.arctan2(2 * CS, CC - SS)
    c, s = np.cos(wt), np.sin(wt)
    YC = c * C + s * S
    YS = c * S - s * C
    CCt = c * c * CC + 2 * c * s * CS + s * s * SS
    SSt = s * s * CC - 2 * c * s * CS + c * c * SS
    with np.errstate(divide="ignore", invalid="ignore"):
        return 0.5 * (YC ** 2 / CCt + np.where(SSt > 1e-12 * N, YS ** 2 / SSt, 0.0))


def _lomb_scargle_grid(t, y, df, K, block=64):
    """:func:`lomb_scargle` on the grid f_k = k·df, k = 1..K, in O(N·K) multiply-adds.

    e^(iω_k t) for k = k0 + j factors as e^(i2π k0 df t) · e^(i2π j df t); the second factor is
    the same for every block of frequencies, so each block costs N exponentials and two
    complex matrix–vector products instead of 2·block·N trigonometric calls.
    """
    t = np.asarray(t, float)
    t = t - 0.5 * (t.min() + t.max())
    y = np.asarray(y, float)
    j = np.arange(block)
    Ej = np.exp(2j * np.pi * df * np.outer(j, t))       # (block, N)
    Ej2 = Ej * Ej
    N = t.size
    k0 = np.arange(1, K + 1, block)
    Z = np.empty((k0.size, block), complex)
    Z2 = np.empty((k0.size, block), complex)
    step = max(1, 2_000_000 // max(N, 1))             # block starts per matrix product
    for a in range(0, k0.size, step):
        E0 = np.exp(2j * np.pi * df * np.outer(t, k0[a:a + step]))     # (N, nb)
        # one matrix product for many blocks: compute-bound instead of memory-bound
        Z[a:a + step] = (Ej @ (y[:, None] * E0)).T               # Σ y e^(iωt) = C + iS
        Z2[a:a + step] = (Ej2 @ (E0 * E0)).T                     # Σ e^(2iωt)
    Z, Z2 = Z.ravel()[:K], Z2.ravel()[:K]
    C, S = Z.real, Z.imag
    CC = 0.5 * (N + Z2.real)                          # Σ cos² = (N + Σ cos 2ωt)/2
    SS = N - CC
    CS = 0.5 * Z2.imag
    return _ls_power(C, S, CC, SS, CS, N)


@dataclass(frozen=True)
class PSDEstimate:
    """A segment-averaged one-sided PSD.

    Attributes
    ----------
    f : ndarray (F,)
        Frequencies in Hz (multiples of 1/segment).
    S : ndarray (F,)
        Mean PSD in (m/s)²/Hz.
    n_segments : int
        Segments averaged (the estimate has ≈ 2·n_segments degrees of freedom).
    segment : float
        Segment length in s.
    """

    f: np.ndarray
    S: np.ndarray
    n_segments: int
    segment: float

    @property
    def dof(self) -> float:
        return 2.0 * self.n_segments


def _is_even(t, rtol=1e-9):
    dt = np.diff(t)
    return dt.size > 0 and np.ptp(dt) <= rtol * abs(np.mean(dt))


def segment_psd(t, v, segment: float = 600.0, fmax: float | None = None,
                method: str = "auto", min_fill: float = 0.5) -> PSDEstimate:
    """Lomb–Scargle PSD averaged over consecutive ``segment``-long windows, each detrended.

    Parameters
    ----------
    t, v : array_like (N,)
        Increasing times in s and speeds in m/s (irregular sampling allowed).
    segment : float
        Window length in s (the paper: 600 s).
    fmax : float, optional
        Highest frequency; default the lowest per-segment mean-rate Nyquist.
    method : {"auto", "lombscargle", "direct"}
        ``auto`` uses an FFT on evenly sampled windows (identical at these frequencies) and
        the block-factored Lomb–Scargle sums otherwise; ``lombscargle`` always uses those
        sums; ``direct`` evaluates every sine and cosine (slow reference).
    min_fill : float
        Windows with fewer than this fraction of the median window's samples are skipped
        (gaps in the record).

    Returns
    -------
    PSDEstimate
    """
    t = np.asarray(t, float)
    v = np.asarray(v, float)
    if t.size != v.size or t.size < 4:
        raise ValueError("t, v: expected two arrays of the same length >= 4")
    # a record of N samples spans N mean steps (the last sample owns one step too)
    span = (t[-1] - t[0]) * t.size / (t.size - 1)
    n_win = int(np.floor(span / segment + 1e-9))
    if n_win < 1:
        raise ValueError(f"series: expected at least one {segment:g} s segment, got "
                         f"{span:g} s")
    # half a mean step of slack so that float rounding of regular stamps never moves a sample
    edges = t[0] + segment * np.arange(n_win + 1) - 0.5 * span / t.size
    edges[0] = t[0]
    idx = np.searchsorted(t, edges, side="left")
    idx[-1] = max(idx[-1], np.searchsorted(t, edges[-1], side="left"))
    counts = np.diff(idx)
    keep = counts >= max(4, min_fill * np.median(counts))
    if not np.any(keep):
        raise ValueError("series: no segment has enough samples")
    nyq = min(0.5 * c / segment for c, k in zip(counts, keep) if k)
    fmax = nyq if fmax is None else min(fmax, nyq)
    K = int(np.floor(fmax * segment + 1e-9))
    f = np.arange(1, K + 1) / segment
    total = np.zeros(K)
    used = 0
    for w in np.flatnonzero(keep):
        ts, vs = t[idx[w]:idx[w + 1]], v[idx[w]:idx[w + 1]]
        # the paper detrends each segment: remove a least-squares line in time
        A = np.c_[np.ones_like(ts), ts - ts.mean()]
        vs = vs - A @ np.linalg.lstsq(A, vs, rcond=None)[0]
        N = ts.size
        if method == "auto" and _is_even(ts) and np.isclose(N * np.mean(np.diff(ts)), segment,
                                                             rtol=1e-9):
            X = np.fft.rfft(vs)
            P = np.abs(X[1:K + 1]) ** 2 / N
            if P.size < K:
                P = np.r_[P, np.full(K - P.size, np.nan)]
            if N % 2 == 0 and K >= N // 2:
                # at Nyquist Σ sin² = 0 and LS keeps half of |X|²/N (the bin is not doubled
                # in a one-sided density either)
                P[N // 2 - 1] *= 0.5
        elif method == "direct":
            P = lomb_scargle(ts, vs, f)
        else:
            P = _lomb_scargle_grid(ts, vs, 1.0 / segment, K)
        total += 2 * P * segment / N
        used += 1
    return PSDEstimate(f=f, S=total / used, n_segments=used, segment=float(segment))


def average_psds(estimates) -> PSDEstimate:
    """Average several nights' :class:`PSDEstimate` (weighted by segment count).

    The frequency grids must share the segment length; the common range is kept.
    """
    estimates = list(estimates)
    seg = estimates[0].segment
    if any(e.segment != seg for e in estimates):
        raise ValueError("estimates: expected the same segment length for every night")
    K = min(e.f.size for e in estimates)
    n = sum(e.n_segments for e in estimates)
    S = sum(e.S[:K] * e.n_segments for e in estimates) / n
    return PSDEstimate(f=estimates[0].f[:K], S=S, n_segments=n, segment=seg)


def welch_psd(v, fs: float, segment: float = 600.0, window: str = "hann",
              overlap: float = 0.5, detrend: str = "linear") -> PSDEstimate:
    """Welch one-sided PSD of a regularly sampled series (scipy), in (m/s)²/Hz.

    Parameters
    ----------
    v : array_like (N,)
    fs : float
        Sampling rate in Hz.
    segment : float
        Segment length in s.

    Returns
    -------
    PSDEstimate
        DC dropped; ``n_segments`` is the nominal count (overlap makes the true dof smaller).
    """
    v = np.asarray(v, float)
    nper = int(round(segment * fs))
    if nper > v.size:
        raise ValueError(f"series: expected at least one {segment:g} s segment, got "
                         f"{v.size / fs:g} s")
    nover = int(round(overlap * nper))
    f, S = signal.welch(v, fs=fs, window=window, nperseg=nper, noverlap=nover,
                        detrend=detrend, scaling="density")
    nseg = 1 + (v.size - nper) // (nper - nover)
    return PSDEstimate(f=f[1:], S=S[1:], n_segments=int(nseg), segment=float(segment))


def whittle_fit_psd(est: PSDEstimate, fs: float = 20.0, fmin: float = 0.0,
                    fmax: float | None = None, **kw) -> ARTFIMA:
    """Whittle fit of an ARTFIMA model to a segment-averaged PSD (weights = segment count).

    Parameters
    ----------
    est : PSDEstimate
    fs : float
        The model's sampling rate (the paper: 20 Hz); frequencies above fs/2 are not used.
    fmin, fmax : float
        Frequency range used, Hz.
    """
    fmax = fs / 2 if fmax is None else min(fmax, fs / 2)
    ok = (est.f > fmin) & (est.f < fmax)
    return ARTFIMA.fit_psd(est.f[ok], est.S[ok], fs=fs, dof=est.dof, **kw)
