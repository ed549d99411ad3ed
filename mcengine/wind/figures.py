"""Wind figures: the PSD fit (paper Fig. 3 analogue) and the night presets (Figs. 1–2 analogues).

Both write a PNG and return its path; matplotlib runs headless (Agg).
"""
from __future__ import annotations

import os

import numpy as np

from .artfima import ARTFIMA
from .presets import NIGHT_PRESETS
from .psd import PSDEstimate
from .series import simulate_night

__all__ = ["psd_fit_figure", "presets_figure"]


def _plt():
    import matplotlib.pyplot as plt  # the backend is the caller's (the CLI picks Agg)

    return plt


def _save(fig, path):
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part.png"
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)
    return path


def psd_fit_figure(est: PSDEstimate, fit: ARTFIMA | None, path, paper: ARTFIMA | None = None,
                   title: str = "") -> str:
    """Log–log plot of a segment-averaged PSD, the fitted model and the paper's model.

    The paper's Eq. 3 gives the shape only, so its gain is matched to the estimate (least
    squares in log S over the plotted band) and the legend says so.

    Parameters
    ----------
    est : PSDEstimate
        Estimate, black.
    fit : ARTFIMA or None
        Fitted model, red, with its ±2σ band of log Φ when it has a covariance.
    path : str
        PNG to write.
    paper : ARTFIMA, optional
        Default: the paper's Eq. 3 model.

    Returns
    -------
    str
        ``path``.
    """
    plt = _plt()
    paper = ARTFIMA() if paper is None else paper
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.loglog(est.f, est.S, color="k", lw=0.8,
              label=f"estimate (Lomb-Scargle, mean of {est.n_segments} × {est.segment:g} s "
                    "segments)")
    fmax = min(est.f.max(), paper.fs / 2)
    f = np.logspace(np.log10(est.f.min()), np.log10(fmax), 400)
    if fit is not None:
        S = fit.psd(f)
        ax.loglog(f, S, color="r", lw=1.5, label=f"ARTFIMA fit (d={fit.d:.3g}, λ={fit.lam:.3g})")
        se = fit.shape_log_stderr(2 * np.pi * f / fit.fs)
        if np.all(np.isfinite(se)):
            ax.fill_between(f, S * np.exp(-2 * se), S * np.exp(2 * se), color="r", alpha=0.2,
                            lw=0, label="fit ±2 standard errors of log PSD")
    band = (est.f <= fmax)
    gain = np.exp(np.mean(np.log(est.S[band]) - np.log(paper.psd(est.f[band]))))
    ax.loglog(f, gain * paper.psd(f), color="tab:blue", ls="--", lw=1.2,
              label="paper Eq. 3 (gain matched)")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD [(m/s)²/Hz]")
    ax.set_title(title or "wind-speed PSD and ARTFIMA fit")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def presets_figure(path, hours: float = 8.0, seed: int = 0) -> str:
    """Time series (left) and speed histograms (right) of the three synthetic night presets.

    Parameters
    ----------
    path : str
        PNG to write.
    hours : float
        Night length.
    seed : int
        Nights are those of ``simulate_night(name, hours, seed)``.
    """

    plt = _plt()
    fig, axes = plt.subplots(len(NIGHT_PRESETS), 2, figsize=(9, 7),
                             gridspec_kw=dict(width_ratios=(3, 1)), sharey="row")
    for row, (name, p) in zip(axes, NIGHT_PRESETS.items()):
        t, v = simulate_night(name, hours, seed)
        step = max(1, t.size // 20000)  # plotting every sample of 8 h adds nothing visible
        row[0].plot(t[::step] / 3600, v[::step], lw=0.4, color="k")
        row[0].set_ylabel("speed [m/s]")
        row[0].set_title(f"{name}: {p.classification} (synthetic)", fontsize=9)
        row[1].hist(v, bins=60, orientation="horizontal", color="0.4")
        row[1].set_xlabel("number of samples")
    axes[-1, 0].set_xlabel("time [h]")
    fig.suptitle("Synthetic stand-ins for Table 1's nights (measured TMT data not available)",
                 fontsize=10)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
