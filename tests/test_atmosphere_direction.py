"""Wind direction models: the OU wander's statistics, the turn, the night preset, a measured
direction column (unwrapped across north)."""
import math

import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.wind import direction_series

PRED = [{"name": "ideal", "kind": "ideal", "spatial": 1, "temporal": 1}]


def wind(**kw):
    doc = {"name": "t", "wind": {"model": "constant", "duration": 1.0, **kw}, "predictors": PRED}
    return parse_config(doc).cases()[0].config.wind


def test_wander_is_a_stationary_ou_process_with_the_stated_std_and_time_constant():
    """Across 400 realisations: std 30° at every time (±4 s.e.), correlation e^(−τ/τθ) at
    τ = τθ = 0.2 s (±0.06), mean the start direction."""
    R, T = 400, 400
    w = wind(direction_model="wander", direction=20.0, direction_std=30.0, direction_tau=0.2)
    th = direction_series(w, 0.0, 1000.0, T, [(1, 0, r) for r in range(R)]).numpy()
    x = th - 20.0
    se = 30.0 / math.sqrt(2 * R)
    for t in (0, 199, 399):
        assert abs(x[:, t].std() - 30.0) < 4 * se
    assert abs(x.mean()) < 4 * 30.0 / math.sqrt(R)
    rho = np.corrcoef(x[:, 100], x[:, 300])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.06)
    again = direction_series(w, 0.0, 1000.0, T, [(1, 0, 7)]).numpy()
    np.testing.assert_array_equal(again[0], th[7])           # a realisation's own stream


def test_turn_constant_and_night_presets():
    w = wind(direction_model="turn", t_turn=0.1, turn_time=0.2, direction_end=120.0)
    th = direction_series(w, 30.0, 1000.0, 400, [(0, 0, 0)]).numpy()[0]
    assert th[100] == 30.0 and th[300] == pytest.approx(120.0)
    assert th[200] == pytest.approx(75.0)
    assert direction_series(wind(), 30.0, 1000.0, 10, [(0, 0, 0)]) is None
    night = wind(direction_model="night", night="2006-11-22")
    th = direction_series(night, 0.0, 1000.0, 2000, [(0, 0, r) for r in range(50)]).numpy()
    assert 25.0 < th.std() < 75.0                           # σ = 50° (± 100° as 2σ)
    assert direction_series(wind(direction_model="night", night="2008-05-09"), 0.0, 1000.0,
                            10, [(0, 0, 0)]) is None


def test_measured_direction_column_is_unwrapped_and_interpolated(tmp_path):
    f = tmp_path / "w.csv"
    t = np.arange(0, 30.0, 0.05)
    d = (350.0 + 2.0 * t) % 360.0                           # crosses north at t = 5 s
    f.write_text("time,speed,direction\n" + "".join(f"{a},{5.0},{b}\n" for a, b in zip(t, d)))
    w = wind(model="measured", file=str(f), section=10.0, separation=0.0,
             direction_model="measured")
    th = direction_series(w, 0.0, 1000.0, 8000, [(0, 0, 0), (0, 0, 1)]).numpy()
    np.testing.assert_allclose(th[0], 350.0 + 2.0 * np.arange(8000) / 1000.0, atol=1e-6)
    np.testing.assert_allclose(th[1, 0], 370.0, atol=1e-6)  # section 1 starts at 10 s
    g = tmp_path / "nodir.csv"
    g.write_text("time,speed\n0,1\n1,2\n")
    from mcengine.errors import InputError
    with pytest.raises(InputError, match="direction column"):
        direction_series(wind(model="measured", file=str(g), section=1.0,
                              direction_model="measured"), 0.0, 1000.0, 10, [(0, 0, 0)])
