r"""The self-measured UMBmark end pose: a ``umbmark_target`` run's two pose fixes → ε, with its
covariance, the way a person's ruler reading is a measurement (``source = "line_target"``).

The run (:mod:`odocal.schemas.serial_messages`, ``umbmark_target``) drives the blind square from
S, crossing the pose target on leg 1 (the **start fix**) and, after the last turn has settled,
searching forward across it again (the **end fix**). :func:`line_target_measurement` fixes
the true pose at each fix's reference sample (:func:`~odocal.coordinator.estimation.pose_fix.
fix_pose`, the contract's crossing speed), and forms Borenstein's end error

.. math::

    \epsilon = A_0 \oplus F_0^{-1} \oplus F_1 \oplus A_1^{-1}

(:mod:`odocal.coordinator.estimation.target_legs`): :math:`A_0` the robot's true motion from
the run's start to the start fix's reference sample (counts :math:`a_0` = the result's start
counts to the fix's reference counts), :math:`A_1` the search's true motion from its start to
the end fix's reference sample.

Where the search started. The result carries the final odometry pose :math:`O_e` (after the
search's stop) and the end counts, not the counts at the search's start. The odometry at the
end fix's reference sample follows from the counts after it, :math:`O_1 = O_e \oplus
\mathrm{arc}(c_e - c_1)^{-1}` (heading hold: an exact arc), and the search is taken to start
where the odometry reached its nominal end :math:`O_n = (0, 0, \pm 2\pi n)`: :math:`a_1` are
the counts of the arc :math:`O_n^{-1} \oplus O_1` at the parameters in force. If the robot
stopped at :math:`O_s \ne O_n` (its leg and turn tolerances: ≈ 0.1 mm, up to 0.3°), ε is
:math:`P_0^{-1} P_e \oplus (O_n^{-1} O_s)^{-1}`, i.e. Borenstein's :math:`x_{abs} - x_{calc}`
with :math:`x_{calc}` the robot's odometry at the search start: the quantity the estimators
model, and what an operator run gives (measured minus the ``Result``'s odometry). It differs
from the simulator's noise-free truth (:math:`x_{abs}`, the odometry assumed nominal) by that
stopping error. A ``RunResult`` that carried the counts at the search's start would give both.

The measuring drive's own odometry. The legs are driven by encoders whose mm per count is the
robot's unknown true radius. Each fix fits the wheel scales :math:`g_l, g_r` (true over in-force
mm per count: the target's lines across are a known 200 mm apart and fix the heading at each);
their inverse-variance mean :math:`\bar g` turns the legs' counts into travel,
:math:`d_i = \bar g_i\,2\pi R^n_i a_i / C` (the parameters in force scaled; L in force, as
the fix measures the heading drift with it). Its error enters the covariance with both fixes'
5 × 5 covariances (pose and scales, correlated), as do the legs' wheel slip
(``NoiseModel.slip_var_per_mm``, heading hold) and each count's quantisation (1/12 count² at
each end of a leg):

.. math::

    \Sigma_\epsilon = J_z \operatorname{blockdiag}(\Sigma_{F_0}, \Sigma_{F_1}) J_z^\top
    + J_w W J_w^\top,

with the Jacobians by central differences (:func:`~odocal.coordinator.estimation.numerics.
central_jacobian`). Within the joint estimator the legs are instead evaluated at the estimated
dimensions (:func:`odocal.coordinator.estimation.target_legs.measured_error`), so the scales'
uncertainty is not needed there and ``legs.between_cov`` carries the fixes' alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.coordinator.estimation import poses
from odocal.coordinator.estimation.numerics import central_jacobian
from odocal.coordinator.estimation.pose_fix import CrossingNoise, PoseFix, PoseFixError, fix_pose
from odocal.coordinator.estimation.records import NoiseModel, UmbmarkRun
from odocal.coordinator.estimation.target_legs import TargetLegs, between_covariance
from odocal.coordinator.estimation.umbmark import end_pose_error
from odocal.schemas import bus, kinematics
from odocal.schemas import serial_protocol as sp
from odocal.schemas.params import RobotParams
from odocal.schemas.scenario_tables import Sensors
from odocal.schemas.station import Crossing, PoseTarget, sensor_offsets

FloatArray = NDArray[np.float64]
DEG = 180.0 / math.pi
#: Variance of the difference of two count quantisations (count²): a leg's two ends.
LEG_QUANTISATION_VAR = 2.0 / 12.0


class LineTargetError(ValueError):
    """A ``umbmark_target`` result that gives no measurement; ``kind`` says why: ``bad_input``
    (not such a result), ``aborted`` (the run did not complete), ``missing_data`` (no
    parameters, counts or final pose), ``start_fix`` / ``end_fix`` (that pose fix failed;
    ``fix_kind`` is its :class:`~odocal.coordinator.estimation.pose_fix.PoseFixError` kind),
    ``inconsistent`` (the counts contradict the procedure)."""

    def __init__(self, kind: str, message: str, *, fix_kind: str = "") -> None:
        super().__init__(f"line target ({kind}): {message}")
        self.kind = kind
        self.fix_kind = fix_kind


@dataclass(frozen=True, eq=False)
class LineTargetMeasurement:
    r"""The UMBmark end error of one ``umbmark_target`` run, measured by the pose target.

    ``x_mm``, ``y_mm``, ``theta_deg``: ε in the run frame (x along the start heading, y to its
    left, θ CCW wrapped; as :class:`~odocal.schemas.bus.Measurement`). ``cov`` (3 × 3; mm², mm·°,
    °²) its covariance, the sum of ``cov_fixes`` (both fixes, their wheel scales included) and
    ``cov_drive`` (the legs' slip and quantisation). ``start_fix``, ``end_fix`` the two
    :class:`PoseFix`\ es (target frame). ``rest_pose`` (x, y, θ rad; target frame) where the
    robot stands after the run (the end fix carried forward by the counts after it at the end
    fix's wheel scales), ``rest_cov`` its covariance (mm², mm·rad, rad²).
    ``legs`` what the joint estimator's exact model needs; ``drive_scale`` ḡ and
    ``drive_scale_cov`` the measuring drive's wheel scales; ``params`` those in force.
    """

    x_mm: float
    y_mm: float
    theta_deg: float
    cov: FloatArray
    cov_fixes: FloatArray
    cov_drive: FloatArray
    start_fix: PoseFix
    end_fix: PoseFix
    rest_pose: tuple[float, float, float]
    rest_cov: FloatArray
    legs: TargetLegs
    drive_scale: FloatArray
    drive_scale_cov: FloatArray
    run_id: str
    direction: str
    laps: int
    side_mm: float
    params: RobotParams

    @property
    def sd_xy_mm(self) -> float:
        """RMS of the x and y standard deviations (a Measurement's per-axis sd)."""
        return math.sqrt(0.5 * (self.cov[0, 0] + self.cov[1, 1]))

    @property
    def sd_theta_deg(self) -> float:
        return math.sqrt(self.cov[2, 2])

    def measurement(self, robot_id: str, *, t_unix_s: float = 0.0) -> bus.Measurement:
        """As a bus ``Measurement`` (source ``line_target``; the full covariance stays here)."""
        return bus.Measurement(
            robot_id=robot_id,
            run_id=self.run_id,
            x_mm=self.x_mm,
            y_mm=self.y_mm,
            theta_deg=self.theta_deg,
            source="line_target",
            sd_xy_mm=self.sd_xy_mm,
            sd_theta_deg=self.sd_theta_deg,
            note="pose target",
            t_unix_s=t_unix_s,
        )


def line_target_measurement(
    result: bus.RunResult,
    *,
    offsets: ArrayLike | None = None,
    target: PoseTarget | None = None,
    noise: CrossingNoise | None = None,
    drive_noise: NoiseModel | None = None,
) -> LineTargetMeasurement:
    """ε of a completed ``umbmark_target`` result from its two pose fixes (module docstring).

    Parameters
    ----------
    result
        The run's bus result (crossings of both fixes, start and end counts, final odometry
        pose, the parameters in force).
    offsets
        (5, 2) sensor positions (forward, lateral), mm; default the contract's default sensor
        table (:class:`~odocal.schemas.scenario_tables.Sensors`).
    target
        The target's design geometry (default :class:`~odocal.schemas.station.PoseTarget`).
    noise
        The crossing noise (default: :class:`CrossingNoise` at the contract's crossing speed).
    drive_noise
        Wheel slip of the legs (``slip_var_per_mm``; default :class:`NoiseModel`).

    Raises
    ------
    LineTargetError
        When the result gives no measurement (see its kinds).
    """
    params = _checked(result)
    off = sensor_offsets(Sensors()) if offsets is None else np.asarray(offsets, float)
    target = target or PoseTarget()
    noise = noise or CrossingNoise(speed_mm_s=float(sp.TARGET_SPEED_MM_S))
    fixes = [_fix(result, f, target, params, off, noise) for f in (0, 1)]
    legs = _legs(result, params, fixes)
    g, g_cov = _drive_scale(fixes)
    drive_noise = drive_noise or NoiseModel()
    eps, cov_fixes, cov_drive = _error(legs, params, fixes, g, drive_noise)
    rest, rest_cov = _rest_pose(result, params, fixes[1], drive_noise)
    scale = np.diag([1.0, 1.0, DEG])
    return LineTargetMeasurement(
        x_mm=float(eps[0]),
        y_mm=float(eps[1]),
        theta_deg=math.degrees(eps[2]),
        cov=scale @ (cov_fixes + cov_drive) @ scale,
        cov_fixes=scale @ cov_fixes @ scale,
        cov_drive=scale @ cov_drive @ scale,
        start_fix=fixes[0],
        end_fix=fixes[1],
        rest_pose=rest,
        rest_cov=rest_cov,
        legs=legs,
        drive_scale=g,
        drive_scale_cov=g_cov,
        run_id=result.run_id,
        direction=result.direction,
        laps=result.laps,
        side_mm=float(result.size_mm),
        params=params,
    )


def predict_umbmark_error(
    true_params: RobotParams | Sequence[float],
    params_in_force: RobotParams,
    direction: str,
    laps: int,
    side_mm: float,
) -> tuple[float, float, float]:
    """The noise-free classic ε (x_mm, y_mm, θ degrees; run frame) of a robot with
    ``true_params`` driving the square by ``params_in_force``
    (:func:`odocal.coordinator.estimation.umbmark.end_pose_error`, the final turn included)."""
    dims = true_params.dimensions() if isinstance(true_params, RobotParams) else true_params
    run = UmbmarkRun(
        direction=direction,  # type: ignore[arg-type]
        nominal=params_in_force,
        x_mm=0.0,
        y_mm=0.0,
        theta_deg=0.0,
        laps=laps,
        side_mm=side_mm,
    )
    x, y, th = (float(v) for v in end_pose_error(np.asarray(dims, float), run))
    if direction == "cw":  # track frame (start heading +y) → run frame
        x, y = y, -x
    return (x, y, math.degrees(th))


# ------------------------------------------------------------------------------ the pieces


def _checked(r: bus.RunResult) -> RobotParams:
    """The parameters in force, after checking the result has what the measurement needs."""
    if r.procedure != "umbmark_target":
        raise LineTargetError("bad_input", f"{r.run_id}: procedure {r.procedure!r}")
    if r.status != "completed":
        raise LineTargetError("aborted", f"{r.run_id}: {r.abort_reason or r.status}")
    missing = [
        name
        for name in (
            "params",
            "counts_start_left",
            "counts_start_right",
            "counts_end_left",
            "counts_end_right",
            "x_mm",
            "y_mm",
            "theta_rad",
        )  # fmt: skip
        if getattr(r, name) is None
    ]
    if missing:
        raise LineTargetError("missing_data", f"{r.run_id}: no {', '.join(missing)}")
    assert r.params is not None
    return r.params


def _fix(
    r: bus.RunResult,
    fix: int,
    target: PoseTarget,
    params: RobotParams,
    offsets: FloatArray,
    noise: CrossingNoise,
) -> PoseFix:
    kind = ("start_fix", "end_fix")[fix]
    crossings = [
        Crossing(c.line, c.sensor, c.counts_left, c.counts_right)
        for c in r.crossings
        if c.fix == fix
    ]
    if not crossings:
        raise LineTargetError(kind, f"{r.run_id}: no crossings", fix_kind="silent_sensor")
    try:
        return fix_pose(crossings, target, params, offsets, noise)
    except PoseFixError as exc:
        raise LineTargetError(kind, f"{r.run_id}: {exc}", fix_kind=exc.kind) from None


def _mm_per_count(params: RobotParams) -> FloatArray:
    return 2 * math.pi * np.array(params.dimensions()[:2]) / params.counts_per_rev


def _legs(r: bus.RunResult, params: RobotParams, fixes: list[PoseFix]) -> TargetLegs:
    """a₀ from the start counts, a₁ from the odometry (module docstring), M and its covariance."""
    k, L = _mm_per_count(params), params.half_wheelbase_mm
    ref0, ref1 = (np.array(f.reference_counts, float) for f in fixes)
    a0 = ref0 - np.array([r.counts_start_left, r.counts_start_right], float)
    tail = np.array([r.counts_end_left, r.counts_end_right], float) - ref1
    o_end = np.array([r.x_mm, r.y_mm, r.theta_rad], float)
    o_fix = poses.compose(o_end, poses.inverse(poses.arc(k[0] * tail[0], k[1] * tail[1], L)))
    turns = 4 * r.laps * (1.0 if r.direction == "ccw" else -1.0)
    q = poses.between(np.array([0.0, 0.0, turns * math.pi / 2]), o_fix)
    half = 0.5 * q[2]
    s = q[0] / (np.sinc(half / math.pi) * math.cos(half))
    a1 = np.array([s - L * q[2], s + L * q[2]]) / k
    if (a0 <= 0).any() or (a1 <= 0).any() or (tail < 0).any():
        raise LineTargetError(
            "inconsistent",
            f"{r.run_id}: legs a0 = {a0.tolist()}, a1 = {a1.round(1).tolist()}, after the end "
            f"fix {tail.tolist()} counts (each must be forward)",
        )
    p0, p1 = fixes[0].pose, fixes[1].pose
    cov = between_covariance(p0, fixes[0].covariance, p1, fixes[1].covariance)
    return TargetLegs(
        start_leg=(float(a0[0]), float(a0[1])),
        search_leg=(float(a1[0]), float(a1[1])),
        between=tuple(float(v) for v in poses.between(p0, p1)),  # type: ignore[arg-type]
        between_cov=_tuple33(cov),
        counts_per_rev=params.counts_per_rev,
    )


def _tuple33(a: FloatArray) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in a)


def _full(f: PoseFix) -> FloatArray:
    if f.full_covariance is None:
        raise LineTargetError("bad_input", "a pose fix without its wheel scales' covariance")
    return f.full_covariance


def _scale_weights(fixes: list[PoseFix]) -> list[FloatArray]:
    r"""The matrices :math:`W\Sigma_k^{-1}`, :math:`W = (\sum_k \Sigma_k^{-1})^{-1}`, of the
    wheel scales' inverse-variance mean :math:`\bar g = \sum_k W\Sigma_k^{-1} g_k`."""
    info = [np.linalg.inv(_full(f)[3:, 3:]) for f in fixes]
    w = np.linalg.inv(info[0] + info[1])
    return [w @ m for m in info]


def _drive_scale(fixes: list[PoseFix]) -> tuple[FloatArray, FloatArray]:
    """ḡ and its covariance W."""
    weights = _scale_weights(fixes)
    g = weights[0] @ fixes[0].wheel_scale + weights[1] @ fixes[1].wheel_scale
    return g, weights[0] @ _full(fixes[0])[3:, 3:]


def _error(
    legs: TargetLegs,
    params: RobotParams,
    fixes: list[PoseFix],
    g: FloatArray,
    drive_noise: NoiseModel,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ε (mm, mm, rad) and its covariance's two parts: (fixes with scales, the legs' noise).

    Inputs z: start fix (x, y, θ, g_l, g_r), end fix (the same), extra wheel travel of the
    start leg (l, r) and of the search leg (l, r), mm."""
    k, L = _mm_per_count(params), params.half_wheelbase_mm
    a = legs.leg_counts()  # (2 legs, 2 wheels)
    weights = _scale_weights(fixes)

    def eps(z: FloatArray) -> FloatArray:
        gbar = z[:, 3:5] @ weights[0].T + z[:, 8:10] @ weights[1].T
        d = gbar[:, None, :] * k * a + z[:, 10:14].reshape(-1, 2, 2)  # (m, leg, wheel)
        moves = poses.arc(d[..., 0], d[..., 1], L)
        m = poses.between(z[:, :3], z[:, 5:8])
        out = poses.compose(poses.compose(moves[:, 0], m), poses.inverse(moves[:, 1]))
        return np.concatenate([out[:, :2], kinematics.wrap_angle(out[:, 2:])], axis=-1)

    z0 = np.concatenate([fixes[0].pose, fixes[0].wheel_scale, fixes[1].pose,
                         fixes[1].wheel_scale, np.zeros(4)])  # fmt: skip
    steps = np.array([1e-4, 1e-4, 1e-7, 1e-7, 1e-7] * 2 + [1e-4] * 4)
    jac = central_jacobian(eps, z0, steps, batched=True)
    travel = np.abs(g * k * a).reshape(-1)  # start l, r; search l, r
    w_var = drive_noise.slip_var_per_mm * travel + LEG_QUANTISATION_VAR * np.tile(k**2, 2)
    c10 = np.zeros((10, 10))
    c10[:5, :5], c10[5:, 5:] = _full(fixes[0]), _full(fixes[1])
    jz, jw = jac[:, :10], jac[:, 10:]
    return eps(z0[None])[0], jz @ c10 @ jz.T, (jw * w_var) @ jw.T


def _rest_pose(
    r: bus.RunResult,
    params: RobotParams,
    end_fix: PoseFix,
    drive_noise: NoiseModel,
) -> tuple[tuple[float, float, float], FloatArray]:
    """The end fix carried forward by the counts after its reference sample at the fix's own
    wheel scales, and its covariance (mm, rad) from the fix's 5 × 5 and the tail's slip."""
    k, L = _mm_per_count(params), params.half_wheelbase_mm
    tail = np.array([r.counts_end_left, r.counts_end_right], float) - end_fix.reference_counts

    def rest(z: FloatArray) -> FloatArray:
        d = z[:, 3:5] * k * tail + z[:, 5:7]
        return poses.compose(z[:, :3], poses.arc(d[:, 0], d[:, 1], L))

    z0 = np.concatenate([end_fix.pose, end_fix.wheel_scale, np.zeros(2)])
    jac = central_jacobian(rest, z0, [1e-4, 1e-4, 1e-7, 1e-7, 1e-7, 1e-4, 1e-4], batched=True)
    c7 = np.zeros((7, 7))
    c7[:5, :5] = _full(end_fix)
    c7[5:, 5:] = np.diag(
        drive_noise.slip_var_per_mm * np.abs(k * tail) + LEG_QUANTISATION_VAR * k**2
    )
    x, y, th = rest(z0[None])[0]
    return (float(x), float(y), float(math.remainder(th, 2 * math.pi))), jac @ c7 @ jac.T
