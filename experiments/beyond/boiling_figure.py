"""The README's boiling table and docs/boiling.png from a run of experiments/beyond/boiling.yaml.

    python experiments/beyond/boiling_figure.py outputs/boiling/boiling.nc docs/boiling.png

Prints, per predictor and boiling timescale, the time-mean RMS over the ideal's and over the
hold's (paired by realisation, Fieller 95 % intervals: mcengine.stats.ratio_interval).
"""
import sys, math
import numpy as np, xarray as xr
import matplotlib; matplotlib.use("Agg"); import matplotlib.pyplot as plt
from mcengine.stats import ratio_interval
ds = xr.open_dataset(sys.argv[1]); out = sys.argv[2]
per = ds["rms_window_realisation"]          # (boiling_timescale, predictor, realisation)
Ts = ds["boiling_timescale"].values
preds = [p for p in ds.predictor.values]
def lab(T): return "∞" if math.isinf(T) else f"{T:g} s"
def ratios(ref):
    res = {}
    for p in preds:
        r, _, lo, hi = ratio_interval(per.sel(predictor=p).values, per.sel(predictor=ref).values)
        res[p] = (r, lo, hi)
    return res
ri, rh = ratios("ideal"), ratios("hold")
print("| predictor | " + " | ".join(f"T = {lab(T)}" for T in Ts) + " |")
print("|---|" + "---|" * len(Ts))
for p in preds:
    cells = [f"{ri[p][0][k]:.3f} [{ri[p][1][k]:.3f}, {ri[p][2][k]:.3f}] / {rh[p][0][k]:.3f}" for k in range(len(Ts))]
    print(f"| {p} | " + " | ".join(cells) + " |")
print("\nideal RMS (rad):", [f"{v:.4f}" for v in per.sel(predictor='ideal').mean('realisation').values])
print("hold RMS (rad):", [f"{v:.4f}" for v in per.sel(predictor='hold').mean('realisation').values])
fig, axes = plt.subplots(1, 2, figsize=(10, 4))
x = np.arange(len(Ts))
for p in preds:
    for ax, rr in zip(axes, (ri, rh)):
        if ax is axes[0] and p in ("hold", "classical", "ideal"):
            continue                      # off this panel's scale (the README's table)
        r, lo, hi = rr[p]
        ax.errorbar(x, r, yerr=[r - lo, hi - r], marker="o", capsize=3, label=p,
                    color=f"C{preds.index(p)}")
for ax, t in zip(axes, ("s3t5 RMS over the ideal's (exact space-time covariance)", "RMS over the hold's (no prediction)")):
    ax.set_xticks(x, [lab(T) for T in Ts]); ax.set_xlabel("boiling timescale T (exponent 0)")
    ax.set_title(t, fontsize=10); ax.grid(alpha=0.3)
axes[0].legend(fontsize=8); axes[1].legend(fontsize=8)
fig.suptitle("Boiling on the 2008-05-09 night (32 × 32, 0.5 m, L0 = 24 m, 6 realisations, 95 % intervals)", fontsize=10)
fig.tight_layout(); fig.savefig(out, dpi=90)
