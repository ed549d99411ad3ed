"""Tracking metrics on synthetic RMS curves whose answers are known in closed form."""
import numpy as np
import pytest
import xarray as xr

from mcengine.metrics import regret, settling_time, smooth, tracking_metrics

T, DT = 2000, 1e-3
TIME = np.arange(T) * DT


def test_smooth_is_centred_mean():
    x = np.arange(10.0)
    np.testing.assert_allclose(smooth(x, 3)[1:-1], x[1:-1])
    assert smooth(x, 3)[0] == pytest.approx(0.5)


def test_settling_time_of_an_exponential_recovery():
    ideal = np.ones(T)
    tau = 0.1
    rms = 1 + 0.5 * np.exp(-(TIME - 1.0) / tau) * (TIME >= 1.0)
    # 0.5 e^(-t/τ) <= 0.05 at t = τ ln 10; the centred window shifts it by < 1 frame here
    got = settling_time(rms, ideal, TIME, 1.0)
    assert got == pytest.approx(tau * np.log(10), abs=0.005)
    assert settling_time(ideal, ideal, TIME, 1.0) == 0.0
    assert settling_time(ideal * 1.2, ideal, TIME, 1.0) == np.inf


def test_regret_integral():
    ideal = np.ones(T)
    rms = np.sqrt(2.0) * np.ones(T)
    assert regret(rms, ideal, TIME) == pytest.approx(T * DT)
    assert regret(rms, ideal, TIME, window=(0.5, 0.9995)) == pytest.approx(0.5, rel=1e-3)


def test_tracking_metrics_dataset():
    tau = np.array([0.02, 0.5])
    rms = np.stack([np.ones(T), *[1 + np.exp(-(TIME - 1) / t) * (TIME >= 1) for t in tau]])
    da = xr.DataArray(np.broadcast_to(rms[:, None], (3, 2, T)),
                      dims=("predictor", "realisation", "time"),
                      coords={"predictor": ["ideal", "fast", "slow"], "time": TIME})
    ds = tracking_metrics(da, "ideal", t_jump=1.0)
    st = ds.settling_time.values
    assert st[0] == 0 and st[1] < st[2]
    assert st[1] == pytest.approx(0.02 * np.log(20), abs=0.01)
    assert ds.regret.sel(predictor="ideal").values.tolist() == [0.0, 0.0]
    assert ds.settling_time.attrs["units"] == "s"
