"""Simulated vs theoretical structure functions: the check a user runs before trusting results.

:func:`measure_structure_functions` drives :class:`PhaseScreens` at a constant speed and
measures the spatial D(r) along both grid axes and the temporal D(τ) at each point, per
realisation; :func:`plot_structure_functions` draws both against von Kármán theory (log–log,
mean and 1σ band across realisations). ``experiments/validation/turbulence.yaml`` runs them.
"""
from __future__ import annotations

import numpy as np
from .._torch import torch

from .screens import PhaseScreens
from .von_karman import von_karman_structure_function

__all__ = ["measure_structure_functions", "plot_structure_functions"]


def measure_structure_functions(r0, L0, speed=12.0, n=32, pitch=0.5, realisations=6,
                                duration=4.0, dt=1e-3, seed=0, sampling="point",
                                backend="torch", lags=(0.5, 1.0, 2.0, 5.0, 10.0),
                                taus=(1e-3, 2e-3, 5e-3, 1e-2, 1e-1)):
    """Measure D(r) and D(τ) of simulated screens.

    Parameters
    ----------
    r0, L0 : float
        Fried parameter at the phase's wavelength and outer scale, metres.
    speed : float
        Constant wind speed, m/s.
    n, pitch, realisations, duration, dt, seed, sampling, backend
        As for :class:`PhaseScreens`.
    lags : sequence of float
        Spatial lags in metres (multiples of the pitch, below n · pitch).
    taus : sequence of float
        Time lags in seconds (multiples of dt, below the duration).

    Returns
    -------
    dict
        ``r`` (L,), ``D_r`` (R, L) simulated, ``theory_r`` (L,), ``tau`` (M,), ``D_tau`` (R, M),
        ``theory_tau`` (M,), all rad² and SI units, plus the parameters.
    """
    frames = int(round(duration / dt))
    screens = PhaseScreens(n=n, pitch=pitch, r0=r0, L0=L0, dt=dt, realisations=realisations,
                           seed=seed, duration=duration, max_speed=speed, sampling=sampling,
                           backend=backend, dtype=torch.float64)
    phi = screens.steps(torch.full((realisations, frames), float(speed)))
    steps = [int(round(r / pitch)) for r in lags]
    d_r = []
    for k in steps:
        dx = ((phi[..., k:] - phi[..., :-k]) ** 2).mean(dim=(1, 2, 3))
        dy = ((phi[..., k:, :] - phi[..., :-k, :]) ** 2).mean(dim=(1, 2, 3))
        d_r.append(0.5 * (dx + dy))
    lagf = [int(round(t / dt)) for t in taus]
    d_t = [((phi[:, k:] - phi[:, :-k]) ** 2).mean(dim=(1, 2, 3)) for k in lagf]
    r = np.asarray(steps, float) * pitch
    tau = np.asarray(lagf, float) * dt
    return {
        "r": r, "D_r": torch.stack(d_r, 1).numpy(),
        "theory_r": von_karman_structure_function(r, r0, L0),
        "tau": tau, "D_tau": torch.stack(d_t, 1).numpy(),
        "theory_tau": von_karman_structure_function(speed * tau, r0, L0),
        "r0": r0, "L0": L0, "speed": speed, "backend": backend, "sampling": sampling,
    }


def plot_structure_functions(result, path=None):
    """Draw simulated (mean, 1σ band) and theoretical D(r) and D(τ), log–log.

    Parameters
    ----------
    result : dict or list of dict
        From :func:`measure_structure_functions`; several (e.g. the torch and hcipy backends
        on the same atmosphere) are overlaid, theory drawn from the first.
    path : str, optional
        Where to save a PNG.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt  # the backend is the caller's (the CLI picks Agg)
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    results = [result] if isinstance(result, dict) else list(result)
    first = results[0]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    for i, res in enumerate(results):
        for ax, x, sim in ((axes[0], res["r"], res["D_r"]),
                           (axes[1], res["tau"] * 1e3, res["D_tau"])):
            mean = sim.mean(0)
            std = sim.std(0, ddof=1) if sim.shape[0] > 1 else np.zeros_like(mean)
            ax.fill_between(x, mean - std, mean + std, color=f"C{i}", alpha=0.25)
            ax.loglog(x, mean, "o", color=f"C{i}",
                      label=f"simulated, {res['backend']} backend (mean, ±1 std. dev. band)")
    for ax, x, th_of, xlabel, title in (
            (axes[0], first["r"],
             lambda xx: von_karman_structure_function(xx, first["r0"], first["L0"]),
             "separation r [m]", "spatial D(r)"),
            (axes[1], first["tau"] * 1e3,
             lambda xx: von_karman_structure_function(first["speed"] * xx * 1e-3, first["r0"],
                                                      first["L0"]),
             "time lag τ [ms]", f"temporal D(τ) at {first['speed']:g} m/s")):
        xx = np.geomspace(x.min(), x.max(), 100)
        ax.loglog(xx, th_of(xx), "k-", label="von Kármán theory")
        # plain-number labels on 1-2-5 ticks only: the default minor labels (2×10⁰, 3×10⁰,
        # ...) collide on axes spanning about a decade
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(xlabel)
        ax.set_ylabel("structure function D [rad²]")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle(f"Phase structure functions of the simulated screens against von Kármán theory\n"
                 f"(r0 = {first['r0']:.3f} m at the science wavelength, L0 = {first['L0']:g} m)",
                 fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig
