"""The frame loop: timing of the prediction, piston removal, streaming, seeds, probes."""

import numpy as np
import pytest
import torch

from mcengine.config import parse_config
import dataclasses

from mcengine.engine import frame_blocks, piston_removed_rms, run_chunk
from mcengine.plan import snapshot_frames

from _engine_fakes import FakeComponents, FakeGrid, case_plan


def _doc(**over):
    doc = {"name": "t", "system": {"n": 6, "delay": 2},
           "wind": {"model": "constant", "duration": 0.04},
           "ensemble": {"realisations": 3, "seed": 7},
           "predictors": [{"name": "hold", "kind": "classical", "spatial": 1, "temporal": 1,
                           "train": 0.01},
                          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 5}]}
    for k, v in over.items():
        sec, key = k.split("__")
        doc.setdefault(sec, {})[key] = v
    return parse_config(doc)


class RampScreens:
    """φ(t) = (t + 1) · pattern, the same for every realisation: residuals are known exactly."""

    def __init__(self, n, R):
        yy, xx = np.mgrid[:n, :n]
        self.pattern = torch.tensor(xx + 0.5 * yy ** 2, dtype=torch.float64)
        self.t, self.R = 0, R

    def steps(self, v):
        k = v.shape[1]
        t = torch.arange(self.t, self.t + k, dtype=torch.float64) + 1.0
        self.t += k
        return (t[None, :, None, None] * self.pattern).expand(self.R, k, *self.pattern.shape).clone()


class ZeroNoise:
    def __init__(self, R, n):
        self.R, self.n = R, n

    def sample(self, k):
        return torch.zeros(self.R, k, self.n, self.n, dtype=torch.float64)


class RampComponents(FakeComponents):
    def screens(self, case, grid, r0, keys, T, max_speed, dtype, device):
        return RampScreens(case.config.system.n, len(keys))

    def noise(self, case, sigma, keys, dtype, device):
        return ZeroNoise(len(keys), case.config.system.n)


def test_residual_is_phase_minus_prediction_made_delay_frames_earlier():
    # The hold predicts φ(t+d) = m(t) = φ(t): e(t) = φ(t) − φ(t−d) = d · pattern.
    cfg = _doc(system__delay=3, runtime__block=4)
    out = run_chunk(case_plan(cfg), [0, 1], components=RampComponents())
    rms = out["residual_rms"]                           # (P, r, T)
    pat = RampScreens(6, 1).pattern.numpy()
    expected = 3 * np.sqrt(np.mean((pat - pat.mean()) ** 2))
    assert np.all(np.isnan(rms[:, :, :3]))              # no prediction for the first d frames
    np.testing.assert_allclose(rms[0, :, 3:], expected, rtol=1e-12)
    # the "ideal" fake uses gain 0.95: e(t) = φ(t) − 0.95 φ(t−d)
    t = np.arange(3, rms.shape[-1]) + 1.0
    e = t[:, None, None] * pat - 0.95 * (t - 3)[:, None, None] * pat
    want = np.sqrt(((e - e.mean(axis=(1, 2), keepdims=True)) ** 2).mean(axis=(1, 2)))
    np.testing.assert_allclose(rms[1, 0, 3:], want, rtol=1e-12)


@pytest.mark.parametrize("block", [1, 3, 10, 100])
def test_block_size_does_not_change_the_result(block):
    ref = run_chunk(case_plan(_doc(runtime__block=7)), [0, 1], components=FakeComponents())
    out = run_chunk(case_plan(_doc(runtime__block=block)), [0, 1], components=FakeComponents())
    np.testing.assert_array_equal(out["residual_rms"], ref["residual_rms"])


def test_realisation_does_not_depend_on_its_chunk():
    comp = FakeComponents()
    case = dataclasses.replace(case_plan(_doc()), index=2)     # keyed (seed, 2, r)
    full = run_chunk(case, [0, 1, 2], components=comp)
    alone = run_chunk(case, [1], components=comp)
    np.testing.assert_array_equal(full["residual_rms"][:, 1], alone["residual_rms"][:, 0])
    np.testing.assert_array_equal(full["wind_speed"][1], alone["wind_speed"][0])
    other_case = run_chunk(dataclasses.replace(case, index=3), [1], components=comp)
    assert not np.array_equal(other_case["residual_rms"][:, 0, 5:],
                              alone["residual_rms"][:, 0, 5:])


def test_piston_removed_rms_ignores_piston_and_invalid_points():
    e = torch.zeros(2, 3, 4, 4, dtype=torch.float64) + 5.0      # pure piston
    assert torch.all(piston_removed_rms(e, None) == 0)
    e[..., 0, 0] = 100.0                                         # an invalid point only
    idx = torch.arange(1, 16)
    assert torch.allclose(piston_removed_rms(e, idx), torch.zeros(2, 3, dtype=torch.float64))
    x = torch.randn(2, 3, 4, 4, dtype=torch.float64)
    flat = x.reshape(2, 3, 16).numpy()
    want = flat.std(axis=-1)
    np.testing.assert_allclose(piston_removed_rms(x, None).numpy(), want, rtol=1e-12)


def test_circular_mask_is_used():
    out = run_chunk(case_plan(_doc(system__aperture="circular")), [0], components=RampComponents())
    g = FakeGrid(6, "circular")
    pat = RampScreens(6, 1).pattern.numpy()[g.mask]
    expected = 2 * pat.std()
    np.testing.assert_allclose(out["residual_rms"][0, 0, 2:], expected, rtol=1e-12)


def test_frame_blocks_cover_and_cut_at_snapshots():
    blocks = frame_blocks(25, 10, cuts=[3, 24, 0])
    assert blocks[0] == (0, 1) and (1, 4) in blocks and blocks[-1][1] == 25
    assert all(a < b for a, b in blocks)
    assert [b for _, b in blocks][:-1] == [a for a, _ in blocks][1:]
    assert all(b - a <= 10 for a, b in blocks)


def test_probes_snapshots_and_extras():
    cfg = _doc(outputs__probes=[[0, 0], [3, 2]], outputs__snapshots=[0.005, 0.03])
    out = run_chunk(case_plan(cfg), [0, 1], components=RampComponents())
    T = out["residual_rms"].shape[-1]
    pp = out["probe_phase"]                               # (r, T, probe, 3, 3)
    assert pp.shape == (2, T, 2, 3, 3)
    pat = RampScreens(6, 1).pattern.numpy()
    assert np.isnan(pp[0, 0, 0, 0, 0]) and np.isnan(pp[0, 0, 0, 1, 0])  # outside the grid
    np.testing.assert_allclose(pp[0, 4, 1], 5.0 * pat[2:5, 1:4])
    np.testing.assert_allclose(out["probe_measurement"], pp, equal_nan=True)  # zero noise
    assert snapshot_frames(cfg, T) == [5, 30]
    c = out["coefficients:hold"]                          # (snap, point, r, n_reg)
    assert c.shape == (2, 2, 2, 1)
    # the fake's coefficient encodes the number of frames processed when it was read
    np.testing.assert_allclose(c[:, 0, 0, 0], [1.0 + 6e-6, 1.0 + 31e-6])
    assert out["extra:gain"].shape == (2, 2, T)


def test_probe_outside_grid_is_input_error():
    from mcengine.errors import InputError
    with pytest.raises(InputError, match=r"outputs.probes\[0\]"):      # the plan refuses it
        case_plan(_doc(outputs__probes=[[6, 0]]))


@pytest.mark.parametrize("block", [3, 16])
def test_real_subsystems_do_not_depend_on_the_block(block):
    """With the real wind, screens, noise and predictors the frame block size changes nothing
    beyond rounding (9 x 9 frames: 81 values, not a multiple of torch's 16-value sampler)."""
    doc = {"name": "real", "system": {"n": 9, "delay": 2},
           "wind": {"model": "night", "night": "2008-05-09", "section": 0.06},
           "ensemble": {"realisations": 2, "seed": 3},
           "predictors": [{"name": "classical", "kind": "classical", "train": 0.02},
                          {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 2,
                           "forgetting": 0.99},
                          {"name": "pooled", "kind": "pooled", "spatial": 3, "temporal": 2}],
           "analysis": {"window": [0.02, 0.06]},   # the RLS start-up outlasts this run
           "runtime": {"threads": 1, "block": 10}}
    a = run_chunk(case_plan(parse_config(doc)), [0, 1])
    doc["runtime"]["block"] = block
    b = run_chunk(case_plan(parse_config(doc)), [0, 1])
    np.testing.assert_allclose(b["residual_rms"], a["residual_rms"], rtol=1e-9)


@pytest.mark.parametrize("direction", [0.0, 30.0])        # the strip and the spectral sum
def test_screens_do_not_depend_on_the_block_at_a_wind_jump(direction):
    """Constant speeds put the strip's displacement on exact half-steps of its resolution,
    where round() follows the last bit: the displacement is one frame-by-frame sum, so the
    screens — and the hold's and the ideal's residuals — are the same bits at any block (a
    sum per block once moved the 74² jump experiments' residuals by 0.7 % after the jump)."""
    out = {}
    for block in (7, 16, 32):
        doc = {"name": "j", "system": {"n": 12}, "atmosphere": {"wind_direction": direction},
               "wind": {"model": "jump", "v0": 5.0, "v1": 12.0, "t_jump": 0.1,
                        "duration": 0.2},
               "ensemble": {"realisations": 2}, "analysis": {"window": [0.0, 0.2]},
               "predictors": [{"name": "i", "kind": "ideal", "spatial": 3, "temporal": 2},
                              {"name": "h", "kind": "hold"}],
               "runtime": {"threads": 1, "progress": False, "block": block}}
        out[block] = run_chunk(case_plan(parse_config(doc)), [0, 1])["residual_rms"]
    assert np.array_equal(out[7], out[16], equal_nan=True)
    assert np.array_equal(out[16], out[32], equal_nan=True)


def test_rls_kernel_changes_nothing_beyond_rounding():
    """runtime.kernel: the compiled RLS recursion and torch's block update give one result."""
    from mcengine.predictors import ckernel

    if ckernel._compiler() is None:
        pytest.skip("no C compiler on this machine")
    doc = {"name": "real", "system": {"n": 9, "delay": 2},
           "wind": {"model": "night", "night": "2008-05-09", "section": 0.06},
           "ensemble": {"realisations": 2, "seed": 3},
           "predictors": [{"name": "rls", "kind": "rls", "spatial": 3, "temporal": 2},
                          {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 2,
                           "forgetting": 0.99}],
           "analysis": {"window": [0.002, 0.06]},  # the RLS start-up outlasts this run
           "runtime": {"threads": 1, "kernel": "torch"}}
    a = run_chunk(case_plan(parse_config(doc)), [0, 1])
    doc["runtime"]["kernel"] = "compiled"
    b = run_chunk(case_plan(parse_config(doc)), [0, 1])
    np.testing.assert_allclose(b["residual_rms"], a["residual_rms"], rtol=1e-9)
    assert not np.array_equal(b["residual_rms"], a["residual_rms"])   # really two paths


def test_real_subsystems_do_not_depend_on_the_chunk():
    """With the real wind, screens, noise and predictors, realisation 2 alone equals
    realisation 2 of a batch of 3, bit for bit."""
    doc = {"name": "real", "system": {"n": 8, "delay": 2},
           "wind": {"model": "night", "night": "2008-05-09", "section": 0.06},
           "ensemble": {"realisations": 3, "seed": 3},
           "predictors": [{"name": "classical", "kind": "classical", "train": 0.02},
                          {"name": "b", "kind": "reset_batch", "spatial": 3, "temporal": 2,
                           "train": 0.02, "reset_every": 0.02},
                          {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 2,
                           "forgetting": 0.99},
                          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2,
                           "speed_step": 1.0}],
           "analysis": {"window": [0.02, 0.06]},   # the RLS start-up outlasts this run
           "runtime": {"threads": 1}}
    cfg = parse_config(doc)
    a = run_chunk(case_plan(cfg), [0, 1, 2])
    b = run_chunk(case_plan(cfg), [2])
    np.testing.assert_array_equal(a["residual_rms"][:, 2], b["residual_rms"][:, 0])
    np.testing.assert_array_equal(a["wind_speed"][2], b["wind_speed"][0])
    assert np.isfinite(a["residual_rms"][:, :, 2:]).all()


def test_prediction_check_passes_finite_values_whose_sum_overflows():
    """The finiteness check reads the sum of a block's sums first (once for all predictors);
    finite predictions whose sum overflows to inf are still accepted, and a single NaN or inf
    is still refused, naming the predictor that returned it."""
    import math
    import types

    from mcengine.engine import _check_finite
    from mcengine.registry import PluginError

    good = types.SimpleNamespace(name="good", kind="x")
    entry = types.SimpleNamespace(name="p", kind="x")
    big = torch.full((2, 3, 4, 4), 1e308, dtype=torch.float64)
    _check_finite([(object(), good, big), (object(), entry, big)], 0)
    for bad, word in ((math.nan, "NaN"), (math.inf, "inf")):
        y = torch.zeros(2, 3, 4, 4, dtype=torch.float64)
        y[1, 2, 0, 3] = bad
        with pytest.raises(PluginError, match=f"'p'.*returned {word} for frame 2 .realisation "
                                              f"index 1"):
            _check_finite([(object(), good, big), (object(), entry, y)], 0)
