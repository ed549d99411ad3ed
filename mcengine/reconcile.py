"""How far a run is from the paper's Table 2, setting by setting, and which conclusions hold.

A *setting* is one combination of every sweep coordinate except the paper's cases (``night`` and
``L0``) together with one classical variant (each s1t1 predictor of the dataset: a gain per
point over 50 frames, or one gain per realisation) — e.g. (hcipy, oversampling 2, noise 1e-4 of
C(0), classical per point). For each setting the 18 entries of Table 2 (classical, reset batch,
forgetting × 3 nights × 2 outer scales) are the ratios to the ideal with their paired 95 %
intervals (:func:`mcengine.stats.ratio_interval`), and the distance to the paper is

    d = sqrt( mean over the entries of (ln ours − ln paper)² ),

so d = 0.10 means the entries are off by about 10 % in the RMS sense. The paper's conclusions
are decided per case from intervals (yes / no / not resolved, :func:`mcengine.stats.verdict`)
and summarised over the six cases:

1. every LMMSE ratio above 1 (reset batch and forgetting);
2. forgetting below reset batch (paired difference of ratios);
3. the s3t5 advantage over the classical predictor under varying wind is smaller than the
   stationary optimum's: the classical/forgetting ratio against the analytic stationary
   s1t1/s3t5 RMS ratio at the case's mean wind speed (von Kármán theory; with another generator
   only indicative, and marked so);
4. the ideal's spread across realisations the smallest (paired bootstrap of the smallest
   excess of another predictor's band).

``python -m mcengine.reconcile DATASET.nc [...] --out DIR`` writes ``reconcile.md`` and
``reconcile.png`` (the map: each entry's log-ratio to the paper, per setting).
"""
from __future__ import annotations

import argparse
import itertools
import math
import os
import sys

import numpy as np
import yaml

from .errors import InputError
from .plots import _mpl
from .predictors import analytic_predictor
from .registry import predictor_kinds
from .results import PAPER_TABLE2, open_dataset
from .stats import bootstrap_interval, ratio_interval, verdict
from .turbulence import r0_at_wavelength

__all__ = ["settings", "reconcile_rows", "write_reconciliation", "main"]

_CASES = [("2007-06-15", 24.0), ("2007-06-15", 80.0), ("2008-05-09", 24.0),
          ("2008-05-09", 80.0), ("2006-11-22", 24.0), ("2006-11-22", 80.0)]


def _roles(ds):
    """Predictor names by Table 2 role: classical variants, reset batch, forgetting, ideal."""
    cfg = yaml.safe_load(ds.attrs.get("config", "")) or {}
    preds = {p["name"]: p for p in cfg.get("predictors", [])}
    names = ds["predictor"].values.tolist()
    role = {}
    for n in names:
        p = preds.get(n, {})
        cls = predictor_kinds.get(p.get("kind")) if isinstance(p.get("kind"), str) else None
        role[n] = cls.paper_role(p.get("spatial", 3), p.get("temporal", 1), p) if cls else None
    s1t1 = [n for n in names if role[n] == "classical"]
    batch = [n for n in names if role[n] == "batch"]
    forget = [n for n in names if role[n] == "forgetting"]
    ideal = ds.attrs.get("reference_predictor") or ""
    return s1t1, batch[:1], forget[:1], ideal


def settings(ds) -> list:
    """Every selection of the sweep coordinates other than night and L0: list of dict."""
    dims = [d for d in ds["ratio_to_ideal"].dims if d not in ("night", "L0", "predictor")]
    values = [ds[d].values.tolist() for d in dims]
    return [dict(zip(dims, combo)) for combo in itertools.product(*values)]


def _sel(ds, sel):
    return ds.sel(sel) if sel else ds


def _stationary_gap(ds, sub, classical, forget):
    """Analytic stationary s1t1/s3t5 RMS ratio at the case's mean wind speed (theory)."""

    cfg = yaml.safe_load(ds.attrs["config"])
    sysd, atm = cfg.get("system", {}), cfg.get("atmosphere", {})
    r0 = r0_at_wavelength(float(atm.get("r0", 0.13)), float(sysd.get("wavelength", 2.2e-6)),
                          float(atm.get("r0_wavelength", 5e-7)))
    L0 = float(sub["L0"]) if "L0" in sub.coords else float(atm.get("L0", 24.0))
    sigma = float(sub["noise_rms"])
    v = float(sub["wind_speed"].mean())
    dt, d = 1.0 / float(sysd.get("loop_rate", 1000.0)), int(sysd.get("delay", 2))
    preds = {p["name"]: p for p in cfg.get("predictors", [])}
    res = []
    for name in (classical, forget):
        p = preds[name]
        _, r = analytic_predictor(int(p.get("spatial", 3)), int(p.get("temporal", 1)),
                                  float(sysd.get("pitch", 0.5)), r0, L0, [v], dt, d,
                                  float(atm.get("wind_direction", 0.0)), sigma ** 2)
        res.append(float(r[0, 0]))
    return math.sqrt(res[0] / res[1])


def _spread_margin(sub, ideal, others, win):
    """Bootstrap interval of the smallest excess of another predictor's band over the ideal's
    (``others``: the setting's predictors)."""
    names = sub["predictor"].values.tolist()
    io = [names.index(n) for n in others]
    ir = names.index(ideal)

    def margin(x):  # (B, predictor, realisation, time) -> (B,)
        with np.errstate(invalid="ignore"):
            band = np.nanmean(np.nanstd(x[..., win], axis=-2, ddof=1), axis=-1)
        return (band[..., io] - band[..., ir:ir + 1]).min(axis=-1)

    x = sub["residual_rms"].transpose("predictor", "realisation", "time").values
    est = float(margin(x[None])[0])
    _, lo, hi = bootstrap_interval(margin, x, axis=-2, batch=20)
    return est, float(lo), float(hi)


def _summary(verdicts):
    """'yes' / 'no' when all cases agree, else the counts."""
    if len(set(verdicts)) == 1:
        return f"{verdicts[0]} (all {len(verdicts)})"
    return ", ".join(f"{v} {verdicts.count(v)}" for v in ("yes", "no", "not resolved")
                     if verdicts.count(v))


def reconcile_rows(ds, label: str = "") -> list:
    """One row per setting: entries, distance and conclusions.

    Parameters
    ----------
    ds : xarray.Dataset
        A results dataset with ``night`` and ``L0`` sweeps (the Table 2 cases) and a reference
        (ideal) predictor.
    label : str
        Prefix naming the dataset (e.g. the generator) in each row's setting.

    Returns
    -------
    list of dict
        ``setting`` (str), ``entries`` {(role, night, L0): (ratio, lower, upper, paper)},
        ``distance`` (float), ``conclusions`` {1..4: str}, ``cases`` (int).
    """
    if "ratio_to_ideal" not in ds or "night" not in ds.sizes or "L0" not in ds.sizes:
        raise ValueError("reconcile: expected a dataset with night and L0 sweeps and a "
                         "reference predictor (ratio_to_ideal)")
    s1t1, batch, forget, ideal = _roles(ds)
    if not (s1t1 and batch and forget and ideal):
        raise ValueError("reconcile: expected an s1t1 classical, a reset batch, a forgetting "
                         "RLS and an ideal predictor")
    theory = "torch" == (yaml.safe_load(ds.attrs["config"]).get("atmosphere", {})
                         .get("backend", "torch"))
    t = ds["time"].values
    a = ds.attrs.get("analysis_window_start_s", 0.0)
    b = ds.attrs.get("analysis_window_end_s", np.inf)
    win = (t >= a - 1e-12) & (t <= b + 1e-12)
    rows = []
    for sel, classical in itertools.product(settings(ds), s1t1):
        sub_all = _sel(ds, sel)
        entries, logs, v = {}, [], {1: [], 2: [], 3: [], 4: []}
        for night, L0 in _CASES:
            if night not in ds["night"].values.tolist() or L0 not in ds["L0"].values.tolist():
                continue
            sub = sub_all.sel(night=night, L0=L0)
            for role, name in (("classical", classical), ("batch", batch[0]),
                               ("forgetting", forget[0])):
                r = float(sub["ratio_to_ideal"].sel(predictor=name))
                lo, hi = sub["ratio_to_ideal_ci"].sel(predictor=name).values.tolist()
                paper = PAPER_TABLE2[role][(night, L0)]
                entries[(role, night, L0)] = (r, lo, hi, paper)
                logs.append(math.log(r / paper))
            lows = [entries[(k, night, L0)][1] for k in ("batch", "forgetting")]
            highs = [entries[(k, night, L0)][2] for k in ("batch", "forgetting")]
            v[1].append(verdict(min(lows) - 1, min(highs) - 1))
            per = sub["rms_window_realisation"]
            _, _, lo, hi = ratio_interval(per.sel(predictor=batch[0]).values
                                          - per.sel(predictor=forget[0]).values,
                                          per.sel(predictor=ideal).values)
            v[2].append(verdict(float(lo), float(hi)))
            # 3: gap under varying wind = classical/forgetting (a paired ratio) below the
            # stationary optimum's s1t1/s3t5 ratio
            gap, _, glo, ghi = ratio_interval(per.sel(predictor=classical).values,
                                              per.sel(predictor=forget[0]).values)
            stat = _stationary_gap(ds, sub, classical, forget[0])
            v[3].append(verdict(stat - float(ghi), stat - float(glo)))
            _, lo4, hi4 = _spread_margin(sub, ideal, [classical, batch[0], forget[0]], win)
            v[4].append(verdict(lo4, hi4))
        name = ", ".join(f"{k} {val:g}" if isinstance(val, float) else f"{k} {val}"
                         for k, val in sel.items())
        rows.append({
            "setting": " · ".join(x for x in (label, name, f"classical = {classical}") if x),
            "entries": entries,
            "distance": math.sqrt(float(np.mean(np.square(logs)))) if logs else math.nan,
            "conclusions": {k: _summary(x) for k, x in v.items()},
            "theory_gap": theory,
            "cases": len(logs) // 3,
        })
    return rows


def _cell(e):
    r, lo, hi, paper = e
    return f"{r:.2f} [{lo:.2f}, {hi:.2f}] ({paper:.2f})"


def write_reconciliation(datasets, folder: str, labels=None) -> list:
    """Write ``reconcile.md`` and ``reconcile.png`` for datasets of the Table 2 cases.

    Parameters
    ----------
    datasets : sequence of xarray.Dataset
    folder : str
    labels : sequence of str, optional
        One name per dataset (default: its backend and grid size).

    Returns
    -------
    list of str
        Paths written.
    """

    rows = []
    for i, ds in enumerate(datasets):
        cfg = yaml.safe_load(ds.attrs["config"])
        atm, n = cfg.get("atmosphere", {}), cfg.get("system", {}).get("n", 74)
        label = (labels[i] if labels else
                 f"{'exact strip' if atm.get('backend', 'torch') == 'torch' else 'hcipy'}, "
                 f"{n} x {n}")
        rows += reconcile_rows(ds, label)
    rows.sort(key=lambda r: r["distance"])
    os.makedirs(folder, exist_ok=True)
    keys = list(rows[0]["entries"]) if rows else []
    lines = ["# How this run relates to the paper's Table 2", "",
             "Distance d = RMS over the entries of ln(ours / paper) (0.10: about 10 % off). "
             "Ratios to the ideal with paired 95 % intervals, the paper's in brackets. "
             "Conclusions per case from 95 % intervals, counted over the cases: "
             "(1) all LMMSE ratios above 1, (2) forgetting below reset batch, (3) the s3t5 "
             "advantage over the classical smaller than the stationary optimum's (analytic, "
             "von Kármán; only indicative for another generator), (4) the ideal's spread "
             "smallest.", "",
             "| setting | d | (1) | (2) | (3) | (4) |", "|---|---|---|---|---|---|"]
    for r in rows:
        c = r["conclusions"]
        three = c[3] if r["theory_gap"] else f"{c[3]} (indicative)"
        lines.append(f"| {r['setting']} | {r['distance']:.3f} | {c[1]} | {c[2]} | {three} | "
                     f"{c[4]} |")
    lines += ["", "## Entries", "", "| setting | " + " | ".join(
        f"{k[0]} {k[1]} L0 {k[2]:g}" for k in keys) + " |",
        "|---|" + "---|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['setting']} | " + " | ".join(_cell(r["entries"][k]) for k in keys)
                     + " |")
    md = os.path.join(folder, "reconcile.md")
    with open(md + ".tmp", "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(md + ".tmp", md)
    out = [md]
    if rows:
        plt = _mpl()
        M = np.array([[math.log(r["entries"][k][0] / r["entries"][k][3]) for k in keys]
                      for r in rows])
        fig, ax = plt.subplots(figsize=(12, 0.3 * len(rows) + 3.0), constrained_layout=True)
        lim = max(0.1, float(np.nanmax(np.abs(M))))
        im = ax.imshow(M, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
        ax.set_xticks(range(len(keys)), [f"{k[0]}  {k[1][5:]}  {k[2]:g} m" for k in keys],
                      fontsize=7, rotation=90)
        ax.set_yticks(range(len(rows)), [f"{r['setting']}  (d = {r['distance']:.2f})"
                                         for r in rows], fontsize=7)
        ax.set_xlabel("Table 2 entry (predictor, night month-day, outer scale in m)")
        cb = fig.colorbar(im, ax=ax)
        cb.set_label("ln(our ratio / paper's ratio): red above the paper, blue below")
        ax.set_title("Distance of each setting from the paper's Table 2 (closest at the top)",
                     fontsize=9)
        png = os.path.join(folder, "reconcile.png")
        fig.savefig(png + ".tmp.png", dpi=110)
        plt.close(fig)
        os.replace(png + ".tmp.png", png)
        out.append(png)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m mcengine.reconcile",
                                description="Map datasets of the Table 2 cases against the "
                                            "paper's table: reconcile.md and reconcile.png.")
    p.add_argument("datasets", nargs="+", help="results .nc files")
    p.add_argument("--out", required=True, help="output folder")
    args = p.parse_args(argv)
    try:
        paths = write_reconciliation([open_dataset(f) for f in args.datasets], args.out)
    except (InputError, ValueError, OSError) as exc:
        print(f"mcengine: error: {exc}", file=sys.stderr)
        return 2
    print("wrote " + ", ".join(paths))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
