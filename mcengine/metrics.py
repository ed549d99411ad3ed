"""Tracking metrics: how fast and at what cost a predictor follows a changing wind.

* **settling time** after a wind jump: the time from the jump until the 50 ms-smoothed
  ensemble-mean residual RMS of a predictor stays within 5 % of the ideal's for the rest of
  the run. The smoothing is a centred moving average, so it adds no lag of its own; a
  predictor that never settles gets +inf, the ideal itself 0.
* **regret**: the time integral of the excess residual variance over the ideal's,
  ∫ (rms² − rms_ideal²) dt over the analysis window, per realisation, in rad² s.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .stats import METHOD_BOOTSTRAP, METHOD_MEAN, bootstrap_interval, mean_interval

__all__ = ["smooth", "settling_time", "regret", "tracking_metrics"]


def smooth(x, window_frames):
    """Centred moving average along the last axis (edges averaged over what exists).

    Parameters
    ----------
    x : ndarray (..., T)
    window_frames : int

    Returns
    -------
    ndarray (..., T)
    """
    x = np.asarray(x, dtype=float)
    w = max(1, int(window_frames))
    valid = np.isfinite(x)
    c = np.cumsum(np.where(valid, x, 0.0), axis=-1)
    n = np.cumsum(valid, axis=-1)
    pad = [(0, 0)] * (x.ndim - 1) + [(1, 0)]
    c, n = np.pad(c, pad), np.pad(n, pad)
    T = x.shape[-1]
    lo = np.clip(np.arange(T) - w // 2, 0, T)
    hi = np.clip(np.arange(T) - w // 2 + w, 0, T)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (c[..., hi] - c[..., lo]) / (n[..., hi] - n[..., lo])


def settling_time(rms, ideal, time, t_jump, window=0.05, tolerance=0.05):
    """Seconds after ``t_jump`` until ``smooth(rms) <= (1 + tolerance) smooth(ideal)`` for good.

    Parameters
    ----------
    rms, ideal : ndarray (..., T)
        Residual RMS of the predictor and of the ideal (e.g. ensemble means), rad.
    time : ndarray (T,)
        Frame times, s.
    t_jump : float
        Time of the wind change, s.
    window : float
        Smoothing window, s.
    tolerance : float
        Allowed relative excess.

    Returns
    -------
    ndarray (...)
        Settling time in s; +inf if the condition fails at the last frame.
    """
    time = np.asarray(time, dtype=float)
    dt = float(np.median(np.diff(time))) if time.size > 1 else 1.0
    w = int(round(window / dt))
    a, b = smooth(rms, w), smooth(ideal, w)
    after = time >= t_jump
    bad = ~(a <= (1.0 + tolerance) * b) & after  # NaN counts as not settled
    # last bad frame after the jump; settled from the next frame on
    idx = np.where(bad, np.arange(time.size), -1).max(axis=-1)
    if not after.any():
        return np.full(idx.shape, np.nan)[()]
    out = np.where(idx < 0, 0.0,
                   np.where(idx >= time.size - 1, np.inf,
                            time[np.minimum(idx + 1, time.size - 1)] - t_jump))
    return np.maximum(out, 0.0)[()]


def regret(rms, ideal, time, window=None):
    """∫ (rms² − ideal²) dt over ``window`` (s, inclusive), rad² s; NaN frames are skipped."""
    time = np.asarray(time, dtype=float)
    dt = float(np.median(np.diff(time))) if time.size > 1 else 1.0
    sel = np.ones(time.size, bool) if window is None else (time >= window[0]) & (time <= window[1])
    excess = np.asarray(rms, float) ** 2 - np.asarray(ideal, float) ** 2
    return np.nansum(np.where(sel, excess, np.nan), axis=-1) * dt


def tracking_metrics(residual_rms: xr.DataArray, ideal: str, t_jump=None, window=None,
                     smoothing=0.05, tolerance=0.05) -> xr.Dataset:
    """Settling time and regret of every predictor against ``ideal``.

    Parameters
    ----------
    residual_rms : DataArray (..., predictor, realisation, time)
    ideal : str
        Name of the reference predictor.
    t_jump : float, optional
        Time of the jump; without it the settling time is NaN.
    window : (float, float), optional
        Regret window in s (default the whole run).

    Returns
    -------
    Dataset
        ``settling_time`` (..., predictor) in s, with ``settling_time_sem`` and
        ``settling_time_ci`` (..., predictor, ci_bound) from a paired bootstrap over
        realisations when ``t_jump`` is given; ``regret`` (..., predictor, realisation) in
        rad² s with ``regret_mean``, ``regret_mean_sem`` and the Student-t ``regret_mean_ci``; CF
        attributes.
    """

    residual_rms = residual_rms.transpose(..., "predictor", "realisation", "time")
    ref = residual_rms.sel(predictor=ideal)
    time = residual_rms["time"].values
    reg = xr.apply_ufunc(regret, residual_rms, ref, kwargs={"time": time, "window": window},
                         input_core_dims=[["time"], ["time"]])
    mean = residual_rms.mean("realisation")
    pdims = mean.dims[:-1]
    ci = ("ci_bound",)
    out = {}
    if t_jump is None:
        settle = xr.full_like(mean.isel(time=0, drop=True), np.nan)
    else:
        settle = xr.apply_ufunc(settling_time, mean, ref.mean("realisation"),
                                kwargs={"time": time, "t_jump": float(t_jump),
                                        "window": smoothing, "tolerance": tolerance},
                                input_core_dims=[["time"], ["time"]])
        ip = list(residual_rms["predictor"].values).index(ideal)

        def stat(x):  # x (B, ..., predictor, realisation, time)
            m = x.mean(axis=-2)
            return settling_time(m, m[..., ip:ip + 1, :], time, float(t_jump), smoothing,
                                 tolerance)

        se, lo, hi = bootstrap_interval(stat, residual_rms.values, axis=-2, batch=10)
        out["settling_time_sem"] = xr.Variable(pdims, se, {
            "units": "s", "long_name": "standard error of settling_time",
            "method": METHOD_BOOTSTRAP})
        out["settling_time_ci"] = xr.Variable(pdims + ci, np.stack([lo, hi], -1), {
            "units": "s", "long_name": "95% confidence interval of settling_time (inf: "
            "never settles)", "method": METHOD_BOOTSTRAP})
    settle.attrs = {"units": "s", "long_name": "settling time after the wind jump",
                    "description": f"until the {smoothing * 1e3:g} ms centred moving average of "
                                   f"the ensemble-mean RMS stays within {tolerance:.0%} of the "
                                   f"'{ideal}' predictor's; inf: never"}
    reg.attrs = {"units": "rad2 s", "long_name": "regret: integrated excess residual variance "
                 f"over '{ideal}', per realisation"}
    m, se, lo, hi = mean_interval(reg.values)
    out["regret_mean"] = xr.Variable(pdims, m, {
        "units": "rad2 s", "long_name": "regret, mean over realisations"})
    out["regret_mean_sem"] = xr.Variable(pdims, se, {
        "units": "rad2 s", "long_name": "standard error of regret_mean", "method": METHOD_MEAN})
    out["regret_mean_ci"] = xr.Variable(pdims + ci, np.stack([lo, hi], -1), {
        "units": "rad2 s", "long_name": "95% confidence interval of regret_mean",
        "method": METHOD_MEAN})
    return xr.Dataset({"settling_time": settle, "regret": reg, **out})
