"""The partial-leg model of a line-target run: exactness, Jacobians, covariances, and the joint
estimator's line-target block against the scatter of synthetic runs it models."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from odocal.coordinator.estimation import poses, synthetic, target_legs, umbmark
from odocal.coordinator.estimation.joint_umbmark import LineTargetBlock, target_process_covariance
from odocal.coordinator.estimation.numerics import central_jacobian
from odocal.coordinator.estimation.records import NoiseModel, RobotRuns, UmbmarkRun
from odocal.schemas.params import datasheet

TRUTH = (16.23, 16.29, 42.95)
LEGS = target_legs.TargetLegs(
    start_leg=(827.0, 829.0),
    search_leg=(870.0, 866.0),
    between=(-12.0, 20.0, 0.12),
    between_cov=((0.1, 0.01, 0.0), (0.01, 1.1, 1e-4), (0.0, 1e-4, 4e-5)),
)


def test_measured_error_is_the_classic_error_when_the_legs_are_exact() -> None:
    """P0 at an arbitrary pose, the start leg, then any motion to P_end and the search leg: the
    fixes' relative pose and the legs at the true dimensions give back P0⁻¹ P_end exactly."""
    p0 = np.array([-3.0, 2.0, 0.02])
    eps = np.array([25.0, -40.0, 0.4])
    a0, a1 = target_legs.leg_motions(np.array(TRUTH), LEGS)
    f0 = poses.compose(p0, a0)
    f1 = poses.compose(poses.compose(p0, eps), a1)
    legs = target_legs.TargetLegs(
        start_leg=LEGS.start_leg,
        search_leg=LEGS.search_leg,
        between=tuple(poses.between(f0, f1)),
        between_cov=LEGS.between_cov,
    )
    np.testing.assert_allclose(target_legs.measured_error(np.array(TRUTH), legs), eps, atol=1e-9)
    # at the datasheet's 16 mm (1.6 % short) it differs by ≈ δ s₁ sin θ laterally: the
    # measuring drive's odometry is in the model
    other = target_legs.measured_error(np.array([16.0, 16.0, 42.7]), legs)
    assert np.abs(other - eps)[:2].max() > 0.5


def test_jacobians_match_central_differences() -> None:
    dims = np.array(TRUTH)
    num = central_jacobian(
        lambda m: target_legs.measured_error(dims, LEGS, m), np.array(LEGS.between), 1e-6,
        batched=True,
    )  # fmt: skip
    np.testing.assert_allclose(target_legs.between_jacobian(dims, LEGS), num, atol=1e-6)
    p0, p1 = np.array([1.0, -2.0, 0.3]), np.array([-15.0, 22.0, 0.5])
    c0, c1 = np.diag([0.06, 0.5, 2e-5]), np.diag([0.07, 0.6, 3e-5])
    jac = central_jacobian(lambda z: poses.between(z[:, :3], z[:, 3:]), np.r_[p0, p1], 1e-6,
                           batched=True)  # fmt: skip
    c6 = np.zeros((6, 6))
    c6[:3, :3], c6[3:, 3:] = c0, c1
    got = target_legs.between_covariance(p0, c0, p1, c1)
    np.testing.assert_allclose(got, jac @ c6 @ jac.T, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("direction", ["ccw", "cw"])
def test_the_line_target_block_covariance_matches_the_scatter_it_models(direction: str) -> None:
    """At the truth, the line-target residuals of 600 synthetic runs scatter as the block's
    covariance says (measured error minus the forward model, track frame): fixes, the path
    between them, the search leg."""
    rng = np.random.default_rng(7)
    runs = tuple(synthetic.umbmark_target_run(rng, TRUTH, direction) for _ in range(600))
    block = LineTargetBlock(RobotRuns(umbmarks=runs), NoiseModel())
    p = np.array(TRUTH)[None]
    res = block.residuals(p)[0]
    model = block.covariance(p[0]).mean(axis=0)
    emp = np.cov(res.T)
    assert np.all(np.abs(res.mean(axis=0)) < 4 * np.sqrt(np.diag(model) / len(runs)))
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(model)), rtol=0.08)
    corr = emp / np.sqrt(np.outer(np.diag(emp), np.diag(emp)))
    model_corr = model / np.sqrt(np.outer(np.diag(model), np.diag(model)))
    np.testing.assert_allclose(corr, model_corr, atol=0.08)


def test_without_partial_legs_the_path_is_the_square() -> None:
    """Legs of zero counts (the fixes at S): the path between the fixes is the whole square, so
    its process covariance is the square's (:func:`umbmark.end_pose_covariance` without the
    measurement; no quantisation)."""
    legs = msgspec.structs.replace(LEGS, start_leg=(0.0, 0.0), search_leg=(0.0, 0.0))
    noise = NoiseModel(quantised=False, ruler_sd_mm=0.0, angle_gauge_sd_rad=0.0)
    for direction in ("ccw", "cw"):
        run = UmbmarkRun(direction=direction, nominal=datasheet(), x_mm=0.0, y_mm=0.0,
                         theta_deg=0.0, laps=2, source="line_target", legs=legs)  # fmt: skip
        full = umbmark.end_pose_covariance(TRUTH, run, noise)
        between = target_process_covariance(TRUTH, run, noise)
        np.testing.assert_allclose(between, full, rtol=1e-6, atol=1e-12)
