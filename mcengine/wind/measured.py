"""Measured wind series: CSV / netCDF readers, the Butterworth filter, classification.

A wind file holds time (s, or ISO date-times), speed (m/s) and optionally direction (degrees):

* CSV: a header row naming ``time`` and ``speed`` (``direction`` optional; ``#`` comments and
  blank lines are skipped);
* netCDF: variables ``speed`` (or ``wind_speed``) on a coordinate ``time`` (seconds, or
  datetimes), ``direction`` optional.

Time stamps may be irregular (the TMT anemometer ran at 10–60 Hz) but must be strictly
increasing; every problem is reported as one :class:`~mcengine.errors.InputError` line naming
the file.
"""
from __future__ import annotations

import csv
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .presets import NIGHT_PRESETS

__all__ = ["WindRecord", "read_wind_file", "butterworth_filter", "butterworth_response",
           "classify", "CLASS_RULES", "wind_file_layout"]

_TIME = ("time", "t", "time_s", "seconds")
_SPEED = ("speed", "wind_speed", "v", "speed_mps")
_DIR = ("direction", "wind_direction", "dir")


@dataclass(frozen=True)
class WindRecord:
    """A validated wind series.

    Attributes
    ----------
    t : ndarray (N,)
        Strictly increasing time in s from the first sample.
    speed : ndarray (N,)
        m/s.
    direction : ndarray (N,) or None
        Degrees.
    source : str
        File name, for messages.
    """

    t: np.ndarray
    speed: np.ndarray
    direction: np.ndarray | None
    source: str

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def _to_seconds(values, path, column):
    try:
        return np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        pass
    try:
        stamps = np.asarray(values, dtype="datetime64[ns]")
    except (TypeError, ValueError):
        bad = next((v for v in values if not _is_number(v)), values[0] if len(values) else "")
        raise InputError(f"{path}: expected numbers of seconds or ISO date-times in column "
                         f"'{column}', got {bad!r}") from None
    return (stamps - stamps[0]) / np.timedelta64(1, "s")


def _is_number(v):
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


def _pick(names, wanted, path, what):
    lower = {n.strip().lower(): n for n in names}
    for w in wanted:
        if w in lower:
            return lower[w]
    if what is None:
        return None
    raise InputError(f"{path}: expected a '{wanted[0]}' {what}, got "
                     f"{', '.join(map(str, names)) or 'none'}")


def _data_lines(fh):
    """The lines of a CSV that hold something: no blank lines, no ``#`` comment lines."""
    return (line for line in fh if line.strip() and not line.lstrip().startswith("#"))


def _read_csv_fast(path):
    """``(t, v, d)`` parsed by numpy straight into float arrays (8 bytes a value: a
    2-million-row file needs tens of MB, where Python strings and lists took over 700 MB), or
    None for anything it does not take as plain numbers (ISO time stamps, quoting, empty
    fields, ragged rows): :func:`_read_csv` then reads it and words the problem."""
    with open(path, newline="", encoding="utf-8") as fh:
        lines = _data_lines(fh)
        first = next(lines, None)
        if first is None:
            return None
        header = [h.strip() for h in next(csv.reader([first]))]
        try:
            tcol = _pick(header, _TIME, path, "column")
            vcol = _pick(header, _SPEED, path, "column")
        except InputError:
            return None
        dcol = _pick(header, _DIR, path, None)
        names = [c for c in (tcol, vcol, dcol) if c is not None]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")      # "empty input": the slow path words it
                arr = np.loadtxt(lines, delimiter=",", comments=None, dtype=float, ndmin=2,
                                 usecols=[header.index(c) for c in names])
        except (ValueError, IndexError):
            return None
    if arr.shape[0] == 0 or arr.shape[1] != len(names):
        return None
    cols = [np.ascontiguousarray(arr[:, i]) for i in range(arr.shape[1])]
    return cols[0], cols[1], (cols[2] if dcol is not None else None)


def _read_csv(path):
    fast = _read_csv_fast(path)
    if fast is not None:
        return fast
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(line for line in fh
                                      if line.strip() and not line.lstrip().startswith("#"))]
    if not rows:
        raise InputError(f"{path}: expected a CSV header with time and speed, got an empty file")
    header = [h.strip() for h in rows[0]]
    tcol = _pick(header, _TIME, path, "column")
    vcol = _pick(header, _SPEED, path, "column")
    dcol = _pick(header, _DIR, path, None)
    body = rows[1:]
    cols = {}
    for name in (tcol, vcol, dcol):
        if name is None:
            continue
        j = header.index(name)
        vals = []
        for i, r in enumerate(body):
            if j >= len(r):
                raise InputError(f"{path}: expected {len(header)} fields on line {i + 2}, "
                                 f"got {len(r)}")
            vals.append(r[j].strip())
        cols[name] = vals
    t = _to_seconds(cols[tcol], path, tcol)
    try:
        v = np.array([float(x) if x else math.nan for x in cols[vcol]])
        d = None if dcol is None else np.array([float(x) if x else math.nan for x in cols[dcol]])
    except ValueError as exc:
        raise InputError(f"{path}: expected numbers in columns '{vcol}'"
                         f"{'' if dcol is None else f', {dcol!r}'}, got {exc}") from None
    return t, v, d


def _read_netcdf(path):
    import xarray as xr

    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except Exception as exc:  # netCDF4/HDF5 raise many kinds
        raise InputError(f"{path}: expected a readable netCDF file, got "
                         f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                         ) from None
    with ds:
        names = list(ds.variables)
        vname = _pick(names, _SPEED, path, "variable")
        tname = _pick(names, _TIME, path, "variable")
        dname = _pick(names, _DIR, path, None)
        traw = ds[tname].values
        if np.issubdtype(traw.dtype, np.datetime64):
            t = (traw - traw[0]) / np.timedelta64(1, "s")
        else:
            t = np.asarray(traw, float)
        v = np.asarray(ds[vname].values, float).ravel()
        d = None if dname is None else np.asarray(ds[dname].values, float).ravel()
    return t, v, d


def read_wind_file(path) -> WindRecord:
    """Read and validate a CSV or netCDF wind file.

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    WindRecord

    Raises
    ------
    InputError
        Unreadable file, missing column, NaN, non-monotonic or duplicate time stamps.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: expected an existing CSV or netCDF file, got no such file")
    with open(path, "rb") as fh:
        magic = fh.read(8)
    try:
        if magic[:3] == b"CDF" or magic[:8] == b"\x89HDF\r\n\x1a\n":
            t, v, d = _read_netcdf(path)
        else:
            t, v, d = _read_csv(path)
    except InputError:
        raise
    except UnicodeDecodeError:
        raise InputError(f"{path}: expected a text CSV or a netCDF file, got binary data") \
            from None
    except OSError as exc:
        raise InputError(f"{path}: expected a readable file, got {exc.strerror or exc}") \
            from None
    if t.size != v.size:
        raise InputError(f"{path}: expected one speed per time stamp, got {v.size} speeds for "
                         f"{t.size} times")
    if t.size < 2:
        raise InputError(f"{path}: expected at least 2 samples, got {t.size}")
    for name, arr in (("time", t), ("speed", v), ("direction", d)):
        if arr is not None and not np.all(np.isfinite(arr)):
            i = int(np.flatnonzero(~np.isfinite(arr))[0])
            raise InputError(f"{path}: expected finite {name} values, got NaN at sample {i}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        kind = "a duplicate" if dt[i] == 0 else "a decreasing"
        raise InputError(f"{path}: expected strictly increasing time, got {kind} time "
                         f"{t[i + 1]:.9g} s after {t[i]:.9g} s at sample {i + 1}")
    if np.any(v < 0):
        i = int(np.flatnonzero(v < 0)[0])
        raise InputError(f"{path}: expected non-negative speeds in m/s, got {v[i]:g} at "
                         f"sample {i}")
    return WindRecord(t=t - t[0], speed=v, direction=d, source=path)


def wind_file_layout(path) -> tuple:
    """``(rows, columns, fast)`` of a wind file without reading its values: the samples, the
    columns a read keeps (time, speed and direction if present) and whether a CSV's first
    row is plain numbers (numpy's parser; else the slower Python one). What
    :mod:`mcengine.plan` sizes a read from; rough for a file it cannot make out (its size
    over 8 bytes a value), which the read itself then refuses."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(8)
        if magic[:3] == b"CDF" or magic[:8] == b"\x89HDF\r\n\x1a\n":
            import netCDF4

            with netCDF4.Dataset(path) as nc:
                names = list(nc.variables)
                tname = _pick(names, _TIME, path, "variable")
                cols = 2 + (_pick(names, _DIR, path, None) is not None)
                return int(nc.variables[tname].size), cols, True
        with open(path, newline="", encoding="utf-8") as fh:
            lines = _data_lines(fh)
            header, first = next(lines, None), next(lines, None)
        if header is None:
            return 0, 2, True
        header = [h.strip() for h in next(csv.reader([header]))]
        cols = 2 + (_pick(header, _DIR, path, None) is not None)
        fast = first is not None and all(_is_number(x) for x in first.split(","))
        rows = 0            # line ends, less the header (comment lines: a slight excess)
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 24), b""):
                rows += block.count(b"\n")
        return max(rows - 1, 0), cols, fast
    except (OSError, UnicodeDecodeError, InputError, ValueError, RuntimeError):
        try:
            return os.path.getsize(path) // 8, 3, True
        except OSError:
            return 0, 2, True


# ------------------------------------------------------------------------ filtering
def butterworth_response(f, fs: float, cutoff: float = 10.0, order: int = 4) -> np.ndarray:
    """|H(f)| of :func:`butterworth_filter` on a regular grid at ``fs`` (zero-phase: squared).

    Parameters
    ----------
    f : array_like
        Hz.

    Returns
    -------
    gain : ndarray, shape of ``f``
    """
    from scipy import signal

    sos = signal.butter(order, cutoff, btype="low", fs=fs, output="sos")
    _, h = signal.sosfreqz(sos, worN=np.atleast_1d(np.asarray(f, float)), fs=fs)
    return np.abs(h) ** 2


def butterworth_filter(t, v, cutoff: float = 10.0, order: int = 4,
                       rate_tol: float = 0.05) -> np.ndarray:
    """Zero-phase Butterworth low-pass that removes the anemometer's 20 Hz artefact.

    The anemometer rate varies (10–60 Hz), so the filter is designed for the *local* rate: the
    record is split where the median sampling step over 10-minute blocks changes by more than
    ``rate_tol`` (or at gaps longer than 10 median steps and 0.5 s), each run of ≥ 64 samples
    is linearly resampled onto a regular grid at its own median rate, filtered forwards and
    backwards (``sosfiltfilt``: no delay, squared magnitude response) and interpolated back to the original stamps. A run
    whose Nyquist frequency is at or below 1.05 × ``cutoff`` holds nothing above the cutoff
    and is passed unchanged (a 20 Hz artefact is already aliased at such rates).

    Parameters
    ----------
    t, v : array_like (N,)
        Strictly increasing s and m/s.
    cutoff : float
        −3 dB point (per pass) in Hz; 10 Hz keeps ≤ 5 Hz within 0.01 dB and takes a 20 Hz tone
        at 60 Hz down by ≈ 76 dB with order 4.
    order : int

    Returns
    -------
    v_filtered : ndarray (N,)
    """
    from scipy import signal

    t = np.asarray(t, float)
    v = np.asarray(v, float)
    out = v.copy()
    if t.size < 16:
        return out
    dt = np.diff(t)
    med = np.median(dt)
    # run boundaries: gaps, and 10-minute blocks whose median step differs
    # a gap is where the record stops (not the jitter of an irregular clock)
    breaks = set(np.flatnonzero(dt > max(10 * med, 0.5)) + 1)
    block = np.searchsorted(t, np.arange(t[0], t[-1], 600.0))
    ends = np.r_[block[1:], t.size]
    steps = [np.median(dt[a:b - 1]) if b - a > 2 else med for a, b in zip(block, ends)]
    for i in range(1, len(block)):
        if abs(steps[i] - steps[i - 1]) > rate_tol * steps[i - 1]:
            breaks.add(int(block[i]))
    edges = [0] + sorted(b for b in breaks if 0 < b < t.size) + [t.size]
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a < 64:       # too short for filtfilt's edge padding: left as measured
            continue
        ts, vs = t[a:b], v[a:b]
        step = np.median(np.diff(ts))
        fs = 1.0 / step
        if fs / 2 <= 1.05 * cutoff:
            continue
        sos = signal.butter(order, cutoff, btype="low", fs=fs, output="sos")
        if np.ptp(np.diff(ts)) <= 1e-9 * step:
            out[a:b] = signal.sosfiltfilt(sos, vs)
            continue
        grid = np.arange(ts[0], ts[-1] + 0.5 * step, step)
        g = signal.sosfiltfilt(sos, np.interp(grid, ts, vs))
        out[a:b] = np.interp(ts, grid, g)
    return out


# --------------------------------------------------------------------- classification
#: Thresholds drawn from Table 1 (m/s and degrees).
CLASS_RULES = dict(slow=5.0, fast=8.0, large_speed_std=3.0, large_speed_range=12.0,
                   large_direction_spread=45.0)


def _circular_std_deg(deg):
    a = np.deg2rad(deg)
    R = np.hypot(np.mean(np.cos(a)), np.mean(np.sin(a)))
    return float(np.rad2deg(np.sqrt(-2 * np.log(max(R, 1e-300)))))


def classify(speed, direction=None) -> dict:
    """Classify a night into Table 1's classes.

    Rules (``CLASS_RULES``), tried in this order:

    1. *varying wind direction* (2006-11-22): mean speed < 5 m/s and the direction's circular
       standard deviation > 45° (or no direction given);
    2. *varying wind speed* (2007-06-15): speed std > 3 m/s or 1st–99th percentile range
       > 12 m/s ("0–20 m/s"), with direction spread ≤ 45°;
    3. *realistic frozen flow* (2008-05-09): mean > 8 m/s, neither of the above;
    4. otherwise ``unclassified``.

    Parameters
    ----------
    speed : array_like (N,)
    direction : array_like (N,), optional
        Degrees.

    Returns
    -------
    dict
        ``night`` (preset name or ``None``), ``classification`` and the statistics used.
    """
    v = np.asarray(speed, float)
    mean, std = float(v.mean()), float(v.std())
    lo, hi = np.percentile(v, [1, 99])
    spread = None if direction is None else _circular_std_deg(direction)
    r = CLASS_RULES
    wide_dir = spread is not None and spread > r["large_direction_spread"]
    if mean < r["slow"] and (spread is None or wide_dir):
        night = "2006-11-22"
    elif not wide_dir and (std > r["large_speed_std"] or hi - lo > r["large_speed_range"]):
        night = "2007-06-15"
    elif not wide_dir and mean > r["fast"]:
        night = "2008-05-09"
    else:
        night = None
    return dict(night=night,
                classification="unclassified" if night is None
                else NIGHT_PRESETS[night].classification,
                mean=mean, std=std, p01=float(lo), p99=float(hi), direction_spread=spread)
