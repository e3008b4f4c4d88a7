"""Encoder glitches (:mod:`odocal.simswarm.encoders`): binomial draws by inverting the CDF."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.simswarm.encoders import apply_glitches, binomial_inverse


@pytest.mark.parametrize(("m", "p"), [(10, 0.3), (18, 0.002), (3, 0.5)])
def test_binomial_inverse_has_the_binomial_distribution(m, p):
    """Over a fine grid of u the fraction mapped to each h is P(B(m, p) = h) (to 1/N)."""
    n = 20000
    h = np.array([binomial_inverse((k + 0.5) / n, m, p) for k in range(n)])
    pmf = [math.comb(m, j) * p**j * (1 - p) ** (m - j) for j in range(m + 1)]
    assert np.bincount(h, minlength=m + 1) / n == pytest.approx(pmf, abs=2 / n)
    assert binomial_inverse(0.7, 5, 1.0) == 5


def test_glitches_take_a_fixed_number_of_uniforms_per_wheel_that_moved():
    """Robot 1 (``i0`` = 1 maps column 0 to it): a moved wheel takes one uniform, two when it
    glitches; a wheel that did not move takes none; robot 0 is untouched."""
    values = np.zeros((2, 8, 1))
    values[1, :, 0] = [0.99, 0.99, 0.1, 0.5, 0.5, 0.5, 0.5, 0.5]  # h = 1, then +1
    cursor = np.zeros(2, np.int64)
    glitch = np.zeros((2, 2), np.int64)
    passed = np.array([[5], [0]], np.int64)
    low = apply_glitches(passed, values, cursor, 0.01, glitch, 1)
    assert cursor.tolist() == [0, 2] and low == 0
    assert glitch[:, 0].tolist() == [0, 0] and glitch[:, 1].tolist() == [1, 0]
    apply_glitches(np.array([[4], [4]], np.int64), values, cursor, 0.01, glitch, 1)
    assert cursor.tolist() == [0, 4]  # u = 0.1 and 0.5: no glitch, one uniform per wheel
