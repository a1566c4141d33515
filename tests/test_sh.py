"""Real SH basis against scipy's complex harmonics and by quadrature; vMF attenuation."""

import numpy as np
import pytest
from scipy.special import sph_harm_y

from usd_shexp.model.sh import num_coefficients, real_sh, vmf_attenuation
from usd_shexp.envmap import cubemap


def _random_dirs(count, seed=0):
    d = np.random.default_rng(seed).normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("degree", [0, 1, 4, 8])
def test_real_sh_matches_scipy_complex_harmonics(degree):
    d = _random_dirs(200)
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    phi = np.arctan2(d[:, 1], d[:, 0])
    ours = real_sh(degree, d)
    for l in range(degree + 1):
        for m in range(-l, l + 1):
            y = sph_harm_y(l, abs(m), theta, phi)  # includes the Condon-Shortley phase
            if m > 0:
                ref = np.sqrt(2) * (-1) ** m * y.real
            elif m < 0:
                ref = np.sqrt(2) * (-1) ** m * y.imag
            else:
                ref = y.real
            np.testing.assert_allclose(ours[:, l * l + l + m], ref, atol=1e-10, err_msg=f"l={l} m={m}")


def test_band_one_is_y_z_x():
    d = _random_dirs(10)
    c = np.sqrt(3 / (4 * np.pi))
    np.testing.assert_allclose(real_sh(1, d)[:, 1:4], c * d[:, [1, 2, 0]], atol=1e-14)


def test_orthonormal_by_cube_quadrature():
    size = 96
    d = cubemap.texel_directions(size).reshape(-1, 3)
    w = cubemap.texel_solid_angles(size).reshape(-1)
    y = real_sh(6, d)
    gram = (y * w[:, None]).T @ y
    np.testing.assert_allclose(gram, np.eye(num_coefficients(6)), atol=2e-3)


def test_vmf_attenuation_closed_form():
    g = vmf_attenuation(9, np.array([0.25, 1.0]))
    l = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2])
    np.testing.assert_allclose(g, np.exp(-0.5 * l * (l + 1) * np.array([[0.25], [1.0]])))


def test_attenuation_constant_scales_the_exponent():
    alpha = np.array([0.25, 0.5, 1.0])
    l = np.floor(np.sqrt(np.arange(36)))
    for c in (0.0, 0.1, 0.25):
        np.testing.assert_allclose(vmf_attenuation(36, alpha, c), np.exp(-c * l * (l + 1) * alpha[:, None]), rtol=1e-15)


def test_talk_attenuation_is_the_vmf_lobe_for_sharp_lobes():
    # SH band ratios of a vMF lobe exp(kappa d.w): I_{l+1/2}(kappa) / I_{1/2}(kappa) (modified Bessel),
    # which tends to exp(-l (l+1) / (2 kappa)) for large kappa; alpha = 1 / kappa.
    from scipy.special import ive

    kappa = 200.0
    l = np.arange(6)
    exact = ive(l + 0.5, kappa) / ive(0.5, kappa)
    g = vmf_attenuation(36, 1.0 / kappa)[[0, 2, 6, 12, 20, 30]]
    np.testing.assert_allclose(g, exact, rtol=2e-3)


def test_degree_limits_are_explicit():
    with pytest.raises(ValueError, match="stable"):
        real_sh(31, np.array([[0.0, 0.0, 1.0]]))
    with pytest.raises(ValueError):
        num_coefficients(-1)
