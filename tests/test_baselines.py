"""The baselines against theory: the hold and the integrator under frozen flow, through the
engine on mcengine's own exact strips.

Both are linear, time-invariant filters acting point by point: e_p(t) = Σ_k h[k] φ_p(t − k)
− Σ_k h_n[k] n_p(t − k) with h the rejection and h_n the noise impulse response (the hold:
h = δ_0 − δ_d, h_n = δ_d). Under frozen flow at velocity v, φ_p(t − k) = φ0(x_p − s(t) + k v dt),
so exactly, for any pupil,

    Cov(e_p, e_q) = Σ_m A[m] C(|x_p − x_q + m v dt|) + σ² N_g δ_pq,

A[m] = Σ_k h[k] h[k − m] the autocorrelation of h, i.e. the inverse transform of |H_rej|²
(computed here from the transfer function on a fine frequency grid, independently of the
predictor's time-domain recursion), and N_g = (1/2π) ∫ |H_noise|² dω. The piston-removed
variance over the N points of the square is (1/N) Σ_p Var(e_p) − (1/N²) Σ_Δ w(Δ) Cov(Δ),
w(Δ) = (n − |Δx|)(n − |Δy|); the noise adds σ² N_g (1 − 1/N). For the hold, A = 2 at 0 and
−1 at ±d: Cov = 2C(Δ) − C(Δ + vτ) − C(Δ − vτ), Var = D(vτ), τ = d dt.

Sample sizes: the estimate is the mean of the per-frame piston-removed variance over the
frames after the loop's start-up and the realisations. The lag error of a 16² pupil at 10 m/s
decorrelates over about a pitch of travel (50 frames), so 600 frames give about 12 independent
looks per realisation at the large scales and far more at the small ones; measured across the
realisations the standard error of the mean ratio is 0.7–1.3 % (printed on failure; a leak
passes the slowest scales, so that case runs 32 realisations at L0 = 8 m). Every
tolerance below is ±5 %, at least 3 standard errors; the test also asserts that the standard
error is below 5/3 %, so a tolerance that the sample cannot resolve fails instead of passing
by luck.
"""
import numpy as np
import pytest
import torch

from mcengine import engine
from mcengine.config import parse_config
from mcengine.plan import build_plan
from mcengine.predictors.baselines import candidate_gains, stable_gain_limit
from mcengine.turbulence import von_karman_covariance, von_karman_structure_function

pytestmark = pytest.mark.usefixtures("one_thread")

N, PITCH, R0, L0, V, DT, D = 16, 0.5, 0.769, 24.0, 10.0, 1e-3, 2
TOL = 0.05


def _run(predictors, R=8, duration=0.65, noise_rms=0.0, L0=L0, comp=None, **analysis):
    noise = {"noise_rms": noise_rms} if noise_rms else {"noise_ratio": 0.0}
    doc = {"name": "baselines",
           "system": {"n": N, "pitch": PITCH, "delay": D, "loop_rate": 1 / DT, **noise},
           "atmosphere": {"L0": L0},
           "wind": {"model": "constant", "speed": V, "duration": duration},
           "ensemble": {"realisations": R},
           "predictors": predictors,
           "analysis": analysis,
           "runtime": {"threads": 1, "progress": False}, "outputs": {"figures": False}}
    case = build_plan(parse_config(doc)).cases[0]
    return case, engine.run_chunk(case, list(range(R)), comp)


def _pupil_variance(A: dict, sigma2=0.0, Ng=0.0, L0=L0):
    """Exact expected piston-removed variance over the N² square (module docstring).

    A : {lag m: weight}, the autocorrelation of the rejection impulse response.
    """
    n = N
    dx, dy = np.meshgrid(np.arange(-n + 1, n), np.arange(-n + 1, n), indexing="ij")
    w = (n - np.abs(dx)) * (n - np.abs(dy))
    cov = np.zeros(dx.shape)
    var = 0.0
    for m, a in A.items():
        shift = m * V * DT
        r = np.hypot(dx * PITCH + shift, dy * PITCH)
        cov += a * von_karman_covariance(r, R0, L0)
        var += a * float(von_karman_covariance(np.array([abs(shift)]), R0, L0)[0])
    Npts = n * n
    return var - (w * cov).sum() / Npts ** 2 + sigma2 * Ng * (1 - 1 / Npts)


def _transfer(gain, leak, d=D, M=1 << 14):
    """|H_rej|² and |H_noise|² on M frequencies of the loop G = g z^-d / (1 − (1 − l) z^-1)."""
    z1 = np.exp(-2j * np.pi * np.arange(M) / M)             # z^-1
    den = 1 - (1 - leak) * z1 + gain * z1 ** d
    return np.abs((1 - (1 - leak) * z1) / den) ** 2, np.abs(gain * z1 ** d / den) ** 2


def _autocorrelation(power, cut=1e-13):
    """{m: A[m]}: the inverse transform of |H|², kept where it matters."""
    a = np.fft.ifft(power).real
    M = a.size
    return {(m if m < M // 2 else m - M): a[m] for m in range(M) if abs(a[m]) > cut}


def _measured(out, j, start):
    """Per-realisation mean of the squared piston-removed RMS of predictor j from ``start``."""
    return (out["residual_rms"][j, :, start:] ** 2).mean(axis=1)


def _check(sim, theory, label):
    ratios = sim / theory
    m, se = ratios.mean(), ratios.std(ddof=1) / np.sqrt(ratios.size)
    assert se < TOL / 3, (label, m, se)
    assert abs(m - 1) < TOL, (label, m, se)
    return m


@pytest.mark.slow
def test_hold_lag_error_equals_the_structure_function_over_the_pupil():
    """Noise-free hold at 10 m/s, d = 2: E = D(vτ) minus the exact piston term, ±5 %; with
    white noise σ = 0.1 rad it adds σ²(1 − 1/N) (the noise enters once, at t − d)."""
    _, out = _run([{"name": "hold", "kind": "hold"}], R=8, duration=0.6)
    theory = _pupil_variance({0: 2.0, D: -1.0, -D: -1.0})
    # the piston term is small for a 2 cm shift on an 8 m pupil: 1.5 % of D(vτ), below the
    # resolution of this test, which checks the level D(vτ) itself
    point = von_karman_structure_function(np.array([D * V * DT]), R0, L0)[0]
    assert 0.97 * point < theory < point
    _check(_measured(out, 0, D), theory, "hold, no noise")
    sigma = 0.1
    _, out = _run([{"name": "hold", "kind": "hold"}], R=8, duration=0.6, noise_rms=sigma)
    _check(_measured(out, 0, D), _pupil_variance({0: 2.0, D: -1.0, -D: -1.0},
                                                 sigma ** 2, 1.0), "hold, noise")


@pytest.mark.slow
@pytest.mark.parametrize("gain,leak,L0,R", [(0.5, 0.0, L0, 8), (0.4, 0.01, 8.0, 32)])
def test_integrator_residual_equals_the_transfer_function_prediction(gain, leak, L0, R):
    """Frozen flow is a temporal tone per spatial frequency, so the integrator's residual is
    |H_rej|² on the turbulence plus the noise gain N_g on the white noise: the exact pupil
    variance from A = IFFT(|H_rej|²), ±5 %, noise-free and with σ = 0.2 rad (noise-dominated:
    the two terms are tested separately by the two runs). With a leak the loop passes
    l/(l + g) of the slowest scales, whose variance converges slowly: L0 = 8 m and 32
    realisations keep the standard error near 1 %."""
    rej, noi = _transfer(gain, leak)
    A, Ng = _autocorrelation(rej), noi.mean()
    preds = [{"name": "int", "kind": "integrator", "gain": gain, "leak": leak}]
    duration = 0.65 if R <= 8 else 0.4
    case, out = _run(preds, R=R, duration=duration, L0=L0)
    start = int(round(case.window[0] * case.config.system.loop_rate))
    assert 0 < start < 150                   # after the loop's start-up, stated by the kind
    _check(_measured(out, 0, start), _pupil_variance(A, L0=L0), f"integrator {gain} {leak}")
    sigma = 0.2
    _, out = _run(preds, R=R, duration=duration, noise_rms=sigma, L0=L0)
    _check(_measured(out, 0, start), _pupil_variance(A, sigma ** 2, Ng, L0=L0),
           f"integrator {gain} {leak} with noise")


def test_noise_gain_of_the_transfer_function_matches_a_closed_form():
    """The test's N_g is right: d = 1, l = 0 has N_g = g/(2 − g); the reference's d = 2,
    g = 0.4, l = 0.01 value 0.381."""
    assert _transfer(0.3, 0.0, d=1)[1].mean() == pytest.approx(0.3 / 1.7, rel=1e-9)
    assert _transfer(0.4, 0.01, d=2)[1].mean() == pytest.approx(0.381, abs=1e-3)


class _Keep(engine.Components):
    """The engine's components, keeping the predictors it builds."""

    def predictors(self, *a, **kw):
        self.built = super().predictors(*a, **kw)
        return self.built


@pytest.mark.slow
def test_gain_auto_picks_the_minimum_of_a_brute_force_scan():
    """``gain: auto`` against 11 fixed-gain integrators on the same turbulence and noise (σ =
    0.2 rad, so the optimum lies inside the range): the scan's true residual over the window
    after the search, ensemble mean, is fitted by a parabola in log g through its lowest three
    points, giving g*. Every realisation's auto gain (chosen from its own measurements over
    frames 250-499) lies within ±10 % of g* — the candidates are 7.6 % apart; measured: all 6
    chose 0.377 against g* = 0.371 — and the auto residual is within 1 % of the scan's lowest
    (measured 0.5 % below it)."""
    scan = np.geomspace(0.08, 0.8, 11)
    preds = [{"name": "auto", "kind": "integrator", "train": 0.5}]
    preds += [{"name": f"g{i}", "kind": "integrator", "gain": float(g)}
              for i, g in enumerate(scan)]
    comp = _Keep()
    _, out = _run(preds, R=6, duration=0.8, noise_rms=0.2, comp=comp, window=[0.5, 0.8])
    start = int(round(0.5 / DT))
    var = np.array([_measured(out, j, start).mean() for j in range(len(preds))])
    k = int(np.argmin(var[1:]))
    assert 0 < k < len(scan) - 1, var           # an interior minimum
    c2, c1, _ = np.polyfit(np.log(scan[k - 1:k + 2]), var[k:k + 3], 2)
    g_star = float(np.exp(-c1 / (2 * c2)))
    chosen = comp.built[0].chosen_gain.numpy()
    assert np.all(np.abs(np.log(chosen / g_star)) < np.log(1.10)), (chosen, g_star)
    assert var[0] < 1.01 * var[1:].min(), var


def test_candidate_gains_span_the_stable_range():
    g = candidate_gains(0.0, 2)
    assert stable_gain_limit(0.0, 2) == pytest.approx(1.0, abs=1e-9)
    assert stable_gain_limit(0.0, 1) == pytest.approx(2.0, abs=1e-9)
    assert g[0] == pytest.approx(0.01) and g[-1] == pytest.approx(0.97) and np.all(np.diff(g) > 0)


# -- the kinds' contract: timing, blocks, refusals ------------------------------------------

def _pred(kind, n=6, R=2, block=64, **params):
    from mcengine.predictors import PredictorContext, build_predictor
    from mcengine.turbulence import PhaseGrid

    cfg = parse_config({"name": "x", "predictors": [{"name": "p", "kind": kind,
                                                     **params}]}).predictors[0]
    ctx = PredictorContext(grid=PhaseGrid(n=n, pitch=0.5), realisations=R, delay=D, dt=DT,
                           block=block, dtype=torch.float64)
    return build_predictor(cfg, ctx)


def _measurements(T, n=6, R=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    walk = torch.randn(R, T, n, n, generator=g, dtype=torch.float64).cumsum(1) * 0.1
    return walk + 0.05 * torch.randn(R, T, n, n, generator=g, dtype=torch.float64)


def test_hold_outputs_the_latest_measurement():
    M = _measurements(40)
    assert torch.equal(_pred("hold").step_block(M), M)


def test_integrator_follows_its_recursion_and_blocks_do_not_matter():
    """ŷ(t + d) = (1 − l) ŷ(t + d − 1) + g (m(t) − ŷ(t)), pending outputs starting at m(0);
    any block size gives the same outputs."""
    g, l, T = 0.4, 0.05, 60
    M = _measurements(T)
    y = _pred("integrator", gain=g, leak=l).step_block(M)
    want = torch.empty_like(M)
    pending = [M[:, 0]] * D                    # ŷ(0), ŷ(1)
    for t in range(T):
        new = (1 - l) * pending[-1] + g * (M[:, t] - pending[0])
        want[:, t] = new
        pending = pending[1:] + [new]
    assert torch.allclose(y, want, rtol=0, atol=1e-12)
    for block in (1, 7):
        p = _pred("integrator", gain=g, leak=l, block=block)
        assert torch.allclose(torch.cat([p.step_block(M[:, a:a + 13])
                                         for a in range(0, T, 13)], 1), y, atol=1e-12)


def test_gain_auto_holds_until_the_search_ends_then_runs_the_chosen_loop():
    """Training of 40 frames: the hold up to the prediction made at frame 38, the chosen
    candidate's loop (run since frame 0) from frame 39 on; the same in blocks of 7."""
    T, train = 80, 40
    M = _measurements(T)
    p = _pred("integrator", train=train * DT)
    y = p.step_block(M)
    assert torch.equal(y[:, :train - 1], M[:, :train - 1])
    g = p.chosen_gain
    assert torch.isfinite(g).all() and (g > 0).all() and (g < 1).all()
    for r in range(2):
        fixed = _pred("integrator", gain=float(g[r]), R=2).step_block(M)
        assert torch.allclose(y[r, train - 1:], fixed[r, train - 1:], atol=1e-12)
    q = _pred("integrator", train=train * DT, block=7)
    assert torch.allclose(torch.cat([q.step_block(M[:, a:a + 9]) for a in range(0, T, 9)], 1),
                          y, atol=1e-12)


def _refused(doc, capsys, tmp_path, needle):
    import yaml

    from mcengine.cli import main

    f = tmp_path / "exp.yaml"
    f.write_text(yaml.safe_dump(doc))
    rc = main(["validate", str(f)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
    return err[0]


def _doc(predictors, **analysis):
    return {"name": "x", "system": {"n": 8},
            "wind": {"model": "constant", "speed": 10.0, "duration": 0.1},
            "predictors": predictors, "analysis": analysis, "runtime": {"threads": 1}}


def test_refusals_are_one_line_exit_2(capsys, tmp_path):
    hold = {"name": "h", "kind": "hold"}
    line = _refused(_doc([hold], reference="integrator"), capsys, tmp_path,
                    "analysis.reference: expected the name or kind of a predictor")
    assert "'integrator'" in line and "names h" in line and "kinds hold" in line
    _refused(_doc([{"name": "i", "kind": "integrator", "gain": 1.2}]), capsys, tmp_path,
             "predictors[0].gain: expected a gain below 1, the stability limit")
    _refused(_doc([{"name": "i", "kind": "integrator", "gain": "high"}]), capsys, tmp_path,
             "predictors[0].gain: expected auto or a positive loop gain, got 'high'")
    _refused(_doc([{**hold, "spatial": 3}]), capsys, tmp_path,
             "predictors[0].spatial: expected 1")
    _refused(_doc([{"name": "i", "kind": "integrator", "train": 0.2}]), capsys, tmp_path,
             "predictors[0].train: expected a training shorter than the run")


def test_reference_by_name_or_kind():
    """A name wins; a kind picks the first predictor of that kind; default the first ideal."""
    from mcengine.plan import reference_predictor

    preds = [{"name": "h", "kind": "hold"}, {"name": "i2", "kind": "integrator", "gain": 0.3},
             {"name": "i1", "kind": "integrator", "gain": 0.5},
             {"name": "ideal", "kind": "ideal", "speed_step": 0.5},
             {"name": "hold", "kind": "integrator", "gain": 0.2}]
    ref = {r: reference_predictor(parse_config(_doc(preds, reference=r)))
           for r in ("hold", "integrator", "i1", "ideal")}
    assert ref == {"hold": "hold", "integrator": "i2", "i1": "i1", "ideal": "ideal"}
    assert reference_predictor(parse_config(_doc(preds))) == "ideal"
    plan = build_plan(parse_config(_doc(preds[:3], reference="integrator")))
    assert plan.reference == "i2"


@pytest.mark.slow
@pytest.mark.parametrize("reference,paper", [(None, True), ("hold", False)])
def test_paper_values_stand_only_beside_ratios_to_the_ideal(tmp_path, reference, paper):
    """The paper's Table 2 ratios are to its ideal: with another reference the summary shows
    neither them nor the paper's conclusions (which are claims about ratios to the oracle)."""
    import yaml

    from mcengine.cli import main

    doc = {"name": "t2", "system": {"n": 8},
           "wind": {"model": "night", "night": "2008-05-09", "section": 0.15},
           "ensemble": {"realisations": 2},
           "predictors": [{"name": "hold", "kind": "hold"},
                          {"name": "classical", "kind": "classical", "train": 0.02},
                          {"name": "forgetting", "kind": "rls", "forgetting": 0.99,
                           "temporal": 2},
                          {"name": "ideal", "kind": "ideal", "temporal": 2,
                           "speed_step": 0.5}],
           "analysis": {"window": [0.1, 0.15], "reference": reference},
           "runtime": {"threads": 1, "progress": False}, "outputs": {"figures": False}}
    f = tmp_path / "t2.yaml"
    f.write_text(yaml.safe_dump(doc))
    assert main(["run", str(f), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "summary.md").read_text()
    assert ("the paper's value in brackets" in text) == paper
    assert ("## The paper's conclusions" in text) == paper


def test_the_plan_counts_the_gain_search():
    """The candidates' states (64 loops × (d + 5) values per point) in the memory estimate,
    and the search's frames in the time estimate; a fixed gain has neither."""
    from mcengine.predictors.baselines import AUTO_CANDIDATES

    def resources(**params):
        doc = _doc([{"name": "i", "kind": "integrator", **params}])
        return build_plan(parse_config(doc)).cases[0].resources

    auto, fixed = resources(train=0.05), resources(gain=0.4)
    S = 8 * 8
    assert auto.parts["predictors"] - fixed.parts["predictors"] \
        == S * AUTO_CANDIDATES * (D + 5) * 8
    assert auto.seconds > fixed.seconds
