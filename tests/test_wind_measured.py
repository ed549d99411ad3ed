"""Measured wind files: readers, validation, Butterworth filter, classification."""
import numpy as np
import pytest
import xarray as xr

from mcengine.errors import InputError
from mcengine.wind import (NIGHT_PRESETS, butterworth_filter, butterworth_response, classify,
                           read_wind_file, simulate_night)


def amplitude(t, y, f):
    """Least-squares amplitude of a tone at f (with a constant)."""
    A = np.c_[np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t), np.ones_like(t)]
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return np.hypot(c[0], c[1])


PASS = [0.002, 0.01, 0.1, 1.0, 5.0]


def test_butterworth_at_60_hz():
    """A 20 Hz tone in a 60 Hz series loses ≥ 40 dB; tones at 0.002–5 Hz pass within 1 dB
    (amplitudes fitted over the central 80 % to leave out the filtfilt edge transients)."""
    fs, T = 60.0, 3000.0
    t = np.arange(int(T * fs)) / fs
    y = 8.0 + sum(np.cos(2 * np.pi * f * t + i) for i, f in enumerate(PASS))
    y += 0.5 * np.cos(2 * np.pi * 20.0 * t)
    out = butterworth_filter(t, y)
    mid = (t > 0.1 * T) & (t < 0.9 * T)
    assert 20 * np.log10(amplitude(t[mid], out[mid], 20.0) / 0.5) <= -40
    for f in PASS:
        assert abs(20 * np.log10(amplitude(t[mid], out[mid], f))) < 1.0, f
    # the design itself (zero-phase: squared magnitude)
    g = 20 * np.log10(butterworth_response([20.0, 5.0, 0.002], 60.0))
    assert g[0] <= -40 and abs(g[1]) < 1 and abs(g[2]) < 1e-6


def test_butterworth_designed_for_the_local_rate():
    """A record whose rate changes from 60 Hz to 48 Hz (each jittered by 0.2 %): the 20 Hz
    tone is removed (≥ 40 dB) in both parts and 1 Hz passes within 1 dB."""
    rng = np.random.default_rng(0)
    t1 = np.arange(0, 1200, 1 / 60.0)
    t2 = np.arange(1200, 2400, 1 / 48.0)
    t = np.r_[t1, t2]
    t = t + rng.uniform(-0.001, 0.001, t.size) / 60.0
    y = np.cos(2 * np.pi * 1.0 * t) + np.cos(2 * np.pi * 20.0 * t)
    out = butterworth_filter(t, y)
    for lo, hi in [(100, 1100), (1300, 2300)]:
        sel = (t > lo) & (t < hi)
        assert 20 * np.log10(amplitude(t[sel], out[sel], 20.0)) <= -40
        assert abs(20 * np.log10(amplitude(t[sel], out[sel], 1.0))) < 1


def test_butterworth_leaves_low_rate_records_alone():
    """At 20 Hz the artefact is already aliased and nothing lies above a 10 Hz cut-off."""
    t = np.arange(4000) / 20.0
    y = np.random.default_rng(1).standard_normal(t.size)
    np.testing.assert_array_equal(butterworth_filter(t, y), y)


def write_csv(path, rows, header="time,speed,direction"):
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return str(path)


def test_read_csv_and_netcdf(tmp_path):
    t = np.cumsum(np.random.default_rng(2).uniform(0.015, 0.05, 500))
    v = 5 + np.sin(t)
    d = 180 + 10 * np.cos(t)
    p = write_csv(tmp_path / "w.csv", zip(t, v, d))
    rec = read_wind_file(p)
    np.testing.assert_allclose(rec.t, t - t[0])
    np.testing.assert_allclose(rec.speed, v)
    np.testing.assert_allclose(rec.direction, d)
    nc = tmp_path / "w.nc"
    xr.Dataset({"speed": ("time", v)}, coords={"time": t}).to_netcdf(nc, engine="netcdf4")
    rec2 = read_wind_file(nc)
    np.testing.assert_allclose(rec2.speed, v)
    assert rec2.direction is None
    iso = tmp_path / "iso.csv"
    iso.write_text("# comment\ntime,speed\n2008-05-09T10:00:00.0,3\n2008-05-09T10:00:00.5,4\n")
    np.testing.assert_allclose(read_wind_file(iso).t, [0.0, 0.5])


@pytest.mark.parametrize("content,match", [
    ("time,velocity\n0,1\n1,2\n", "expected a 'speed' column, got time, velocity"),
    ("speed\n1\n2\n", "expected a 'time' column"),
    ("time,speed\n0,1\n2,2\n1,3\n", "strictly increasing time, got a decreasing"),
    ("time,speed\n0,1\n1,2\n1,3\n", "strictly increasing time, got a duplicate"),
    ("time,speed\n0,1\n1,nan\n2,3\n", "finite speed values, got NaN at sample 1"),
    ("time,speed\n0,1\n1,\n2,3\n", "finite speed values, got NaN"),
    ("time,speed\n0,1\n1,abc\n", "expected numbers"),
    ("time,speed\n0,1\n1,-2\n", "non-negative speeds"),
    ("time,speed\n0,1\n", "at least 2 samples"),
    ("", "empty file"),
])
def test_bad_csv(tmp_path, content, match):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(InputError, match=match) as err:
        read_wind_file(p)
    msg = str(err.value)
    assert msg.startswith(str(p)) and "\n" not in msg and "expected" in msg


def test_unreadable_files(tmp_path):
    junk = tmp_path / "junk.csv"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match="junk.csv: expected"):
        read_wind_file(junk)
    broken = tmp_path / "broken.nc"
    broken.write_bytes(b"CDF\x01" + b"\x00\xff" * 50)
    with pytest.raises(InputError, match="broken.nc: expected a readable netCDF file"):
        read_wind_file(broken)
    with pytest.raises(InputError, match="no such file"):
        read_wind_file(tmp_path / "absent.csv")
    nc = tmp_path / "nospeed.nc"
    xr.Dataset({"u": ("time", np.ones(3))}, coords={"time": np.arange(3.0)}).to_netcdf(nc)
    with pytest.raises(InputError, match="expected a 'speed' variable"):
        read_wind_file(nc)


@pytest.mark.parametrize("name", list(NIGHT_PRESETS))
def test_presets_classify_as_themselves(name):
    t, v = simulate_night(name, 2.0, seed=4)
    assert classify(v)["night"] == name


def test_classify_uses_direction():
    rng = np.random.default_rng(5)
    slow = 3 + 0.5 * rng.standard_normal(5000)
    assert classify(slow, direction=rng.uniform(0, 360, 5000))["night"] == "2006-11-22"
    fast = 12 + 1.0 * rng.standard_normal(5000)
    assert classify(fast, direction=200 + 5 * rng.standard_normal(5000))["night"] == "2008-05-09"
    # fast wind with a wandering direction fits none of Table 1's classes
    assert classify(fast, direction=rng.uniform(0, 360, 5000))["night"] is None
    varying = np.abs(10 + 5 * rng.standard_normal(5000))
    assert classify(varying, direction=90 + 5 * rng.standard_normal(5000))["night"] == "2007-06-15"
