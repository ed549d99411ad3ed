"""``mcengine wind fit FILE`` and ``mcengine wind simulate --night ... --hours ... --out ...``."""
from __future__ import annotations

import argparse
import os

from ..errors import InputError

FIT_FORMATS = """\
file formats:
  CSV      a header row naming the columns 'time' (seconds, or ISO date-times such as
           2007-06-15T22:00:00.05) and 'speed' (m/s); 'direction' (degrees) optional.
           Also accepted: t, time_s, seconds / wind_speed, v, speed_mps / wind_direction,
           dir. Lines starting with # and blank lines are skipped. Example:
               time,speed,direction
               0.00,8.41,212
               0.05,8.37,213
  netCDF   a variable 'speed' (or 'wind_speed', m/s) on a coordinate 'time' (seconds or
           datetimes), 'direction' optional; e.g. the output of 'mcengine wind simulate'.
Time stamps may be irregular (10-60 Hz) but must increase strictly; no NaN, no negative
speed. The series must span at least one --segment (600 s by default)."""

__all__ = ["add_commands", "cmd_fit", "cmd_simulate", "night_dataset", "fit_dataset"]


def add_commands(subparsers) -> None:
    """Register the ``wind`` command group on an argparse ``_SubParsersAction``."""
    wind = subparsers.add_parser("wind", help="wind-speed models: fit a file, simulate a night")
    sub = wind.add_subparsers(dest="wind_command", required=True)

    p = sub.add_parser(
        "fit", help="fit the ARTFIMA model to a measured CSV/netCDF series",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fit the paper's ARTFIMA wind-speed model (Whittle likelihood on a\n"
                    "segment-averaged Lomb-Scargle PSD) to a measured series; print the\n"
                    "parameters with standard errors and write <file stem>_psd_fit.png and\n"
                    "<file stem>_psd_fit.nc (the PSDs and parameters, CF-1.8).",
        epilog=FIT_FORMATS)
    p.add_argument("file", help="CSV or netCDF wind file (formats below)")
    p.add_argument("--out", default=".", metavar="DIR",
                   help="folder for the PSD figure and data (default: current folder)")
    p.add_argument("--segment", type=float, default=600.0, metavar="S",
                   help="PSD segment length in s (default: 600); the file must span at "
                        "least one segment, so at least 600 s by default")
    p.add_argument("--fs", type=float, default=20.0, metavar="HZ",
                   help="sampling rate of the fitted model in Hz (default: 20); the fit uses "
                        "frequencies up to fs/2")
    p.add_argument("--no-filter", action="store_true",
                   help="skip the Butterworth low-pass filter (default: filter)")
    p.add_argument("--cutoff", type=float, default=10.0, metavar="HZ",
                   help="Butterworth cut-off in Hz (default: 10)")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("simulate", help="write a synthetic night preset as netCDF")
    p.add_argument("--night", default="2007-06-15",
                   help="2007-06-15 (varying speed), 2008-05-09 (frozen flow), "
                        "2006-11-22 (varying direction)")
    p.add_argument("--hours", type=float, default=1.0)
    p.add_argument("--out", required=True, help="output .nc file")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_simulate)


def cmd_fit(args) -> int:
    """Read, filter, estimate the segment-averaged LS PSD, Whittle-fit, print, plot."""
    from .figures import psd_fit_figure
    from .measured import butterworth_filter, classify, read_wind_file
    from .psd import segment_psd, whittle_fit_psd

    rec = read_wind_file(args.file)
    span = rec.duration * rec.t.size / (rec.t.size - 1)
    if span < args.segment:
        raise InputError(f"{args.file}: expected at least one {args.segment:g} s segment of "
                         f"data, got {span:g} s")
    v = rec.speed if args.no_filter else butterworth_filter(rec.t, rec.speed, args.cutoff)
    # the model lives at fs: frequencies above fs/2 are neither fitted nor plotted
    est = segment_psd(rec.t, v, segment=args.segment, fmax=args.fs / 2)
    try:
        fit = whittle_fit_psd(est, fs=args.fs)
    except (ValueError, FloatingPointError) as exc:
        raise InputError(f"{args.file}: expected a series the ARTFIMA model can fit, got "
                         f"{exc}") from None
    cls = classify(rec.speed, rec.direction)
    print(f"{args.file}: {rec.t.size} samples, {rec.duration / 3600:.3g} h, "
          f"{est.n_segments} segment(s) of {args.segment:g} s; mean {cls['mean']:.3g} m/s, "
          f"std {cls['std']:.3g} m/s; class: {cls['classification']}")
    print(f"ARTFIMA Whittle fit (fs = {args.fs:g} Hz, ± 1 standard error):")
    print(fit.describe(multiline=True))
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.splitext(os.path.basename(args.file))[0]
    path = psd_fit_figure(est, fit, os.path.join(args.out, f"{stem}_psd_fit.png"),
                          title=f"{stem}: wind-speed PSD and ARTFIMA fit")
    print(f"figure: {path}")
    from ..results import write_netcdf

    nc = write_netcdf(fit_dataset(est, fit, args), os.path.join(args.out, f"{stem}_psd_fit.nc"))
    print(f"data: {nc}")
    return 0


def fit_dataset(est, fit, args):
    """The ``wind fit`` result as a CF-labelled dataset: the segment-averaged PSD estimate and
    the fitted model's PSD on ``frequency`` (Hz), the parameters with their standard errors as
    attributes (``fit_<name>``, ``fit_<name>_stderr``).

    Parameters
    ----------
    est : PSDEstimate
    fit : ARTFIMA
    args : argparse.Namespace
        The command's options (file, segment, fs, filter), recorded in the attributes.

    Returns
    -------
    xarray.Dataset
    """
    import numpy as np
    import xarray as xr

    f = np.asarray(est.f, float)
    attrs = {
        "title": f"ARTFIMA fit of the wind-speed series {os.path.basename(args.file)}",
        "Conventions": "CF-1.8",
        "source": "mcengine wind fit",
        "history": f"mcengine wind fit {os.path.basename(args.file)} --segment "
                   f"{args.segment:g} --fs {args.fs:g}"
                   + (" --no-filter" if args.no_filter else f" --cutoff {args.cutoff:g}"),
        "method": "Whittle likelihood on the segment-averaged Lomb-Scargle PSD; standard "
                  "errors from the inverse Hessian",
        "n_segments": int(est.n_segments), "segment_s": float(est.segment),
        "fs_model_hz": float(fit.fs),
    }
    names = ["d", "lam", *(f"phi{j + 1}" for j in range(len(fit.phi))),
             *(f"theta{j + 1}" for j in range(len(fit.theta))), "sigma2"]
    values = [fit.d, fit.lam, *fit.phi, *fit.theta, fit.sigma2]
    for name, v in zip(names, values):
        attrs[f"fit_{name}"] = float(v)
        if fit.stderr.get(name) is not None:
            attrs[f"fit_{name}_stderr"] = float(fit.stderr[name])
    unit = "m2 s-2 Hz-1"
    band = f <= fit.fs / 2
    model = np.where(band, fit.psd(np.where(band, f, fit.fs / 4)), np.nan)
    return xr.Dataset(
        {"psd_estimate": ("frequency", np.asarray(est.S, float), {
            "units": unit, "long_name": "wind-speed PSD, segment-averaged Lomb-Scargle "
            "estimate (one-sided)"}),
         "psd_model": ("frequency", np.asarray(model, float), {
             "units": unit, "long_name": "wind-speed PSD of the fitted ARTFIMA model "
             "(one-sided; NaN above fs/2)"})},
        coords={"frequency": ("frequency", f, {"units": "Hz", "long_name": "frequency"})},
        attrs=attrs)


def night_dataset(night, hours: float, seed: int = 0):
    """A synthetic night as an ``xarray.Dataset`` (time in s, speed in m/s, model attributes).

    Parameters
    ----------
    night : str
        Preset name.
    hours : float
    seed : int
        The night of ``simulate_night(night, hours, seed)`` (the night every case of an
        experiment with that seed uses).

    Returns
    -------
    xarray.Dataset
        ``speed(time)``.
    """
    import numpy as np
    import xarray as xr

    from .presets import night_preset
    from .series import simulate_night

    p = night_preset(night, "--night")
    t, v = simulate_night(p.name, hours, seed)
    m = p.model
    attrs = {
        "title": f"synthetic wind-speed night {p.name} ({p.classification})",
        "comment": "SYNTHETIC stand-in for a Table 1 night of van Kooten et al.; the measured "
                   "TMT sonic-anemometer data are not available. Exact ARTFIMA draw "
                   "(circulant embedding), v = |mean + x|.",
        "Conventions": "CF-1.8",
        "night": p.name, "classification": p.classification, "mean_speed": p.mean,
        "std_speed": p.std, "psd_gain_sigma2": m.sigma2, "seed": int(seed),
        "hours": float(hours), "source": "mcengine wind simulate",
        "history": f"mcengine wind simulate --night {p.name} --hours {float(hours):g} "
                   f"--seed {int(seed)}",
    }
    for k, val in m.to_attrs().items():
        attrs[f"artfima_{k}"] = np.asarray(val, float) if isinstance(val, list) else val
    return xr.Dataset(
        {"speed": ("time", np.asarray(v), {"units": "m s-1", "long_name": "wind speed",
                                            "standard_name": "wind_speed"})},
        coords={"time": ("time", np.asarray(t), {"units": "s", "standard_name": "time",
                                                 "axis": "T",
                                                 "long_name": "time since start of night"})},
        attrs=attrs)


def cmd_simulate(args) -> int:
    """Write a night preset to netCDF atomically (temporary name, then os.replace)."""
    if not args.hours > 0:
        raise InputError(f"--hours: expected a positive number of hours, got {args.hours:g}")
    ds = night_dataset(args.night, args.hours, args.seed)
    out = os.fspath(args.out)
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise InputError(f"--out: expected a file in an existing folder, got {out}")
    from ..results import write_netcdf

    write_netcdf(ds, out)  # atomic, CF-1.8 clean, the user's umask
    print(f"{out}: {ds.sizes['time']} samples of {ds.attrs['title']} "
          f"(mean {float(ds.speed.mean()):.3g} m/s, std {float(ds.speed.std()):.3g} m/s)")
    return 0
