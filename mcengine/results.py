"""Results: chunks → one labelled, CF-annotated xarray Dataset; summaries; netCDF I/O.

Dimensions: the sweep axes (e.g. ``night``, ``L0``, in case order), ``predictor``,
``realisation`` and ``time`` (s, frame index / loop rate). Variables:

``residual_rms`` (sweeps…, predictor, realisation, time), rad
    Piston-removed RMS over the valid points of φ(t) − ŷ(t); NaN for the first ``delay``
    frames (no prediction exists yet).
``wind_speed`` (sweeps…, realisation, time), m/s
    The speed the predictors are given: with ``atmosphere.layers``, layer 0's.
``layer_wind_speed``, ``layer_wind_direction`` (sweeps…, layer, realisation, time), m/s and
    degrees; ``layer_outer_scale`` (sweeps…, layer), m
    Layered runs only: every layer's simulated wind (``layer`` coordinates ``layer_fraction``,
    the Cn² fractions).
``noise_rms`` (sweeps…), rad — the per-point measurement-noise RMS used.
``fried_parameter`` (sweeps…, realisation, time), m
    With ``atmosphere.r0_model`` only: each realisation's r0(t) at ``r0_wavelength``, every
    frame (the phase of frame t is the constant-r0 phase times (r0(t)/r0)^(−5/6)).
``rms_mean``, ``rms_std``, ``rms_sem`` (sweeps…, predictor, time), rad
    Per frame: mean across realisations, the standard deviation (ddof = 1: the spread of
    single realisations, the figures' band) and the standard error of the mean.
``wind_speed_mean``, ``wind_speed_std`` (sweeps…, time), m/s
``rms_window_realisation`` (sweeps…, predictor, realisation), rad
    Time mean over the analysis window, per realisation: what every interval starts from.
``rms_window_mean`` (+ ``_sem``, ``_ci``), ``band_window_mean`` (sweeps…, predictor), rad
    Mean over realisations of the above, with its standard error and Student-t 95 %
    interval; the time mean of ``rms_std``.
``ratio_to_ideal`` (+ ``_sem``, ``_ci``) (sweeps…, predictor), 1
    ``rms_window_mean`` over the reference's (``analysis.reference``, default the first
    predictor of kind ``ideal``): the paper's Table 2; delta-method standard error and
    Fieller's paired interval. Present only with a reference, as are ``settling_time``
    (+ ``_sem``, ``_ci``, bootstrap; s) and ``regret`` (per realisation) with
    ``regret_mean`` (+ ``_sem``, ``_ci``), rad² s (:mod:`mcengine.metrics`).

``halo`` (sweeps…, predictor, halo_y, halo_x), 1; ``contrast``, ``contrast_along``,
    ``contrast_across`` (+ ``_sem``, ``_ci``, and ``_realisation`` per realisation) and
    ``contrast_gain`` (+ ``_sem``, ``_ci``) (sweeps…, predictor, separation), 1
    With ``outputs.contrast`` only: each predictor's perfect-coronagraph halo in units of the
    PSF peak, averaged over the selected frames of the analysis window per realisation
    (``halo``: then over realisations), its means in annuli of 1 λ/D and in wedges along and
    across the wind, and the reference's contrast over each predictor's (paired ratio,
    Fieller interval); ``halo_x``, ``halo_y`` and ``separation`` are in λ/D
    (:mod:`mcengine.contrast`).

Every ``_ci`` variable has a last dimension ``ci_bound`` = (0.025, 0.975) and a ``method``
attribute; :mod:`mcengine.stats` computes them. On file, strings are char arrays, integers
int32, and ``time`` carries CF time units with a nominal reference date
(:func:`cf_file_view`); :func:`open_dataset` gives seconds back.

The analysis window and the reference predictor come from the run plan
(:func:`mcengine.plan.analysis_window`, :func:`mcengine.plan.reference_predictor`); both are in
the attributes, and :func:`summarise` reads them from there.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import warnings
from importlib import metadata

import numpy as np
import xarray as xr
import yaml

from ._threads import AUTO
from .contrast import WEDGE_HALF_WIDTH, halo_axis, profiles, separations
from .errors import InputError
from .metrics import tracking_metrics
from .predictors.statistics import statistics_source
from .registry import plugin_search_dir
from .records import (COEFFICIENTS, FRIED_PARAMETER, LAYER_WIND_DIRECTION, LAYER_WIND_SPEED,
                      PREDICTOR_EXTRA, PROBE_MEASUREMENT, PROBE_PHASE, RESIDUAL_RMS,
                      WIND_SPEED)
from .stats import LEVEL, METHOD_MEAN, METHOD_RATIO, mean_interval, ratio_interval
from .wind.direction import direction_model, start_direction
from .wind.series import speed_model

__all__ = ["assemble", "summarise", "write_dataset", "open_dataset",
           "PAPER_TABLE2", "versions", "git_commit", "default_file_mode",
           "write_netcdf", "cf_file_view", "TIME_UNITS_ON_FILE"]

#: The paper's Table 2: predictor → {(night, L0): ratio to the ideal s3t5}.
PAPER_TABLE2 = {
    "classical": dict(zip([("2007-06-15", 24.0), ("2007-06-15", 80.0), ("2008-05-09", 24.0),
                           ("2008-05-09", 80.0), ("2006-11-22", 24.0), ("2006-11-22", 80.0)],
                          [1.42, 1.40, 1.96, 1.59, 1.19, 1.49])),
    "batch": dict(zip([("2007-06-15", 24.0), ("2007-06-15", 80.0), ("2008-05-09", 24.0),
                       ("2008-05-09", 80.0), ("2006-11-22", 24.0), ("2006-11-22", 80.0)],
                      [1.21, 1.19, 1.83, 1.55, 1.59, 1.77])),
    "forgetting": dict(zip([("2007-06-15", 24.0), ("2007-06-15", 80.0), ("2008-05-09", 24.0),
                            ("2008-05-09", 80.0), ("2006-11-22", 24.0), ("2006-11-22", 80.0)],
                           [1.08, 1.13, 1.47, 1.35, 1.04, 1.36])),
}

# Units and long names of sweepable keys (by their last path element).
_SWEEP_META = {
    "L0": ("m", "outer scale"),
    "r0": ("m", "Fried parameter at r0_wavelength"),
    "noise_ratio": ("1", "noise variance over the reference variance"),
    "speed": ("m s-1", "wind speed"),
    "v1": ("m s-1", "wind speed after the jump"),
    "mean": ("m s-1", "mean wind speed"),
    "std": ("m s-1", "wind-speed standard deviation"),
    "night": ("1", "night preset (synthetic ARTFIMA stand-in)"),
    "forgetting": ("1", "RLS forgetting factor"),
    "timescale": ("s", "boiling correlation time T of the Fourier modes at the reference "
                  "wavenumber (inf: frozen modes)"),
}


def versions() -> dict:
    """Versions of mcengine and the packages that decide the numbers."""

    out = {}
    for mod in ("mcengine", "torch", "numpy", "scipy", "xarray", "netCDF4", "hcipy", "dask"):
        try:
            # An imported module knows its version; asking the installed metadata instead
            # avoids importing hcipy (seconds) just to read a string.
            loaded = sys.modules.get(mod)
            out[mod] = str(loaded.__version__ if loaded is not None
                           else metadata.version(mod))
        except Exception:  # noqa: BLE001 - a missing optional package is just not listed
            pass
    return out


def git_commit() -> str:
    """The source tree's git commit (with ``-dirty`` when modified), or 'unknown'."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except Exception:  # noqa: BLE001 - not a checkout, or no git
        return "unknown"


def _sweep_coord(sweep):
    units, long = _SWEEP_META.get(sweep.path[-1], ("1", sweep.name))
    values = list(sweep.values)
    if all(isinstance(v, str) for v in values):
        data = np.asarray(values, dtype=object)
    else:
        data = np.asarray(values, dtype=float)
    attrs = {"long_name": long} if data.dtype == object else {"units": units, "long_name": long}
    return xr.Variable(sweep.name, data, attrs)


def _threads_attrs(threads) -> dict:
    """``threads`` and ``threads_rule``: a fixed count as given; ``auto`` as such."""
    if threads == AUTO:
        return {"threads": AUTO, "threads_rule": "auto: at most the free cores, followed during "
                "the run (run.log says how the realisation-frames were shared)"}
    return {"threads": int(threads), "threads_rule": "runtime.threads"}


def _table_statistics(cfg) -> str:
    """Where the ideal/scheduled/analytic covariances came from (atmosphere.statistics)."""

    a = cfg.atmosphere
    if statistics_source(a, plugin_search_dir(cfg.source)) == "theory":
        return "von Karman theory (analytic covariances)"
    return (f"measured on the {a.backend} generator: structure function at "
            f"{a.statistics_step:g} m/s steps, {a.statistics_frames} frames x "
            f"{a.statistics_realisations} realisations per speed")


def assemble(plan, parts: dict) -> xr.Dataset:
    """Build the results dataset from finished chunks.

    Parameters
    ----------
    plan : mcengine.plan.RunPlan
        The run plan: the experiment (sweeps kept), its cases' snapshot frames, the analysis
        window, the reference predictor and the fingerprint.
    parts : dict
        ``{(case index, realisation tuple): arrays}`` as :func:`mcengine.engine.run_chunk`
        returns them; every chunk of the plan must be present.

    Returns
    -------
    xarray.Dataset
        See the module docstring.
    """
    cfg = plan.config
    shape = tuple(len(s.values) for s in cfg.sweeps)
    sdims = tuple(cfg.dims)
    g = _gather(cfg, parts, int(np.prod(shape)) if shape else 1)
    rate = float(cfg.system.loop_rate)

    def shaped(x):
        return x.reshape(shape + x.shape[1:])

    coords = _axes(cfg, g["T"], rate)
    data = {
        RESIDUAL_RMS.variable(): xr.Variable(sdims + RESIDUAL_RMS.dims, shaped(g["rms"]), {
            "units": RESIDUAL_RMS.units, "long_name": RESIDUAL_RMS.long_name,
            "comment": "piston-removed RMS over the valid points of the phase minus the "
                       "prediction made delay frames earlier"}),
        WIND_SPEED.variable(): xr.Variable(sdims + WIND_SPEED.dims, shaped(g["wind"]), {
            "units": WIND_SPEED.units,
            "long_name": WIND_SPEED.long_name if not cfg.atmosphere.layers else
            "wind speed of layer 0 (the speed the predictors are given; every layer's is "
            "layer_wind_speed)"}),
        "noise_rms": xr.Variable(sdims, shaped(g["noise"]), {
            "units": "rad", "long_name": "per-point measurement-noise RMS"}),
        "statistics_max_relative_se": xr.Variable(sdims, shaped(g["stat_se"]), {
            "units": "1", "long_name": "largest relative standard error of the generator "
            "structure function the ideal/scheduled/analytic tables were built from (0: "
            "von Karman theory)"}),
    }
    if g["seeing"] is not None:
        data[FRIED_PARAMETER.variable()] = xr.Variable(
            sdims + FRIED_PARAMETER.dims, shaped(g["seeing"]),
            {"units": FRIED_PARAMETER.units, "long_name": FRIED_PARAMETER.long_name})
    for e, arr in g["extras"].items():
        data[PREDICTOR_EXTRA.variable(e)] = xr.Variable(
            sdims + PREDICTOR_EXTRA.dims, shaped(arr),
            {"units": PREDICTOR_EXTRA.units,
             "long_name": PREDICTOR_EXTRA.long_name.format(member=e)})
    if g["layers"]:
        _layer_variables(plan, g["layers"], sdims, shaped, coords, data)
    if g["probe"]:
        _probe_variables(cfg, g["probe"], sdims, shaped, coords, data)
    if g["halo"] is not None:
        _contrast_variables(plan, g["halo"], sdims, shaped, coords, data)
    if g["coefs"]:
        times = [f / rate for f in plan.cases[0].snapshot_frames]
        _coefficient_variables(g["coefs"], times, sdims, shaped, coords, data)
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(_attributes(plan))
    return summarise(ds)


def _gather(cfg, parts, C):
    """The chunks' arrays placed into (case, ...) arrays: ``rms`` (C, P, R, T), ``wind``
    (C, R, T), ``seeing`` (C, R, T) or None, ``noise``, ``stat_se`` (C,), ``extras``
    {name: (C, P, R, T)}, ``layers`` {name: (C, L, R, T)}, ``halo`` (C, P, R, N, N) or None,
    ``probe`` {name: (C, R, T, probe, m, m)}, ``coefs`` {predictor: (C, snap, point, R,
    n_reg)} with ``_points``, and ``T``."""
    R = int(cfg.ensemble.realisations)
    # any chunking will do, as long as every realisation of every case is there
    have = {(case, r) for case, reals in parts for r in reals}
    missing = [(c, r) for c in range(C) for r in range(R) if (c, r) not in have]
    if missing:
        raise RuntimeError(f"assemble: {len(missing)} realisation(s) missing, e.g. (case, "
                           f"realisation) {missing[0]}")
    names = [p.name for p in cfg.predictors]
    P = len(names)
    T = next(iter(parts.values()))[RESIDUAL_RMS.key()].shape[-1]
    rms = np.full((C, P, R, T), np.nan)
    wind = np.full((C, R, T), np.nan)
    noise = np.full((C,), np.nan)
    stat_se = np.full((C,), np.nan)
    extra_names = sorted({PREDICTOR_EXTRA.member(k) for a in parts.values() for k in a
                          if PREDICTOR_EXTRA.member(k) is not None})
    extras = {e: np.full((C, P, R, T), np.nan) for e in extra_names}
    probe = {}
    coefs = {}
    layers = {}
    halo = seeing = None
    for (case, reals), a in parts.items():
        ri = np.asarray(reals)
        if "contrast_halo" in a:        # (P, r, N, N) -> (C, P, R, N, N)
            if halo is None:
                halo = np.full((C, P, R) + a["contrast_halo"].shape[2:], np.nan)
            halo[case][:, ri] = a["contrast_halo"]
        rms[case][:, ri] = a[RESIDUAL_RMS.key()]
        wind[case][ri] = a[WIND_SPEED.key()]
        noise[case] = float(a["noise_rms"])
        stat_se[case] = float(a.get("statistics_max_relative_se", 0.0))
        for e in extra_names:
            if PREDICTOR_EXTRA.key(e) in a:
                extras[e][case][:, ri] = a[PREDICTOR_EXTRA.key(e)]
        for key in (LAYER_WIND_SPEED.key(), LAYER_WIND_DIRECTION.key()):
            if key in a:        # (r, L, T) -> (C, L, R, T)
                layers.setdefault(key, np.full((C, a[key].shape[1], R, T), np.nan))
                layers[key][case][:, ri] = np.swapaxes(a[key], 0, 1)
        if FRIED_PARAMETER.key() in a:
            if seeing is None:
                seeing = np.full((C, R, T), np.nan)
            seeing[case][ri] = a[FRIED_PARAMETER.key()]
        for key in (PROBE_PHASE.key(), PROBE_MEASUREMENT.key()):
            if key in a:
                probe.setdefault(key, np.full((C, R) + a[key].shape[1:], np.nan))
                probe[key][case][ri] = a[key]
        for p in names:
            key = COEFFICIENTS.key(p)
            if key in a:
                c = a[key]  # (n_snapshot, n_point, r, n_reg)
                arr = coefs.setdefault(p, np.full((C,) + c.shape[:2] + (R,) + c.shape[3:],
                                                  np.nan))
                arr[case][:, :, ri] = c
                coefs.setdefault("_points", a["coefficient_points"])
    return {"rms": rms, "wind": wind, "noise": noise, "stat_se": stat_se, "extras": extras,
            "probe": probe, "coefs": coefs, "layers": layers, "halo": halo, "seeing": seeing,
            "T": T}


def _axes(cfg, T, rate) -> dict:
    """Coordinates of the sweep axes, predictors, realisations and time."""
    names = [p.name for p in cfg.predictors]
    coords = {s.name: _sweep_coord(s) for s in cfg.sweeps}
    coords["predictor"] = xr.Variable("predictor", np.asarray(names, dtype=object),
                                      {"long_name": "predictor name"})
    coords["predictor_kind"] = xr.Variable(
        "predictor", np.asarray([p.kind for p in cfg.predictors], dtype=object),
        {"long_name": "predictor kind"})
    coords["spatial_order"] = xr.Variable(
        "predictor", np.asarray([p.spatial for p in cfg.predictors], dtype=np.int32),
        {"units": "1", "long_name": "spatial order s (s x s neighbourhood)"})
    coords["temporal_order"] = xr.Variable(
        "predictor", np.asarray([p.temporal for p in cfg.predictors], dtype=np.int32),
        {"units": "1", "long_name": "temporal order Q (past frames)"})
    coords["realisation"] = xr.Variable(
        "realisation", np.arange(int(cfg.ensemble.realisations), dtype=np.int32),
        {"units": "1", "long_name": "realisation index"})
    coords["time"] = xr.Variable("time", np.arange(T) / rate,
                                 {"units": "s", "standard_name": "time", "axis": "T",
                                  "long_name": "time since run start"})
    return coords


def _layer_variables(plan, layers, sdims, shaped, coords, data) -> None:
    """The layer coordinates and every layer's simulated speed, direction and outer scale."""
    atm = plan.config.atmosphere
    L = len(atm.layers)
    coords["layer"] = xr.Variable("layer", np.arange(L, dtype=np.int32), {
        "units": "1", "long_name": "layer index (atmosphere.layers order)"})
    coords["layer_fraction"] = xr.Variable(
        "layer", np.asarray([l.fraction for l in atm.layers], dtype=float),
        {"units": "1", "long_name": "layer's fraction of Cn2"})
    # atmosphere.L0 may be swept: a layer without its own L0 follows it case by case
    outer = np.asarray([[c.config.atmosphere.L0 if l.L0 is None else l.L0
                         for l in c.config.atmosphere.layers] for c in plan.cases], float)
    data["layer_outer_scale"] = xr.Variable(sdims + ("layer",), shaped(outer), {
        "units": "m", "long_name": "layer's outer scale L0"})
    ld = sdims + ("layer", "realisation", "time")
    data["layer_wind_speed"] = xr.Variable(ld, shaped(layers["layer_wind_speed"]), {
        "units": "m s-1", "long_name": "layer's wind speed (the simulated frozen flow)"})
    data["layer_wind_direction"] = xr.Variable(ld, shaped(layers["layer_wind_direction"]), {
        "units": "degree", "long_name": "direction the layer's wind moves toward (0 along "
        "+column, 90 along +row)"})


def _contrast_variables(plan, halo, sdims, shaped, coords, data) -> None:
    """The halo's coordinates, its realisation mean and its per-realisation profiles
    (``contrast_realisation`` and the wedges'); :func:`summarise` adds the intervals."""
    cfg = plan.config
    con, n = cfg.outputs.contrast, int(cfg.system.n)
    pad = int(con["pad"])
    lo, hi = con["separation"]
    seps = separations(n, lo, hi)
    theta = float(cfg.atmosphere.wind_direction)
    x = halo_axis(n, pad)
    for ax, what in (("halo_x", "along +x (columns; the wind direction 0 deg)"),
                     ("halo_y", "along +y (rows)")):
        coords[ax] = xr.Variable(ax, x, {"units": "1", "long_name": f"focal-plane "
                                         f"separation {what} in units of lambda/D"})
    coords["separation"] = xr.Variable("separation", seps, {
        "units": "1", "long_name": "angular separation in units of lambda/D (centre of an "
        "annulus 1 lambda/D wide)"})
    every = int(con["every"])
    how = (f"perfect coronagraph, E = P (exp(i e) - <exp(i e)>_P), zero-padded {pad}x, "
           f"in units of the non-coronagraphic PSF peak; every {every}-th frame of the "
           f"analysis window")
    with warnings.catch_warnings():     # a case with no selected frame is NaN throughout
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(halo, axis=2)
    data["halo"] = xr.Variable(sdims + ("predictor", "halo_y", "halo_x"), shaped(mean), {
        "units": "1", "long_name": "coronagraphic halo of the residual, mean over frames "
        "and realisations", "comment": how})
    prof = profiles(halo, n, pad, seps, wind_direction=theta)
    wedge = (f"wedges within {WEDGE_HALF_WIDTH:g} deg of the wind axis (both signs; "
             f"direction {theta:g} deg)")
    for key, where in (("contrast", "annulus"), ("contrast_along", wedge),
                       ("contrast_across", wedge.replace("the wind axis",
                                                          "the axis across the wind"))):
        data[f"{key}_realisation"] = xr.Variable(
            sdims + ("predictor", "realisation", "separation"), shaped(prof[key]), {
                "units": "1", "long_name": f"raw contrast, mean of the halo over the "
                f"{where}, per realisation", "comment": how})


def _contrast_summary(ds) -> None:
    """``contrast*`` means with intervals over realisations and ``contrast_gain``: the
    reference's contrast over each predictor's, paired by realisation."""
    for key in ("contrast", "contrast_along", "contrast_across"):
        per = ds[f"{key}_realisation"].transpose(..., "separation", "realisation")
        dims = per.dims[:-1]
        m, se, lo, hi = mean_interval(per.values)
        for k, v in _interval_vars(key, dims, m, se, lo, hi, "1",
                                   per.attrs["long_name"].replace("per realisation",
                                                                  "mean over realisations"),
                                   METHOD_MEAN).items():
            ds[k] = v
    ref = ds.attrs.get("reference_predictor") or ""
    if ref and ref in list(ds["predictor"].values):
        per = ds["contrast_realisation"].transpose(..., "separation", "realisation")
        r, se, lo, hi = ratio_interval(per.sel(predictor=ref).values[..., None, :, :],
                                       per.values)
        for k, v in _interval_vars(
                "contrast_gain", per.dims[:-1], r, se, lo, hi, "1",
                f"contrast gain: the annulus contrast of '{ref}' over the predictor's "
                "(ratio of the means over realisations; > 1: darker than the reference)",
                METHOD_RATIO).items():
            ds[k] = v


def _probe_variables(cfg, probe, sdims, shaped, coords, data) -> None:
    """The probe coordinates and the phase and measurement around each probe point."""
    half = next(iter(probe.values())).shape[-1] // 2
    probes = cfg.outputs.probes
    coords["probe"] = xr.Variable("probe", np.arange(len(probes), dtype=np.int32), {
        "units": "1", "long_name": "probe index (outputs.probes order)"})
    coords["probe_row"] = xr.Variable("probe", np.asarray([p[0] for p in probes],
                                                          dtype=np.int32), {
        "units": "1", "long_name": "probe point row index"})
    coords["probe_column"] = xr.Variable("probe", np.asarray([p[1] for p in probes],
                                                             dtype=np.int32), {
        "units": "1", "long_name": "probe point column index"})
    offsets = np.arange(-half, half + 1, dtype=np.int32)
    coords["offset_row"] = xr.Variable("offset_row", offsets, {
        "units": "1", "long_name": "row offset from the probe point"})
    coords["offset_column"] = xr.Variable("offset_column", offsets, {
        "units": "1", "long_name": "column offset from the probe point"})
    pd = sdims + ("realisation", "time", "probe", "offset_row", "offset_column")
    for key, long in (("probe_phase", "true phase around the probe point"),
                      ("probe_measurement", "measurement (phase + noise) around the "
                                            "probe point")):
        data[key] = xr.Variable(pd, shaped(probe[key]), {"units": "rad", "long_name": long})


def _coefficient_variables(coefs, times, sdims, shaped, coords, data) -> None:
    """The snapshot and point coordinates and each predictor's coefficient snapshots."""
    coefs = dict(coefs)
    pts = coefs.pop("_points")
    coords["snapshot"] = xr.Variable("snapshot", np.asarray(times, dtype=float), {
        "units": "s", "long_name": "time of the coefficient snapshot"})
    coords["point"] = xr.Variable("point", np.arange(len(pts), dtype=np.int32), {
        "units": "1", "long_name": "index of the predicted point whose coefficients are kept"})
    coords["point_row"] = xr.Variable("point", pts[:, 0].astype(np.int32), {
        "units": "1", "long_name": "row index of the predicted point"})
    coords["point_column"] = xr.Variable("point", pts[:, 1].astype(np.int32), {
        "units": "1", "long_name": "column index of the predicted point"})
    for p, arr in coefs.items():
        rdim = f"regressor_{p}"
        data[COEFFICIENTS.variable(p)] = xr.Variable(
            sdims + ("snapshot", "point", "realisation", rdim), shaped(arr), {
                "units": "1", "long_name": f"prediction coefficients of '{p}' "
                "(regressors ordered lag-major, then row-major in the s x s neighbourhood)"})
        coords[rdim] = xr.Variable(rdim, np.arange(arr.shape[-1], dtype=np.int32), {
            "units": "1", "long_name": f"regressor index of '{p}'"})


def _attributes(plan) -> dict:
    """The dataset's global attributes: provenance, configuration, conventions, window."""
    cfg = plan.config
    s = cfg.system
    a, b, rule = plan.window
    if s.noise_rms is not None:
        noise = f"noise_rms = {s.noise_rms} rad (absolute)"
    else:
        what = ("C(0), the point variance" if s.noise_reference == "point"
                else "piston-removed variance over the valid points")
        noise = f"noise_ratio x {s.noise_reference} variance ({what})"
    attrs = {
        "title": f"mcengine experiment '{cfg.name}'",
        # Deterministic on purpose (a resumed run must give the identical file); the wall
        # times are in run.json and run.log.
        "history": f"mcengine {versions().get('mcengine', '?')}: mcengine run of experiment "
                   f"'{cfg.name}' (config fingerprint {plan.fingerprint})",
        "source": "mcengine Monte-Carlo simulation",
        "description": cfg.description,
        "Conventions": "CF-1.8",
        "experiment": cfg.name,
        "config": cfg.to_yaml(),
        "config_fingerprint": plan.fingerprint,
        "seed": int(cfg.ensemble.seed),
        "versions": json.dumps(versions(), sort_keys=True),
        "git_commit": git_commit(),
        "noise_reference": noise,
        "noise_reference_kind": "absolute" if s.noise_rms is not None else s.noise_reference,
        "table_statistics": _table_statistics(cfg),
        "delay_frames": int(s.delay),
        "loop_rate_hz": float(s.loop_rate),
        "first_frames": "the first delay frames have no prediction: residual_rms is NaN",
        "analysis_window_start_s": float(a),
        "analysis_window_end_s": float(b),
        "analysis_window_rule": rule,
        "reference_predictor": plan.reference or "",
        "smoke": int(bool(cfg.runtime.smoke)),
        "wind_note": _wind_note(cfg),
        # the numbers do not depend on it; an auto run's counts follow the host's load, which
        # is not the dataset's business (run.log says how the frames were shared), so a
        # resumed or repeated run gives an identical dataset
        **_threads_attrs(cfg.runtime.threads),
    }
    if not cfg.atmosphere.layers:
        attrs.update(speed_model(cfg.wind).attrs(cfg.wind))
    m = cfg.atmosphere.r0_model
    if m is not None:       # only then: constant-r0 datasets keep their attributes
        attrs["seeing_note"] = (
            f"r0(t) log-normal (atmosphere.r0_model): median atmosphere.r0, spread "
            f"{m['spread']:g} of ln r0, timescale {m['timescale']:g} s (fried_parameter); "
            f"the noise and the ideal/scheduled/analytic designs are at the median r0")
    return attrs


def _wind_phrase(wind, default_direction) -> str:
    """A wind section in a few words: its speed model and its direction path."""

    th = start_direction(wind, default_direction)
    speed = speed_model(wind).describe(wind)
    where = direction_model(wind).describe(wind, th)
    return f"{speed}, {where}"


def _wind_note(cfg) -> str:
    """What the dataset's wind was: the model, or every layer's wind in a layered run."""
    a = cfg.atmosphere
    if a.layers:
        def outer(l):
            if l.L0 is not None:
                return f"{l.L0:g} m"
            return "atmosphere.L0" if isinstance(a.L0, tuple) else f"{a.L0:g} m"
        each = "; ".join(
            f"layer {i} ({l.fraction:g} of Cn2, L0 {outer(l)}): "
            f"{_wind_phrase(l.wind, a.wind_direction)}" for i, l in enumerate(a.layers))
        return (f"{len(a.layers)} frozen-flow layer(s) - {each}; wind_speed is layer 0's (the "
                f"speed the predictors are given), layer_wind_speed and layer_wind_direction "
                f"hold every layer's")
    return speed_model(cfg.wind).note(cfg.wind)


def _ci_coord():
    return xr.Variable("ci_bound", np.round([(1 - LEVEL) / 2, (1 + LEVEL) / 2], 9), {
        "units": "1", "long_name": "cumulative probability of the confidence bound "
        f"(two-sided {LEVEL:.0%} interval: lower, upper)"})


def _interval_vars(name, dims, est, sem, lo, hi, units, long, method, est_long=None):
    """``name``, ``name_sem`` and ``name_ci`` (dims + ci_bound) as xarray Variables."""
    out = {}
    if est is not None:
        out[name] = xr.Variable(dims, est, {"units": units, "long_name": est_long or long})
    out[f"{name}_sem"] = xr.Variable(dims, sem, {
        "units": units, "long_name": f"standard error of {name} across realisations",
        "method": method})
    out[f"{name}_ci"] = xr.Variable(dims + ("ci_bound",), np.stack([lo, hi], axis=-1), {
        "units": units, "long_name": f"{LEVEL:.0%} confidence interval of {name}",
        "method": method})
    return out


def summarise(ds: xr.Dataset) -> xr.Dataset:
    """Add (or recompute) the summary variables from ``residual_rms`` and ``wind_speed``.

    Uses the attributes ``analysis_window_start_s``/``_end_s`` and ``reference_predictor``.
    Every statistic over realisations comes with its standard error (``_sem``) and 95 %
    interval (``_ci``, last dimension ``ci_bound``), computed by :mod:`mcengine.stats`; the
    variable's ``method`` attribute says how.
    """
    ds = ds.copy()
    rms = ds["residual_rms"]
    n_real = rms.count("realisation")
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = rms.mean("realisation", skipna=True)
        std = rms.std("realisation", skipna=True, ddof=1)
        sem = std / np.sqrt(n_real)
    ds["rms_mean"] = mean.assign_attrs(units="rad", long_name="mean residual RMS",
                                       comment="mean over realisations of residual_rms")
    ds["rms_std"] = std.assign_attrs(
        units="rad", long_name="residual RMS, standard deviation across realisations "
        "(ddof=1): the spread of single realisations")
    ds["rms_sem"] = sem.assign_attrs(
        units="rad", long_name="residual RMS, standard error of rms_mean (rms_std / sqrt(n))")
    with np.errstate(invalid="ignore"):
        ds["wind_speed_mean"] = ds["wind_speed"].mean("realisation").assign_attrs(
            units="m s-1", long_name="wind speed, mean over realisations")
        ds["wind_speed_std"] = ds["wind_speed"].std("realisation", ddof=1).assign_attrs(
            units="m s-1", long_name="wind speed, standard deviation across realisations "
            "(ddof=1)")
    a = ds.attrs.get("analysis_window_start_s", 0.0)
    b = ds.attrs.get("analysis_window_end_s", float(ds["time"].max()) + 1.0)
    sel = (ds["time"] >= a - 1e-12) & (ds["time"] <= b + 1e-12)
    win = f"time: mean (over the analysis window, {a:g} s to {b:g} s)"
    per = rms.where(sel).mean("time", skipna=True)
    ds["rms_window_realisation"] = per.assign_attrs(
        units="rad", long_name="time mean of residual_rms over the analysis window, per "
        "realisation", cell_methods=win)
    pdims = per.dims[:-1]
    assert per.dims[-1] == "realisation"
    ds = ds.assign_coords(ci_bound=_ci_coord())
    m, se, lo, hi = mean_interval(per.values)
    for k, v in _interval_vars("rms_window_mean", pdims, m, se, lo, hi, "rad",
                               "time-mean residual RMS over the analysis window, mean over "
                               "realisations", METHOD_MEAN).items():
        ds[k] = v
    ds["band_window_mean"] = std.where(sel).mean("time", skipna=True).assign_attrs(
        units="rad", long_name="time mean of rms_std over the analysis window",
        cell_methods=win)
    ref = ds.attrs.get("reference_predictor") or ""
    if ref and ref in list(ds["predictor"].values):
        x = per.values
        y = per.sel(predictor=ref).values[..., None, :]
        r, se, lo, hi = ratio_interval(x, y)
        for k, v in _interval_vars(
                "ratio_to_ideal", pdims, r, se, lo, hi, "1",
                f"time-mean RMS over the analysis window divided by that of '{ref}', "
                "ratio of the means over realisations (paper Table 2)",
                METHOD_RATIO).items():
            ds[k] = v

        t_jump = ds.attrs.get("wind_jump_time_s")
        if t_jump is None and ds.attrs.get("config"):
            wind = (yaml.safe_load(ds.attrs["config"]) or {}).get("wind", {})
            if "model" in wind:          # datasets written before the attribute existed
                t_jump = speed_model(wind).attrs(wind).get("wind_jump_time_s")
            if t_jump is not None:
                ds.attrs["wind_jump_time_s"] = t_jump
        # settling needs the run after the jump; regret is over the analysis window
        track = tracking_metrics(rms, ref, t_jump=t_jump, window=(a, b))
        for k in track.data_vars:
            ds[k] = track[k]
    if "contrast_realisation" in ds:
        _contrast_summary(ds)
    return ds


def _encoding(ds):
    """netCDF encoding that the CF checker accepts: strings as char arrays (a string-valued
    coordinate is then a CF label variable, and xarray reads it back as strings), no int64,
    no _FillValue on coordinates."""
    enc = {}
    for name, var in ds.variables.items():
        e = {}
        if var.dtype.kind == "f":
            if var.ndim and name not in ds.coords:
                e.update(zlib=True, complevel=1)
            if name in ds.coords:
                e["_FillValue"] = None
        elif var.dtype == object or var.dtype.kind == "U":
            e["dtype"] = "S1"
        elif var.dtype.kind in "iu" and var.dtype.itemsize == 8:
            e["dtype"] = "int32"
        if name in ds.coords and var.dtype.kind in "iu":
            e["_FillValue"] = None
        enc[name] = e
    return enc


#: global attribute written as the last step of :func:`write_netcdf`
COMPLETE_ATTR = "mcengine_complete"


def default_file_mode() -> int:
    """``0o666`` less the process umask: the mode ``open()`` would give a new file
    (``tempfile.mkstemp`` creates 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


#: CF wants a reference date in a time coordinate's units; ours count from the run's start.
TIME_UNITS_ON_FILE = "seconds since 1970-01-01 00:00:00"
_TIME_NOTE = ("the time coordinates count seconds from the start of the run; the reference "
              "date in their units on file is nominal (CF asks for one); "
              "mcengine.open_dataset reads them back as plain seconds")


def cf_file_view(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` as it goes on file: time coordinates (standard_name ``time``, units ``s``)
    get the units :data:`TIME_UNITS_ON_FILE`; :func:`open_dataset` undoes it."""
    out = ds.copy()
    for name in out.coords:
        v = out[name]
        if v.attrs.get("standard_name") == "time" and v.attrs.get("units") == "s":
            out[name].attrs["units"] = TIME_UNITS_ON_FILE
            out.attrs["time_coordinates"] = _TIME_NOTE
    return out


def _from_file_view(ds: xr.Dataset) -> xr.Dataset:
    if ds.attrs.pop("time_coordinates", None) is None:
        return ds
    for name in ds.coords:
        if ds[name].attrs.get("units") == TIME_UNITS_ON_FILE:
            ds[name].attrs["units"] = "s"
    return ds


def write_netcdf(ds: xr.Dataset, path: str) -> str:
    """Write ``ds`` to netCDF-4 complete or not at all, and CF-1.8 clean.

    A temporary file in the same folder (see :func:`cf_file_view`, ``_encoding``) gets the
    data, then, as its last write step, the global attribute ``mcengine_complete``; it is
    given the mode a new file gets under the user's umask and only then renamed to ``path``
    (``os.replace``). A reader never sees a half-written file under ``path``, and a file
    without the attribute (an interrupted temporary, a copy cut short) is refused by
    :func:`open_dataset`.
    """
    import netCDF4

    folder = os.path.dirname(os.path.abspath(path))
    ds = ds.copy()
    ds.attrs.pop(COMPLETE_ATTR, None)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".nc", dir=folder)
    os.close(fd)
    try:
        view = cf_file_view(ds)
        view.to_netcdf(tmp, engine="netcdf4", encoding=_encoding(view))
        with netCDF4.Dataset(tmp, "a") as nc:
            nc.setncattr(COMPLETE_ATTR, 1)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_dataset(ds: xr.Dataset, path: str) -> str:
    """Write a results dataset (see :func:`write_netcdf`)."""
    return write_netcdf(ds, path)


def open_dataset(path: str) -> xr.Dataset:
    """Open a results file fully into memory (the file is closed again); times in s.

    Raises
    ------
    InputError
        The file is not a complete dataset written by :func:`write_dataset` (no
        ``mcengine_complete`` attribute).
    """
    with xr.open_dataset(path, engine="netcdf4", decode_times=False) as ds:
        if COMPLETE_ATTR not in ds.attrs:
            raise InputError(f"{path}: not a complete mcengine dataset (it lacks the "
                             f"'{COMPLETE_ATTR}' mark that the last write step sets: the "
                             f"write was interrupted, or mcengine did not write it)")
        ds = ds.load()
    ds.attrs.pop(COMPLETE_ATTR)
    return _from_file_view(ds)
