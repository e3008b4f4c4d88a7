"""SE(2) helpers: composition, inverse, relative pose and the arc against the kinematics."""

from __future__ import annotations

import numpy as np

from odocal.coordinator.estimation import poses
from odocal.schemas import kinematics


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.c_[rng.uniform(-300, 300, (n, 2)), rng.uniform(-4, 4, n)]


def test_inverse_and_between_undo_composition() -> None:
    rng = np.random.default_rng(0)
    a, b = _random_poses(rng, 50), _random_poses(rng, 50)
    np.testing.assert_allclose(poses.compose(a, poses.inverse(a)), 0.0, atol=1e-9)
    np.testing.assert_allclose(poses.between(a, poses.compose(a, b)), b, atol=1e-9)
    c = _random_poses(rng, 50)  # associativity
    left = poses.compose(poses.compose(a, b), c)
    np.testing.assert_allclose(left, poses.compose(a, poses.compose(b, c)), atol=1e-9)


def test_between_is_the_pose_in_the_first_frame() -> None:
    """A point 10 mm ahead of a robot facing +y at (5, 5) is at (5, 15); relative: (10, 0)."""
    np.testing.assert_allclose(
        poses.between([5.0, 5.0, np.pi / 2], [5.0, 15.0, np.pi]), [10.0, 0.0, np.pi / 2], atol=1e-12
    )


def test_arc_is_the_kinematics_arc_update() -> None:
    rng = np.random.default_rng(1)
    dl, dr = rng.uniform(-300, 300, 20), rng.uniform(-300, 300, 20)
    got = poses.arc(dl, dr, 42.7)
    want = kinematics.arc_update(np.zeros((20, 3)), dl, dr, 42.7)
    np.testing.assert_allclose(got, want, atol=1e-9)
