r"""Synthetic run records from known dimensions under the stated noise model.

Pure and seeded: every draw comes from the :class:`numpy.random.Generator` passed in. This is
*not* the simulator (``odocal.simswarm`` simulates sensors, line following and motors); it
draws exactly the noise :class:`~odocal.coordinator.estimation.records.NoiseModel` states, so that
the estimators' uncertainty claims and the Cramér–Rao bound can be checked against data whose
generating model is known. ``expected=True`` gives the noise-free (expected) records the bound
is computed from.

Circuit run (ticks :math:`T_0..T_3`, see :mod:`odocal.coordinator.estimation.records`)
    :math:`\tau_k \sim N(0, \sigma_\tau^2)`, :math:`\psi_k \sim N(0, \sigma_\psi^2)` at every
    tick. The tick sensors lead the axle by a (``sensor_offset_mm``), so the sections are
    split the way a real robot splits them: with the lag angle :math:`\lambda =
    \operatorname{asin}(a/\rho)` (the axle's angular position on its arc behind the sensors'
    at T2) and the axle-path radius :math:`\rho_a = \sqrt{\rho^2 - a^2}`,

    * T0→T1: axle path :math:`d\kappa + \tau_1 - \tau_0`, heading change
      :math:`\psi_1 - \psi_0`;
    * T1→T2: path :math:`(a + \rho_a(\alpha - \lambda))\kappa + \tau_2 - \tau_1`, heading
      change :math:`\pm(\alpha - \lambda) + \psi_2 - \psi_1`;
    * T2→T3: path :math:`(d - a(1 - \cos\lambda))\kappa + \tau_3 - \tau_2`, heading change
      :math:`\pm\lambda + \psi_3 - \psi_2`;

    so T1→T3 turns by :math:`\pm\alpha + \psi_3 - \psi_1` while the turn section alone is
    ≈ 8 % short of α at ρ = 150 mm and the second straight's wheels do not travel d
    (≈ 488 / 510 mm). The path lengths of T1→T2 and T2→T3 are plausible, not exact: the
    estimators use neither. Wheels: :math:`d_{l,r} = s \mp L\Delta\theta`, plus slip
    :math:`N(0, q\,|d|)`; cumulative counts :math:`c = u + \sum C d/(2\pi R)` from a uniform
    phase u, floored at every tick. ``sensor_offset_mm=0`` gives the idealised split
    (0, α, 0).
Linear run
    One line-followed straight of ``strip_mm`` between two ticks, the same way; the record
    carries the counts and the firmware's reported distance computed from them with the
    nominal parameters.
UMBmark run
    The firmware's counts (:func:`odocal.coordinator.estimation.umbmark.firmware_counts`), slip on
    every segment, scrub after every turn, the exact end pose, plus ruler and angle-gauge noise.
Line-target UMBmark run (:func:`umbmark_target_run`)
    The same square with leg 1 split at the start fix (``START_LEG_MM`` of nominal odometry) and
    the search leg appended (from the end of the square to the end fix, the same distance less
    the expected ε's x); each fix is the true pose there plus N(0, ``fix_cov``); the record
    carries the legs (:class:`~odocal.coordinator.estimation.target_legs.TargetLegs`) and, as
    its stand-alone value, ε at the true radii times (1 + N(0, ``scale_sd``²)) per wheel (the
    measuring drive's fitted scales), with the covariance of the fixes and of those scales
    (not the legs' slip, which only the stand-alone value would feel).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from odocal.coordinator.estimation import poses, target_legs, umbmark
from odocal.coordinator.estimation.numerics import central_jacobian
from odocal.coordinator.estimation.records import (
    CampaignDesign,
    CircuitRun,
    CircuitTrack,
    Direction,
    LinearRun,
    NoiseModel,
    RobotRuns,
    SegmentCounts,
    UmbmarkRun,
    default_nominal,
    direction_sign,
)
from odocal.schemas import kinematics
from odocal.schemas.params import RobotParams

#: Default distance of the tick sensors ahead of the axle (the scenario's ``forward_offset_mm``).
SENSOR_OFFSET_MM = 38.0
#: Axle travel from S to the start fix's first crossing (first leading edge 270.5 mm less the
#: sensors' 38 mm lead), and a typical pose fix's covariance (target frame; the simulator's
#: fixes: x 0.25 mm, y 0.75 mm, θ 0.25°).
START_LEG_MM = 232.5
TYPICAL_FIX_COV = np.diag([0.25**2, 0.75**2, math.radians(0.25) ** 2])


def _counts(
    rng: np.random.Generator,
    travel: np.ndarray,
    radius: float,
    counts_per_rev: float,
    noise: NoiseModel,
    expected: bool,
) -> np.ndarray:
    """Per-section counts of one wheel from its ground travels (sections share ticks)."""
    rolled = travel.copy()
    if not expected:
        rolled = rolled + rng.standard_normal(travel.shape) * np.sqrt(
            noise.line_slip_var_per_mm * np.abs(travel)
        )
    real = rolled * counts_per_rev / (2 * math.pi * radius)
    if expected or not noise.quantised:
        return real
    cum = rng.uniform(0.0, 1.0) + np.concatenate([[0.0], np.cumsum(real)])
    return np.diff(np.floor(cum))


def circuit_run(
    rng: np.random.Generator,
    truth: ArrayLike,
    direction: Direction,
    *,
    track: CircuitTrack | None = None,
    noise: NoiseModel | None = None,
    counts_per_rev: float | None = None,
    sensor_offset_mm: float = SENSOR_OFFSET_MM,
    lag_rad: float | None = None,
    expected: bool = False,
    run_id: str = "",
) -> CircuitRun:
    """One synthetic calibration-circuit run of a robot with true ``(R_l, R_r, L)``.

    ``sensor_offset_mm`` is a, the tick sensors' lead over the axle; ``lag_rad`` overrides the
    lag angle asin(a/ρ) by which the turn section falls short of α (the simulator's default
    scenario: 0.37 rad, from the outer sensors' lateral offset and the tick's width too).
    """
    track = track or CircuitTrack()
    noise = noise or NoiseModel()
    c = counts_per_rev or default_nominal().counts_per_rev
    rl, rr, L = (float(x) for x in np.asarray(truth, dtype=float))
    if expected:
        tau, psi = np.zeros(4), np.zeros(4)
    else:
        tau = rng.standard_normal(4) * noise.tick_sd_mm
        psi = rng.standard_normal(4) * noise.heading_sd_rad
    kappa = noise.path_factor
    rho, a = track.arc_radius_mm, min(sensor_offset_mm, 0.99 * track.arc_radius_mm)
    lag = math.asin(a / rho) if lag_rad is None else lag_rad  # axle still turning at T2
    rho_a = math.sqrt(rho**2 - a**2)
    sign = direction_sign(direction)
    s = kappa * np.array(
        [
            track.straight_mm,
            a + rho_a * (track.turn_rad - lag),
            track.straight_mm - a * (1 - math.cos(lag)),
        ]
    )
    s = s + np.diff(tau)
    dth = sign * np.array([0.0, track.turn_rad - lag, lag]) + np.diff(psi)
    el = _counts(rng, s - L * dth, rl, c, noise, expected)
    er = _counts(rng, s + L * dth, rr, c, noise, expected)
    seg = [SegmentCounts(left=float(el[j]), right=float(er[j])) for j in range(3)]
    return CircuitRun(
        direction=direction,
        straight0=seg[0],
        turn=seg[1],
        straight1=seg[2],
        counts_per_rev=c,
        straight_mm=track.straight_mm,
        turn_rad=track.turn_rad,
        arc_radius_mm=track.arc_radius_mm,
        run_id=run_id,
    )


def linear_run(
    rng: np.random.Generator,
    truth: ArrayLike,
    *,
    nominal: RobotParams | None = None,
    strip_mm: float = 500.0,
    noise: NoiseModel | None = None,
    expected: bool = False,
    run_id: str = "",
) -> LinearRun:
    """One synthetic linear test (counts and the firmware's reported distance)."""
    nominal = nominal or default_nominal()
    noise = noise or NoiseModel()
    rl, rr, L = (float(x) for x in np.asarray(truth, dtype=float))
    c = nominal.counts_per_rev
    if expected:
        tau, psi = np.zeros(2), np.zeros(2)
    else:
        tau = rng.standard_normal(2) * noise.tick_sd_mm
        psi = rng.standard_normal(2) * noise.heading_sd_rad
    s = np.array([strip_mm * noise.path_factor + tau[1] - tau[0]])
    dth = psi[1] - psi[0]
    el = float(_counts(rng, s - L * dth, rl, c, noise, expected)[0])
    er = float(_counts(rng, s + L * dth, rr, c, noise, expected)[0])
    d = math.pi * (nominal.wheel_radius_left_mm * el + nominal.wheel_radius_right_mm * er) / c
    return LinearRun(
        nominal=nominal,
        counts=SegmentCounts(left=el, right=er),
        reported_distance_mm=d,
        strip_mm=strip_mm,
        run_id=run_id,
    )


def umbmark_run(
    rng: np.random.Generator,
    truth: ArrayLike,
    direction: Direction,
    *,
    nominal: RobotParams | None = None,
    laps: int = 2,
    side_mm: float = 500.0,
    final_turn: bool = True,
    noise: NoiseModel | None = None,
    expected: bool = False,
    run_id: str = "",
) -> UmbmarkRun:
    """One synthetic UMBmark run with its measured end-pose error."""
    nominal = nominal or default_nominal()
    noise = noise or NoiseModel()
    run = UmbmarkRun(
        direction=direction,
        nominal=nominal,
        x_mm=0.0,
        y_mm=0.0,
        theta_deg=0.0,
        laps=laps,
        side_mm=side_mm,
        final_turn=final_turn,
        run_id=run_id,
    )
    dims = np.asarray(truth, dtype=float)
    if expected:
        end = umbmark.end_pose_error(dims, run)
    else:
        var = umbmark.noise_variances(dims, run, noise)
        z = rng.standard_normal(var.shape) * np.sqrt(var)
        end = umbmark.end_pose_error(dims, run, z)
        meas = np.array([noise.ruler_sd_mm, noise.ruler_sd_mm, noise.angle_gauge_sd_rad])
        end = end + rng.standard_normal(3) * meas
    return msgspec.structs.replace(
        run,
        x_mm=float(end[0]),
        y_mm=float(end[1]),
        theta_deg=math.degrees(float(kinematics.wrap_angle(end[2] + run.nominal_end_heading_rad))),
    )


def umbmark_target_run(
    rng: np.random.Generator,
    truth: ArrayLike,
    direction: Direction,
    *,
    nominal: RobotParams | None = None,
    laps: int = 1,
    side_mm: float = 500.0,
    noise: NoiseModel | None = None,
    fix_cov: ArrayLike = TYPICAL_FIX_COV,
    scale_sd: float = 0.0018,
    run_id: str = "",
) -> UmbmarkRun:
    """One synthetic line-target UMBmark run (module docstring), track frame."""
    nominal = nominal or default_nominal()
    noise = noise or NoiseModel()
    dims = np.asarray(truth, dtype=float)
    design = UmbmarkRun(direction=direction, nominal=nominal, x_mm=0.0, y_mm=0.0, theta_deg=0.0,
                        laps=laps, side_mm=side_mm, run_id=run_id)  # fmt: skip
    k = 2 * math.pi * np.array(nominal.dimensions()[:2]) / nominal.counts_per_rev
    ahead = umbmark.end_pose_error(dims, design)
    x_ahead = ahead[1] if direction == "cw" else ahead[0]  # the track frame's start heading
    a0 = np.floor(START_LEG_MM / k + rng.uniform(0, 1, 2))
    a1 = np.floor((START_LEG_MM - x_ahead) / k + rng.uniform(0, 1, 2))
    if (a1 <= 0).any():
        raise ValueError(f"umbmark_target_run: the square ends {x_ahead:.0f} mm ahead of S")
    el, er, turn = umbmark.firmware_counts(design)
    left = np.concatenate([[a0[0], el[0] - a0[0]], el[1:], [a1[0]]])
    right = np.concatenate([[a0[1], er[0] - a0[1]], er[1:], [a1[1]]])
    var = umbmark.noise_variances(dims, design, noise)
    var = np.concatenate([var[:1] * a0.mean() / el[0], var[:1] * (1 - a0.mean() / el[0]),
                          var[1:], var[:1] * a1.mean() / el[0]])  # fmt: skip
    z = rng.standard_normal(var.shape) * np.sqrt(var)
    c = nominal.counts_per_rev
    k_true = 2 * math.pi * dims[:2] / c
    for j in (1, -1):  # the fixes' reference samples: one count's quantisation per wheel
        z[j, :2] += k_true * (rng.uniform(0, 1, 2) - 0.5) * math.sqrt(12 * noise.quantisation_var)
    ends = [umbmark.path_end_pose(dims, left[:j], right[:j], c, 0.0, z[:j]) for j in (1, len(left))]
    fixes = [e + rng.multivariate_normal(np.zeros(3), fix_cov) for e in ends]
    legs = target_legs.TargetLegs(
        start_leg=(float(a0[0]), float(a0[1])),
        search_leg=(float(a1[0]), float(a1[1])),
        between=tuple(float(v) for v in poses.between(fixes[0], fixes[1])),  # type: ignore[arg-type]
        between_cov=_tuple33(target_legs.between_covariance(fixes[0], fix_cov, fixes[1], fix_cov)),
        counts_per_rev=c,
    )
    return _target_record(
        design, legs, dims * np.array([*(1 + scale_sd * rng.standard_normal(2)), 1]), scale_sd
    )


def _tuple33(a: np.ndarray) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in a)


def _target_record(
    design: UmbmarkRun, legs: target_legs.TargetLegs, drive: np.ndarray, scale_sd: float
) -> UmbmarkRun:
    """The record: ε at the drive's dimensions, its covariance (fixes and scales), track frame."""
    eps = target_legs.measured_error(drive, legs)
    jac = central_jacobian(lambda d: target_legs.measured_error(d, legs), drive, 1e-6, batched=True)
    scale = np.diag([(scale_sd * drive[0]) ** 2, (scale_sd * drive[1]) ** 2, 0.0])
    cov = target_legs.error_covariance(drive, legs) + jac @ scale @ jac.T
    track = target_legs.track_rotation(design.direction)  # run frame → track frame
    eps = track @ eps
    rot = np.diag([1.0, 1.0, 180 / math.pi]) @ track
    return msgspec.structs.replace(
        design,
        x_mm=float(eps[0]),
        y_mm=float(eps[1]),
        theta_deg=math.degrees(float(eps[2])),
        source="line_target",
        covariance=_tuple33(rot @ cov @ rot.T),
        legs=legs,
    )


def campaign(
    rng: np.random.Generator,
    truth: ArrayLike,
    *,
    design: CampaignDesign | None = None,
    noise: NoiseModel | None = None,
    nominal: RobotParams | None = None,
    expected: bool = False,
) -> RobotRuns:
    """A whole campaign of one robot: circuits (ccw then cw), linear runs, UMBmark runs."""
    design = design or CampaignDesign()
    noise = noise or NoiseModel()
    nominal = nominal or default_nominal()
    kw = {"noise": noise, "expected": expected}
    circuits = tuple(
        circuit_run(
            rng,
            truth,
            d,
            track=design.circuit,
            counts_per_rev=nominal.counts_per_rev,
            run_id=f"c-{d}-{i}",
            **kw,
        )
        for d, n in (("ccw", design.circuit_ccw), ("cw", design.circuit_cw))
        for i in range(n)
    )
    linears = tuple(
        linear_run(rng, truth, nominal=nominal, strip_mm=design.strip_mm, run_id=f"l-{i}", **kw)
        for i in range(design.linear_runs)
    )
    umbmarks = tuple(
        umbmark_run(
            rng,
            truth,
            d,
            nominal=nominal,
            laps=design.umbmark_laps,
            side_mm=design.umbmark_side_mm,
            run_id=f"u-{d}-{i}",
            **kw,
        )
        for d, n in (("cw", design.umbmark_cw), ("ccw", design.umbmark_ccw))
        for i in range(n)
    )
    return RobotRuns(circuits=circuits, linears=linears, umbmarks=umbmarks)
