"""Analytic predictor and the ideal table against direct evaluation of the theory."""
import math

import numpy as np
import pytest
import torch

from mcengine.predictors import (PredictorContext, analytic_predictor, build_predictor,
                                 regressor_index)
from mcengine.predictors.analytic import analytic_covariances, pattern_index
from mcengine.predictors.ideal import SpeedTable
from mcengine.predictors.regressors import availability
from mcengine.config import PredictorConfig
from mcengine.turbulence import PhaseGrid
from mcengine.turbulence.von_karman import von_karman_covariance, von_karman_variance

R0, L0, DT, D = 0.769, 24.0, 1e-3, 2
C0 = von_karman_variance(R0, L0)
NOISE = C0 / 50


pytestmark = pytest.mark.usefixtures("one_thread")


def test_covariances_match_pairwise_definition():
    """Every entry from the frozen-flow formula, written out pair by pair (wind 90°: +y)."""
    s, Q, v, th = 3, 2, 7.0, 90.0
    C, c, c00 = analytic_covariances(s, Q, 0.5, R0, L0, [v], DT, D, th, NOISE)
    e = np.array([math.cos(math.radians(th)), math.sin(math.radians(th))])
    taps = [(q, a, b) for q in range(Q) for a in range(s) for b in range(s)]
    pos = lambda a, b: np.array([(b - 1) * 0.5, (a - 1) * 0.5])     # (x, y)
    for i, (qi, ai, bi) in enumerate(taps):
        # target φ(0, t + d): separation x_i + v dt (q_i + d) ê
        r = np.linalg.norm(pos(ai, bi) + v * DT * (qi + D) * e)
        assert c[0, i] == pytest.approx(von_karman_covariance(r, R0, L0), rel=1e-13)
        for j, (qj, aj, bj) in enumerate(taps):
            r = np.linalg.norm(pos(ai, bi) - pos(aj, bj) + v * DT * (qi - qj) * e)
            want = von_karman_covariance(r, R0, L0) + (NOISE if i == j else 0.0)
            assert C[0, i, j] == pytest.approx(want, rel=1e-13)
    assert c00 == pytest.approx(C0)


def test_s1t1_closed_form():
    v = 12.0
    a, res = analytic_predictor(1, 1, 0.5, R0, L0, [v], DT, D, 0.0, NOISE)
    cd = von_karman_covariance(v * DT * D, R0, L0)
    assert a.item() == pytest.approx(cd / (C0 + NOISE), rel=1e-12)
    assert res.item() == pytest.approx(C0 - cd ** 2 / (C0 + NOISE), rel=1e-12)


def test_fig4_pattern_s5t1_10ms():
    """Paper Fig. 4: own point largest, ≈ 0.1 on the neighbour along the wind (upwind, −x)."""
    a, _ = analytic_predictor(5, 1, 0.5, R0, L0, [10.0], DT, D, 0.0, NOISE)
    a = a[0, 0].reshape(5, 5)
    own, up, down = a[2, 2], a[2, 1], a[2, 3]
    others = a.clone()
    others[2, 2] = -1
    assert own == a.max() and own > 2 * others.max()
    assert up == others.max()
    assert 0.07 < up < 0.15
    assert up > down                       # the wind breaks the ±x symmetry
    assert torch.allclose(a, a.flip(0), atol=1e-12)   # but not ±y (wind along x)


def test_s1t1_over_s3t5_ratio_matches_physics_reference():
    """docs/physics.md: analytic stationary RMS ratio s1t1/s3t5 ≈ 2.1 at L0 = 24 m, 12 m/s."""
    _, r11 = analytic_predictor(1, 1, 0.5, R0, L0, [12.0], DT, D, 0.0, NOISE)
    _, r35 = analytic_predictor(3, 5, 0.5, R0, L0, [12.0], DT, D, 0.0, NOISE)
    ratio = math.sqrt(r11.item() / r35.item())
    assert 2.0 < ratio < 2.25, ratio


def test_edge_pattern_is_the_truncated_problem():
    """Unavailable entries are removed exactly: same as solving the reduced system."""
    s, Q = 3, 2
    mask = np.ones((5, 5), bool)
    avail = availability(mask, s, Q)
    corner = avail[0]                                    # point (0, 0)
    a, res = analytic_predictor(s, Q, 0.5, R0, L0, [9.0], DT, D, 0.0, NOISE, corner[None])
    C, c, _ = analytic_covariances(s, Q, 0.5, R0, L0, [9.0], DT, D, 0.0, NOISE)
    keep = corner.numpy()
    sub = np.linalg.solve(C[0][np.ix_(keep, keep)], c[0][keep])
    np.testing.assert_allclose(a[0, 0].numpy()[keep], sub, rtol=1e-9)
    assert np.all(a[0, 0].numpy()[~keep] == 0)
    assert res.item() == pytest.approx(C0 - c[0][keep] @ sub, rel=1e-12)
    _, res_full = analytic_predictor(s, Q, 0.5, R0, L0, [9.0], DT, D, 0.0, NOISE)
    assert res.item() > res_full.item()                  # less information, worse


def test_ideal_table_interpolation_within_1e3():
    mask = np.ones((6, 6), bool)
    patterns, _ = pattern_index(availability(mask, 3, 5))
    assert len(patterns) == 9                            # interior, 4 edges, 4 corners
    table = SpeedTable(3, 5, 0.5, R0, L0, DT, D, 0.0, NOISE, patterns, 0.05, 25.0)
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.uniform(0, 25, 40), [0.025, 0.33, 24.99]])
    got = table.lookup(torch.as_tensor(v))
    want, _ = analytic_predictor(3, 5, 0.5, R0, L0, v, DT, D, 0.0, NOISE, patterns)
    err = (got - want).abs().max().item()
    assert err < 1e-3, err
    # the table is not trivially flat: coefficients change by far more across the speeds
    assert (want[0] - want[-2]).abs().max() > 50 * err


def _ctx(n=6, R=2, **kw):
    return PredictorContext(grid=PhaseGrid(n=n, pitch=0.5), realisations=R, delay=D, dt=DT,
                            r0=R0, L0=L0, noise_variance=NOISE, **kw)


def test_ideal_kind_uses_true_speed_each_frame():
    ctx = _ctx()
    p = build_predictor(PredictorConfig("ideal", "ideal", 3, 2,
                                        {"speed_step": 0.05, "max_speed": 25.0}), ctx)
    g = torch.Generator().manual_seed(0)
    M = torch.randn(2, 6, 6, 6, generator=g, dtype=torch.float64)
    ws = torch.tensor([[3.0, 3.2, 8.7, 8.7, 15.01, 20.0], [0.0, 1.0, 2.0, 3.0, 4.0, 25.0]],
                      dtype=torch.float64)
    Y = p.step_block(M, ws)
    # frame 5: w(5) from frames 5, 4; coefficients of the true speed at frame 5, per point
    from mcengine.predictors.regressors import regressor_block
    W = regressor_block(M[:, 4:6], 3, 2)[:, :, 0]                      # (R, S, 18)
    pats, idx = pattern_index(p.available)
    direct, _ = analytic_predictor(3, 2, 0.5, R0, L0, ws[:, 5].numpy(), DT, D, 0.0, NOISE, pats)
    want = torch.einsum("rsn,rsn->rs", W, direct[:, idx])
    assert torch.allclose(Y[:, 5].reshape(2, 36), want, atol=1e-3 * want.abs().max())
    assert torch.allclose(p.coefficients, direct[:, idx], atol=1e-3)
    with pytest.raises(ValueError, match="wind_speed"):
        p.step(M[:, 0])


def test_analytic_kind_and_residual_variance():
    ctx = _ctx()
    p = build_predictor(PredictorConfig("an", "analytic", 3, 1, {"speed": 10.0}), ctx)
    a, res = analytic_predictor(3, 1, 0.5, R0, L0, [10.0], DT, D, 0.0, NOISE)
    centre = 2 * 6 + 2
    assert torch.allclose(p.coefficients[:, centre], a[0, 0].expand(2, 9), rtol=1e-12)
    assert torch.allclose(p.residual_variance[:, centre], res[0, 0].expand(2), rtol=1e-12)
    # corner differs (truncated), speed null designs at the first true speed per realisation
    assert not torch.allclose(p.coefficients[0, 0], a[0, 0])
    q = build_predictor(PredictorConfig("an2", "analytic", 3, 1, {"speed": None}), ctx)
    q.step(torch.zeros(2, 6, 6, dtype=torch.float64), torch.tensor([10.0, 4.0]))
    assert torch.allclose(q.coefficients[0], p.coefficients[0], rtol=1e-12)
    assert not torch.allclose(q.coefficients[1], p.coefficients[1])


def test_solve_psd_is_the_eigen_pseudo_inverse_solution():
    """The Cholesky fast path must give the pseudo-inverse solution: on well-conditioned
    matrices, singular ones (a structurally empty tap, rank one) and ones with eigenvalues
    across the cut, compared with an explicit eigen-decomposition."""
    from mcengine.predictors.analytic import solve_psd
    g = torch.Generator().manual_seed(0)
    n = 12
    X = torch.randn(40, 60, n, generator=g, dtype=torch.float64)
    C = X.mT @ X
    C[:5, :, 3] = 0.0
    C[:5, 3, :] = 0.0
    v = torch.arange(1.0, n + 1, dtype=torch.float64)
    C[5:8] = torch.outer(v, v)
    spread = torch.diag(torch.logspace(0, -14, n, dtype=torch.float64))
    C[8:12] = X[8:12, :n] @ spread @ X[8:12, :n].mT
    c = torch.randn(40, n, generator=g, dtype=torch.float64)
    for rcond in (1e-10, 1e-4):
        evals, evecs = torch.linalg.eigh(C)
        keep = evals > rcond * evals[:, -1:]
        inv = torch.where(keep, 1.0 / torch.where(keep, evals, torch.ones_like(evals)),
                          torch.zeros_like(evals))
        ref = (evecs @ (inv * (evecs.mT @ c.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1)).squeeze(-1)
        got = solve_psd(C, c, rcond)
        err = (got - ref).norm(dim=-1) / ref.norm(dim=-1)
        assert float(err.max()) < 1e-8, (rcond, err)
    assert solve_psd(C.float(), c.float(), 1e-10).dtype == torch.float32


def test_solve_psd_rounds_a_filter_alike_in_any_batch():
    """A filter solved alone (one new velocity of the ideal, one uncertified filter of a
    chunk) equals the same filter solved among others, bit for bit: a realisation's numbers
    must not depend on its chunk. Edge patterns put some through the eigen path."""
    from mcengine.predictors.analytic import analytic_covariances, pattern_index, solve_psd
    from mcengine.predictors.regressors import availability

    rng = np.random.default_rng(0)
    V = 12
    speeds = np.round(rng.uniform(2, 15, V) / 0.5) * 0.5
    directions = np.round(rng.uniform(0, 180, V))
    pats, _ = pattern_index(torch.as_tensor(availability(np.ones((12, 12), bool), 3, 5)))
    C, c, _ = analytic_covariances(3, 5, 0.5, 0.769, 24.0, speeds, 1e-3, 2, directions, 0.3)
    C, c = torch.as_tensor(C), torch.as_tensor(c)
    for mp in torch.as_tensor(pats.numpy(), dtype=torch.float64):
        Cp = C * (mp[:, None] * mp[None]) + torch.diag(1.0 - mp)
        cp = c * mp
        together = solve_psd(Cp, cp)
        alone = torch.stack([solve_psd(Cp[j:j + 1], cp[j:j + 1])[0] for j in range(V)])
        assert torch.equal(together, alone)


@pytest.mark.parametrize("B", [1, 2, 7])
def test_solve_matvec_keeps_the_batched_bits_for_any_batch_and_view(B):
    """solve_psd's products go through the compiled matvec where a compiler exists (the
    transposed factor read in place): the bits stay _batched.bmm's, a lone filter's too."""
    from mcengine.predictors import ckernel
    from mcengine.predictors._batched import bmm
    from mcengine.predictors.analytic import _matvec
    g = torch.Generator().manual_seed(B)
    L = torch.randn(B, 45, 45, generator=g, dtype=torch.float64)
    v = torch.randn(B, 45, generator=g, dtype=torch.float64)
    for A in (L, L.mT):
        assert torch.equal(_matvec(A, v), bmm(A, v.unsqueeze(-1))[..., 0])
    if ckernel._compiler() is not None:
        assert torch.equal(ckernel.matvec(L, v, transpose=True), _matvec(L.mT, v))
