"""The spectral sum in the wind's frame (mcengine.turbulence.rotated) for constant oblique winds.

Geometry is checked exactly (a realisation is the axis sum of its key at 0°, turned; a shift
along a lattice direction moves the frame by whole points), statistics against von Kármán
theory two-sided: the along-wind temporal D(τ) and the space-time covariances at 30° are
tests/test_atmosphere.py's (PhaseScreens picks this generator for a constant oblique wind);
here the spatial D(r) inside frames at directions the grid's axes do not share.
"""
import math

import numpy as np
import pytest
import torch

from mcengine.turbulence import PhaseScreens, von_karman_structure_function
from mcengine.turbulence.rotated import RotatedScreens, rotated_memory
from mcengine.turbulence.spectral import SpectralScreens

R0, L0 = 0.769, 24.0


def _speeds(R, k, seed=0):
    g = torch.Generator().manual_seed(seed)
    return 4.0 + 20.0 * torch.rand((R, k), generator=g, dtype=torch.float64)


@pytest.mark.parametrize("sampling", ["point", "subaperture"])
def test_a_realisation_is_the_axis_sum_at_zero_degrees_turned(sampling):
    """The same key's draws: at 0° the axis grid's frames; at 90°, 180°, 270° (and −90°) those
    frames turned (the grid is symmetric about its centre), to float32 rounding of the two
    products' different sums (measured 2e-6 of the frames' largest value)."""
    R, n, v = 3, 12, _speeds(3, 30)
    ref = SpectralScreens(n=n, realisations=R, seed=5, sampling=sampling).steps(v)
    tol = 1e-5 * float(ref.abs().max())
    turn = {0.0: lambda a: a, 90.0: lambda a: a.transpose(-1, -2).flip(-1),
            180.0: lambda a: a.flip(-1).flip(-2), 270.0: lambda a: a.transpose(-1, -2).flip(-2),
            -90.0: lambda a: a.transpose(-1, -2).flip(-2)}
    for theta, f in turn.items():
        got = RotatedScreens(n=n, realisations=R, seed=5, wind_direction=theta,
                             sampling=sampling).steps(v)
        assert (got - f(ref)).abs().max() < tol, theta


def test_a_shift_along_a_lattice_direction_moves_the_frame_by_whole_points():
    """θ = atan(1/2): s = m √5 Δ is m points along (2, 1); the overlap is the same field, to
    float32 rounding (each frame its own sum), over 0–2 km of travel and at sub-millimetre
    offsets of the start."""
    n, pitch = 10, 0.5
    theta = math.degrees(math.atan2(1.0, 2.0))
    s = RotatedScreens(n=n, realisations=2, seed=9, wind_direction=theta)
    step = math.sqrt(5.0) * pitch
    for start in (0.0, 0.0004, 2000.0):
        base = torch.full((2, 1), start, dtype=torch.float64)
        shifts = torch.tensor([[1.0, 2.0, 3.0]] * 2, dtype=torch.float64) * step + start
        f0, f = s.frames_at(base)[:, 0], s.frames_at(shifts)
        tol = 2e-5 * float(f0.abs().max())
        for m in (1, 2, 3):
            # φ(x, s + mΔ√5) = φ0(x − s ê − m (2, 1) Δ): point (i, j) sees (i − m, j − 2m)
            moved = f[:, m - 1, m:, 2 * m:]
            assert (moved - f0[:, :n - m, :n - 2 * m]).abs().max() < tol, (start, m)


@pytest.mark.slow
def test_spatial_structure_function_inside_frames_at_oblique_angles():
    """E[(φ(x + δ) − φ(x))²] = D(|δ|) for grid offsets δ along, across and between the grid's
    axes, at 30° and 117°. 256 realisations, 40 frames each 100 m of travel apart (≫ L0: nearly
    independent samples of the realisation's modes). One realisation's ratio spreads by 9–19 %
    (0.5–1.8 m; measured over 512, the mode count's, as for the axis grid), so the ensemble
    mean's standard error is 0.6–1.2 % and ±3 % binds to 0.5–1.1 m (3 s.e. at 1.8 m); each
    realisation within ±60 % to 0.7 m, ±100 % beyond (where one in 256 reached 78 %). Measured over
    512: 1.003–1.011."""
    R, n = 256, 8
    for theta in (30.0, 117.0):
        s = RotatedScreens(n=n, r0=R0, L0=L0, realisations=R, seed=31, wind_direction=theta)
        phi = s.frames_at(torch.arange(40, dtype=torch.float64)[None].expand(R, 40) * 100.0)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (2, -1), (3, 2)):
            a = phi[:, :, max(0, -dy):n - max(0, dy), max(0, -dx):n - max(0, dx)]
            b = phi[:, :, max(0, dy):n - max(0, -dy), max(0, dx):n - max(0, -dx)]
            d = ((a - b) ** 2).mean(dim=(1, 2, 3)).numpy()
            ratio = d / von_karman_structure_function(0.5 * math.hypot(dx, dy), R0, L0)
            sem = ratio.std(ddof=1) / math.sqrt(R)
            label = (theta, dy, dx, ratio.mean(), sem)
            if abs(dx) + abs(dy) <= 3:
                assert sem < 0.012, label
                assert abs(ratio.mean() - 1) < 0.03, label
            else:
                assert abs(ratio.mean() - 1) < max(0.03, 3 * sem), label
            each = 0.6 if dx * dx + dy * dy <= 2 else 1.0
            assert np.all(np.abs(ratio - 1) < each), (label, np.abs(ratio - 1).max())


def test_frames_depend_on_the_key_and_the_path_only():
    """Blocks of 1, 7 or 40 frames, a realisation alone or among others, one or two threads:
    the same bits (every frame its own fixed-order sum), laid out frame by frame."""
    R, n, theta = 3, 9, 33.0
    v = _speeds(R, 40, seed=2)
    whole = RotatedScreens(n=n, realisations=R, seed=5, wind_direction=theta).steps(v)
    # frame-major memory too: reductions over a strided view would round by the block
    assert whole.is_contiguous()
    assert RotatedScreens(n=n, realisations=R, wind_direction=theta, dtype=torch.float32
                          ).steps(v[:, :7]).is_contiguous()
    for k in (1, 7):
        s = RotatedScreens(n=n, realisations=R, seed=5, wind_direction=theta)
        got = torch.cat([s.steps(v[:, i:i + k]) for i in range(0, 40, k)], 1)
        assert torch.equal(got, whole), k
    alone = RotatedScreens(n=n, realisations=1, seed=[(5, 1)], wind_direction=theta)
    assert torch.equal(alone.steps(v[1:2]), whole[1:2])
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1 if threads > 1 else 2)
        other = RotatedScreens(n=n, realisations=R, seed=5, wind_direction=theta).steps(v)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(other, whole)


def test_the_along_wind_path_is_the_trapezoid_of_the_speeds():
    v = _speeds(2, 25, seed=4)
    s = RotatedScreens(n=4, realisations=2, seed=1, wind_direction=200.0)
    s.steps(v[:, :10])
    s.steps(v[:, 10:])
    expect = (0.5 * (v[:, 1:] + v[:, :-1]) * 1e-3).sum(1)
    torch.testing.assert_close(s.displacement, expect, rtol=1e-13, atol=1e-13)


def test_what_it_cannot_do_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"^boiling_timescale: the rotated spectral sum cannot"):
        RotatedScreens(n=4, boiling_timescale=0.1)
    s = RotatedScreens(n=4, realisations=2, wind_direction=30.0)
    with pytest.raises(ValueError, match=r"^wind_direction: expected the screens' constant 30"):
        s.steps(torch.full((2, 3), 10.0), torch.full((2, 3), 31.0))
    assert s.steps(torch.full((2, 3), 10.0), torch.full((2, 3), 390.0)).shape == (2, 3, 4, 4)
    with pytest.raises(ValueError, match=r"^wind_speed: expected a Tensor \(R=2, k\)"):
        s.steps(torch.full((3, 2), 10.0))
    with pytest.raises(ValueError, match=r"^wind_speed: expected finite speeds"):
        s.steps(torch.full((2, 2), -1.0))
    with pytest.raises(ValueError, match=r"^wind_direction: expected an angle"):
        RotatedScreens(n=4, wind_direction=float("nan"))
    # boiling or a turning wind at an oblique angle go to the axis grid
    assert isinstance(PhaseScreens(n=4, wind_direction=30.0, boiling_timescale=0.1),
                      SpectralScreens)


def test_memory_model_bounds_what_it_holds():
    """The plan's per-realisation bytes cover the state and one block's temporaries."""
    R, n, k = 4, 20, 16
    s = RotatedScreens(n=n, realisations=R, wind_direction=30.0)
    state = s._G.numel() * s._G.element_size() + 2 * s.k_along.numel() * 8
    fixed, per = rotated_memory(n, L0, 1, block=k)
    assert state <= R * per < 1.5 * state + R * k * (8 * n * n + 8 * s.k_along.shape[1])
    assert fixed == 40 * s.k_along.shape[1] * n * n


def test_without_the_compiled_products_the_frames_are_torchs_to_float32_rounding(monkeypatch):
    """No C compiler (or another device): both products are torch's, the same frames to the
    float32 rounding of other sums (measured 1e-6 of the largest value), still laid out frame
    by frame."""
    from mcengine.predictors import framekernels

    v = _speeds(2, 20, seed=6)
    ours = RotatedScreens(n=10, realisations=2, seed=8, wind_direction=75.0).steps(v)
    monkeypatch.setattr(framekernels, "gemm", lambda A, B: None)
    monkeypatch.setattr(framekernels, "gemm_complex", lambda Z, B: None)
    blas = RotatedScreens(n=10, realisations=2, seed=8, wind_direction=75.0).steps(v)
    err = float((ours - blas).abs().max())
    assert 0 < err < 2e-5 * float(ours.abs().max()), err
    assert blas.is_contiguous()


@pytest.mark.parametrize("make", [
    lambda: PhaseScreens(n=4, realisations=2, duration=0.1),
    lambda: RotatedScreens(n=4, realisations=2, wind_direction=30.0),
    lambda: SpectralScreens(n=4, realisations=2, wind_direction=30.0, boiling_timescale=0.1)],
    ids=["strip", "rotated", "spectral"])
def test_no_frames_are_no_frames_and_move_nothing(make):
    """A call for zero frames returns (R, 0, n, n) and leaves the path where it was: the next
    frames are those of a run that never made the call."""
    v = _speeds(2, 6, seed=3)
    ref = make().steps(v)
    s = make()
    first = s.steps(v[:, :3])
    assert s.steps(v[:, :0]).shape == (2, 0, 4, 4)
    assert torch.equal(torch.cat([first, s.steps(v[:, 3:])], 1), ref)


def test_a_boolean_direction_is_refused():
    for cls in (RotatedScreens, SpectralScreens):
        with pytest.raises(ValueError, match=r"^wind_direction: expected an angle"):
            cls(n=4, wind_direction=True)
