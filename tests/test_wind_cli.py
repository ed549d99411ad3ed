"""``mcengine wind simulate`` / ``mcengine wind fit`` and the wind figures."""
import os

import numpy as np
import pytest
import xarray as xr

from mcengine.cli import main
from mcengine.wind import simulate_night
from mcengine.wind.figures import presets_figure, psd_fit_figure
from mcengine.wind.psd import segment_psd


def test_simulate_writes_labelled_dataset(tmp_path, capsys):
    out = tmp_path / "night.nc"
    assert main(["wind", "simulate", "--night", "2007-06-15", "--hours", "0.25", "--out",
                 str(out), "--seed", "5"]) == 0
    assert "night.nc" in capsys.readouterr().out
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]
    with xr.open_dataset(out, engine="netcdf4", decode_times=False) as ds:
        assert ds.time.attrs["units"] == "seconds since 1970-01-01 00:00:00"  # nominal date
        assert ds.time.attrs["standard_name"] == "time" and ds.speed.attrs["units"] == "m s-1"
        assert ds.speed.attrs["long_name"] == "wind speed"
        assert ds.attrs["night"] == "2007-06-15" and ds.attrs["artfima_d"] == 0.91
        assert "SYNTHETIC" in ds.attrs["comment"]
        assert ds.sizes["time"] == 0.25 * 3600 * 20 + 1
        t, v = simulate_night("2007-06-15", 0.25, 5)
        np.testing.assert_array_equal(ds.speed.values, v)


@pytest.mark.parametrize("argv,msg", [
    (["--night", "1999-01-01", "--hours", "1"], "--night: expected a night preset"),
    (["--hours", "-1"], "--hours: expected a positive number"),
])
def test_simulate_bad_options(tmp_path, capsys, argv, msg):
    assert main(["wind", "simulate", "--out", str(tmp_path / "x.nc"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "\n" not in err


def test_fit_prints_parameters_and_writes_figure(tmp_path, capsys):
    t, v = simulate_night("2008-05-09", 0.34, 2)
    # an irregular ≈ 25 Hz record (random stamps), 4 segments of 300 s
    rng = np.random.default_rng(0)
    tt = np.unique(np.round(rng.uniform(0, t[-1], int(t[-1] * 25)), 6))
    vv = np.interp(tt, t, v)
    p = tmp_path / "site.csv"
    p.write_text("time,speed\n" + "\n".join(f"{a:.6f},{b:.6f}" for a, b in zip(tt, vv)))
    assert main(["wind", "fit", str(p), "--segment", "300", "--out",
                 str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert "4 segment(s) of 300 s" in out
    for name in ("d =", "lam =", "phi1 =", "theta1 =", "sigma2 =", "±", "class:"):
        assert name in out
    assert os.path.getsize(tmp_path / "figs" / "site_psd_fit.png") > 10_000


@pytest.mark.parametrize("content,msg", [
    ("time,wind\n0,1\n1,2\n", "expected a 'speed' column"),
    ("time,speed\n0,1\n0,2\n", "strictly increasing time, got a duplicate"),
    ("time,speed\n1,1\n0,2\n", "got a decreasing"),
    ("time,speed\n0,1\n1,nan\n", "got NaN"),
    ("time,speed\n" + "\n".join(f"{i / 20},{5}" for i in range(2000)),
     "expected at least one 600 s segment"),
])
def test_fit_bad_files_exit_2(tmp_path, capsys, content, msg):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    assert main(["wind", "fit", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mcengine: error: ") and str(p) in err and msg in err
    assert "\n" not in err


def test_fit_unreadable_file_exit_2(tmp_path, capsys):
    p = tmp_path / "bin.nc"
    p.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)
    assert main(["wind", "fit", str(p)]) == 2
    assert "bin.nc: expected a readable netCDF file" in capsys.readouterr().err


def test_figures(tmp_path):
    path = presets_figure(tmp_path / "presets.png", hours=0.5)
    assert os.path.getsize(path) > 10_000
    t, v = simulate_night("2006-11-22", 0.5, 0)
    est = segment_psd(t, v, segment=600.0)
    path = psd_fit_figure(est, None, tmp_path / "psd.png")
    assert os.path.getsize(path) > 10_000


def test_simulate_then_fit_round_trip(tmp_path, capsys):
    """The netCDF written by ``wind simulate`` is a valid ``wind fit`` input, and the fit of
    40 minutes of the varying-speed preset finds its d within 4 standard errors."""
    out = tmp_path / "n.nc"
    assert main(["wind", "simulate", "--hours", "0.67", "--out", str(out), "--seed", "9"]) == 0
    assert main(["wind", "fit", str(out), "--segment", "300", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    line = next(s for s in text.splitlines() if s.strip().startswith("d ="))
    d, se = (float(v) for v in line.split("=")[1].split("±"))
    assert abs(d - 0.91) < 4 * se


def test_fit_help_documents_formats_and_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["wind", "fit", "--help"])
    out = capsys.readouterr().out
    for want in ("CSV", "netCDF", "time,speed", "default: 600", "600 s", "default: 20",
                 "default: 10"):
        assert want in out, want
