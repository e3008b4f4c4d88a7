"""The central-difference Jacobian against analytic Jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from odocal.coordinator.estimation.numerics import central_jacobian, relative_steps

X0 = np.array([0.7, -1.3, 2.1])


def _f(x: np.ndarray) -> np.ndarray:
    """f(x) = (sin x0 · x1², exp(x0 x2), x1 / x2, x0 + x1 + x2); rows of a batch along axis 0."""
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    return np.stack([np.sin(x0) * x1**2, np.exp(x0 * x2), x1 / x2, x0 + x1 + x2], axis=-1)


def _jac(x: np.ndarray) -> np.ndarray:
    x0, x1, x2 = x
    return np.array(
        [
            [np.cos(x0) * x1**2, 2 * np.sin(x0) * x1, 0.0],
            [x2 * np.exp(x0 * x2), 0.0, x0 * np.exp(x0 * x2)],
            [0.0, 1 / x2, -x1 / x2**2],
            [1.0, 1.0, 1.0],
        ]
    )


@pytest.mark.parametrize("batched", [False, True])
def test_matches_the_analytic_jacobian(batched):
    j = central_jacobian(_f, X0, 1e-5, batched=batched)
    assert j.shape == (4, 3)
    np.testing.assert_allclose(j, _jac(X0), rtol=1e-8, atol=1e-9)


def test_batched_and_point_by_point_agree_exactly():
    steps = [1e-4, 1e-3, 1e-5]
    np.testing.assert_array_equal(
        central_jacobian(_f, X0, steps, batched=True), central_jacobian(_f, X0, steps)
    )


def test_truncation_error_is_second_order():
    """Halving h quarters the error (cubic f: the error is exactly h²/6 · f''')."""

    def cubic(x: np.ndarray) -> np.ndarray:
        return np.array([x[0] ** 3 * x[1], x[1] ** 3])

    x = np.array([1.5, 0.8])
    exact = np.array([[3 * x[0] ** 2 * x[1], x[0] ** 3], [0.0, 3 * x[1] ** 2]])
    errors = [np.abs(central_jacobian(cubic, x, h) - exact).max() for h in (1e-2, 5e-3)]
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=1e-3)
    # d/dx0 of x0³ x1 is off by exactly h² x1 (f''' = 6 x1)
    j = central_jacobian(cubic, x, 1e-2)
    assert j[0, 0] - exact[0, 0] == pytest.approx(1e-4 * x[1], rel=1e-6)


def test_output_shape_and_per_coordinate_steps():
    def outer(x: np.ndarray) -> np.ndarray:
        return np.outer(x, x)

    x = np.array([2.0, -3.0])
    j = central_jacobian(outer, x, relative_steps(x, 1e-6))
    assert j.shape == (2, 2, 2)
    # d(x_a x_b)/dx_k = δ_ak x_b + x_a δ_bk
    eye = np.eye(2)
    exact = np.einsum("ak,b->abk", eye, x) + np.einsum("a,bk->abk", x, eye)
    np.testing.assert_allclose(j, exact, rtol=1e-9, atol=1e-9)


def test_relative_steps():
    np.testing.assert_allclose(
        relative_steps([0.1, -20.0, 3.0], 1e-5), [1e-5, 2e-4, 3e-5], rtol=1e-15
    )


def test_rejects_bad_steps_and_shapes():
    with pytest.raises(ValueError):
        central_jacobian(_f, X0, [1e-5, 0.0, 1e-5])
    with pytest.raises(ValueError):
        central_jacobian(_f, X0.reshape(1, 3), 1e-5)
    with pytest.raises(ValueError):
        central_jacobian(lambda p: _f(p[0]), X0, 1e-5, batched=True)
