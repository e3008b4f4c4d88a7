r"""The joint estimator's UMBmark residual blocks: measured end errors against the square's
forward model (:mod:`odocal.coordinator.estimation.umbmark`), per run three residuals.

Ruler runs (``UmbmarkBlock``, data type ``umbmark``)
    The measured error :math:`e` (:attr:`UmbmarkRun.error`) minus the forward model
    :math:`\epsilon(p)`; covariance the process noise propagated through the linearised model
    (:func:`~odocal.coordinator.estimation.umbmark.end_pose_covariance`) plus the measurement's:
    the ruler and angle gauge of the :class:`NoiseModel`, or the run's own ``covariance`` when
    it states one.

Line-target runs (``LineTargetBlock``, data type ``line_target``)
    The measured error is re-evaluated at p with the run's partial legs
    (:func:`~odocal.coordinator.estimation.target_legs.measured_error`,
    :math:`\epsilon_m(p) = A_0(p) \oplus M \oplus A_1(p)^{-1}`, rotated into the track frame),
    so the measuring drive's odometry is the robot's own, estimated with everything else. The
    residual :math:`\epsilon_m(p) - \epsilon(p)` does not depend on the noise of the start leg
    (the square from the start fix on is what links M to ε), so its covariance is M's through
    :math:`\partial\epsilon_m/\partial M` plus the process noise of the path **from the start
    fix to the end fix**: leg 1's remainder, the rest of the square, and the search leg (each
    with slip; the two partial legs also with one count's quantisation at the fix's reference
    sample), propagated through the linearised path by central differences
    (:func:`target_process_covariance`).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.coordinator.estimation import poses, target_legs, umbmark
from odocal.coordinator.estimation.numerics import central_jacobian
from odocal.coordinator.estimation.records import NoiseModel, RobotRuns, UmbmarkRun
from odocal.schemas import kinematics

FloatArray = NDArray[np.float64]


def _design_key(r: UmbmarkRun) -> tuple:
    n = r.nominal
    return (r.direction, n.dimensions(), n.counts_per_rev, r.laps, r.side_mm, r.final_turn)


class _Designs:
    """Runs grouped by design, so runs with the same design share one forward evaluation."""

    def __init__(self, runs: tuple[UmbmarkRun, ...]) -> None:
        keys: dict[tuple, int] = {}
        self.group = np.array(
            [keys.setdefault(_design_key(r), len(keys)) for r in runs], dtype=int
        ).reshape(-1)
        first = {g: i for i, g in reversed(list(enumerate(self.group)))}
        self.designs = [runs[first[g]] for g in range(len(keys))]

    def predicted(self, p: FloatArray) -> FloatArray:
        """(m, n, 3) the forward model per run for parameter rows ``p`` (m, 3)."""
        pred = np.stack([umbmark.end_pose_error(p, r) for r in self.designs], axis=1)
        return pred[:, self.group]


class UmbmarkBlock:
    """Ruler (or stated-covariance) UMBmark runs; see the module docstring."""

    name = "umbmark"

    def __init__(self, campaign: RobotRuns, noise: NoiseModel):
        runs = tuple(r for r in campaign.umbmarks if r.legs is None)
        self.n = len(runs)
        self.noise = noise
        self.process = msgspec.structs.replace(noise, ruler_sd_mm=0.0, angle_gauge_sd_rad=0.0)
        self.obs = np.array([r.error for r in runs], dtype=float).reshape(-1, 3)
        ruler = np.diag([noise.ruler_sd_mm**2, noise.ruler_sd_mm**2, noise.angle_gauge_sd_rad**2])
        self.meas = np.array(
            [ruler if r.error_covariance is None else r.error_covariance for r in runs]
        ).reshape(-1, 3, 3)
        self.by_design = _Designs(runs)

    def residuals(self, p: FloatArray) -> FloatArray:
        res = self.obs - self.by_design.predicted(p)
        res[..., 2] = kinematics.wrap_angle(res[..., 2])
        return res

    def covariance(self, p: FloatArray) -> FloatArray:
        d = self.by_design
        cov = np.array([umbmark.end_pose_covariance(p, r, self.process) for r in d.designs])
        return cov[d.group] + self.meas


def to_track_frame(run: UmbmarkRun, eps: FloatArray) -> FloatArray:
    """Run-frame errors ``(..., 3)`` of ``run`` in its track frame (cw: rotated by +90°)."""
    return eps @ target_legs.track_rotation(run.direction).T


class LineTargetBlock:
    """Line-target runs with their partial legs; see the module docstring."""

    name = "line_target"

    def __init__(self, campaign: RobotRuns, noise: NoiseModel):
        self.runs = tuple(r for r in campaign.umbmarks if r.legs is not None)
        self.n = len(self.runs)
        self.noise = noise
        self.by_design = _Designs(self.runs)

    def measured(self, p: FloatArray) -> FloatArray:
        """(m, n, 3) each run's measured error (track frame) at parameter rows ``p``."""
        out = [
            to_track_frame(r, target_legs.measured_error(p, r.legs))  # type: ignore[arg-type]
            for r in self.runs
        ]
        return np.stack(out, axis=1)

    def residuals(self, p: FloatArray) -> FloatArray:
        res = self.measured(p) - self.by_design.predicted(p)
        res[..., 2] = kinematics.wrap_angle(res[..., 2])
        return res

    def covariance(self, p: FloatArray) -> FloatArray:
        out = []
        for r in self.runs:
            legs = r.legs
            assert legs is not None
            rot = target_legs.track_rotation(r.direction)
            meas = rot @ target_legs.error_covariance(p, legs) @ rot.T
            out.append(meas + target_process_covariance(p, r, self.noise))
        return np.array(out).reshape(-1, 3, 3)


def target_path(run: UmbmarkRun) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Counts ``(left, right)`` of every segment of a line-target run, start leg first: the
    start leg, leg 1's remainder, the rest of the square, the search leg; and the variance
    of each segment's extra heading (scrub after a turn)."""
    legs = run.legs
    assert legs is not None
    el, er, turn = umbmark.firmware_counts(run)
    a = legs.leg_counts()
    left = np.concatenate([[a[0, 0], el[0] - a[0, 0]], el[1:], [a[1, 0]]])
    right = np.concatenate([[a[0, 1], er[0] - a[0, 1]], er[1:], [a[1, 1]]])
    is_turn = np.concatenate([[False, False], turn[1:], [False]])
    return left, right, is_turn


def target_process_covariance(dims: ArrayLike, run: UmbmarkRun, noise: NoiseModel) -> FloatArray:
    r"""Covariance (3 × 3; mm, rad; track frame) of a line-target run's measured error from the
    process noise between its two fixes (module docstring): noise inputs on every segment but
    the start leg, :math:`\Sigma = G V G^\top`, G by central differences."""
    d = np.asarray(dims, dtype=float)
    legs = run.legs
    assert legs is not None
    left, right, is_turn = target_path(run)
    c, th0 = run.nominal.counts_per_rev, umbmark.start_heading(run.direction)
    n = len(left) - 1  # noisy segments: all but the start leg
    k = 2 * math.pi * d[:2] / c
    a1 = poses.arc(k[0] * left[-1], k[1] * right[-1], d[2])
    a1_inv = poses.inverse(a1)

    def error(z: FloatArray) -> FloatArray:
        zz = np.concatenate([np.zeros((len(z), 1, 3)), z.reshape(-1, n, 3)], axis=1)
        end = umbmark.path_end_pose(d, left, right, c, th0, zz)
        return poses.compose(end, a1_inv)

    travel = np.abs(np.stack([k[0] * left[1:], k[1] * right[1:]], axis=-1))  # (n, 2)
    q = np.where(is_turn[1:], noise.spot_turn_slip_var_per_mm, noise.slip_var_per_mm)
    var = np.zeros((n, 3))
    var[:, :2] = q[:, None] * travel
    var[[0, -1], :2] += noise.quantisation_var * k**2  # the fixes' reference samples
    var[:, 2] = np.where(is_turn[1:], noise.spot_turn_heading_sd_rad**2, 0.0)
    steps = np.tile([1e-3, 1e-3, 1e-5], n)
    jac = central_jacobian(error, np.zeros(3 * n), steps, batched=True)
    return (jac * var.reshape(-1)) @ jac.T
