"""The distortion models of tagvio.geometry.distortion: Jacobians against central differences."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.geometry.distortion import coeff_jacobian, distort, distort_jac

MODELS = [
    ("none", ()),
    ("radtan", (-0.28, 0.074, 0.0019, -0.0012)),
    ("radtan", (-0.21, 0.034, 0.0013, 0.0009, 0.0211)),
    ("equidistant", (-0.013, 0.021, -0.014, 0.0036)),
]


def _points(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-0.6, 0.6, (2, 200))
    x[:3], y[:3] = [0.0, 1e-10, 3e-9], [0.0, -2e-10, 0.0]  # the equidistant model's centre series
    return x, y


@pytest.mark.parametrize(("model", "coeffs"), MODELS)
def test_point_jacobian_is_symmetric_and_matches_differences(model: str, coeffs: tuple[float, ...]) -> None:
    x, y = _points(0)
    xd, yd, j00, j01, j11 = distort_jac(model, coeffs, x, y)
    np.testing.assert_array_equal(np.stack(distort(model, coeffs, x, y)), np.stack([xd, yd]))
    h = 1e-6
    far = np.hypot(x, y) > 1e-4  # differences across r = 0 are not the Jacobian of equidistant
    dx = (np.stack(distort(model, coeffs, x + h, y)) - np.stack(distort(model, coeffs, x - h, y))) / (2 * h)
    dy = (np.stack(distort(model, coeffs, x, y + h)) - np.stack(distort(model, coeffs, x, y - h))) / (2 * h)
    np.testing.assert_allclose(j00[far], dx[0, far], atol=1e-8)
    np.testing.assert_allclose(j01[far], dx[1, far], atol=1e-8)
    np.testing.assert_allclose(j01[far], dy[0, far], atol=1e-8)
    np.testing.assert_allclose(j11[far], dy[1, far], atol=1e-8)
    np.testing.assert_allclose(j00[:3], 1.0, atol=1e-7)  # the identity at the centre
    np.testing.assert_allclose(j01[:3], 0.0, atol=1e-7)


@pytest.mark.parametrize(("model", "coeffs"), MODELS)
def test_coefficient_jacobian_matches_differences(model: str, coeffs: tuple[float, ...]) -> None:
    x, y = _points(1)
    J = coeff_jacobian(model, coeffs, x, y)
    assert J.shape == (200, 2, len(coeffs))
    h = 1e-7
    for i in range(len(coeffs)):
        cp, cm = list(coeffs), list(coeffs)
        cp[i] += h
        cm[i] -= h
        d = (np.stack(distort(model, tuple(cp), x, y)) - np.stack(distort(model, tuple(cm), x, y))) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], d.T, atol=1e-9, err_msg=f"{model} coefficient {i}")
