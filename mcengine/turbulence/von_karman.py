"""von Kármán phase statistics: covariance, structure function, power spectrum.

All functions take metres and return rad² (phase at the wavelength at which ``r0`` is given).
They accept numpy arrays, Python scalars or torch tensors and return the same kind (torch
tensors keep their dtype and device). The Bessel function is evaluated with scipy, so torch
inputs make a round trip through numpy; these functions build covariance matrices and spectra,
they are not on a per-frame hot path.

References
----------
.. [1] F. Assémat, R. W. Wilson, E. Gendron, "Method for simulating infinitely long and non
   stationary phase screens with optimized memory storage", Opt. Express 14, 988 (2006).
.. [2] R. Conan, "Modélisation des effets de l'échelle externe de cohérence spatiale du front
   d'onde pour l'observation à haute résolution angulaire en astronomie", PhD thesis (2000).
.. [3] M. van Kooten, N. Doelman, M. Kenworthy, "Impact of time-variant turbulence behavior on
   prediction for adaptive optics systems", JOSA A (2019), Eqs. 1 and 13.
"""
from __future__ import annotations

import numpy as np
from .._torch import is_tensor, torch
from scipy import special

__all__ = [
    "von_karman_covariance",
    "von_karman_structure_function",
    "von_karman_variance",
    "von_karman_psd",
    "von_karman_psd_constant",
    "r0_at_wavelength",
]

_G = special.gamma
# (24/5 Γ(6/5))^(5/6): the constant that turns r0 into the Kolmogorov 6.88 (r/r0)^(5/3).
_K = (24.0 / 5.0 * _G(6.0 / 5.0)) ** (5.0 / 6.0)
_COV_PREFACTOR = _G(11.0 / 6.0) / (2.0 ** (5.0 / 6.0) * np.pi ** (8.0 / 3.0)) * _K
# lim_{x->0} x^(5/6) K_(5/6)(x) = 2^(-1/6) Γ(5/6); this makes C(0) the r -> 0 limit of C(r)
# (the paper's Eq. 13 misses the Γ(5/6); docs/physics.md).
_SMALL_X_LIMIT = 2.0 ** (-1.0 / 6.0) * _G(5.0 / 6.0)
# Exact form of the 0.0229 in W(κ) = 0.0229 r0^(-5/3) (κ² + L0^-2)^(-11/6), κ in cycles/m.
von_karman_psd_constant = _G(11.0 / 6.0) ** 2 / (2.0 * np.pi ** (11.0 / 3.0)) * _K


def _to_numpy(x):
    """Return (ndarray float64, restore) where restore maps a result back to x's kind."""
    if is_tensor(x):
        dtype = x.dtype if x.is_floating_point() else torch.float64
        device = x.device
        arr = x.detach().cpu().to(torch.float64).numpy()
        return arr, lambda y: torch.as_tensor(y, dtype=dtype, device=device)
    if np.isscalar(x) or np.ndim(x) == 0:
        return np.asarray(x, dtype=np.float64), lambda y: float(y)
    return np.asarray(x, dtype=np.float64), lambda y: y


def _check_positive(value, name):
    if not np.all(np.asarray(value, dtype=float) > 0):
        raise ValueError(f"{name}: expected a positive number of metres, got {value!r}")


def von_karman_variance(r0, L0):
    """Phase variance C(0) of von Kármán turbulence.

    Parameters
    ----------
    r0 : float
        Fried parameter in metres at the wavelength of interest.
    L0 : float
        Outer scale in metres.

    Returns
    -------
    float
        C(0) in rad², ``(L0/r0)^(5/3) Γ(11/6) Γ(5/6) / (2 π^(8/3)) (24 Γ(6/5)/5)^(5/6)``.
        For r0 = 0.769 m and L0 = 24 m this is about 26.7 rad².
    """
    _check_positive(r0, "r0")
    _check_positive(L0, "L0")
    return float((L0 / r0) ** (5.0 / 3.0) * _COV_PREFACTOR * _SMALL_X_LIMIT)


def von_karman_covariance(r, r0, L0):
    """Phase covariance C(r) of von Kármán turbulence (paper Eq. 1).

    Parameters
    ----------
    r : array_like or Tensor
        Separation in metres (any shape; the sign is ignored).
    r0, L0 : float
        Fried parameter and outer scale in metres.

    Returns
    -------
    same kind as ``r``
        C(r) in rad², equal to :func:`von_karman_variance` at r = 0.
    """
    _check_positive(r0, "r0")
    _check_positive(L0, "L0")
    arr, restore = _to_numpy(r)
    x = 2.0 * np.pi * np.abs(arr) / L0
    with np.errstate(invalid="ignore", over="ignore"):
        shape = np.where(x > 0, x ** (5.0 / 6.0) * special.kv(5.0 / 6.0, np.where(x > 0, x, 1.0)),
                         _SMALL_X_LIMIT)
    # K_(5/6) underflows to 0 beyond x ~ 700 (r ~ 100 L0); the covariance is 0 there anyway.
    shape = np.nan_to_num(shape, nan=0.0, posinf=_SMALL_X_LIMIT)
    return restore((L0 / r0) ** (5.0 / 3.0) * _COV_PREFACTOR * shape)


def von_karman_structure_function(r, r0, L0):
    """Phase structure function D(r) = 2 (C(0) - C(r)).

    Parameters
    ----------
    r : array_like or Tensor
        Separation in metres.
    r0, L0 : float
        Fried parameter and outer scale in metres.

    Returns
    -------
    same kind as ``r``
        D(r) in rad². For r << L0 it tends to Kolmogorov's 6.88 (r/r0)^(5/3).
    """
    arr, restore = _to_numpy(r)
    c0 = von_karman_variance(r0, L0)
    x = 2.0 * np.pi * np.abs(arr) / L0
    d = 2.0 * (c0 - np.asarray(von_karman_covariance(arr, r0, L0), dtype=float))
    small = x < 0.5
    if np.any(small):
        # 2 (C(0) - C(r)) cancels catastrophically for r << L0; use the series of
        # 1 - x^ν K_ν(x) / (2^(ν-1) Γ(ν)), ν = 5/6, which has no cancellation.
        d = np.where(small, 2.0 * c0 * _one_minus_shape(np.where(small, x, 0.0)), d)
    return restore(d)


def _one_minus_shape(x, terms=12):
    """1 - x^ν K_ν(x) / lim_{x->0}(x^ν K_ν(x)) for ν = 5/6, by its power series (x < 1)."""
    nu = 5.0 / 6.0
    q = (x / 2.0) ** 2
    # x^ν K_ν = 2^(ν-1) Γ(ν) Σ q^k/(k! (1-ν)_k) + 2^(-ν-1) Γ(-ν) x^(2ν) Σ q^k/(k! (1+ν)_k)
    a, b = np.zeros_like(x), np.zeros_like(x)
    ta, tb = np.ones_like(x), np.ones_like(x)
    for k in range(terms):
        if k > 0:
            ta = ta * q / (k * (k - nu))
            a = a + ta
        b = b + tb
        tb = tb * q / ((k + 1) * (k + 1 + nu))
    ratio = special.gamma(-nu) / special.gamma(nu) * 2.0 ** (-2.0 * nu)
    return -a - ratio * x ** (2.0 * nu) * b


def von_karman_psd(kappa, r0, L0):
    """Two-dimensional phase power spectrum W(κ).

    Parameters
    ----------
    kappa : array_like or Tensor
        Spatial frequency modulus in cycles per metre.
    r0, L0 : float
        Fried parameter and outer scale in metres.

    Returns
    -------
    same kind as ``kappa``
        W(κ) = 0.0229 r0^(-5/3) (κ² + L0^(-2))^(-11/6) in rad² m², normalised so that its
        integral over the plane (in cycles/m) is C(0).
    """
    _check_positive(r0, "r0")
    _check_positive(L0, "L0")
    arr, restore = _to_numpy(kappa)
    return restore(von_karman_psd_constant * r0 ** (-5.0 / 3.0)
                   * (arr ** 2 + L0 ** -2.0) ** (-11.0 / 6.0))


def r0_at_wavelength(r0, wavelength, r0_wavelength=500e-9):
    """Scale a Fried parameter to another wavelength, r0 ∝ λ^(6/5).

    Parameters
    ----------
    r0 : float
        Fried parameter in metres at ``r0_wavelength``.
    wavelength, r0_wavelength : float
        Target and reference wavelengths in metres.

    Returns
    -------
    float
        r0 at ``wavelength``; 0.13 m at 500 nm is 0.769 m at 2.2 µm.
    """
    _check_positive(r0, "r0")
    _check_positive(wavelength, "wavelength")
    _check_positive(r0_wavelength, "r0_wavelength")
    return float(r0 * (wavelength / r0_wavelength) ** (6.0 / 5.0))
