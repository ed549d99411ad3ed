"""Measured wind inputs: likely mistakes warn (and the warnings travel in the dataset), and the
plan's memory estimate counts the files a run reads."""
import json
import subprocess
import sys

import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.plan import build_plan

PRED = [{"name": "hold", "kind": "classical", "spatial": 1, "temporal": 1, "train": 0.01}]


def _csv(path, t, speed, direction=None, fmt="%.6f"):
    cols = [t, speed] + ([direction] if direction is not None else [])
    with open(path, "w") as fh:
        fh.write("time,speed" + (",direction" if direction is not None else "") + "\n")
        np.savetxt(fh, np.column_stack(cols), fmt=fmt, delimiter=",")
    return str(path)


def _doc(wind, **atm):
    return {"name": "w", "system": {"n": 4}, "atmosphere": atm,
            "wind": {"duration": 0.05, **wind}, "ensemble": {"realisations": 1},
            "predictors": PRED, "runtime": {"threads": 1, "progress": False},
            "outputs": {"figures": False}}


def _measured(path, **extra):
    return {"model": "measured", "file": path, "direction_model": "measured", "section": 0.5,
            "separation": 0.0, "filter": False, **extra}


def test_a_direction_column_in_radians_warns(tmp_path):
    t = np.arange(0, 1.0, 0.05)
    rad = _csv(tmp_path / "rad.csv", t, 10 + t, np.linspace(0.1, 1.2, t.size))
    deg = _csv(tmp_path / "deg.csv", t, 10 + t, np.linspace(10.0, 70.0, t.size))
    w = build_plan(parse_config(_doc(_measured(rad)))).warnings
    assert len(w) == 1 and w[0].startswith("wind.file: every direction in rad.csv lies within "
                                            "+-2 pi (0.1 to 1.2)") and "radians" in w[0], w
    assert not build_plan(parse_config(_doc(_measured(deg)))).warnings
    # the speed alone from the file: its direction column is not used, no warning
    speed_only = _measured(rad, direction_model="constant")
    assert not build_plan(parse_config(_doc(speed_only))).warnings


@pytest.mark.parametrize("turn,message", [
    ({"t_turn": 0.08}, "wind.t_turn: the turn starts at 0.08 s, after the last frame of the run "
                       "(0.049 s); the direction never changes"),
    ({"t_turn": 0.04, "turn_time": 0.018},
     "wind.turn_time: the turn ends at 0.058 s, after the last frame of the run (0.049 s); it "
     "gets 50% of the way to direction_end"),
    ({"t_turn": 0.01, "turn_time": 0.02}, None),
])
def test_a_turn_after_the_end_of_the_run_warns(turn, message):
    w = build_plan(parse_config(_doc({"model": "constant", "speed": 8.0,
                                      "direction_model": "turn", **turn}))).warnings
    assert w == ((message,) if message else ()), w


def test_the_warnings_are_stored_in_the_dataset(tmp_path):
    from mcengine.runs import run_experiment

    t = np.arange(0, 1.0, 0.05)
    rad = _csv(tmp_path / "rad.csv", t, 10 + t, np.linspace(0.1, 1.2, t.size))
    layers = [{"fraction": 0.5, "wind": _measured(rad)},
              {"fraction": 0.5, "wind": {"speed": 5.0, "direction_model": "turn",
                                         "t_turn": 1.0}}]
    doc = _doc({}, layers=layers)
    ds, _ = run_experiment(parse_config(doc), str(tmp_path / "out"), progress=False)
    stored = ds.attrs["warnings"].splitlines()
    assert [s.split(":")[0] for s in stored] == ["atmosphere.layers[0].wind.file",
                                                 "atmosphere.layers[1].wind.t_turn"], stored


# The peak is VmHWM of a fresh process (see tests/test_plan.py): the run with the small file,
# then the same run with the large one; the high-water mark grows by what the large file adds
# (the small run's freed chunk memory is kept and reused, so it does not count twice).
_MEASURE = """
import json, sys
from mcengine._alloc import keep_freed_memory
from mcengine.config import parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan
keep_freed_memory()
for doc in json.loads(sys.argv[1]):
    case = build_plan(parse_config(doc)).cases[0]
    run_chunk(case, (0,))
    hwm = next(int(ln.split()[1]) for ln in open("/proc/self/status")
               if ln.startswith("VmHWM:"))
    print(hwm * 1024, case.resources.chunk_peak)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is in Linux /proc only")
def test_the_memory_estimate_counts_a_large_wind_file(tmp_path, repo_root):
    """A 600 000-row CSV (speed and direction, filtered) after a 20-row one, same run: the
    estimate grows by what the measured peak grows by, within 0.75-1.33 (it grew by nothing
    while the reader peaked at 1.1 GB for 2 million rows), and the whole estimate stays
    within 0.8-1.5 of the measured peak."""
    rng = np.random.default_rng(0)
    N = 600_000
    t = np.arange(N) / 20.0
    big = _csv(tmp_path / "big.csv", t, np.abs(10 + 2 * rng.standard_normal(N)),
               180 + 30 * rng.standard_normal(N), fmt="%.3f")
    small = _csv(tmp_path / "small.csv", t[:20], 10 + t[:20], 180 + t[:20])
    docs = [_doc(_measured(path, filter=True)) for path in (small, big)]
    proc = subprocess.run([sys.executable, "-c", _MEASURE, json.dumps(docs)],
                          cwd=repo_root, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    (hwm_small, est_small), (hwm_big, est_big) = (
        tuple(map(int, line.split())) for line in proc.stdout.splitlines())
    grew, planned = hwm_big - hwm_small, est_big - est_small
    print(f"measured +{grew / 2 ** 20:.0f} MiB, planned +{planned / 2 ** 20:.0f} MiB; "
          f"big: {hwm_big / 2 ** 20:.0f} MiB measured, {est_big / 2 ** 20:.0f} estimated")
    assert grew > 30 * 2 ** 20, proc.stdout     # the file is what the big run adds
    assert 0.75 < planned / grew < 1.33, (grew / 2 ** 20, planned / 2 ** 20)
    assert 0.8 < est_big / hwm_big < 1.5, proc.stdout


def test_the_fast_csv_reader_gives_the_python_parser_s_numbers(tmp_path, monkeypatch):
    """numpy's parser (8 bytes a value) reads the same doubles as ``float()`` did, and what
    it does not take (ISO time stamps, an empty field) still goes through the Python reader
    and its one-line errors."""
    from mcengine.errors import InputError
    from mcengine.wind import measured

    text = ("# a comment\ntime,speed,direction\n\n0,1e-3,359.999999999999999\n"
            "0.05, 12.345678901234567 ,-0\n0.1,7,1.5e2\n")
    (tmp_path / "a.csv").write_text(text)
    fast = measured.read_wind_file(tmp_path / "a.csv")
    monkeypatch.setattr(measured, "_read_csv_fast", lambda path: None)
    slow = measured.read_wind_file(tmp_path / "a.csv")
    for a, b in ((fast.t, slow.t), (fast.speed, slow.speed), (fast.direction, slow.direction)):
        assert a.tobytes() == b.tobytes()
    monkeypatch.undo()
    (tmp_path / "iso.csv").write_text("time,speed\n2007-06-15T00:00:00,5\n"
                                      "2007-06-15T00:00:01,6\n")
    assert measured.read_wind_file(tmp_path / "iso.csv").t.tolist() == [0.0, 1.0]
    (tmp_path / "gap.csv").write_text("time,speed\n0,5\n1,\n2,6\n")
    with pytest.raises(InputError, match="expected finite speed values, got NaN at sample 1"):
        measured.read_wind_file(tmp_path / "gap.csv")


def test_a_measured_direction_needs_an_existing_file_before_the_run(tmp_path):
    from mcengine.config import ConfigError
    from mcengine.errors import InputError

    wind = {"model": "constant", "speed": 8.0, "direction_model": "measured"}
    with pytest.raises(ConfigError, match=r"^wind.file: expected a path to a CSV or netCDF "
                                          r"wind file with a direction column"):
        parse_config(_doc(wind))
    with pytest.raises(InputError, match=r"^wind.file: expected an existing CSV"):
        build_plan(parse_config(_doc({**wind, "file": str(tmp_path / "none.csv")})))
