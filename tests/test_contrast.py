"""The coronagraphic halo (mcengine.contrast) against its theory: normalisation, white noise,
the zero-order hold under frozen flow on mcengine's own strip screens, and Maréchal."""
import math

import numpy as np
import pytest
import torch

from mcengine import contrast as C
from mcengine.turbulence import PhaseScreens

R0, L0, PITCH, DT, DELAY = 0.769, 24.0, 0.5, 1e-3, 2
# Bands of separation in λ/D covering 3-20, each tested along and across the wind.
LO, HI = np.array([3.0, 5.0, 8.0, 12.0]), np.array([5.0, 8.0, 12.0, 20.0])


def bands(halo, n, pad, half_width=30.0):
    return C.profiles(halo, n, pad, (LO + HI) / 2, half_width=half_width, width=HI - LO)


def test_normalisation_peak_and_parseval():
    n, pad = 12, 2
    P = np.ones((n, n), bool)
    assert C.psf(P, pad)[n, n] == pytest.approx(1.0)          # the PSF peak is 1
    assert C.halo_axis(n, pad)[n] == 0.0 and C.halo_axis(n, pad)[n + 1] == 0.5
    g = torch.Generator().manual_seed(1)
    e = 0.3 * torch.randn((3, 5, n, n), generator=g, dtype=torch.float64)
    H = C.coronagraphic_halo(e, P, pad)
    assert H.shape == (3, 5, 2 * n, 2 * n)
    u = torch.exp(1j * e)
    E = u - u.mean((-2, -1), keepdim=True)
    # Parseval: Σ_f |FFT_N E|² = N² Σ_x |E|², in units of the peak (ΣP)² = n⁴
    expect = (2 * n) ** 2 * (E.abs() ** 2).sum((-2, -1)) / n ** 4
    torch.testing.assert_close(H.sum((-2, -1)), expect)
    assert float(H[..., n, n].abs().max()) < 1e-20           # the coherent part is gone
    # a pure tilt of one cycle across the pupil puts the light at 1 λ/D along +x
    x = torch.arange(n, dtype=torch.float64)
    tilt = (2 * math.pi * x / n).expand(n, n)
    assert C.strehl(tilt, P).item() == pytest.approx(0.0, abs=1e-25)
    h = C.coronagraphic_halo(tilt, P, pad)
    assert tuple(divmod(int(h.argmax()), 2 * n)) == (n, n + 2)
    assert h.max().item() == pytest.approx(1.0)
    # float32 (what the engine computes in) against float64: rounding ~1e-7 of the halo
    h32 = C.coronagraphic_halo(e, P, pad, dtype=torch.float32).double()
    b64, b32 = bands(H.numpy(), n, pad), bands(h32.numpy(), n, pad)
    np.testing.assert_allclose(b32["contrast"], b64["contrast"], rtol=1e-5)


def test_white_noise_halo_is_flat_at_its_level():
    """σ² per point, white: flat at (1 − e^{−σ²})/N_pts (σ²/N_pts in the small-phase form).
    Each pixel of one frame's halo is exponential (relative SD 1); a wedge band holds ≥ 40
    pixels (half of them independent: the halo of a real field is symmetric), so 300 frames
    give a relative SE ≤ 1/√(20 · 300) ≈ 1.3 % per band: ±5 % is ≥ 3.8 SE."""
    n, pad = 48, 2
    P = np.ones((n, n), bool)
    g = torch.Generator().manual_seed(3)
    for sigma2 in (0.01, 1.0):
        e = math.sqrt(sigma2) * torch.randn((3, 100, n, n), generator=g, dtype=torch.float64)
        H = C.coronagraphic_halo(e, P, pad).mean((0, 1)).numpy()
        got, want = bands(H, n, pad), bands(C.white_halo(sigma2, P, pad), n, pad)
        for k in ("contrast_along", "contrast_across"):
            np.testing.assert_allclose(got[k] / want[k], 1.0, atol=0.05)
        # the small-phase level is 1/0.63 too high at σ² = 1 (and right at 0.01)
        small = bands(C.white_halo(sigma2, P, pad, small_phase=True), n, pad)["contrast"]
        ratio = got["contrast"] / small
        if sigma2 == 1.0:
            assert np.all(ratio < 0.7)
        else:
            np.testing.assert_allclose(ratio, 1.0, atol=0.05)


def test_piston_removed_theory_is_exact_for_white_noise():
    n, pad = 10, 3
    P = np.ones((n, n), bool)
    P[0, :3] = False                       # a pupil that is not the full square
    white = C.expected_halo(lambda dy, dx: 0.5 * ((dy == 0) & (dx == 0)), n, pad, P,
                            small_phase=True)
    np.testing.assert_allclose(white, C.white_halo(0.5, P, pad, small_phase=True),
                               atol=1e-15)


RESOLUTION = 0.02


def hold_pairs(n, realisations, pairs, speed, seed, jump=12.0, chunk=4):
    """Noise-free hold residuals e = φ(t) − φ(t − d), d = 2 frames, on the strip.

    Frames come in groups of four at speeds (v, v, v, V): frames 0 and 2 of a group are
    2 v dt apart (the trapezoidal path), and the jump V moves the screen ``jump`` metres to
    the next group, so one realisation gives many nearly independent pupils (a halo
    decorrelates only as new screen enters the pupil, over ~D of travel) at the cost of one
    strip. A 2 cm lattice (RESOLUTION) keeps each group's start (a whole number of jumps of
    12 or 18 m) and the pair's 2 v dt (2 cm at 10 m/s, 4 cm at 20) whole numbers of steps, so
    the pair is exactly 2 v dt apart; frames 1 and 3 are not used.
    """
    V = jump / DT - 3 * speed
    v = torch.tensor([speed, speed, speed, V], dtype=torch.float64).repeat(pairs)
    keys = [(seed, c, i) for c in range(realisations // chunk) for i in range(chunk)]
    out = []
    for lo in range(0, len(keys), 2):       # two strips at a time: a screen is its key's alone
        s = PhaseScreens(n=n, pitch=PITCH, r0=R0, L0=L0, dt=DT, realisations=2,
                         seed=keys[lo:lo + 2], wind_direction=0.0,
                         dtype=torch.float64, duration=4 * pairs * DT, max_speed=V,
                         resolution=RESOLUTION)
        phi = s.steps(v.expand(2, -1)).reshape(2, pairs, 4, n, n)
        out.append(phi[:, :, 2] - phi[:, :, 0])
        del s, phi
    return torch.cat(out)                                   # (R, pairs, n, n)


@pytest.mark.slow
def test_hold_halo_matches_theory_along_and_across_the_wind(one_thread):
    """74², 10 m/s (about 11 s). 16 realisations × 40 pairs 18 m apart: 720 m of screen,
    about 20 pupils per realisation. Measured on seeds 8 and 9: the relative SE over
    realisations of a band mean is ≤ 2.0 % (3-5 λ/D) and ≤ 1.1 % beyond 5 λ/D, so ±5 % is
    ≥ 2.5 SE at the worst band and ≥ 4.5 SE beyond it; the ratios came out 0.99-1.02 (48²:
    0.98-1.02 on three seeds) on a 1 cm lattice, 0.985-1.017 on the 2 cm one used now (the
    band means' SE 1.7-2.0 % at 3-5 λ/D, ≤ 1.2 % beyond; 11 s instead of 17)."""
    n, pad, v = 74, 2, 10.0
    e = hold_pairs(n, 16, 40, v, seed=8, jump=18.0)
    # per realisation (R, N, N), in float32 as the engine computes it
    H = C.coronagraphic_halo(e, None, pad, dtype=torch.float32).double().mean(1)
    theory = C.hold_halo(n, pad, R0, L0, PITCH, v, DELAY * DT)
    got, want = bands(H.numpy(), n, pad), bands(theory, n, pad)
    for k in ("contrast_along", "contrast_across"):
        ratio = got[k].mean(0) / want[k]
        np.testing.assert_allclose(ratio, 1.0, atol=0.05, err_msg=k)
    # the wind-driven halo: brighter along the wind than across it (1.4-3× in these bands)
    assert np.all(want["contrast_along"] > 1.3 * want["contrast_across"])
    # the infinite-aperture form misses the square pupil's diffraction across the wind
    f = C.halo_axis(n, pad) / (n * PITCH)
    FX, FY = np.meshgrid(f, f)
    from mcengine.turbulence.von_karman import von_karman_psd
    kappa = np.hypot(FX, FY)
    infinite = 2 * (1 - np.cos(2 * np.pi * FX * v * DELAY * DT)) * von_karman_psd(
        kappa, R0, L0) / (n * PITCH) ** 2
    naive = bands(infinite, n, pad)["contrast_across"]
    assert np.max(np.abs(naive / want["contrast_across"] - 1)) > 0.1


@pytest.mark.slow
def test_marechal_strehl_of_the_hold(one_thread):
    """Strehl ≈ exp(−σ²_ε) per frame for small residuals: at 20 m/s the hold's σ²_ε ≈ 0.04
    rad², where the difference is O(σ⁴) ≈ 0.1 %; the 1 % tolerance separates it from the
    linear form 1 − σ²_ε once σ²_ε reaches ~0.8 rad² (20× the residual variance)."""
    n = 32
    e = hold_pairs(n, 4, 20, 20.0, seed=5)
    var = (e - e.mean((-2, -1), keepdim=True)).pow(2).mean((-2, -1))
    S = C.strehl(e)
    assert 0.01 < float(var.mean()) < 0.1
    torch.testing.assert_close(S, torch.exp(-var), rtol=0.01, atol=0)
    big, varb = math.sqrt(20.0) * e, 20.0 * var
    torch.testing.assert_close(C.strehl(big), torch.exp(-varb), rtol=0.05, atol=0)
    assert float((C.strehl(big) / (1 - varb) - 1).abs().min()) > 0.5


# -- the engine's outputs.contrast ---------------------------------------------------------

from mcengine.predictors import Predictor, apply_coefficients  # noqa: E402


class _Hold(Predictor):
    """ŷ(t + d) = m(t), the zero-order hold (a test stand-in for a hold kind)."""

    def __init__(self, name, spatial, temporal, context):
        super().__init__(name, spatial, temporal, context)
        self.reset_state()

    def reset_state(self):
        self.a = self.zoh_coefficients()

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        return apply_coefficients(w_predict, self.a)


def _contrast_doc(contrast, n=32, realisations=16, duration=0.4):
    return {"name": "contrast", "system": {"n": n, "noise_ratio": 0.0},
            "wind": {"model": "constant", "speed": 10.0, "duration": duration},
            "ensemble": {"realisations": realisations, "seed": 11},
            "predictors": [{"name": "ideal", "kind": "analytic", "spatial": 3,
                            "temporal": 2, "speed": 10.0}],
            "analysis": {"reference": "ideal"},
            "outputs": {"figures": False, "contrast": contrast},
            "runtime": {"threads": 1, "progress": False}}


@pytest.mark.slow
def test_engine_halo_of_the_hold_and_residuals_unchanged(one_thread):
    """The engine's halo of a noise-free hold against the theory at 32², 10 m/s; 16
    realisations × 0.4 s (4 m of travel each, every 5th frame). Measured: the relative SE
    over realisations of a 1-λ/D, ±15° wedge bin is 3-9 % (3-12 λ/D); the ±30° bands here
    pool 4-16 such bins, so their SE is below ~5 % and ±20 % is ≥ 4 SE; the ratios came out
    0.99-1.04. A test of the wiring (normalisation, the orientation of
    halo_x/halo_y against the wind: swapping them moves these bands by 1.4-3×), not of the
    physics, which the strip tests above check at ±5 %. Switching the halo on leaves every
    residual bit-identical, and off it adds nothing to the dataset."""
    import mcengine
    hold = {"name": "hold", "kind": _Hold, "spatial": 1, "temporal": 1}
    on = mcengine.run(_contrast_doc({"every": 5, "pad": 2}), predictors=[hold])
    off = mcengine.run(_contrast_doc(None), predictors=[hold])
    np.testing.assert_array_equal(on["residual_rms"].values, off["residual_rms"].values)
    assert not any(k.startswith(("contrast", "halo")) for k in off.variables)
    n, pad = 32, 2
    assert on["halo"].dims == ("predictor", "halo_y", "halo_x")
    assert on["halo"].shape == (2, 2 * n, 2 * n)
    np.testing.assert_array_equal(on["separation"].values, np.arange(1, 17))
    theory = bands(C.hold_halo(n, pad, R0, L0, PITCH, 10.0, DELAY * DT), n, pad)
    lo, hi = np.array([3.0, 5.0, 8.0]), np.array([5.0, 8.0, 12.0])
    per = on["halo"].sel(predictor="hold").values
    got = C.profiles(per, n, pad, (lo + hi) / 2, half_width=30.0, width=hi - lo)
    for k in ("contrast_along", "contrast_across"):
        np.testing.assert_allclose(got[k] / theory[k][:3], 1.0, atol=0.2, err_msg=k)
    g = on["contrast_gain"]
    np.testing.assert_array_equal(g.sel(predictor="ideal").values, 1.0)
    ci = on["contrast_gain_ci"].sel(predictor="hold").values
    assert np.all(ci[:, 0] <= g.sel(predictor="hold").values)
    assert np.all(g.sel(predictor="hold").values <= ci[:, 1])
    # the analytic s3t2 predictor darkens the hold's halo at every separation
    assert np.all(g.sel(predictor="hold").values < 1.0)
    c = on["contrast"].sel(predictor="hold").values
    np.testing.assert_allclose(on["contrast_realisation"].sel(predictor="hold").mean(
        "realisation").values, c)


@pytest.mark.parametrize("contrast,expect", [
    ("{every: 0}", "outputs.contrast.every: expected a whole number of frames >= 1"),
    ("{pad: 1}", "outputs.contrast.pad: expected a whole zero-padding factor >= 2, got 1"),
    ("{separation: [1, 17]}", "outputs.contrast.separation: expected [lo, hi] in lambda/D "
                              "within the control radius n/2 = 16 (n = 32 points), got"),
    ("{separation: [3, 2]}", "outputs.contrast.separation: expected [lo, hi]"),
    ("{evry: 2}", "outputs.contrast.evry: unknown key; did you mean 'every'?"),
])
def test_bad_contrast_settings_are_refused_in_one_line(tmp_path, capsys, contrast, expect):
    import yaml
    from mcengine.cli import main
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(_contrast_doc(None)))
    assert main(["validate", str(path), "--set", f"outputs.contrast={contrast}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expect in err, err


def test_the_plan_counts_the_accumulators():
    from mcengine.config import parse_config
    from mcengine.plan import build_plan
    on = build_plan(parse_config(_contrast_doc({"every": 1, "pad": 3}, n=16)))
    off = build_plan(parse_config(_contrast_doc(None, n=16)))
    parts = on.cases[0].resources.parts
    # one predictor: its float64 sums (48² per realisation) and one block's FFT work (32 frames)
    assert parts["contrast"] == 48 ** 2 * 8 + 32 * 48 ** 2 * 28
    assert "contrast" not in off.cases[0].resources.parts
    assert (on.cases[0].resources.per_realisation - off.cases[0].resources.per_realisation
            == parts["contrast"])


def test_fingerprint_unchanged_when_off_and_changed_when_on():
    """Off, the key is left out of the fingerprint (existing runs and their checkpoints keep
    theirs); on, it decides the dataset's variables, so chunks without halos never resume
    into a run with them."""
    from mcengine.config import fingerprint, numbers_doc, parse_config
    off = parse_config(_contrast_doc(None))
    assert "contrast" not in numbers_doc(off)["outputs"]
    on = [fingerprint(parse_config(_contrast_doc(c)))
          for c in ({"every": 10}, {"every": 5}, {"every": 10, "pad": 3})]
    assert len({fingerprint(off), *on}) == 4


def test_window_frames_and_the_accumulator():
    """Every k-th frame of the window from its first scored frame; the accumulator's mean over
    blocks is the mean halo of exactly those frames."""
    keep = C.window_frames(40, 1000.0, (0.0, 0.0305), delay=2, every=7)
    np.testing.assert_array_equal(np.flatnonzero(keep), [2, 9, 16, 23, 30])
    keep = C.window_frames(40, 1000.0, (0.010, 0.039), delay=2, every=1)
    np.testing.assert_array_equal(np.flatnonzero(keep), np.arange(10, 40))
    n, pad, R, T = 8, 2, 3, 40
    g = torch.Generator().manual_seed(2)
    e = 0.2 * torch.randn((2, R, T, n, n), generator=g, dtype=torch.float64)
    P = np.ones((n, n), bool)
    P[0, 0] = False
    frames = C.window_frames(T, 1000.0, (0.005, 0.035), delay=2, every=3)
    acc = C.HaloAccumulator(2, R, n, pad, P, frames, torch.device("cpu"))
    for t0 in range(0, T, 16):                      # the engine's blocks
        for j in range(2):
            acc.add(j, t0, min(T, t0 + 16), e[j, :, t0:t0 + 16])
    idx = torch.as_tensor(np.flatnonzero(frames))
    want = C.coronagraphic_halo(e[:, :, idx], P, pad).mean(2).numpy()
    np.testing.assert_allclose(acc.mean(), want, rtol=1e-5, atol=1e-12)
