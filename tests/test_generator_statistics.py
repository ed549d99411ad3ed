"""Generator-consistent statistics: the structure function measured on the screens themselves.

With the exact strip the measurement must reproduce von Kármán theory (so the generator-built
ideal equals the analytic one within the measurement's error); with hcipy's layer on the
phase-point grid the theory-built ideal is beaten by a trained batch predictor, and the
generator-built one is not.
"""
import numpy as np
import pytest
import torch

from mcengine.config import parse_config
from mcengine.runs import run_experiment
from mcengine.predictors.analytic import pattern_index, solve_patterns
from mcengine.predictors.regressors import availability
from mcengine.predictors.statistics import GeneratorStatistics, TheoryStatistics
from mcengine.turbulence import PhaseGrid, PhaseScreens
from mcengine.turbulence.statistics import measure_structure
from mcengine.turbulence.von_karman import von_karman_covariance, von_karman_variance

R0, L0, DT = 0.769, 24.0, 1e-3
C0 = von_karman_variance(R0, L0)
SPEEDS = [0.0, 6.0, 12.0]
S, L = 2, 4


def _exact(v, R):
    return PhaseScreens(n=10, pitch=0.5, r0=R0, L0=L0, dt=DT, realisations=R,
                        seed=[(9, int(v), r) for r in range(R)], duration=0.65,
                        max_speed=max(v, 0.5), dtype=torch.float64)


@pytest.fixture(scope="module")
def measured():
    return measure_structure(_exact, SPEEDS, S, L, frames=600, realisations=10)


def _theory_D(v):
    oa, ob, lag = np.meshgrid(np.arange(-S, S + 1), np.arange(-S, S + 1), np.arange(L + 1),
                              indexing="ij")
    # φ(x + o, t + ℓ) − φ(x, t) of φ0(x − v t ê), ê = +x (columns): separation o − v ℓ dt ê
    return 2.0 * (C0 - von_karman_covariance(np.hypot(ob * 0.5 - v * DT * lag, oa * 0.5),
                                             R0, L0))


@pytest.mark.slow
def test_exact_strip_structure_function_matches_theory(measured):
    D, se = measured
    for i, v in enumerate(SPEEDS):
        th = _theory_D(v)
        z = (D[i] - th) / np.where(se[i] > 0, se[i], 1.0)
        assert np.abs(z).max() < 4.5, f"{v} m/s: an entry {np.abs(z).max():.1f} SE from theory"
        if v > 0:   # and the temporal D(1-4 ms) is measured precisely enough to mean it
            assert np.all(se[i][S, S, 1:] < 0.03 * th[S, S, 1:]), se[i][S, S, 1:] / th[S, S, 1:]
    assert np.all(D[:, S, S, 0] == 0)


@pytest.mark.slow
def test_measured_table_is_the_analytic_one_within_its_error(measured):
    D, se = measured
    gen = GeneratorStatistics(D, se, SPEEDS, C0)
    theory = TheoryStatistics(0.5, R0, L0, DT, 0.0)
    s, Q, d, noise = 3, 3, 2, C0 / 50
    speeds = np.array([3.0, 9.0, 12.0])          # between and on the measured speeds
    Cg, cg, _ = gen.covariances(s, Q, speeds, d, noise)
    Ct, ct, _ = theory.covariances(s, Q, speeds, d, noise)
    ag, _ = solve_patterns(Cg, cg, C0)
    at, res_t = solve_patterns(Ct, ct, C0)
    # Excess error of the measured-statistics filter under the true statistics: (Δa)ᵀ C Δa.
    da = (ag - at)[:, 0].numpy()
    excess = np.einsum("vi,vij,vj->v", da, Ct, da)
    assert np.all(excess < 0.02 * res_t[:, 0].numpy()), excess / res_t[:, 0].numpy()
    # between measured speeds the interpolation stays below the error too; outside it refuses
    with pytest.raises(ValueError, match="measured for 0-12 m/s"):
        gen.covariances(s, Q, [13.0], d, noise)
    with pytest.raises(ValueError, match="offsets up to 2"):
        gen.covariances(5, 1, [5.0], d, noise)


def test_measurement_is_cached_and_keyed(tmp_path):
    calls = []

    def make(v, R):
        calls.append(v)
        return _exact(v, R)

    key = {"backend": "torch", "n": 10}
    a = GeneratorStatistics.measure(make, [0.0, 5.0], 1, 2, C0, frames=30, realisations=2,
                                    key=key, cache=tmp_path)
    (f,) = list(tmp_path.iterdir())
    b = GeneratorStatistics.measure(make, [0.0, 5.0], 1, 2, C0, frames=30, realisations=2,
                                    key=key, cache=tmp_path)
    assert calls == [0.0, 5.0] and np.array_equal(a.D, b.D)
    GeneratorStatistics.measure(make, [0.0, 5.0], 1, 2, C0, frames=30, realisations=2,
                                key={**key, "n": 11}, cache=tmp_path)
    assert calls == [0.0, 5.0, 0.0, 5.0]              # another generator: measured again
    f.write_bytes(b"garbage")                         # a corrupt cache entry is re-measured
    GeneratorStatistics.measure(make, [0.0, 5.0], 1, 2, C0, frames=30, realisations=2,
                                key=key, cache=tmp_path)
    assert calls == [0.0, 5.0] * 3


@pytest.mark.slow
def test_hcipy_generator_ideal_is_not_beaten_by_a_trained_batch(tmp_path, monkeypatch):
    """Issue: under hcipy the theory-built ideal was worse than a trained batch predictor."""
    pytest.importorskip("hcipy")
    monkeypatch.setenv("MCENGINE_CACHE", str(tmp_path / "cache"))
    doc = {"name": "hc", "system": {"n": 12, "noise_ratio": 1e-3},
           "atmosphere": {"L0": 24.0, "backend": "hcipy", "statistics_step": 12.0,
                          "statistics_frames": 150, "statistics_realisations": 4},
           "wind": {"model": "constant", "speed": 12.0, "duration": 1.4},
           "ensemble": {"realisations": 3, "seed": 3},
           "predictors": [{"name": "batch", "kind": "batch", "spatial": 3, "temporal": 3,
                           "train": 1.0},
                          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 3,
                           "max_speed": 12.0}],
           "analysis": {"window": [1.05, 1.4]}, "outputs": {"figures": False},
           "runtime": {"threads": 1, "progress": False}}
    rms = {}
    for stats in ("generator", "theory"):
        doc["atmosphere"]["statistics"] = stats
        ds, _ = run_experiment(parse_config(doc), str(tmp_path / stats))
        r = ds.residual_rms.sel(time=slice(1.05, 1.4)).mean(["time", "realisation"])
        rms[stats] = dict(zip(ds.predictor.values.tolist(), r.values.tolist()))
    assert rms["generator"]["batch"] == rms["theory"]["batch"]     # same screens and noise
    assert rms["generator"]["ideal"] <= rms["generator"]["batch"]
    assert rms["theory"]["ideal"] > 1.2 * rms["theory"]["batch"]  # the defect, made visible
