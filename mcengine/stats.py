"""Confidence intervals across realisations.

Every summary statistic of an experiment is a function of per-realisation numbers (e.g. the
time-mean residual RMS of each realisation over the analysis window). The realisations of
one case are independent draws, and every predictor sees the *same* realisations (common
random numbers), so comparisons between predictors are paired:

* :func:`mean_interval` — mean, standard error (sample standard deviation, ddof = 1, over
  √n) and the Student-t interval, exact for normal data at any n ≥ 2;
* :func:`ratio_interval` — the ratio of two paired means x̄ / ȳ (ratio to the ideal, or a
  difference of ratios, (x̄₁ − x̄₂) / ȳ), its delta-method standard error and Fieller's
  interval: the set of R with (x̄ − R ȳ)² ≤ t² s²(x − R y) / n, exact for normal pairs at
  any n ≥ 2 (the delta-method interval is its large-n limit). When ȳ is not distinguishable
  from zero the set is unbounded and the interval is (−∞, ∞);
* :func:`bootstrap_interval` — a paired percentile bootstrap over realisations with a fixed
  seed, for statistics without a closed form (settling time, spread).

All functions reduce the *last* axis (realisations); NaNs are left out per slice.
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy import stats as _sps

__all__ = ["LEVEL", "BOOTSTRAP_SEED", "BOOTSTRAP_SAMPLES", "t_quantile", "mean_interval",
           "ratio_interval", "bootstrap_interval", "verdict", "METHOD_MEAN", "METHOD_RATIO",
           "METHOD_BOOTSTRAP"]

#: Two-sided confidence level of every interval mcengine reports.
LEVEL = 0.95
#: Seed and resample count of :func:`bootstrap_interval`: the same dataset gives the same
#: interval every time.
BOOTSTRAP_SEED = 20240613
BOOTSTRAP_SAMPLES = 400

METHOD_MEAN = ("Student t interval of the mean across realisations: mean +/- t(0.975, n-1) "
               "s / sqrt(n), s the sample standard deviation (ddof=1)")
METHOD_RATIO = ("paired ratio of means across the same realisations (common random numbers): "
                "standard error by the delta method, 95% interval by Fieller's theorem, "
                "(xbar - R ybar)^2 <= t(0.975, n-1)^2 s^2(x - R y) / n")
METHOD_BOOTSTRAP = (f"paired percentile bootstrap over realisations, {BOOTSTRAP_SAMPLES} "
                    f"resamples, seed {BOOTSTRAP_SEED}; standard error = bootstrap standard "
                    "deviation")


def t_quantile(n, level: float = LEVEL):
    """Two-sided Student-t quantile t((1 + level)/2, n − 1); NaN where n < 2.

    Parameters
    ----------
    n : int or ndarray of int

    Returns
    -------
    float or ndarray, same shape as ``n``
    """
    n = np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore"):
        q = _sps.t.ppf(0.5 + level / 2, np.where(n >= 2, n - 1, np.nan))
    return q[()]


def _moments(*xs):
    """Per-slice count, means and centred sums of products over the last axis, using only
    the realisations where every input is finite."""
    xs = [np.asarray(x, dtype=float) for x in xs]
    xs = np.broadcast_arrays(*xs)
    ok = np.logical_and.reduce([np.isfinite(x) for x in xs])
    n = ok.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = [np.where(ok, x, 0.0).sum(axis=-1) / n for x in xs]
        dev = [np.where(ok, x - m[..., None], 0.0) for x, m in zip(xs, means)]
    return n, means, dev


def mean_interval(x, level: float = LEVEL):
    """Mean over the last axis with its standard error and Student-t interval.

    Parameters
    ----------
    x : ndarray (..., n)
        Per-realisation values.

    Returns
    -------
    mean, sem, lower, upper : ndarray (...)
        sem = s / √n with s the sample standard deviation (ddof = 1); NaN where fewer than
        two finite values.
    """
    n, (m,), (d,) = _moments(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        sem = np.sqrt((d * d).sum(axis=-1) / (n - 1) / n)
        sem = np.where(n >= 2, sem, np.nan)
    h = t_quantile(n, level) * sem
    return m[()], sem[()], (m - h)[()], (m + h)[()]


def ratio_interval(x, y, level: float = LEVEL):
    """Paired ratio of means R = x̄ / ȳ over the last axis: delta-method SE, Fieller interval.

    Parameters
    ----------
    x, y : ndarray (..., n)
        Paired per-realisation values (the same realisations in both; broadcastable).

    Returns
    -------
    ratio, sem, lower, upper : ndarray (...)
        ``(−inf, inf)`` where ȳ is not significantly different from zero; a slice whose
        x ≡ R y exactly (e.g. the reference over itself) gets sem 0 and ``[R, R]``.
    """
    n, (mx, my), (dx, dy) = _moments(x, y)
    with np.errstate(invalid="ignore", divide="ignore"):
        sxx = (dx * dx).sum(axis=-1) / (n - 1)
        syy = (dy * dy).sum(axis=-1) / (n - 1)
        sxy = (dx * dy).sum(axis=-1) / (n - 1)
        r = mx / my
        var_z = np.maximum(sxx - 2 * r * sxy + r * r * syy, 0.0)
        sem = np.where(n >= 2, np.sqrt(var_z / n) / np.abs(my), np.nan)
        k = t_quantile(n, level) ** 2 / n
        a = my * my - k * syy
        b = mx * my - k * sxy            # the quadratic is a R² − 2 b R + c ≤ 0
        c = mx * mx - k * sxx
        disc = np.sqrt(np.maximum(b * b - a * c, 0.0))
        bounded = a > 0
        lo = np.where(bounded, (b - disc) / a, -np.inf)
        hi = np.where(bounded, (b + disc) / a, np.inf)
    lo = np.where(n >= 2, np.minimum(lo, r), np.nan)
    hi = np.where(n >= 2, np.maximum(hi, r), np.nan)
    return r[()], sem[()], lo[()], hi[()]


def bootstrap_interval(stat, x, axis: int = -1, level: float = LEVEL,
                       samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED,
                       batch: int = 50):
    """Paired percentile bootstrap over the realisation axis of ``x``.

    Every slice is resampled with the *same* realisation indices (paired), so a statistic
    comparing predictors keeps the common random numbers.

    Parameters
    ----------
    stat : callable
        ``stat(xb) -> ndarray (B, ...)`` with ``xb`` shaped ``(B, *x.shape)``: a batch of
        resamples. It must address axes from the end (negative axes), so that it means the
        same axes on ``x`` and on ``xb``.
    x : ndarray (..., n, ...)
    axis : int
        The realisation axis of ``x``.

    Returns
    -------
    sem, lower, upper : ndarray (...)
        Bootstrap standard deviation (over the finite resamples) and the percentile
        interval (inverted-CDF quantiles, so infinite values such as "never settled" are
        allowed).
    """
    x = np.asarray(x, dtype=float)
    axis = axis % x.ndim
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.shape[axis], size=(samples, x.shape[axis]))
    # np.take puts the (b, n) index block at `axis`; the batch axis then moves to the front
    v = np.concatenate([np.asarray(stat(np.moveaxis(np.take(x, idx[i:i + batch], axis=axis),
                                                    axis, 0)))
                        for i in range(0, samples, batch)], axis=0)
    with warnings.catch_warnings():  # a slice with no finite resample has no sem: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        sem = np.nanstd(np.where(np.isfinite(v), v, np.nan), axis=0, ddof=1)
    a = (1 - level) / 2
    lo = np.quantile(v, a, axis=0, method="inverted_cdf")
    hi = np.quantile(v, 1 - a, axis=0, method="inverted_cdf")
    return sem[()], lo[()], hi[()]


def verdict(lower, upper, threshold: float = 0.0) -> str:
    """'yes' when the interval lies wholly above ``threshold``, 'no' when wholly below,
    else 'not resolved'."""
    if lower > threshold:
        return "yes"
    if upper < threshold:
        return "no"
    return "not resolved"
