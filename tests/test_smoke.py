"""--smoke scales every time-like key (Field.time_like) by the factor that shortens the run:
the wind's turn and jump, each layer's wind, every predictor's times (plugins included)."""
import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.smoke import smoke_doc
from mcengine.plan import n_frames
from mcengine.wind import direction_series

TURN = {"model": "constant", "speed": 10.0, "duration": 4.0, "direction_model": "turn",
        "direction": 0.0, "direction_end": 90.0, "t_turn": 2.0, "turn_time": 0.2}


def _turn_frame(wind, rate, T):
    """First frame whose direction has left the start, and the last frame's direction."""
    theta = direction_series(wind, 0.0, rate, T, [(0, 0, 0)]).numpy()[0]
    return int(np.argmax(theta > 0.0)), float(theta[-1])


def test_a_turn_still_turns_in_the_smoke_run_at_the_scaled_time():
    cfg = parse_config(smoke_doc({"name": "t", "wind": TURN,
                                  "predictors": [{"name": "f", "kind": "rls"}]}))
    f = cfg.wind.duration / 4.0
    assert f < 0.1
    assert cfg.wind.t_turn == pytest.approx(2.0 * f) and cfg.wind.turn_time == pytest.approx(0.2 * f)
    rate, T = cfg.system.loop_rate, n_frames(cfg)
    start, end = _turn_frame(cfg.wind, rate, T)
    assert start == int(np.floor(2.0 * f * rate)) + 1   # half way through, as in the full run
    assert end == pytest.approx(90.0)                   # and the turn completes


def test_a_layers_turn_and_jump_are_scaled_too():
    layers = [{"fraction": 0.5, "wind": dict(TURN, duration=None)},
              {"fraction": 0.5, "wind": {"model": "jump", "v0": 5.0, "v1": 15.0,
                                         "t_jump": 2.0, "direction": 45.0}}]
    doc = {"name": "t", "atmosphere": {"layers": layers},
           "wind": {"model": "constant", "duration": 4.0},
           "predictors": [{"name": "f", "kind": "rls"}]}
    cfg = parse_config(smoke_doc(doc))
    f = cfg.wind.duration / 4.0
    turn, jump = (l.wind for l in cfg.atmosphere.layers)
    assert turn.t_turn == pytest.approx(2.0 * f) and jump.t_jump == pytest.approx(2.0 * f)
    rate, T = cfg.system.loop_rate, n_frames(cfg)
    start, end = _turn_frame(turn, rate, T)
    assert start == int(np.floor(2.0 * f * rate)) + 1 and end == pytest.approx(90.0)


PLUGIN = '''
import torch
from mcengine.predictors import Field, Predictor


class Hold(Predictor):
    """Zero-order hold with two keys in seconds: one marked on its Field, one named in
    time_parameters (the older way), and one key in frames."""
    time_parameters = ("horizon",)
    parameters = {"memory": Field("float", 1.0, "a time in seconds", unit="s", time_like=True),
                  "horizon": Field("float", 2.0, "a time in seconds"),
                  "lag": Field("float", 30.0, "a number of frames", unit="frames")}

    def __init__(self, name, spatial, temporal, context, memory=1.0, horizon=2.0, lag=30.0):
        super().__init__(name, spatial, temporal, context)

    def reset_state(self):
        pass

    def current_coefficients(self):
        return self.zoh_coefficients()
'''


def test_plugin_time_keys_are_scaled(tmp_path, monkeypatch):
    (tmp_path / "smokeplug.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    doc = {"name": "t", "wind": {"model": "constant", "duration": 4.0},
           "predictors": [{"name": "h", "kind": "smokeplug:Hold", "memory": 2.0}]}
    params = parse_config(smoke_doc(doc)).predictors[0].params
    f = 0.3 / 4.0
    assert params["memory"] == pytest.approx(2.0 * f)
    assert params["horizon"] == pytest.approx(2.0 * f)
    assert params["lag"] == 30.0


def test_the_strip_lattice_is_coarsened_to_a_centimetre_and_never_refined():
    """The strip's cost is its 2 L0 margin at every along-wind step: a smoke run draws it at
    1 cm (the full run's 1 mm took most of a smoke run's set-up), and a coarser lattice the
    experiment asks for stays as it is."""
    base = {"name": "t", "wind": {"model": "constant", "duration": 4.0},
            "predictors": [{"name": "f", "kind": "rls"}]}
    assert parse_config(base).atmosphere.resolution == pytest.approx(1e-3)
    assert parse_config(smoke_doc(base)).atmosphere.resolution == pytest.approx(0.01)
    coarse = dict(base, atmosphere={"resolution": 0.5})
    assert parse_config(smoke_doc(coarse)).atmosphere.resolution == pytest.approx(0.5)
