"""The README's boiling table and docs/boiling.png from a run of experiments/beyond/boiling.yaml.

    python experiments/beyond/boiling_figure.py outputs/boiling/boiling.nc docs/boiling.png

Prints, per predictor and boiling timescale, the time-mean RMS over the ideal's (the
dataset's ``ratio_to_ideal`` and its interval) and over the hold's (paired by realisation,
Fieller 95 % intervals: mcengine.stats.ratio_interval, as the dataset's own ratios).
"""
import math
import sys

import matplotlib
import numpy as np
import xarray as xr

from mcengine.stats import ratio_interval

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

#: off the left panel's scale (their ratios are in the table)
OFF_SCALE = ("hold", "classical", "ideal")


def label(T):
    return "∞" if math.isinf(T) else f"{T:g} s"


def main(path, out):
    ds = xr.open_dataset(path)
    per = ds["rms_window_realisation"]              # (boiling_timescale, predictor, realisation)
    Ts, preds = ds["boiling_timescale"].values, list(ds["predictor"].values)
    ci = ds["ratio_to_ideal_ci"]
    to_ideal = {p: (ds["ratio_to_ideal"].sel(predictor=p).values,
                    ci.sel(predictor=p).isel(ci_bound=0).values,
                    ci.sel(predictor=p).isel(ci_bound=1).values) for p in preds}
    hold = per.sel(predictor="hold").values
    to_hold = {}
    for p in preds:
        r, _, lo, hi = ratio_interval(per.sel(predictor=p).values, hold)
        to_hold[p] = (r, lo, hi)
    print("| predictor | " + " | ".join(f"T = {label(T)}" for T in Ts) + " |")
    print("|---|" + "---|" * len(Ts))
    for p in preds:
        (r, lo, hi), h = to_ideal[p], to_hold[p][0]
        print(f"| {p} | " + " | ".join(f"{r[k]:.3f} [{lo[k]:.3f}, {hi[k]:.3f}] / {h[k]:.3f}"
                                       for k in range(len(Ts))) + " |")
    for p in ("ideal", "hold"):
        print(f"{p} RMS (rad):", [f"{v:.4f}" for v in per.sel(predictor=p).mean("realisation").values])

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(Ts))
    for p in preds:
        for ax, ratios in zip(axes, (to_ideal, to_hold)):
            if ax is axes[0] and p in OFF_SCALE:
                continue
            r, lo, hi = ratios[p]
            ax.errorbar(x, r, yerr=[r - lo, hi - r], marker="o", capsize=3, label=p,
                        color=f"C{preds.index(p)}")
    for ax, title in zip(axes, ("s3t5 RMS over the ideal's (exact space-time covariance)",
                                "RMS over the hold's (no prediction)")):
        ax.set_xticks(x, [label(T) for T in Ts])
        ax.set_xlabel("boiling timescale T (exponent 0)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Boiling on the 2008-05-09 night (32 × 32, 0.5 m, L0 = 24 m, 6 realisations, "
                 "95 % intervals)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=90)


if __name__ == "__main__":
    main(*sys.argv[1:3])
