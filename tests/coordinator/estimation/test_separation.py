"""The CW/CCW centroid separation: its value, the interval's coverage, its link to the test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.estimation.separation import centroid_separation

COV_A = np.array([[9.0, 2.0], [2.0, 4.0]])  # unequal, anisotropic end-point scatter (mm²)
COV_B = np.array([[2.0, 0.0], [0.0, 6.0]])


def _draw(rng: np.random.Generator, delta: float, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    a = rng.multivariate_normal([delta / math.sqrt(2), delta / math.sqrt(2)], COV_A, n)
    return a, rng.multivariate_normal([0.0, 0.0], COV_B, n)


def test_value_is_the_distance_between_the_centroids():
    a = np.array([[10.0, 1.0], [12.0, -1.0], [11.0, 0.5], [11.0, -0.5]])
    b = np.array([[1.0, 3.0], [-1.0, 5.0], [0.0, 4.5], [0.0, 3.5]])
    s = centroid_separation(a, b)
    assert s.value_mm == pytest.approx(math.hypot(11.0, -4.0))
    assert s.difference_mm == pytest.approx((11.0, -4.0)) and s.groups == (4, 4)
    lo, hi = s.ci95_mm
    assert 0 < lo < s.value_mm < hi and s.p_value < 0.05


@pytest.mark.parametrize("delta", [0.0, 2.0, 8.0])
def test_interval_covers_the_true_separation_at_least_95_percent(delta):
    rng = np.random.default_rng(int(10 * delta) + 1)
    hits = [
        lo <= delta <= hi
        for lo, hi in (centroid_separation(*_draw(rng, delta)).ci95_mm for _ in range(600))
    ]
    # a projection of the 95 % region: ≈ 0.95 at 0 (the test's size), more when separated
    assert 0.93 <= np.mean(hits) <= (0.985 if delta == 0 else 1.0)


def test_interval_excludes_zero_exactly_when_the_test_rejects():
    rng = np.random.default_rng(5)
    for _ in range(300):
        s = centroid_separation(*_draw(rng, 3.0))
        assert (s.ci95_mm[0] > 0) == (s.p_value < 0.05)


def test_a_calibrated_robot_reads_as_at_most_so_many_millimetres():
    rng = np.random.default_rng(6)
    s = centroid_separation(*_draw(rng, 0.0, n=5))
    assert s.ci95_mm[0] == 0.0 and s.ci95_mm[1] > s.value_mm and s.p_value >= 0.05
    assert 2 < s.dof < 8  # Krishnamoorthy–Yu ν lies between min(n) − 1 and n1 + n2 − 2
    assert s.se_mm > 0


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="2 or more points"):
        centroid_separation([[0.0, 0.0]], [[1.0, 1.0], [2.0, 2.0]])
    line = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]
    with pytest.raises(ValueError, match="two dimensions"):
        centroid_separation(line, line)
