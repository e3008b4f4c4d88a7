r"""The tables of a scenario file: one frozen Struct per table, its field defaults the one place
the defaults live. :mod:`odocal.schemas.scenario` assembles them into a :class:`Scenario` and is
the module every side imports them from.

``[nominal]`` (:class:`Nominal`) — the datasheet set, version 0
    ``wheel_radius_mm`` 16.0 (both wheels), ``half_wheelbase_mm`` 42.7, ``counts_per_rev`` 358.3;
    same bounds as :class:`~odocal.schemas.params.RobotParams`.
``[tolerance]`` (:class:`Tolerance`) — normal spread of generated robots' truths, mm
    ``wheel_radius_mm`` = {``mean`` 16.25, ``sd`` 0.06}, ``half_wheelbase_mm`` = {``mean``
    42.87, ``sd`` 0.15} (the seed's medians; the sds are estimates). Means must lie within the
    RobotParams bounds; sd <= 1 mm (radius), <= 5 mm (half-wheelbase).
``[[robot]]`` (:class:`RobotSpec`) — robots with given truths
    ``id`` (required, ``[A-Za-z0-9_-]{1,8}``), ``wheel_radius_left_mm``,
    ``wheel_radius_right_mm``, ``half_wheelbase_mm`` (required, mm, RobotParams bounds);
    optional ``counts_per_rev`` (default: the edition's exact value), ``motor_gain_left``,
    ``motor_gain_right`` (0.5..1.5; default: drawn), ``note`` (free text).

``[noise]`` (:class:`Noise`)
    ``sensor_noise`` 15.0 — per-sample sd of each line-sensor reading, calibrated units (0..1000).
    ``ambient_offset_sd`` 40.0 — sd of a per-run ambient-light offset added to every reading,
    calibrated units. ``slip_sd`` 0.002 — sd of the fractional wheel slip :math:`s` (ground
    travel = rim travel × (1 − s)), redrawn independently per wheel every ``slip_length_mm``
    (50.0 mm) of wheel travel, so it does not depend on the time step. ``slip_accel_gain`` 0.005 —
    extra slip sd per m/s² of wheel acceleration; ``slip_turn_gain`` 0.001 — extra slip sd per
    rad/s of yaw rate: :math:`\sigma_s = \text{slip\_sd} + \text{slip\_accel\_gain}\,|a| +
    \text{slip\_turn\_gain}\,|\omega|`. ``encoder_glitch_rate`` 0.0 — probability per encoder
    count that it is missed or doubled. ``placement_sd_mm`` 2.0 — sd of the position error (per
    axis) each time a robot is put on a track; ``placement_heading_sd_deg`` 1.0 — its heading
    error, degrees. ``print_scale_sd`` 0.001 — sd of the printed track's fractional scale error.
    ``ruler_sd_mm`` 1.0 — sd of the UMBmark end-pose measurement per axis;
    ``angle_gauge_sd_deg`` 0.1 — its angle error, degrees. ``motor_gain_sd`` 0.03 — fractional
    per-robot, per-motor gain spread.
``[tracks]`` (:class:`Tracks`), all mm
    ``circuit_arc_radius_mm`` 150, ``straight_mm`` 500 (circuit straights), ``square_side_mm``
    500 (UMBmark), ``strip_length_mm`` 500 (linear test, tick to tick), ``line_width_mm`` 19,
    ``tick_width_mm`` 19 (along the line), ``tick_length_mm`` 120 (across the line, centred on it;
    DN1/DN5 still see it with ±30 mm of lateral error).
``[motion]`` (:class:`Motion`)
    ``speed_mm_s`` 70 — line-following / straight speed; ``turn_speed_mm_s`` 40 — wheel speed of
    on-the-spot turns; ``accel_limit_mm_s2`` 200 — wheel acceleration limit of the set-points;
    ``motor_time_constant_s`` 0.05 — first-order motor response; ``control_period_ms`` 10 —
    firmware control loop; ``physics_dt_ms`` 5.0 — simulator step (must divide
    ``control_period_ms``); ``telemetry_period_ms`` 100; ``umbmark_laps`` 2; ``realtime`` false
    (pace simulated time to the wall clock). ``line_pid`` = {kp 4.0 (mm/s per mm), ki 0.5 (mm/s
    per mm·s), kd 0.05 (mm/s per mm/s)}: input the line's lateral offset from the sensor-row
    centre in mm (left positive), output :math:`u` in mm/s with :math:`v_l = v - u,
    v_r = v + u`. ``wheel_pid`` = {kp 0.8, ki 8.0, kd 0.0}: input wheel-speed error in mm/s,
    output motor command in library units (−400..400).
``[sensors]`` (:class:`Sensors`) — geometry **estimates** (Pololu publishes none)
    ``spacing_mm`` (24.0, 9.5, 0.0, −9.5, −24.0) — lateral position of DN1..DN5 in the robot
    frame, mm, left positive, strictly decreasing; ``forward_offset_mm`` 38.0 — distance of the
    row ahead of the axle; ``footprint_radius_mm`` 3.0 — radius of each sensor's circular
    footprint; ``threshold`` 500 — rising-edge detection level, calibrated units;
    ``hysteresis`` 100 — the reading must fall below ``threshold - hysteresis`` to re-arm.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from odocal.schemas import params as P

ID_PATTERN = r"^[A-Za-z0-9_-]{1,8}$"

RobotId = Annotated[str, msgspec.Meta(pattern=ID_PATTERN)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
SensorUnits = Annotated[float, msgspec.Meta(ge=0.0, le=1000.0)]
MotorGain = Annotated[float, msgspec.Meta(ge=0.5, le=1.5)]

_STRUCT = {"frozen": True, "forbid_unknown_fields": True, "kw_only": True}


class Nominal(msgspec.Struct, **_STRUCT):
    """Datasheet parameters every robot's firmware starts with (mm; counts per wheel rev)."""

    wheel_radius_mm: P.RadiusMM = P.NOMINAL_WHEEL_RADIUS_MM
    half_wheelbase_mm: P.HalfWheelbaseMM = P.NOMINAL_HALF_WHEELBASE_MM
    counts_per_rev: P.CountsPerRev = 358.3


class RadiusSpread(msgspec.Struct, **_STRUCT):
    """Normal spread of a true wheel radius, mm: ``mean`` within RobotParams bounds, sd <= 1."""

    mean: P.RadiusMM
    sd: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class HalfWheelbaseSpread(msgspec.Struct, **_STRUCT):
    """Normal spread of a true half-wheelbase, mm: ``mean`` within bounds, sd <= 5."""

    mean: P.HalfWheelbaseMM
    sd: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)]


class Tolerance(msgspec.Struct, **_STRUCT):
    """Manufacturing spread of the true dimensions (mm); defaults are the seed's medians."""

    wheel_radius_mm: RadiusSpread = RadiusSpread(mean=16.25, sd=0.06)
    half_wheelbase_mm: HalfWheelbaseSpread = HalfWheelbaseSpread(mean=42.87, sd=0.15)


class RobotSpec(msgspec.Struct, **_STRUCT):
    """A ``[[robot]]`` entry: a robot with given true dimensions (mm).

    ``counts_per_rev`` defaults to the edition's exact value; ``motor_gain_left/right``
    (fractional, 1 = nominal) default to draws from ``noise.motor_gain_sd``; ``note`` is free text.
    """

    id: RobotId
    wheel_radius_left_mm: P.RadiusMM
    wheel_radius_right_mm: P.RadiusMM
    half_wheelbase_mm: P.HalfWheelbaseMM
    counts_per_rev: P.CountsPerRev | None = None
    motor_gain_left: MotorGain | None = None
    motor_gain_right: MotorGain | None = None
    note: str = ""

    def dimensions(self) -> tuple[float, float, float]:
        """``(R_l, R_r, L)`` in millimetres."""
        return (self.wheel_radius_left_mm, self.wheel_radius_right_mm, self.half_wheelbase_mm)

    def __post_init__(self) -> None:
        diff = abs(self.wheel_radius_left_mm - self.wheel_radius_right_mm)
        if diff > P.RADIUS_MAX_DIFF_MM:
            raise ValueError(
                f"wheel_radius_right_mm differs from wheel_radius_left_mm by {diff:.3f} mm, "
                f"more than {P.RADIUS_MAX_DIFF_MM} mm"
            )


class Noise(msgspec.Struct, **_STRUCT):
    """Random effects of the simulated world; units in this module's docstring."""

    sensor_noise: SensorUnits = 15.0
    ambient_offset_sd: SensorUnits = 40.0
    slip_sd: Fraction = 0.002
    slip_length_mm: Positive = 50.0
    slip_accel_gain: NonNeg = 0.005
    slip_turn_gain: NonNeg = 0.001
    encoder_glitch_rate: Fraction = 0.0
    placement_sd_mm: Annotated[float, msgspec.Meta(ge=0.0, le=50.0)] = 2.0
    placement_heading_sd_deg: Annotated[float, msgspec.Meta(ge=0.0, le=30.0)] = 1.0
    print_scale_sd: Annotated[float, msgspec.Meta(ge=0.0, le=0.05)] = 0.001
    ruler_sd_mm: Annotated[float, msgspec.Meta(ge=0.0, le=50.0)] = 1.0
    angle_gauge_sd_deg: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1
    motor_gain_sd: Annotated[float, msgspec.Meta(ge=0.0, le=0.1)] = 0.03


class Tracks(msgspec.Struct, **_STRUCT):
    """Printed track geometry, millimetres."""

    circuit_arc_radius_mm: Annotated[float, msgspec.Meta(ge=50.0, le=5000.0)] = 150.0
    straight_mm: Annotated[float, msgspec.Meta(ge=50.0, le=10000.0)] = 500.0
    square_side_mm: Annotated[float, msgspec.Meta(ge=50.0, le=10000.0)] = 500.0
    strip_length_mm: Annotated[float, msgspec.Meta(ge=50.0, le=10000.0)] = 500.0
    line_width_mm: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 19.0
    tick_width_mm: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 19.0
    tick_length_mm: Annotated[float, msgspec.Meta(gt=0.0, le=300.0)] = 120.0


class Pid(msgspec.Struct, **_STRUCT):
    """PID gains (all three required when the table is given); units in this module's docstring."""

    kp: NonNeg
    ki: NonNeg
    kd: NonNeg


class Motion(msgspec.Struct, **_STRUCT):
    """Firmware motion settings and the simulator's time steps."""

    speed_mm_s: Annotated[float, msgspec.Meta(gt=0.0, le=4000.0)] = 70.0
    turn_speed_mm_s: Annotated[float, msgspec.Meta(gt=0.0, le=4000.0)] = 40.0
    accel_limit_mm_s2: Positive = 200.0
    motor_time_constant_s: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.05
    control_period_ms: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 10
    physics_dt_ms: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 5.0
    telemetry_period_ms: Annotated[int, msgspec.Meta(ge=0, le=60000)] = 100
    umbmark_laps: Annotated[int, msgspec.Meta(ge=1, le=20)] = 2
    line_pid: Pid = Pid(kp=4.0, ki=0.5, kd=0.05)
    wheel_pid: Pid = Pid(kp=0.8, ki=8.0, kd=0.0)
    realtime: bool = False

    def __post_init__(self) -> None:
        ratio = self.control_period_ms / self.physics_dt_ms
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics_dt_ms = {self.physics_dt_ms} must divide "
                f"control_period_ms = {self.control_period_ms}"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return round(self.control_period_ms / self.physics_dt_ms)


class Sensors(msgspec.Struct, **_STRUCT):
    """Line-sensor geometry (ESTIMATES, mm) and tick detection (calibrated units 0..1000)."""

    spacing_mm: Annotated[
        tuple[Annotated[float, msgspec.Meta(ge=-60.0, le=60.0)], ...],
        msgspec.Meta(min_length=5, max_length=5),
    ] = (24.0, 9.5, 0.0, -9.5, -24.0)
    forward_offset_mm: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 38.0
    footprint_radius_mm: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 3.0
    threshold: SensorUnits = 500.0
    hysteresis: SensorUnits = 100.0

    def __post_init__(self) -> None:
        if any(a <= b for a, b in zip(self.spacing_mm, self.spacing_mm[1:], strict=False)):
            raise ValueError("spacing_mm must be strictly decreasing (DN1 leftmost, left positive)")
        if self.hysteresis > self.threshold:
            raise ValueError(f"hysteresis = {self.hysteresis} exceeds threshold {self.threshold}")
