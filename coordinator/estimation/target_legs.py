r"""The partial legs of a line-target UMBmark run: what the exact model needs of one run.

A ``umbmark_target`` run (:mod:`odocal.schemas.serial_messages`) starts at rest at S, drives the
blind square and then searches forward for the pose target; the target fixes the true pose
twice, at the reference sample of the **start fix** (on leg 1, :math:`F_0`) and of the **end
fix** (on the search, :math:`F_1`), both in the target frame. The classic UMBmark error is the
true pose when the last turn had settled, :math:`P_e`, in the frame of the true start pose
:math:`P_0`, :math:`\epsilon = P_0^{-1} \oplus P_e`. Neither pose is fixed directly: the robot
drove

* **the start leg** :math:`A_0`: from the run's start to :math:`F_0`'s reference sample, with
  heading hold from rest (the count ratio constant: an exact arc), encoder counts
  :math:`a_0` (the run's start counts to the fix's reference counts), and
* **the search leg** :math:`A_1`: from the search's start to :math:`F_1`'s reference sample,
  again with heading hold, counts :math:`a_1`,

so :math:`P_0 = F_0 \oplus A_0^{-1}`, :math:`P_e = F_1 \oplus A_1^{-1}` and

.. math::

    \epsilon(p) = A_0(p) \oplus M \oplus A_1(p)^{-1}, \qquad M = F_0^{-1} \oplus F_1 ,

where :math:`A_k(p)` is the arc of the wheel travels :math:`2\pi R_i a_{k,i} / C` of the
robot's **true** dimensions p = (R_l, R_r, L): the measuring drive's own odometry. M (the
relative pose between the two fixes' reference samples) is what the target measured; the two
legs are what the robot's encoders say it drove, and how far that is depends on the robot's
true wheels. :func:`measured_error` evaluates ε(p) for any p, so an estimator can make the legs
part of its forward model instead of fixing them at the parameters in force.

Frames: the run frame (x along the start heading, y to the left), as
:class:`~odocal.schemas.bus.Measurement`.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.coordinator.estimation import poses
from odocal.schemas import kinematics
from odocal.schemas.params import STANDARD_COUNTS_PER_REV

FloatArray = NDArray[np.float64]
Pair = tuple[float, float]
Triple = tuple[float, float, float]
#: Run frame → the square's track frame of a cw run (a rotation by +90°) on (x, y, θ); a ccw
#: run's frames coincide (:mod:`odocal.coordinator.estimation.inputs`).
CW_TO_TRACK = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def track_rotation(direction: str) -> FloatArray:
    """The (3, 3) rotation taking run-frame (x, y, θ) of a run in ``direction`` to its track
    frame (row vectors: ``e @ R.T``; covariances ``R C Rᵀ``)."""
    return CW_TO_TRACK if direction == "cw" else np.eye(3)


class TargetLegs(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One line-target run as the exact model needs it (see the module docstring).

    Attributes
    ----------
    start_leg
        :math:`a_0`, encoder counts (left, right) from the run's start to the start fix's
        reference sample.
    search_leg
        :math:`a_1`, encoder counts (left, right) from the search's start to the end fix's
        reference sample (derived: the search starts where the robot's odometry reached its
        nominal end, :mod:`odocal.coordinator.estimation.line_target`).
    between
        M: the end fix's reference pose in the frame of the start fix's (mm, mm, rad).
    between_cov
        Covariance of M (mm², mm·rad, rad²) from both fixes.
    counts_per_rev
        C of the robot.
    """

    start_leg: Pair
    search_leg: Pair
    between: Triple
    between_cov: tuple[Triple, Triple, Triple]
    counts_per_rev: Annotated[float, msgspec.Meta(gt=0.0)] = STANDARD_COUNTS_PER_REV

    def leg_counts(self) -> FloatArray:
        """(2, 2): rows start leg, search leg; columns left, right."""
        return np.array([self.start_leg, self.search_leg], dtype=float)


def leg_motions(dims: ArrayLike, legs: TargetLegs) -> tuple[FloatArray, FloatArray]:
    """The true motions :math:`A_0(p), A_1(p)` (each ``(..., 3)``) for dimensions ``(..., 3)``."""
    d = np.asarray(dims, dtype=float)
    k = 2 * math.pi / legs.counts_per_rev
    a = legs.leg_counts()
    rl, rr, L = d[..., 0, None], d[..., 1, None], d[..., 2, None]
    moves = poses.arc(k * rl * a[:, 0], k * rr * a[:, 1], L)  # (..., 2, 3)
    return moves[..., 0, :], moves[..., 1, :]


def measured_error(
    dims: ArrayLike, legs: TargetLegs, between: ArrayLike | None = None
) -> FloatArray:
    r""":math:`\epsilon(p) = A_0(p) \oplus M \oplus A_1(p)^{-1}` in the run frame,
    ``(..., 3)`` (mm, mm, rad wrapped), for dimensions ``dims`` ``(..., 3)``; ``between``
    overrides M (``(..., 3)``, for the propagation of its covariance)."""
    a0, a1 = leg_motions(dims, legs)
    m = np.asarray(legs.between if between is None else between, dtype=float)
    eps = poses.compose(poses.compose(a0, m), poses.inverse(a1))
    return np.concatenate([eps[..., :2], kinematics.wrap_angle(eps[..., 2:])], axis=-1)


def between_covariance(
    start: ArrayLike, start_cov: ArrayLike, end: ArrayLike, end_cov: ArrayLike
) -> FloatArray:
    r"""Covariance (3 × 3) of :math:`M = F_0^{-1} \oplus F_1` from two independent poses
    (``(3,)`` each, covariances ``(3, 3)``): with :math:`u = R(-\theta_0)(p_1 - p_0)`,
    :math:`\partial M/\partial F_1 = \mathrm{diag}(R(-\theta_0), 1)` and
    :math:`\partial M/\partial F_0 = -[[R(-\theta_0), -Su], [0, 1]]`, S the 90° rotation."""
    p0, p1 = np.asarray(start, float), np.asarray(end, float)
    c, s = math.cos(p0[2]), math.sin(p0[2])
    rot = np.array([[c, s], [-s, c]])  # R(-θ0)
    u = rot @ (p1[:2] - p0[:2])
    j1 = np.eye(3)
    j1[:2, :2] = rot
    j0 = -np.eye(3)
    j0[:2, :2] = -rot
    j0[:2, 2] = [u[1], -u[0]]
    return j0 @ np.asarray(start_cov, float) @ j0.T + j1 @ np.asarray(end_cov, float) @ j1.T


def between_jacobian(dims: ArrayLike, legs: TargetLegs) -> FloatArray:
    r""":math:`\partial\epsilon / \partial M` (3 × 3) at dimensions ``dims`` ``(3,)``:
    composition is affine in M's position and rotates it by :math:`A_0`'s heading; M's
    heading also swings :math:`A_1^{-1}`'s translation."""
    a0, a1 = leg_motions(dims, legs)
    c0, s0 = math.cos(a0[2]), math.sin(a0[2])
    head = a0[2] + legs.between[2]  # heading of A0 ⊕ M
    t = poses.inverse(a1)  # translation of A1^-1, rotated by that heading
    c, s = math.cos(head), math.sin(head)
    dt = np.array([-s * t[0] - c * t[1], c * t[0] - s * t[1]])
    return np.array([[c0, -s0, dt[0]], [s0, c0, dt[1]], [0.0, 0.0, 1.0]])


def error_covariance(dims: ArrayLike, legs: TargetLegs) -> FloatArray:
    """Covariance (3 × 3; mm, rad) of :func:`measured_error` from M's alone, at ``dims``."""
    j = between_jacobian(dims, legs)
    return j @ np.asarray(legs.between_cov, dtype=float) @ j.T
