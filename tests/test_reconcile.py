"""The reconciliation map: distances to the paper's Table 2 and conclusions, on hand-made data
whose ratios are known exactly."""
import math

import numpy as np
import pytest
import xarray as xr
import yaml

from mcengine.reconcile import main, reconcile_rows, write_reconciliation
from mcengine.results import PAPER_TABLE2, summarise, write_dataset

NIGHTS = ["2007-06-15", "2008-05-09", "2006-11-22"]
PREDS = [("classical", "batch", 1, 1, None), ("classical_pool", "classical", 1, 1, None),
         ("batch", "reset_batch", 3, 5, None), ("forgetting", "rls", 3, 5, 0.999),
         ("ideal", "ideal", 3, 5, None)]
SHIFT = {0.02: {"classical": 0.1, "classical_pool": 0.1, "batch": 0.1, "forgetting": 0.1},
         1e-4: {"classical": -0.2, "classical_pool": 0.0, "batch": 0.0, "forgetting": 0.0}}


def _dataset(R=5, T=40):
    rng = np.random.default_rng(0)
    noise = [0.02, 1e-4]
    L0 = [24.0, 80.0]
    rms = np.empty((2, 2, 3, len(PREDS), R, T))
    common = 1 + 0.002 * rng.standard_normal((R, 1))        # the same realisations for all
    for a, nr in enumerate(noise):
        for b, l0 in enumerate(L0):
            for c, night in enumerate(NIGHTS):
                base = 0.3 * (1 + b)
                for p, (name, *_rest) in enumerate(PREDS):
                    role = "classical" if name.startswith("classical") else name
                    ratio = (1.0 if name == "ideal" else
                             PAPER_TABLE2[role][(night, l0)] * math.exp(SHIFT[nr][name]))
                    own = 1 + 1e-5 * rng.standard_normal((R, 1))
                    rms[a, b, c, p] = base * ratio * common * own
    config = {"system": {"n": 16, "noise_ratio": noise},
              "atmosphere": {"L0": L0, "backend": "torch"},
              "wind": {"model": "night", "night": NIGHTS},
              "predictors": [{"name": n, "kind": k, "spatial": s, "temporal": q,
                              **({"forgetting": f} if f else {})} for n, k, s, q, f in PREDS]}
    ds = xr.Dataset(
        {"residual_rms": (("noise_ratio", "L0", "night", "predictor", "realisation", "time"),
                          rms, {"units": "rad"}),
         "wind_speed": (("night", "realisation", "time"), np.full((3, R, T), 10.0)),
         "noise_rms": (("noise_ratio", "L0"), np.array([[0.7, 2.0], [0.05, 0.14]]))},
        coords={"noise_ratio": noise, "L0": L0, "night": NIGHTS,
                "predictor": [p[0] for p in PREDS], "realisation": np.arange(R),
                "time": np.arange(T) * 1e-3},
        attrs={"config": yaml.safe_dump(config), "reference_predictor": "ideal",
               "analysis_window_start_s": 0.0, "analysis_window_end_s": 1.0})
    return summarise(ds)


def test_distances_and_conclusions_from_known_ratios():
    rows = {r["setting"]: r for r in reconcile_rows(_dataset())}
    assert len(rows) == 4                                  # 2 noise levels x 2 classical variants
    d = {k: r["distance"] for k, r in rows.items()}
    assert d["noise_ratio 0.02 · classical = classical"] == pytest.approx(0.1, abs=2e-3)
    assert d["noise_ratio 0.0001 · classical = classical"] == pytest.approx(
        math.sqrt(6 * 0.2 ** 2 / 18), abs=2e-3)
    assert d["noise_ratio 0.0001 · classical = classical_pool"] == pytest.approx(0.0, abs=2e-3)
    row = rows["noise_ratio 0.0001 · classical = classical_pool"]
    assert len(row["entries"]) == 18 and row["cases"] == 6
    r, lo, hi, paper = row["entries"][("batch", "2008-05-09", 80.0)]
    assert r == pytest.approx(1.55, rel=2e-3) and lo < r < hi and paper == 1.55
    # the paper's own table: LMMSE above 1 and forgetting below batch in every case; the ideal
    # is the lowest level, so its (proportional) spread is the smallest
    assert row["conclusions"][1] == "yes (all 6)"
    assert row["conclusions"][2] == "yes (all 6)"
    assert row["conclusions"][4] == "yes (all 6)"
    assert row["conclusions"][3].split(" ")[0] in ("yes", "no", "not")


def test_written_map_and_command_line(tmp_path, capsys):
    ds = _dataset()
    paths = write_reconciliation([ds], str(tmp_path / "a"))
    text = open(paths[0]).read()
    lines = [ln for ln in text.splitlines() if ln.startswith("| exact strip")]
    assert "classical = classical_pool" in lines[0] and "| 0.00" in lines[0]   # closest first
    assert paths[1].endswith("reconcile.png")
    f = write_dataset(ds, str(tmp_path / "ds.nc"))
    assert main([f, "--out", str(tmp_path / "b")]) == 0
    assert main([str(tmp_path / "missing.nc"), "--out", str(tmp_path / "c")]) == 2
    assert capsys.readouterr().err.startswith("mcengine: error: ")
    with pytest.raises(ValueError, match="night and L0"):
        reconcile_rows(ds.isel(night=0, drop=True))
