"""Per-frame records are declared once (mcengine.records): the chunk writes them under their
keys, the dataset names them by their variables, and the plan's memory model counts the same
values per frame the chunk keeps, a plugin's declared per-frame outputs included."""
import numpy as np
import torch

from mcengine.config import parse_config
from mcengine.engine import run_chunk
from mcengine.plan import _records, build_plan
from mcengine.predictors import Predictor, apply_coefficients
from mcengine.records import FRAME_RECORDS, PREDICTOR_EXTRA, RESIDUAL_RMS, values_per_frame
from mcengine.results import assemble


class HoldWithGain(Predictor):
    """Half the zero-order hold, with a per-frame output it declares (``frame_records``)."""

    frame_records = ("gain",)

    def __init__(self, name, spatial, temporal, context):
        super().__init__(name, spatial, temporal, context)
        self.reset_state()

    def reset_state(self):
        self.a = 0.5 * self.zoh_coefficients()

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        return apply_coefficients(w_predict, self.a)

    def step_block(self, M, wind_speed=None, regressors=None):
        self._k = M.shape[1]
        return super().step_block(M, wind_speed, regressors)

    def extra_outputs(self):
        return {"gain": torch.full((self.R, self._k), 0.5)}


def _doc(**outputs):
    return {"name": "rec", "system": {"n": 8},
            "wind": {"model": "constant", "speed": 5.0, "duration": 0.03},
            "ensemble": {"realisations": 2},
            "predictors": [{"name": "hold", "kind": "hold", "spatial": 1, "temporal": 1},
                           {"name": "gain", "kind": f"{__name__}:HoldWithGain", "spatial": 1,
                            "temporal": 1}],
            "outputs": outputs, "runtime": {"threads": 1}}


def _per_frame(arrays, R, T) -> int:
    """Values per realisation and frame of the arrays with a time axis of length T."""
    return sum(a.size // (R * T) for k, a in arrays.items()
               if k in {r.key() for r in FRAME_RECORDS if not r.per_member}
               or PREDICTOR_EXTRA.member(k) is not None)


def test_the_memory_model_counts_what_the_chunk_keeps():
    cfg = parse_config(_doc(probes=[[3, 3], [4, 5]]))
    plan = build_plan(cfg)
    case = plan.cases[0]
    arrays = run_chunk(case, [0, 1])
    R, T = 2, case.frames
    assert PREDICTOR_EXTRA.key("gain") in arrays
    # residual (P) + the plugin's gain (P) + wind (1) + 2 probes x 3 x 3, twice
    assert _records(case.config, case.config.predictors) == 2 + 2 + 1 + 2 * 2 * 9
    assert _per_frame(arrays, R, T) == _records(case.config, case.config.predictors)


def test_values_per_frame_follows_the_declarations():
    # one extra output (P values), three layers (speed and direction each), no probes
    assert values_per_frame(4, 1, 3, 0, 3) == 4 + 4 + 1 + 3 + 3
    assert values_per_frame(1, 0, 0, 1, 3) == 1 + 1 + 2 * 9


def test_the_dataset_names_and_units_come_from_the_declarations():
    cfg = parse_config(_doc())
    plan = build_plan(cfg)
    ds = assemble(plan, {(0, (0, 1)): run_chunk(plan.cases[0], [0, 1])})
    var = PREDICTOR_EXTRA.variable("gain")
    assert ds[var].attrs["units"] == PREDICTOR_EXTRA.units
    assert ds[var].dims[-3:] == PREDICTOR_EXTRA.dims
    # the hold has no gain: NaN there; the plugin's is its 0.5
    vals = ds[var].sel(predictor="gain").values
    assert np.all(vals == 0.5) and np.isnan(ds[var].sel(predictor="hold").values).all()
    assert ds[RESIDUAL_RMS.variable()].attrs["units"] == RESIDUAL_RMS.units
