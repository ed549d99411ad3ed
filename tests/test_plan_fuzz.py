"""Property test: any configuration the schema accepts, at tiny sizes, either runs to a dataset
with finite scores or is refused by ``mcengine run`` with exit 2, one line and no folder —
never a traceback."""
import contextlib
import io
import os
import tempfile

import numpy as np
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mcengine.cli import main  # noqa: E402
from mcengine.config import PREDICTOR_KINDS, SCHEMA  # noqa: E402


def _choice(section, key):
    return st.sampled_from(SCHEMA[section][key].choices)


def _maybe(strategy):
    """Absent (the schema default) or drawn."""
    return st.one_of(st.just(None), strategy)


# Keys drawn, at sizes that run in about a second; the choices come from the schema. Other keys
# keep their defaults (loop rate, resolution, backend, devices and clusters are out of scope).
SECTIONS = {
    "system": {
        "n": st.integers(4, 10),
        "aperture": _choice("system", "aperture"),
        "sampling": _choice("system", "sampling"),
        "delay": st.integers(1, 3),
        "noise_ratio": st.sampled_from([0.0, 0.02, 0.5, 2.0]),
        "noise_reference": _choice("system", "noise_reference"),
    },
    "atmosphere": {
        # (80 m works too, but its strip's FFT alone takes a GB: the suite's memory budget)
        "L0": st.sampled_from([8.0, 24.0]),
        "wind_direction": st.sampled_from([0.0, 90.0, 180.0, 270.0]),
    },
    "ensemble": {
        "realisations": st.integers(1, 2),
        "seed": st.integers(0, 1000),
        "chunk": st.integers(1, 2),
    },
    "outputs": {
        "probes": st.lists(st.tuples(st.integers(0, 11), st.integers(0, 11)).map(list),
                           max_size=2),
        "snapshots": st.lists(st.sampled_from([0.0, 0.01, 0.03, 0.2]), max_size=2),
    },
    "runtime": {
        "dtype": _choice("runtime", "dtype"),
        "block": st.integers(1, 16),
        "kernel": st.sampled_from(["auto", "torch"]),
        "memory": st.sampled_from([1e-3, 4.0]),
    },
}

WINDS = st.one_of(
    st.fixed_dictionaries({"model": st.just("constant"),
                           "speed": st.sampled_from([0.0, 3.0, 12.0, 60.0])}),
    st.fixed_dictionaries({"model": st.just("jump"), "v0": st.sampled_from([0.0, 5.0]),
                           "v1": st.sampled_from([12.0, 30.0]),
                           "t_jump": st.sampled_from([0.01, 0.02])}),
    st.fixed_dictionaries({"model": st.just("artfima"), "mean": st.sampled_from([2.0, 10.0]),
                           "std": st.sampled_from([0.0, 2.0])}),
)

PREDICTOR_PARAMS = {
    "train": st.sampled_from([0.005, 0.02, 0.06]),
    "reset_every": st.sampled_from([0.01, 0.02]),
    "forgetting": st.sampled_from([0.9, 0.99, 1.0]),
    "speed_step": st.sampled_from([0.5, 1.0]),
    "max_speed": st.sampled_from([None, 10.0, 40.0]),
    "speed": st.sampled_from([None, 0.0, 10.0]),
    "pool": st.booleans(),
}


@st.composite
def predictor(draw, i):
    kind = draw(st.sampled_from(sorted(PREDICTOR_KINDS)))
    entry = {"name": f"p{i}", "kind": kind, "spatial": draw(st.sampled_from([1, 3])),
             "temporal": draw(st.integers(1, 2))}
    for key in PREDICTOR_KINDS[kind]:
        if key in PREDICTOR_PARAMS and draw(st.booleans()):
            entry[key] = draw(PREDICTOR_PARAMS[key])
    if kind in ("ideal", "scheduled"):
        entry.setdefault("speed_step", 0.5)      # the 0.05 m/s default table takes seconds
    return entry


@st.composite
def experiment(draw):
    doc = {"name": "fuzz"}
    for section, keys in SECTIONS.items():
        values = {k: v for k, s in keys.items() if (v := draw(_maybe(s))) is not None}
        if values:
            doc[section] = values
    doc["wind"] = {**draw(WINDS), "duration": draw(st.sampled_from([0.004, 0.02, 0.05]))}
    doc.setdefault("runtime", {}).update(threads=1, progress=False)
    count = draw(st.integers(1, 2))
    doc["predictors"] = [draw(predictor(i)) for i in range(count)]
    return doc


@pytest.mark.slow
@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(experiment())
def test_every_valid_configuration_runs_or_is_refused_in_one_line(doc):
    from mcengine import open_dataset

    with tempfile.TemporaryDirectory() as tmp:
        f = os.path.join(tmp, "exp.yaml")
        with open(f, "w") as fh:
            yaml.safe_dump(doc, fh)
        out = os.path.join(tmp, "out")
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(["run", f, "--out", out])
        lines = [x for x in err.getvalue().splitlines()
                 if not x.startswith("mcengine: warning: ")]
        if rc == 2:
            assert len(lines) == 1 and lines[0].startswith("mcengine: error: "), err.getvalue()
            assert not os.path.exists(out), lines
            return
        assert rc == 0, err.getvalue()
        ds = open_dataset(os.path.join(out, "fuzz.nc"))
        d = doc.get("system", {}).get("delay", 2)
        rms = ds["residual_rms"].values
        assert np.isnan(rms[..., :d]).all()
        assert np.isfinite(rms[..., d:]).all(), doc
        assert np.isfinite(ds["wind_speed"].values).all()
