"""Figures and the summary table, all rebuilt from a results dataset alone.

* ``rms_time.png`` — residual RMS against time with 1σ bands per predictor, above a
  wind-speed panel (mean and 1σ band), one cell per case (the paper's Figs. 5–8);
* ``coefficients.png`` — coefficient maps of the newest frame's s × s taps for every
  predictor at each snapshot, averaged over realisations (Fig. 4, left);
* ``wind_psd.png`` — the simulated wind-speed PSD beside the ARTFIMA model's PSD (Fig. 3), when
  ``outputs.wind_psd`` is set;
* ``turbulence_<case>.png`` — simulated vs theoretical structure functions, when
  ``outputs.turbulence`` is set (``experiments/validation/turbulence.yaml``);
* ``summary.md`` — the Table-2-style ratios to the ideal predictor, ours beside the paper's.
"""
from __future__ import annotations

import itertools
import os

import numpy as np
import yaml

__all__ = ["make_report", "plot_rms_time", "plot_coefficients", "plot_wind_psd",
           "write_summary", "case_selections", "paper_value"]

_KIND_COLOURS = {"classical": "tab:red", "batch": "tab:green", "reset_batch": "tab:green",
                 "rls": "black", "ideal": "tab:blue", "analytic": "tab:purple"}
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


def _colours(ds) -> dict:
    """The paper's colours by role: s1t1 classical red, batch green, RLS black, ideal blue."""
    out, used, spare = {}, set(), iter(_SPARE * 4)
    for name, kind, so, to in zip(ds["predictor"].values.tolist(),
                                  ds["predictor_kind"].values.tolist(),
                                  ds["spatial_order"].values.tolist(),
                                  ds["temporal_order"].values.tolist()):
        role = "classical" if kind in ("batch", "classical") and so == 1 and to == 1 else kind
        c = _KIND_COLOURS.get(role)
        if c is None or c in used:
            c = next(spare)
        used.add(c)
        out[name] = c
    return out


def _config(ds) -> dict:
    return yaml.safe_load(ds.attrs.get("config", "")) or {}


def plot_rms_time(ds, path: str) -> str:
    """RMS vs time with 1σ bands per predictor above a wind-speed panel, one cell per case.

    Parameters
    ----------
    ds : xarray.Dataset
        A results dataset (``rms_mean``, ``rms_std``, ``wind_speed_mean``, …).
    path : str
        PNG file to write.
    """
    plt = _mpl()
    sels = case_selections(ds, night_first=True)   # nights down, L0 across, as Fig. 7
    dims = list(sels[0]) if sels and sels[0] else []
    if len(dims) == 2:
        nrow, ncol = ds.sizes[dims[0]], ds.sizes[dims[1]]
    else:
        ncol = min(len(sels), 3)
        nrow = int(np.ceil(len(sels) / ncol))
    fig = plt.figure(figsize=(5.2 * ncol, 4.2 * nrow), constrained_layout=True)
    outer = fig.add_gridspec(nrow, ncol)
    colours = _colours(ds)
    t = ds["time"].values
    for i, sel in enumerate(sels):
        cell = outer[i // ncol, i % ncol].subgridspec(2, 1, height_ratios=(3, 1), hspace=0.05)
        ax = fig.add_subplot(cell[0])
        axw = fig.add_subplot(cell[1], sharex=ax)
        sub = ds.sel(sel) if sel else ds
        for name in ds["predictor"].values.tolist():
            m = sub["rms_mean"].sel(predictor=name).values
            s = sub["rms_std"].sel(predictor=name).values
            kind = str(sub["predictor_kind"].sel(predictor=name).values)
            so = int(sub["spatial_order"].sel(predictor=name).values)
            to = int(sub["temporal_order"].sel(predictor=name).values)
            ax.plot(t, m, color=colours[name], lw=1.0, label=f"{name} ({kind} s{so}t{to})")
            ax.fill_between(t, m - s, m + s, color=colours[name], alpha=0.2, lw=0)
        a = ds.attrs.get("analysis_window_start_s")
        if a is not None:
            ax.axvline(a, color="0.6", lw=0.6, ls=":")
        # A few frames of RLS start-up transient must not flatten the rest of the curves.
        vals = (sub["rms_mean"] + sub["rms_std"]).values
        vals = vals[np.isfinite(vals)]
        if vals.size:
            ax.set_ylim(0.0, 1.15 * float(np.percentile(vals, 98)))
        ax.set_ylabel("residual RMS [rad]")
        ax.set_title(_label(sel), fontsize=10)
        ax.tick_params(labelbottom=False)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right")
        wm, ws = sub["wind_speed_mean"].values, sub["wind_speed_std"].values
        axw.plot(t, wm, color="k", lw=0.8)
        axw.fill_between(t, wm - ws, wm + ws, color="0.5", alpha=0.3, lw=0)
        axw.set_ylabel("wind [m/s]")
        axw.set_xlabel("time [s]")
    note = ds.attrs.get("wind_note", "")
    fig.suptitle(f"{ds.attrs.get('experiment', '')}: mean over {ds.sizes['realisation']} "
                 f"realisations, 1σ bands; noise {ds.attrs.get('noise_reference_kind', '?')} "
                 f"reference" + ("\nnights: synthetic ARTFIMA stand-ins" if "synthetic" in note
                                 else ""), fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_coefficients(ds, path: str) -> str | None:
    """Coefficient maps (newest frame, s × s taps) per predictor and snapshot (Fig. 4, left).

    Regressors are ordered ``q · s² + a · s + b`` (lag-major, then row-major), so the newest
    frame's taps are the first s². Averaged over realisations, first case, first point.
    Returns None when the dataset holds no coefficients.
    """
    names = [v[len("coefficients_"):] for v in ds.data_vars if v.startswith("coefficients_")]
    if not names:
        return None
    plt = _mpl()
    sel0 = case_selections(ds)[0]
    snaps = ds["snapshot"].values
    rows, cols = len(names), len(snaps)
    if cols == 1:  # one snapshot: predictors side by side, like the paper's Fig. 4
        rows, cols = 1, len(names)
    fig, grid = plt.subplots(rows, cols, squeeze=False, figsize=(2.8 * cols + 0.8, 2.6 * rows),
                             constrained_layout=True)
    axes = grid if len(snaps) > 1 else grid.T
    cfg = _config(ds)
    direction = float(cfg.get("atmosphere", {}).get("wind_direction", 0.0))
    for i, name in enumerate(names):
        s = int(ds["spatial_order"].sel(predictor=name).values)
        coef = ds[f"coefficients_{name}"]
        coef = coef.sel(sel0) if sel0 else coef
        for j in range(len(snaps)):
            ax = axes[i, j]
            c = coef.isel(snapshot=j, point=0).mean("realisation").values[: s * s]
            img = c.reshape(s, s)
            lim = max(float(np.nanmax(np.abs(img))), 1e-12)
            im = ax.imshow(img, cmap="RdBu_r", vmin=-lim, vmax=lim, origin="lower")
            ax.add_patch(plt.Rectangle((s // 2 - 0.5, s // 2 - 0.5), 1, 1, fill=False,
                                       ec="red", lw=1.5))
            for (a, b), val in np.ndenumerate(img):
                ax.text(b, a, f"{val:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if abs(val) > 0.6 * lim else "black")
            ang = np.deg2rad(direction)
            ax.annotate("", xy=(s - 0.7, -0.2 + 0.3 * np.sin(ang)),
                        xytext=(s - 0.7 - 0.6 * np.cos(ang), -0.2), annotation_clip=False,
                        arrowprops=dict(arrowstyle="->", color="k"))
            ax.set_title(f"{name}, newest frame, t = {snaps[j]:g} s", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
            fig.colorbar(im, ax=ax, shrink=0.7)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_wind_psd(ds, path: str) -> str:
    """Wind-speed PSD of the simulated series (Welch, averaged over realisations and cases)
    beside the configured ARTFIMA model's one-sided PSD (Fig. 3), both in (m/s)²/Hz."""
    from scipy import signal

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
        from .wind import wind_model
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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _paper_name(name, kind, spatial, temporal, forgetting):
    from .results import PAPER_TABLE2
    if name in PAPER_TABLE2:
        return name
    if kind in ("batch", "classical") and spatial == 1 and temporal == 1:
        return "classical"
    if kind == "reset_batch":
        return "batch"
    if kind == "rls" and forgetting is not None and forgetting < 1:
        return "forgetting"
    return None


def paper_value(name, kind, spatial, temporal, forgetting, sel):
    """The paper's Table 2 ratio for this predictor and case, or None."""
    from .results import PAPER_TABLE2
    key = _paper_name(name, kind, spatial, temporal, forgetting)
    if key is None or "night" not in sel or "L0" not in sel or not sel.get("_night_model", 1):
        return None
    return PAPER_TABLE2[key].get((str(sel["night"]), float(sel["L0"])))


def write_summary(ds, path: str) -> str:
    """``summary.md``: ratios to the ideal beside the paper's Table 2, RMS levels and bands."""
    cfg = _config(ds)
    preds = {p["name"]: p for p in cfg.get("predictors", [])}
    sels = case_selections(ds, night_first=True)
    names = ds["predictor"].values.tolist()
    smoke = bool(ds.attrs.get("smoke", 0))
    lines = [f"# {ds.attrs.get('experiment', '')} — summary", ""]
    if ds.attrs.get("description"):
        lines += [ds.attrs["description"], ""]
    if smoke:
        lines += ["**Smoke run** (shrunk grid, frames and realisations): numbers are not "
                  "meaningful, only the pipeline is exercised.", ""]
    lines += [f"- Realisations per case: {ds.sizes['realisation']}; run length "
              f"{ds.sizes['time'] / float(ds.attrs.get('loop_rate_hz', 1)):g} s; delay "
              f"{ds.attrs.get('delay_frames')} frame(s).",
              f"- Noise reference: {ds.attrs.get('noise_reference', '?')}; per-point noise RMS "
              + ", ".join(f"{float(x):.3g}" for x in np.ravel(ds['noise_rms'].values)) + " rad.",
              f"- Analysis window: {ds.attrs.get('analysis_window_start_s', 0):g} – "
              f"{ds.attrs.get('analysis_window_end_s', 0):g} s "
              f"({ds.attrs.get('analysis_window_rule', '')}).",
              f"- Wind: {ds.attrs.get('wind_note', '')}."]
    if "synthetic" in ds.attrs.get("wind_note", ""):
        lines.append("- The nights below are **synthetic** stand-ins labelled by the paper's "
                     "dates; the paper used the measured TMT series.")
    lines.append("")
    header = "| predictor | " + " | ".join(_label(s) for s in sels) + " |"
    rule = "|---|" + "---|" * len(sels)

    # A night or L0 that is not swept is still a Table 2 case: take it from the config.
    wind, atm = cfg.get("wind", {}), cfg.get("atmosphere", {})
    fixed = {}
    if wind.get("model") == "night" and not isinstance(wind.get("night"), list):
        fixed["night"] = str(wind.get("night"))
    if not isinstance(atm.get("L0"), list):
        fixed["L0"] = atm.get("L0")
    if wind.get("model") != "night":
        fixed["_night_model"] = 0

    def info(name):
        p = preds.get(name, {})
        return (p.get("kind"), p.get("spatial"), p.get("temporal"), p.get("forgetting"))

    if "ratio_to_ideal" in ds:
        ref = ds.attrs.get("reference_predictor", "")
        lines += [f"## Time-mean RMS over that of `{ref}` (paper Table 2)", "",
                  "Ours (paper's value in brackets where the paper has one).", "",
                  header, rule]
        for name in names:
            if name == ref:
                continue
            cells = []
            for sel in sels:
                r = float(ds["ratio_to_ideal"].sel(sel).sel(predictor=name)) if sel else \
                    float(ds["ratio_to_ideal"].sel(predictor=name))
                pv = paper_value(name, *info(name), {**fixed, **sel})
                cells.append(f"{r:.2f}" + (f" ({pv:.2f})" if pv is not None else ""))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Time-mean RMS ± mean 1σ band over the window [rad]", "", header, rule]
    for name in names:
        cells = []
        for sel in sels:
            sub = ds.sel(sel) if sel else ds
            m = float(sub["rms_window_mean"].sel(predictor=name))
            b = float(sub["band_window_mean"].sel(predictor=name))
            cells.append(f"{m:.3f} ± {b:.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += _tracking(ds, names, sels, header, rule)
    lines += _conclusions(ds, preds, sels)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def _tracking(ds, names, sels, header, rule):
    """Settling time after a jump and regret, per predictor and case (mcengine.metrics)."""
    if "regret" not in ds:
        return []
    ref = ds.attrs.get("reference_predictor", "")
    out = []
    settle = ds["settling_time"].values if "settling_time" in ds else np.array([np.nan])
    if not np.isnan(settle).all():
        out += [f"## Settling time after the wind jump [ms] (50 ms-smoothed mean RMS within "
                f"5 % of `{ref}` for good; ∞: not within the run)", "", header, rule]
        for name in names:
            cells = []
            for sel in sels:
                v = float((ds.sel(sel) if sel else ds)["settling_time"].sel(predictor=name))
                cells.append("∞" if np.isinf(v) else f"{v * 1e3:.0f}")
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("")
    out += [f"## Regret over the window: ∫ (rms² − rms_{ref}²) dt [rad² ms], mean ± 1σ over "
            "realisations", "", header, rule]
    for name in names:
        cells = []
        for sel in sels:
            r = (ds.sel(sel) if sel else ds)["regret"].sel(predictor=name) * 1e3
            cells.append(f"{float(r.mean()):.1f} ± {float(r.std(ddof=0)):.1f}")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    out.append("")
    return out


def _conclusions(ds, preds, sels):
    """The paper's conclusions 1, 2 and 4, checked case by case where the roles exist."""
    if "ratio_to_ideal" not in ds:
        return []
    kinds = {n: preds.get(n, {}).get("kind") for n in ds["predictor"].values.tolist()}
    ref = ds.attrs.get("reference_predictor", "")
    lmmse = [n for n, k in kinds.items() if k in ("reset_batch", "rls") and n != ref]
    batch = [n for n, k in kinds.items() if k == "reset_batch"]
    forget = [n for n, k in kinds.items() if k == "rls"
              and (preds[n].get("forgetting") or 1.0) < 1.0]
    if not lmmse:
        return []
    out = ["## The paper's conclusions, checked on these cases", ""]
    r = ds["ratio_to_ideal"]
    ok1 = bool((r.sel(predictor=lmmse) > 1).all())
    out.append(f"1. All LMMSE ratios above 1: **{'yes' if ok1 else 'no'}** "
               f"(min {float(r.sel(predictor=lmmse).min()):.3f}).")
    if batch and forget:
        diff = r.sel(predictor=forget[0]) - r.sel(predictor=batch[0])
        ok2 = bool((diff < 0).all())
        n_ok = int((diff < 0).sum())
        out.append(f"2. Forgetting below reset batch: **{'yes' if ok2 else 'no'}** "
                   f"({n_ok} of {diff.size} cases).")
    out.append("3. s3t5-vs-classical gap smaller than under stationary wind: compare with "
               "`experiments/paper/stationary.yaml` (not decidable from this dataset alone).")
    band = ds["band_window_mean"]
    if ref:
        others = [n for n in ds["predictor"].values.tolist() if n != ref]
        ok4 = bool((band.sel(predictor=ref) < band.sel(predictor=others).min("predictor")).all())
        out.append(f"4. The ideal's spread smallest: **{'yes' if ok4 else 'no'}**.")
    out.append("")
    return out


def make_report(ds, folder: str) -> list:
    """Write every figure that applies and ``summary.md`` into ``folder``; return the paths."""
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
    return paths


def plot_turbulence(ds, folder: str) -> list:
    """Simulated vs theoretical D(r) and D(τ) per case (``outputs.turbulence``).

    The run loop streams and keeps no phase history, so the screens are drawn again here with
    the case's atmosphere, grid, speed and seed (deterministic) and measured by
    :func:`mcengine.turbulence.validation.measure_structure_functions`; lags beyond the grid
    or the run are left out. One ``turbulence_<case>.png`` per case.
    """
    from .turbulence import r0_at_wavelength
    from .turbulence.validation import measure_structure_functions, plot_structure_functions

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

