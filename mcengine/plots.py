"""Figures and the summary table, all rebuilt from a results dataset alone.

* ``rms_time.png`` — residual RMS against time per predictor (mean, ±1 standard deviation
  across realisations), its ratio to the reference (zoomed) and the wind speed, one cell per
  case (the paper's Figs. 5–8);
* ``coefficients.png`` — coefficient maps of the newest frame's s × s taps for every
  predictor at each snapshot, averaged over realisations (Fig. 4, left);
* ``wind_psd.png`` — the simulated wind-speed PSD beside the ARTFIMA model's PSD (Fig. 3), when
  ``outputs.wind_psd`` is set;
* ``turbulence_<case>.png`` — simulated vs theoretical structure functions, when
  ``outputs.turbulence`` is set (``experiments/validation/turbulence.yaml``);
* ``contrast.png``, ``halos.png``, ``contrast_gain.png`` — raw contrast against separation per
  predictor with 95 % bands, the 2-D halos side by side on one log scale, and the contrast
  gains over the reference with bands, when ``outputs.contrast`` is set;
* ``summary.md`` — every statistic with its 95 % interval, the Table-2-style ratios to the
  ideal beside the paper's, and the paper's conclusions as yes / no / not resolved.
"""
from __future__ import annotations

import itertools
import os
import warnings

import numpy as np
import yaml
from scipy import signal

from .registry import predictor_kinds, wind_models
from .results import PAPER_TABLE2
from .stats import LEVEL, bootstrap_interval, ratio_interval, verdict
from .turbulence import r0_at_wavelength
from .turbulence.validation import measure_structure_functions, plot_structure_functions
from .wind import wind_model

__all__ = ["make_report", "plot_rms_time", "plot_coefficients", "plot_wind_psd",
           "write_summary", "case_selections", "paper_value", "plot_contrast", "plot_halos",
           "plot_contrast_gain", "plot_contrast_figures"]

_SPARE = ["tab:orange", "tab:cyan", "tab:brown", "tab:pink", "tab:olive", "tab:gray"]


def _mpl():
    # the backend is the caller's (the CLI picks Agg); a library call leaves it alone
    import matplotlib.pyplot as plt
    return plt


def sweep_dims(ds) -> list:
    """The dataset's sweep axes (the dimensions of ``noise_rms``), in case order."""
    return list(ds["noise_rms"].dims)


def case_selections(ds, night_first: bool = False) -> list:
    """One ``{dim: value}`` selection per case, in case order (night outermost on request,
    as the paper's Table 2 is laid out)."""
    dims = sweep_dims(ds)
    if night_first and "night" in dims:
        dims = ["night"] + [d for d in dims if d != "night"]
    return [dict(zip(dims, combo)) for combo in
            itertools.product(*(ds[d].values.tolist() for d in dims))]


def _label(sel) -> str:
    return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in sel.items()) or "single case"


def _builtin(kind):
    """The built-in class of a kind named in a dataset, or None (a plugin's kind: its code
    need not be importable where the report is made)."""
    return predictor_kinds.get(kind) if isinstance(kind, str) else None


def _paper_role(kind, spatial, temporal, forgetting=None):
    cls = _builtin(kind)
    return cls.paper_role(spatial, temporal, {"forgetting": forgetting}) if cls else None


def _colours(ds) -> dict:
    """The colours each kind declares (the paper's: s1t1 classical red, batch green, RLS
    black, ideal blue); a spare one for the others and for a colour already taken."""
    rows = list(zip(ds["predictor"].values.tolist(), ds["predictor_kind"].values.tolist(),
                    ds["spatial_order"].values.tolist(), ds["temporal_order"].values.tolist()))
    declared = {}
    for name, kind, so, to in rows:
        cls = _builtin(kind)
        declared[name] = cls.plot_colour(so, to) if cls else None
    # a spare never takes a colour another predictor declares, even one later in the list
    taken = {c for c in declared.values() if c is not None}
    spare = iter([c for c in _SPARE if c not in taken] * 4 + _SPARE * 4)
    out, used = {}, set()
    for name, *_ in rows:
        c = declared[name]
        if c is None or c in used:
            c = next(spare)
        used.add(c)
        out[name] = c
    return out


def _styles(ds) -> dict:
    """Line style per predictor: the 2nd, 3rd, … predictor of a kind (a forgetting sweep)
    dashed, dotted, dash-dotted, so near-identical curves stay distinguishable."""
    seen, out = {}, {}
    for name, kind in zip(ds["predictor"].values.tolist(),
                          ds["predictor_kind"].values.tolist()):
        k = seen.get(kind, 0)
        seen[kind] = k + 1
        out[name] = ("-", "--", ":", "-.")[k % 4]
    return out


def _config(ds) -> dict:
    return yaml.safe_load(ds.attrs.get("config", "")) or {}


def _robust_top(vals, margin=1.15):
    """Upper y limit from the 98th percentile: a few start-up spikes must not flatten the rest
    of the curves (they are marked as off scale instead)."""
    vals = np.asarray(vals, float)
    vals = vals[np.isfinite(vals)]
    return margin * float(np.percentile(vals, 98)) if vals.size else None


def _mark_off_scale(ax, t, y, top, colour):
    """Small triangles on the top edge where ``y`` runs above ``top``; returns whether any."""
    off = np.isfinite(y) & (y > top)
    if off.any():
        idx = np.flatnonzero(off)
        idx = idx[:: max(1, idx.size // 40)]       # a row of triangles, not a solid bar
        ax.plot(t[idx], np.full(idx.size, top), ls="none", marker=6, ms=4, color=colour,
                clip_on=False)
    return bool(off.any())


def plot_rms_time(ds, path: str) -> str:
    """Residual RMS against time per predictor, its ratio to the reference, and the wind.

    One cell per case, three panels each: (top) the mean residual RMS over realisations with
    a band of ±1 standard deviation across realisations (``rms_std``, the spread of single
    realisations); (middle) the per-realisation ratio to the reference predictor, mean ± 1
    standard deviation, zoomed so the best predictors' bands are visible; (bottom) the wind
    speed, mean and ±1 standard deviation across realisations. The y ranges are robust (98th
    percentile); values above are marked with triangles on the top edge. The grey span is
    the part of the run outside the analysis window that every time mean uses.

    Parameters
    ----------
    ds : xarray.Dataset
        A results dataset (``residual_rms``, ``rms_mean``, ``rms_std``, ``wind_speed_mean``…).
    path : str
        PNG file to write.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plt = _mpl()
    sels = case_selections(ds, night_first=True)   # nights down, L0 across, as Fig. 7
    dims = list(sels[0]) if sels and sels[0] else []
    if len(dims) == 2:
        nrow, ncol = ds.sizes[dims[0]], ds.sizes[dims[1]]
    else:
        ncol = min(len(sels), 3)
        nrow = int(np.ceil(len(sels) / ncol))
    tall = 6.0 if (ds.attrs.get("reference_predictor") or "") in ds["predictor"].values else 4.4
    fig = plt.figure(figsize=(max(5.6 * ncol, 9.0), tall * nrow + 1.0), constrained_layout=True)
    outer = fig.add_gridspec(nrow, ncol)
    colours = _colours(ds)
    styles = _styles(ds)
    t = ds["time"].values
    names = ds["predictor"].values.tolist()
    ref = ds.attrs.get("reference_predictor") or ""
    a = ds.attrs.get("analysis_window_start_s")
    b = ds.attrs.get("analysis_window_end_s")
    win = np.ones(t.size, bool) if a is None else (t >= a - 1e-12) & (t <= b + 1e-12)
    any_off = False
    handles = []
    for i, sel in enumerate(sels):
        # without a reference there is no ratio panel
        has_ref = ref in names
        cell = outer[i // ncol, i % ncol].subgridspec(
            3 if has_ref else 2, 1, height_ratios=(3, 2, 1) if has_ref else (3, 1),
            hspace=0.05)
        ax = fig.add_subplot(cell[0])
        axr = fig.add_subplot(cell[1], sharex=ax) if has_ref else None
        axw = fig.add_subplot(cell[-1], sharex=ax)
        sub = ds.sel(sel) if sel else ds
        top = _robust_top((sub["rms_mean"] + sub["rms_std"]).values[..., win])
        rr = sub["residual_rms"]
        ratio = rr / rr.sel(predictor=ref) if ref in names else None
        rtop = None
        if ratio is not None:
            others = [n for n in names if n != ref]
            upper = (ratio.mean("realisation") + ratio.std("realisation", ddof=1)) \
                .sel(predictor=others).values[..., win]
            # zoom on the best predictor (lowest time-mean ratio): its band must be visible;
            # worse ones may run off the top
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # an empty window
                score = np.nanmean(ratio.mean("realisation").sel(predictor=others)
                                   .values[..., win], axis=-1)
            best_top = _robust_top(upper[int(np.nanargmin(score))], margin=1.0) \
                if np.isfinite(score).any() else None
            if best_top is not None:
                rtop = max(1.0 + 1.6 * (best_top - 1.0), 1.05)
        for name in names:
            m = sub["rms_mean"].sel(predictor=name).values
            sd = sub["rms_std"].sel(predictor=name).values
            kind = str(sub["predictor_kind"].sel(predictor=name).values)
            so = int(sub["spatial_order"].sel(predictor=name).values)
            to = int(sub["temporal_order"].sel(predictor=name).values)
            c = colours[name]
            line, = ax.plot(t, m, color=c, lw=1.0, ls=styles[name], label=f"{name} ({kind} s{so}t{to})")
            ax.fill_between(t, m - sd, m + sd, color=c, alpha=0.2, lw=0)
            if top is not None:
                any_off |= _mark_off_scale(ax, t, m, top, c)
            if i == 0:
                handles.append(line)
            if ratio is not None and name != ref:
                rm = ratio.sel(predictor=name).mean("realisation").values
                rs = ratio.sel(predictor=name).std("realisation", ddof=1).values
                axr.plot(t, rm, color=c, lw=1.0, ls=styles[name])
                axr.fill_between(t, rm - rs, rm + rs, color=c, alpha=0.25, lw=0)
                if rtop is not None:
                    any_off |= _mark_off_scale(axr, t, rm, rtop, c)
        for axis in (x for x in (ax, axr, axw) if x is not None):
            if a is not None and a > t[0]:
                axis.axvspan(t[0], a, color="#efe9d6", lw=0, zorder=0)
            if b is not None and b < t[-1]:
                axis.axvspan(b, t[-1], color="#efe9d6", lw=0, zorder=0)
        if top is not None:
            ax.set_ylim(0.0, top)
        ax.set_ylabel("residual RMS [rad]")
        ax.set_title(_label(sel), fontsize=10)
        ax.tick_params(labelbottom=False)
        if ratio is not None:
            axr.axhline(1.0, color=colours.get(ref, "k"), lw=0.8, ls="--")
            lo = np.nanmin((ratio.mean("realisation") - ratio.std("realisation", ddof=1))
                           .values[..., win])
            if rtop is not None and np.isfinite(lo):
                axr.set_ylim(max(0.0, min(lo, 1.0) - 0.02 * (rtop - 1.0)), rtop)
            axr.set_ylabel(f"RMS / RMS of {ref}", fontsize=9)
            axr.tick_params(labelbottom=False)
        wm, ws = sub["wind_speed_mean"].values, sub["wind_speed_std"].values
        axw.plot(t, wm, color="k", lw=0.8)
        axw.fill_between(t, wm - ws, wm + ws, color="0.5", alpha=0.3, lw=0)
        axw.set_ylabel("wind [m/s]")
        axw.set_xlabel("time [s]")
    R = ds.sizes["realisation"]
    handles += [Patch(color="0.6", alpha=0.35, label="±1 std. dev. across realisations "
                      "(spread of single runs)"),
                Patch(color="#efe9d6", label="outside the analysis window (not in the time means)")]
    if ref in names:
        handles.append(Line2D([], [], color=colours.get(ref, "k"), ls="--",
                              label=f"middle panels: ratio 1 = as good as {ref}"))
    if any_off:
        handles.append(Line2D([], [], ls="none", marker=6, color="0.3",
                              label="off scale (runs above the axis)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=2 if ncol == 1 else 4,
               fontsize=8, frameon=False)
    fig.suptitle(f"{ds.attrs.get('experiment', '')}: how well each predictor follows the "
                 f"turbulence — residual wavefront error (lower is better), mean of {R} "
                 "realisations", fontsize=10)
    _replace_into(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def plot_coefficients(ds, path: str) -> str | None:
    """Coefficient maps (newest frame, s × s taps) per predictor and snapshot (Fig. 4, left).

    Regressors are ordered ``q · s² + a · s + b`` (lag-major, then row-major), so the newest
    frame's taps are the first s². Averaged over realisations, first case, first kept point.
    Every predictor is drawn on the largest s × s neighbourhood, taps it does not use in
    grey, so an s1t1 predictor is one coloured centre cell; one symmetric colour scale per
    predictor (its colourbar). Returns None when the dataset holds no coefficients.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    names = [v[len("coefficients_"):] for v in ds.data_vars if v.startswith("coefficients_")]
    if not names:
        return None
    plt = _mpl()
    sel0 = case_selections(ds)[0]
    snaps = ds["snapshot"].values
    smax = max(int(ds["spatial_order"].sel(predictor=n).values) for n in names)
    h = smax // 2
    rows, cols = len(names), len(snaps)
    fig, grid = plt.subplots(rows, cols, squeeze=False,
                             figsize=(max(2.9 * cols + 1.2, 7.0), 2.7 * rows + 1.5),
                             constrained_layout=True)
    cfg = _config(ds)
    direction = float(cfg.get("atmosphere", {}).get("wind_direction", 0.0) or 0.0)
    pitch = float(cfg.get("system", {}).get("pitch", 0.5))
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="0.88")
    for i, name in enumerate(names):
        s = int(ds["spatial_order"].sel(predictor=name).values)
        kind = str(ds["predictor_kind"].sel(predictor=name).values)
        to = int(ds["temporal_order"].sel(predictor=name).values)
        coef = ds[f"coefficients_{name}"]
        coef = coef.sel(sel0) if sel0 else coef
        imgs = []
        for j in range(len(snaps)):
            c = coef.isel(snapshot=j, point=0).mean("realisation").values[: s * s]
            img = np.full((smax, smax), np.nan)
            o = (smax - s) // 2
            img[o:o + s, o:o + s] = c.reshape(s, s)
            imgs.append(img)
        lim = max(max(float(np.nanmax(np.abs(im))) for im in imgs), 1e-12)
        for j, img in enumerate(imgs):
            ax = grid[i, j]
            im = ax.imshow(np.ma.masked_invalid(img), cmap=cmap, vmin=-lim, vmax=lim,
                           origin="lower", extent=(-h - 0.5, h + 0.5, -h - 0.5, h + 0.5))
            ax.add_patch(plt.Rectangle((-0.5, -0.5), 1, 1, fill=False, ec="red", lw=1.5))
            for (ra, cb), val in np.ndenumerate(img):
                if np.isfinite(val):
                    ax.text(cb - h, ra - h, f"{val:.2f}", ha="center", va="center",
                            fontsize=7, color="white" if abs(val) > 0.6 * lim else "black")
            ax.set_title(f"{name} ({kind} s{s}t{to}), t = {snaps[j]:g} s", fontsize=8)
            ax.set_xticks(range(-h, h + 1))
            ax.set_yticks(range(-h, h + 1))
            ax.set_xlabel(f"column offset [× {pitch:g} m]", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"row offset [× {pitch:g} m]", fontsize=8)
        cb = fig.colorbar(im, ax=list(grid[i]), shrink=0.8)
        cb.set_label("coefficient [1]", fontsize=8)
    n = cfg.get("system", {}).get("n", "?")
    pr, pc = (int(ds["point_row"].values[0]), int(ds["point_column"].values[0])) \
        if "point_row" in ds else ("?", "?")
    ang = np.deg2rad(direction)
    handles = [Patch(fc="none", ec="red", lw=1.5, label="the predicted point itself"),
               Patch(color="0.88", label="tap not used by this predictor"),
               Line2D([], [], color="k", marker=r"$\rightarrow$" if abs(np.cos(ang)) > 0.5
                      else r"$\uparrow$", ls="none", ms=12,
                      label=f"wind direction {direction:g}° (towards +column at 0°)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=8,
               frameon=False)
    fig.suptitle(
        "Prediction coefficients on the newest available measurement\n(made "
        f"{ds.attrs.get('delay_frames', 2)} frames before the predicted frame) for the point "
        f"at row {pr}, column {pc}\nof the {n} × {n} grid (pitch {pitch:g} m); mean over "
        f"{ds.sizes['realisation']} realisations" + (f"; {_label(sel0)}" if sel0 else ""),
        fontsize=9)
    _replace_into(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def plot_wind_psd(ds, path: str) -> str:
    """Wind-speed PSD of the simulated series (Welch, averaged over realisations and cases)
    beside the configured ARTFIMA model's one-sided PSD (Fig. 3), both in (m/s)²/Hz."""

    plt = _mpl()
    cfg = _config(ds)
    rate = float(ds.attrs.get("loop_rate_hz", 1000.0))
    v = ds["wind_speed"].values.reshape(-1, ds.sizes["time"])
    nper = min(v.shape[-1], max(256, v.shape[-1] // 8))
    f, p = signal.welch(v, fs=rate, nperseg=nper, detrend="linear", axis=-1)
    p = p.mean(axis=0)
    f, p = f[1:], p[1:]
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    ax.loglog(f, p, color="k", lw=1.0, label="simulated (Welch, mean over series)")
    try:
        model = wind_model(cfg.get("wind", {}))
        fm = f[f <= model.fs / 2]
        ax.loglog(fm, np.asarray(model.psd(fm), dtype=float), color="tab:red", lw=1.2,
                  label="ARTFIMA model")
        ax.text(0.02, 0.02, f"d = {model.d:g}, λ = {model.lam:g}, φ = {list(model.phi)}, "
                f"θ = {list(model.theta)}, fs = {model.fs:g} Hz", transform=ax.transAxes,
                fontsize=7)
    except Exception as exc:  # noqa: BLE001 - the figure still shows the simulated PSD
        ax.text(0.02, 0.02, f"model PSD unavailable: {exc}", transform=ax.transAxes, fontsize=7)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD [(m/s)² / Hz]")
    ax.set_title(f"{ds.attrs.get('experiment', '')}: wind-speed PSD", fontsize=9)
    ax.legend(fontsize=8)
    _replace_into(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def _paper_name(name, kind, spatial, temporal, forgetting):
    if name in PAPER_TABLE2:
        return name
    return _paper_role(kind, spatial, temporal, forgetting)


def paper_value(name, kind, spatial, temporal, forgetting, sel):
    """The paper's Table 2 ratio for this predictor and case, or None."""
    key = _paper_name(name, kind, spatial, temporal, forgetting)
    if key is None or "night" not in sel or "L0" not in sel or not sel.get("_night_model", 1):
        return None
    return PAPER_TABLE2[key].get((str(sel["night"]), float(sel["L0"])))



def _replace_into(path, write):
    """``write(tmp)`` a temporary beside ``path``, then rename it into place: a report that is
    interrupted leaves the previous file or none, never half of one."""
    tmp = os.path.join(os.path.dirname(path) or ".", ".tmp-" + os.path.basename(path))
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise

def _fmt(v, digits=3):
    """A number for the summary: ∞ for inf, significant digits otherwise."""
    v = float(v)
    if np.isnan(v):
        return "n/a"
    if np.isinf(v):
        return "∞" if v > 0 else "−∞"
    return f"{v:.{digits}g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def _ci(est, ci, digits=3, scale=1.0, decimals=None):
    """'est [lo, hi]' from an estimate and its 2-element interval, all with the same
    decimals: enough for two significant digits of the interval's half-width and of the
    estimate (at most ``digits + 1``), or ``decimals`` when given (tables)."""
    est = float(est) * scale
    lo, hi = (float(v) * scale for v in np.asarray(ci, float).ravel())
    if not all(np.isfinite([est, lo, hi])):
        return f"{_fmt(est, digits)} [{_fmt(lo, digits)}, {_fmt(hi, digits)}]"
    want = [abs(x) for x in ((hi - lo) / 2, est) if x > 0]
    dec = max([1 - int(np.floor(np.log10(x))) for x in want] or [digits])
    dec = int(np.clip(dec, 0, digits + 1)) if decimals is None else decimals
    return f"{est:.{dec}f} [{lo:.{dec}f}, {hi:.{dec}f}]"


def _scale_note(ds, cfg) -> str | None:
    """Why the paper's numbers are not directly comparable, or None at the paper's scale."""
    sysd = cfg.get("system", {})
    diffs = []
    if int(sysd.get("n", 74)) != 74:
        diffs.append(f"a {sysd.get('n')} × {sysd.get('n')} grid instead of 74 × 74")
    if bool(ds.attrs.get("smoke", 0)):
        diffs.append("a smoke run (shortened)")
    if not diffs:
        return None
    return ("**Scale differs from the paper's**: this run uses " + " and ".join(diffs)
            + ", so its ratios are not expected to match the paper's values in brackets.")


def write_summary(ds, path: str) -> str:
    """``summary.md``: ratios to the ideal with 95 % intervals beside the paper's Table 2,
    RMS levels, tracking metrics and the paper's conclusions as yes / no / not resolved."""

    cfg = _config(ds)
    preds = {p["name"]: p for p in cfg.get("predictors", [])}
    sels = case_selections(ds, night_first=True)
    names = ds["predictor"].values.tolist()
    smoke = bool(ds.attrs.get("smoke", 0))
    n_real = ds.sizes["realisation"]
    lines = [f"# {ds.attrs.get('experiment', '')} — summary", ""]
    if ds.attrs.get("description"):
        lines += [ds.attrs["description"], ""]
    if smoke:
        lines += ["**Smoke run** (shrunk grid, frames and realisations): numbers are not "
                  "meaningful, only the pipeline is exercised.", ""]
    lines += [f"- Realisations per case: {n_real}; run length "
              f"{ds.sizes['time'] / float(ds.attrs.get('loop_rate_hz', 1)):g} s; delay "
              f"{ds.attrs.get('delay_frames')} frame(s).",
              f"- Noise reference: {ds.attrs.get('noise_reference', '?')}; per-point noise RMS "
              + ", ".join(f"{float(x):.3g}" for x in np.ravel(ds['noise_rms'].values)) + " rad.",
              f"- Analysis window: {ds.attrs.get('analysis_window_start_s', 0):g} – "
              f"{ds.attrs.get('analysis_window_end_s', 0):g} s "
              f"({ds.attrs.get('analysis_window_rule', '')}).",
              f"- Wind: {ds.attrs.get('wind_note', '')}.",
              *([f"- Seeing: {ds.attrs['seeing_note']}."] if "seeing_note" in ds.attrs
                else []),
              f"- Uncertainty: every `value [a, b]` is the mean over the {n_real} realisations "
              f"with its {LEVEL:.0%} confidence interval (Student t for means, Fieller's "
              "paired interval for ratios and differences, since all predictors see the same "
              "realisations; settling times and spreads by a paired bootstrap). It is the "
              "uncertainty of the ensemble mean, not the spread of single realisations.",
              ""]
    header = "| predictor | " + " | ".join(_label(s) for s in sels) + " |"
    rule = "|---|" + "---|" * len(sels)

    # A night or L0 that is not swept is still a Table 2 case: take it from the config.
    wind, atm = cfg.get("wind", {}), cfg.get("atmosphere", {})
    fixed = {}
    # only the synthetic nights' cases are the paper's Table 2 cases (the model says so)
    nights = getattr(wind_models.get(wind.get("model")), "paper_nights", False)
    if nights and not isinstance(wind.get("night"), list):
        fixed["night"] = str(wind.get("night"))
    if not isinstance(atm.get("L0"), list):
        fixed["L0"] = atm.get("L0")
    if not nights:
        fixed["_night_model"] = 0

    def info(name):
        p = preds.get(name, {})
        return (p.get("kind"), p.get("spatial"), p.get("temporal"), p.get("forgetting"))

    def cell(var, sel, name, decimals=3, scale=1.0):
        sub = (ds.sel(sel) if sel else ds)
        return _ci(sub[var].sel(predictor=name), sub[f"{var}_ci"].sel(predictor=name),
                   scale=scale, decimals=decimals)

    if "ratio_to_ideal" in ds:
        ref = ds.attrs.get("reference_predictor", "")
        # the paper's ratios are to its ideal: beside another reference they would mislead
        oracle = getattr(_builtin(info(ref)[0]), "oracle", False)
        has_paper = oracle and any(paper_value(n, *info(n), {**fixed, **sel}) is not None
                                   for n in names for sel in sels)
        lines += [f"## Time-mean RMS over that of `{ref}` (paper Table 2)", ""]
        if has_paper:
            lines += ["Ours with its 95 % interval; the paper's value in brackets."]
            note = _scale_note(ds, cfg)
            if note:
                lines += ["", note]
            lines.append("")
        lines += [header, rule]
        for name in names:
            if name == ref:
                continue
            cells = []
            for sel in sels:
                pv = paper_value(name, *info(name), {**fixed, **sel}) if oracle else None
                cells.append(cell("ratio_to_ideal", sel, name, 2) +
                             (f" ({pv:.2f})" if pv is not None else ""))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Time-mean residual RMS over the window [rad], with its 95 % interval", "",
              header, rule]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(cell("rms_window_mean", sel, name)
                                                  for sel in sels) + " |")
    lines.append("")
    lines += ["## Spread of single realisations: time mean of the per-frame standard "
              "deviation (ddof = 1) [rad]", "", header, rule]
    for name in names:
        spread = [float((ds.sel(sel) if sel else ds)["band_window_mean"].sel(predictor=name))
                  for sel in sels]               # NaN with one realisation: n/a, as elsewhere
        lines.append(f"| {name} | " + " | ".join(
            f"{v:.3f}" if np.isfinite(v) else _fmt(v) for v in spread) + " |")
    lines.append("")
    lines += _tracking(ds, names, sels, header, rule, cell)
    lines += _conclusions(ds, preds, sels)
    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")

    _replace_into(path, write)
    return path


def _tracking(ds, names, sels, header, rule, cell):
    """Settling time after a jump and regret, per predictor and case (mcengine.metrics)."""
    if "regret" not in ds:
        return []
    ref = ds.attrs.get("reference_predictor", "")
    out = []
    settle = ds["settling_time"].values if "settling_time" in ds else np.array([np.nan])
    if not np.isnan(settle).all():
        out += [f"## Settling time after the wind jump [ms] (50 ms-smoothed mean RMS within "
                f"5 % of `{ref}` for good; ∞: not within the run), with its 95 % interval "
                "(paired bootstrap)", "", header, rule]
        for name in names:
            out.append(f"| {name} | " + " | ".join(cell("settling_time", sel, name, 0, 1e3)
                                                    for sel in sels) + " |")
        out.append("")
    units = ds["regret"].attrs.get("units", "rad2 s").replace("rad2", "rad²")
    out += [f"## Regret over the window: ∫ (rms² − rms_{ref}²) dt [{units}], mean over "
            "realisations with its 95 % interval", "", header, rule]
    for name in names:
        out.append(f"| {name} | " + " | ".join(cell("regret_mean", sel, name)
                                                for sel in sels) + " |")
    out.append("")
    return out


def _per_case(sels, verdicts, texts):
    """One headline verdict for all cases and, with several cases, one line per case."""
    if all(v == "yes" for v in verdicts):
        head = "yes"
    elif any(v == "no" for v in verdicts):
        head = "no"
    else:
        head = "not resolved"
    if len(sels) <= 1:
        return head, [], texts[0]
    counts = ", ".join(f"{verdicts.count(k)} {k}" for k in ("yes", "no", "not resolved")
                       if verdicts.count(k))
    return head, [f"   - {_label(s)}: {v}, {t}" for s, v, t in zip(sels, verdicts, texts)], \
        f"{counts} of {len(sels)} cases"


def _conclusions(ds, preds, sels):
    """The paper's conclusions 1, 2 and 4 as yes / no / not resolved from 95 % intervals."""

    if "ratio_to_ideal" not in ds:
        return []
    kinds = {n: preds.get(n, {}).get("kind") for n in ds["predictor"].values.tolist()}
    ref = ds.attrs.get("reference_predictor", "")
    if not getattr(_builtin(kinds.get(ref)), "oracle", False):
        return []                       # they are claims about ratios to the oracle
    lmmse = [n for n, k in kinds.items() if getattr(_builtin(k), "lmmse", False) and n != ref]
    role = {n: _paper_role(k, preds[n].get("spatial"), preds[n].get("temporal"),
                           preds[n].get("forgetting")) for n, k in kinds.items() if n in preds}
    batch = [n for n in kinds if role.get(n) == "batch"]
    forget = [n for n in kinds if role.get(n) == "forgetting"]
    if not lmmse:
        return []
    out = ["## The paper's conclusions, checked on these cases", "",
           "yes / no: the 95 % interval lies wholly on one side; not resolved: it straddles "
           "the threshold (more realisations would decide).", ""]
    subs = [ds.sel(s) if s else ds for s in sels]

    # 1. every LMMSE ratio above 1: the weakest (lowest lower bound) decides each case
    v1, t1 = [], []
    for sub in subs:
        lo = sub["ratio_to_ideal_ci"].sel(predictor=lmmse).isel(ci_bound=0)
        worst = lmmse[int(np.argmin(lo.values))]
        r = sub["ratio_to_ideal"].sel(predictor=worst)
        ci = sub["ratio_to_ideal_ci"].sel(predictor=worst).values
        v1.append(verdict(ci[0] - 1, ci[1] - 1))
        t1.append(f"weakest `{worst}` {_ci(r, ci, 4)}")
    head, rows, tail = _per_case(sels, v1, t1)
    out += [f"1. All LMMSE ratios above 1: **{head}** ({tail}).", *rows]

    # 2. forgetting below reset batch: (x_batch − x_forget)/x_ref, paired (Fieller)
    if batch and forget:
        v2, t2 = [], []
        for sub in subs:
            per = sub["rms_window_realisation"]
            d, _, lo, hi = ratio_interval(per.sel(predictor=batch[0]).values
                                          - per.sel(predictor=forget[0]).values,
                                          per.sel(predictor=ref).values)
            v2.append(verdict(lo, hi))
            t2.append(("by " if lo > 0 else "difference ") + _ci(d, [lo, hi], 2))
        head, rows, tail = _per_case(sels, v2, t2)
        out += [f"2. `{forget[0]}` below `{batch[0]}` (ratio difference): **{head}** "
                f"({tail}).", *rows]
    out.append("3. s3t5-vs-classical gap smaller than under stationary wind: compare with "
               "`experiments/paper/stationary.yaml` (not decidable from this dataset alone).")

    # 4. the reference's spread smallest: band(other) − band(ref) > 0 for every other
    if ref:
        others = [n for n in ds["predictor"].values.tolist() if n != ref]
        a = ds.attrs.get("analysis_window_start_s", 0.0)
        b = ds.attrs.get("analysis_window_end_s", np.inf)
        t = ds["time"].values
        win = (t >= a - 1e-12) & (t <= b + 1e-12)
        names = ds["predictor"].values.tolist()
        io = [names.index(n) for n in others]
        ir = names.index(ref)

        def margin(x):  # x (B, predictor, realisation, time) -> (B,) smallest excess
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # one realisation: NaN
                band = np.nanmean(np.nanstd(x[..., win], axis=-2, ddof=1), axis=-1)
            return (band[..., io] - band[..., ir:ir + 1]).min(axis=-1)
        v4, t4 = [], []
        for sub in subs:
            x = sub["residual_rms"].transpose(..., "predictor", "realisation", "time").values
            est = float(margin(x[None])[0])
            _, lo, hi = bootstrap_interval(margin, x, axis=-2, batch=20)
            v4.append(verdict(lo, hi))
            t4.append(f"smallest excess of another predictor's spread {_ci(est, [lo, hi], 2)} "
                      "rad")
        head, rows, tail = _per_case(sels, v4, t4)
        small = (f" A bootstrap over {ds.sizes['realisation']} realisations is coarse."
                 if ds.sizes["realisation"] < 5 else "")
        out += [f"4. The `{ref}` spread smallest: **{head}** ({tail}).{small}", *rows]
    out.append("")
    return out


# -- contrast (outputs.contrast) -----------------------------------------------------------

def _contrast_grid(plt, nsel, width=5.4, height=3.8):
    ncol = min(nsel, 3)
    nrow = int(np.ceil(nsel / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(width * ncol, height * nrow + 0.6),
                             constrained_layout=True, squeeze=False)
    for ax in axes.flat[nsel:]:
        ax.set_visible(False)
    return fig, axes.flat


def _band_curves(ds, ax, sel, var, skip=()):
    """Mean of ``var`` against separation per predictor with its 95 % interval as a band;
    returns whether anything was drawn."""
    colours, styles = _colours(ds), _styles(ds)
    s = ds["separation"].values
    drawn = False
    for name in ds["predictor"].values.tolist():
        if name in skip:
            continue
        m = ds[var].sel(sel).sel(predictor=name).values
        ci = ds[f"{var}_ci"].sel(sel).sel(predictor=name).transpose(..., "ci_bound").values
        if not np.isfinite(m).any():
            continue
        c = colours[name]
        ax.plot(s, m, color=c, ls=styles[name], lw=1.3, label=name)
        ax.fill_between(s, ci[..., 0], ci[..., 1], color=c, alpha=0.2, lw=0)
        drawn = True
    return drawn


def _contrast_title(ds):
    cfg = _config(ds)
    n = cfg.get("system", {}).get("n", "?")
    return (f"{ds.attrs.get('experiment', '')}: {n}² points, {ds.sizes.get('realisation', 0)} "
            "realisations (bands: 95 % intervals over realisations)")


def plot_contrast(ds, path: str) -> str:
    """Raw contrast (annulus mean of the coronagraphic halo) against separation in λ/D, log
    scale, per predictor with its 95 % interval over realisations; one panel per case."""
    plt = _mpl()
    sels = case_selections(ds)
    fig, axes = _contrast_grid(plt, len(sels))
    for ax, sel in zip(axes, sels):
        _band_curves(ds, ax, sel, "contrast")
        ax.set_yscale("log")
        m = ds["contrast"].sel(sel).values
        m = m[np.isfinite(m) & (m > 0)]
        if m.size:      # a band whose lower bound is ≤ 0 (few realisations) runs off the bottom
            ax.set_ylim(bottom=0.3 * float(m.min()))
        ax.set_xlabel("separation [λ/D]")
        ax.set_ylabel("raw contrast (perfect coronagraph)")
        ax.set_title(_label(sel), fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(_contrast_title(ds), fontsize=9)
    _replace_into(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def plot_contrast_gain(ds, path: str) -> str | None:
    """Contrast gain over the reference (its contrast over each predictor's, paired ratio) per
    predictor with its 95 % interval; 1 is the reference. None without ``contrast_gain``."""
    if "contrast_gain" not in ds:
        return None
    plt = _mpl()
    ref = ds.attrs.get("reference_predictor") or ""
    sels = case_selections(ds)
    fig, axes = _contrast_grid(plt, len(sels))
    for ax, sel in zip(axes, sels):
        _band_curves(ds, ax, sel, "contrast_gain", skip=(ref,))
        ax.axhline(1.0, color="k", lw=0.8, ls="--", label=f"{ref} (reference)")
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel("separation [λ/D]")
        ax.set_ylabel(f"contrast gain over '{ref}' (> 1: darker)")
        ax.set_title(_label(sel), fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(_contrast_title(ds), fontsize=9)
    _replace_into(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def plot_halos(ds, path: str) -> str:
    """The 2-D halos (mean over frames and realisations) of every predictor side by side, one
    row per case, log10 on one colour scale, axes in λ/D, the wind direction arrowed."""
    from matplotlib.colors import LogNorm

    plt = _mpl()
    sels = case_selections(ds)
    names = ds["predictor"].values.tolist()
    h = ds["halo"].transpose(..., "predictor", "halo_y", "halo_x").values
    pos = h[np.isfinite(h) & (h > 0)]
    top = float(np.percentile(pos, 99.9)) if pos.size else 1.0
    # from the darkest halo's floor (its 2nd percentile: the few pixels at the removed core
    # would otherwise stretch the scale over decades nothing else uses), at most 5 decades
    low = float(np.percentile(pos, 2)) if pos.size else top * 1e-4
    norm = LogNorm(vmin=max(low, top * 1e-5), vmax=top)
    x, y = ds["halo_x"].values, ds["halo_y"].values
    step = float(x[1] - x[0]) if x.size > 1 else 1.0
    extent = (x[0] - step / 2, x[-1] + step / 2, y[0] - step / 2, y[-1] + step / 2)
    theta = np.radians(float(_config(ds).get("atmosphere", {}).get("wind_direction", 0.0)))
    fig, axes = plt.subplots(len(sels), len(names), squeeze=False, constrained_layout=True,
                             figsize=(3.2 * len(names) + 1.2, 3.2 * len(sels) + 0.6))
    im = None
    for r, sel in enumerate(sels):
        for c, name in enumerate(names):
            ax = axes[r, c]
            img = ds["halo"].sel(sel).sel(predictor=name).values
            im = ax.imshow(np.clip(img, norm.vmin, None), origin="lower", extent=extent,
                           norm=norm, cmap="inferno", interpolation="nearest")
            L = 0.35 * x[-1]
            ax.annotate("", xy=(0.6 * x[-1] + L * np.cos(theta), 0.75 * y[-1]
                                + L * np.sin(theta)),
                        xytext=(0.6 * x[-1], 0.75 * y[-1]),
                        arrowprops=dict(arrowstyle="->", color="cyan", lw=1.2))
            ax.set_title(name + (f"\n{_label(sel)}" if sel else ""), fontsize=8)
            ax.set_xlabel("halo_x [λ/D]", fontsize=8)
            if c == 0:
                ax.set_ylabel("halo_y [λ/D]", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.colorbar(im, ax=axes, shrink=0.8, label="halo / PSF peak (log scale)")
    fig.suptitle(f"{ds.attrs.get('experiment', '')}: coronagraphic halos "
                 "(arrow: wind direction)", fontsize=9)
    _replace_into(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
    return path


def plot_contrast_figures(ds, folder: str) -> list:
    """``contrast.png``, ``halos.png`` and (with a reference) ``contrast_gain.png`` when the
    dataset has the contrast variables (``outputs.contrast``); none otherwise."""
    if "contrast" not in ds or "halo" not in ds:
        return []
    paths = [plot_contrast(ds, os.path.join(folder, "contrast.png")),
             plot_halos(ds, os.path.join(folder, "halos.png"))]
    g = plot_contrast_gain(ds, os.path.join(folder, "contrast_gain.png"))
    return paths + ([g] if g else [])


def make_report(ds, folder: str) -> list:
    """Write every figure that applies and ``summary.md`` into ``folder``; return the paths."""
    # One realisation (or an empty window) gives NaN spreads and intervals, which the
    # figures and the summary show as missing: numpy's warnings about it say nothing more.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Degrees of freedom|Mean of empty slice|All-NaN",
                                RuntimeWarning)
        os.makedirs(folder, exist_ok=True)
        cfg = _config(ds)
        outs = cfg.get("outputs", {})
        paths = [write_summary(ds, os.path.join(folder, "summary.md"))]
        if outs.get("figures", True):
            paths.append(plot_rms_time(ds, os.path.join(folder, "rms_time.png")))
            c = plot_coefficients(ds, os.path.join(folder, "coefficients.png"))
            if c:
                paths.append(c)
            if outs.get("wind_psd"):
                paths.append(plot_wind_psd(ds, os.path.join(folder, "wind_psd.png")))
            if outs.get("turbulence"):
                paths += plot_turbulence(ds, folder)
            paths += plot_contrast_figures(ds, folder)
    return paths


def plot_turbulence(ds, folder: str) -> list:
    """Simulated vs theoretical D(r) and D(τ) per case (``outputs.turbulence``).

    The run loop streams and keeps no phase history, so the screens are drawn again here with
    the case's atmosphere, grid, speed and seed (deterministic) and measured by
    :func:`mcengine.turbulence.validation.measure_structure_functions`; lags beyond the grid
    or the run are left out. One ``turbulence_<case>.png`` per case.
    """

    plt = _mpl()
    cfg = _config(ds)
    sysd, atm = cfg["system"], cfg["atmosphere"]
    rate = float(ds.attrs.get("loop_rate_hz", 1000.0))
    duration = min(ds.sizes["time"] / rate, 4.0)
    n, pitch = int(sysd["n"]), float(sysd["pitch"])
    lags = [r for r in (0.5, 1.0, 2.0, 5.0, 10.0) if r / pitch < n - 1]
    taus = [t for t in (1e-3, 2e-3, 5e-3, 1e-2, 1e-1) if t < duration / 2]
    paths = []
    for i, sel in enumerate(case_selections(ds)):
        L0 = float(sel.get("L0", atm["L0"] if not isinstance(atm["L0"], list) else atm["L0"][0]))
        r0_500 = float(sel.get("r0", atm["r0"] if not isinstance(atm["r0"], list) else atm["r0"][0]))
        sub = ds.sel(sel) if sel else ds
        speed = float(sub["wind_speed"].mean())
        r0 = r0_at_wavelength(r0_500, float(sysd["wavelength"]), float(atm["r0_wavelength"]))
        res = measure_structure_functions(
            r0, L0, speed=speed, n=n, pitch=pitch, realisations=ds.sizes["realisation"],
            duration=duration, dt=1.0 / rate, seed=int(ds.attrs.get("seed", 0)),
            sampling=sysd.get("sampling", "point"), backend=atm.get("backend", "torch"),
            lags=lags, taus=taus)
        tag = "_".join(f"{k}-{v}" for k, v in sel.items()) or "case"
        path = os.path.join(folder, f"turbulence_{tag}.png")
        fig = plot_structure_functions(res, path)
        plt.close(fig)
        paths.append(path)
    return paths

