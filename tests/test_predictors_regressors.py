"""Regressor layout, edge/aperture zeros and the sliding history (exact checks)."""
import numpy as np
import pytest
import torch

from mcengine.predictors import own_index, regressor_index
from mcengine.predictors.regressors import FrameHistory, availability, regressor_block, tap_points


def _manual(frames, s, Q, mask=None):
    """Per-point, per-tap loop: the definition the vectorised builder must reproduce."""
    R, T, n, _ = frames.shape
    h = s // 2
    out = np.zeros((R, n * n, T - Q + 1, Q * s * s))
    for r in range(R):
        for j in range(T - Q + 1):
            t = j + Q - 1
            for i in range(n):
                for c in range(n):
                    for q in range(Q):
                        for a in range(s):
                            for b in range(s):
                                ii, cc = i + a - h, c + b - h
                                if 0 <= ii < n and 0 <= cc < n and (mask is None or mask[ii, cc]):
                                    out[r, i * n + c, j, regressor_index(q, a, b, s)] = \
                                        frames[r, t - q, ii, cc]
    return out


@pytest.mark.parametrize("s,Q", [(1, 1), (3, 1), (3, 3), (5, 2)])
def test_block_matches_definition(s, Q):
    g = torch.Generator().manual_seed(1)
    frames = torch.randn(2, Q + 3, 6, 6, generator=g, dtype=torch.float64)
    got = regressor_block(frames, s, Q).numpy()
    np.testing.assert_array_equal(got, _manual(frames.numpy(), s, Q))


@pytest.mark.parametrize("s,Q", [(1, 1), (3, 5), (5, 2)])
def test_tap_points_match_definition(s, Q):
    """The few-point gather (edge classes of the pooled kinds) against the per-point loop."""
    g = torch.Generator().manual_seed(2)
    frames = torch.randn(2, Q + 3, 6, 6, generator=g, dtype=torch.float64)
    points = torch.tensor([0, 5, 6, 14, 30, 35, 1])        # corners, edges, interior, unsorted
    got = tap_points(frames, s, Q, points).numpy()         # (R, K, n_reg, S_sel)
    want = _manual(frames.numpy(), s, Q)[:, points.numpy()].transpose(0, 2, 3, 1)
    np.testing.assert_array_equal(got, want)


def test_index_convention_and_wind_neighbour():
    # index = q s² + a s + b: a = rows (y), b = columns (x); own point of newest frame is centre
    assert regressor_index(1, 2, 0, 3) == 9 + 6
    assert own_index(3) == 4 and own_index(5) == 12
    frames = torch.zeros(1, 2, 5, 5, dtype=torch.float64)
    frames[0, 1, 2, 1] = 7.0           # newest frame, point left (−x) of the centre (2, 2)
    frames[0, 0, 1, 2] = 3.0           # previous frame, point above (−y)
    w = regressor_block(frames, 3, 2)[0, 2 * 5 + 2, 0]
    assert w[regressor_index(0, 1, 0, 3)] == 7.0
    assert w[regressor_index(1, 0, 1, 3)] == 3.0
    assert torch.count_nonzero(w) == 2


def test_edges_and_aperture_are_zero():
    n, s = 6, 3
    frames = torch.ones(1, 1, n, n, dtype=torch.float64)
    w = regressor_block(frames, s, 1)[0, :, 0]          # (S, 9)
    counts = w.sum(1).reshape(n, n)
    assert counts[0, 0] == 4 and counts[0, 3] == 6 and counts[3, 3] == 9   # corner, edge, interior
    mask = np.ones((n, n), bool)
    mask[2, 3] = False
    avail = availability(mask, s, 2)
    assert avail.shape == (n * n, 18)
    # the centre (2,2) lacks its +x neighbour in both frames, nothing else
    missing = (~avail[2 * n + 2]).nonzero().ravel().tolist()
    assert missing == [regressor_index(0, 1, 2, 3), regressor_index(1, 1, 2, 3)]
    # a masked point is also absent as its own regressor
    assert not avail[2 * n + 3, own_index(3)]


def test_history_slides():
    mask = torch.ones(4, 4, dtype=torch.float64)
    mask[0, 0] = 0
    hist = FrameHistory(2, 4, 3, mask, torch.float64, "cpu")
    a = torch.randn(2, 2, 4, 4, dtype=torch.float64)
    b = torch.randn(2, 5, 4, 4, dtype=torch.float64)
    f1 = hist.extend(a)
    assert f1.shape == (2, 5, 4, 4) and torch.all(f1[:, :3] == 0)
    f2 = hist.extend(b)
    want = torch.cat([a, b], 1) * mask          # 7 real frames after one zero frame
    assert f2.shape == (2, 8, 4, 4)
    assert torch.equal(f2[:, 1:], want) and torch.all(f2[:, 0] == 0)
    assert torch.all(f2[:, :, 0, 0] == 0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("R,n,s,Q,T", [(2, 12, 3, 5, 9), (1, 7, 1, 1, 1), (3, 9, 5, 2, 4),
                                       (2, 8, 7, 1, 3)])
def test_compiled_gather_is_the_torch_copy_bit_for_bit(R, n, s, Q, T, dtype):
    """regressor_block on CPU gathers with the compiled kernel (threads sharing the rows);
    with a compiler it must be used and equal the tap-major torch path exactly, for every
    spatial order (s = 1, 3, 5 inlined, 7 the generic loop) and on non-contiguous frames."""
    from mcengine.predictors import ckernel
    from mcengine.predictors.regressors import _gathered_block, tap_block
    if ckernel._compiler() is None:
        pytest.skip("no C compiler on this machine: the gather cannot be built")
    g = torch.Generator().manual_seed(3)
    frames = torch.randn(R, T + Q - 1, n, n + 2, generator=g, dtype=dtype)[..., 1:-1]
    taps = tap_block(frames, s, Q)
    want = taps.reshape(R, -1, n * n).transpose(1, 2).reshape(R, n * n, T, Q * s * s)
    got = _gathered_block(frames, s, Q)
    assert got is not None, "a C compiler exists but the compiled gather was not used"
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        two = regressor_block(frames, s, Q)
    finally:
        torch.set_num_threads(threads)
    assert got.dtype == dtype and torch.equal(got, want) and torch.equal(two, want)
