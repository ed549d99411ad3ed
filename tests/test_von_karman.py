"""von Kármán theory against closed forms, quadrature and hcipy's independent implementation."""
import numpy as np
import pytest
import torch
from scipy import integrate, special

from mcengine.turbulence import (r0_at_wavelength, von_karman_covariance, von_karman_psd,
                                 von_karman_structure_function, von_karman_variance)

R0, L0 = 0.769, 24.0


def test_variance_value_and_limit():
    # docs/physics.md: C(0) ≈ 26.7 rad² for r0 = 0.769 m, L0 = 24 m
    assert von_karman_variance(R0, L0) == pytest.approx(26.70, abs=0.01)
    c = von_karman_covariance(np.array([0.0, 1e-7, 1e-4]), R0, L0)
    assert c[0] == pytest.approx(von_karman_variance(R0, L0), rel=1e-12)
    assert c[1] == pytest.approx(c[0], rel=1e-6)
    # closed form of C(0) written out, independent of the module's constants
    closed = ((L0 / R0) ** (5 / 3) * special.gamma(11 / 6) * special.gamma(5 / 6)
              / (2 * np.pi ** (8 / 3)) * (24 * special.gamma(6 / 5) / 5) ** (5 / 6))
    assert von_karman_variance(R0, L0) == pytest.approx(closed, rel=1e-12)


def test_structure_function_kolmogorov_limit():
    # For r << L0, D(r) -> 6.88 (r/r0)^(5/3); the outer-scale correction is ~ (r/L0)^(1/3).
    r = np.array([1e-3, 1e-2])
    kolmo = 2 * (24 / 5 * special.gamma(6 / 5)) ** (5 / 6) * (r / R0) ** (5 / 3)
    # (r/L0)^(1/3) is 1e-4 at L0 = 1e9 m: the series form keeps full precision there
    d = von_karman_structure_function(r, R0, 1e9)
    np.testing.assert_allclose(d, kolmo, rtol=1e-3)
    assert 6.88 == pytest.approx(2 * (24 / 5 * special.gamma(6 / 5)) ** (5 / 6), abs=0.005)


def test_psd_integrates_to_variance():
    for l0 in (24.0, 80.0):
        val = integrate.quad(lambda k: 2 * np.pi * k * von_karman_psd(k, R0, l0), 0, np.inf,
                             limit=400)[0]
        assert val == pytest.approx(von_karman_variance(R0, l0), rel=1e-7)
    # 0.0229 is the rounded constant of W(κ)
    assert von_karman_psd(0.0, 1.0, 1.0) == pytest.approx(0.0229, rel=2e-3)


def test_covariance_is_hankel_transform_of_psd():
    for r in (0.5, 2.0, 10.0):
        val = integrate.quad(lambda k: 2 * np.pi * k * von_karman_psd(k, R0, L0)
                             * special.j0(2 * np.pi * k * r), 0, 60, limit=2000)[0]
        assert von_karman_covariance(r, R0, L0) == pytest.approx(val, rel=1e-4)


def test_against_hcipy():
    hcipy = pytest.importorskip("hcipy")
    grid = hcipy.CartesianGrid(hcipy.UnstructuredCoords([np.array([0.5, 1.0, 5.0, 20.0]),
                                                         np.zeros(4)]))
    theirs = np.asarray(hcipy.atmosphere.phase_covariance_von_karman(R0, L0)(grid))
    ours = von_karman_covariance(np.array([0.5, 1.0, 5.0, 20.0]), R0, L0)
    np.testing.assert_allclose(ours, theirs, rtol=1e-6)


def test_numpy_and_torch_in_same_type_out():
    r = torch.tensor([0.5, 1.0], dtype=torch.float32)
    out = von_karman_covariance(r, R0, L0)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy(), von_karman_covariance(r.double().numpy(), R0, L0),
                               rtol=1e-6)
    assert isinstance(von_karman_structure_function(1.0, R0, L0), float)
    assert isinstance(von_karman_psd(np.ones(3), R0, L0), np.ndarray)


def test_r0_wavelength_scaling():
    assert r0_at_wavelength(0.13, 2.2e-6) == pytest.approx(0.769, abs=5e-4)
    assert r0_at_wavelength(0.13, 500e-9) == pytest.approx(0.13)
    with pytest.raises(ValueError, match="r0"):
        von_karman_variance(-1.0, 24.0)
