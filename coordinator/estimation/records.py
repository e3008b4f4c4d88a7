r"""Run records the estimators consume, the noise model they assume, and what they return.

Everything here is a frozen :class:`msgspec.Struct`: pure data, no behaviour beyond small
derived properties. Units: millimetres, radians (the UMBmark measured heading is in degrees,
as a person reads it off an angle gauge), encoder counts (integers on the wire; floats are
allowed so that *expected* noise-free runs can be represented for the Cramér–Rao bound).

Frames and signs follow :mod:`odocal.schemas.kinematics` (θ counter-clockwise positive) and
:mod:`odocal.schemas.tracks`:

* circuit ``ccw`` turns left (heading change +α over the arc), ``cw`` turns right (−α);
* a UMBmark run's end pose is expressed in the square's track frame: origin at the start,
  x right, y up; ``ccw`` starts heading +x, ``cw`` heading +y; the error is the measured end
  pose minus the firmware's own final odometry pose (nominally the origin, facing the start
  heading), i.e. Borenstein's :math:`\epsilon = x_{abs} - x_{calc}`.

The noise model
---------------
:class:`NoiseModel` is the *stated* model every estimator, the synthetic generator and the
Cramér–Rao bound share. Per circuit run the robot crosses four ticks :math:`T_0..T_3` (T0
start, T1 straight→arc, T2 arc→straight, T3 end); at tick :math:`k` the detected position
along the line is off by :math:`\tau_k \sim N(0, \sigma_\tau^2)` and the robot's heading
relative to the line is :math:`\psi_k \sim N(0, \sigma_\psi^2)` (line-following oscillation).

The outer line sensors that see the ticks sit a = 26–40 mm *ahead* of the axle. At T0, T1
and T3 the axle is on a straight, settled on the line (T1: the sensors have just reached the
arc), so the heading there is the line's plus :math:`\psi_k`. At T2 the sensors leave the arc
while the axle is still in it: the heading change of the turn section T1→T2 is short of α by
a lag angle (≈ asin(a/ρ), 8 % of π at ρ = 150 mm) that the second straight T2→T3 makes up,
and its size depends on line-following dynamics. The model therefore uses only what is clean:

* first straight T0→T1: axle path :math:`s_0 = d\,\kappa + \tau_1 - \tau_0`, heading change
  :math:`\psi_1 - \psi_0`;
* turn + second straight T1→T3 (``turn`` + ``straight1`` counts): heading change
  :math:`\pm\alpha + \psi_3 - \psi_1`, exact because both ends lie on straights (its path
  length depends on the axle-path radius, unknown, and is not used; nor is the split at T2);

with :math:`\kappa = 1 + \bar\psi_w^2/2` the lengthening of a path that wiggles with RMS
heading :math:`\bar\psi_w`. Each wheel's ground travel is then :math:`d_{l,r} = s \mp L\,\Delta
\theta` plus slip, a random walk of variance ``line_slip_var_per_mm`` × |travel| per wheel,
and the encoder count between two ticks is the difference of two floors of the cumulative
count, i.e. a quantisation error :math:`-(f_b - f_a)` with :math:`f \sim U(0, 1)` (variance
1/12 per tick per wheel, treated as Gaussian by the estimators). The two spans share T1, so
their heading residuals are correlated (covariance :math:`-\sigma_\psi^2` plus T1's
quantisation).

A linear run is one straight of length ``strip_mm`` between two ticks (only the mean of the two
wheels' travels is used: the strip is driven with heading hold, so the wheel difference carries
no information).

A UMBmark run is driven by the firmware's nominal odometry (see
:mod:`odocal.coordinator.estimation.umbmark`); its noise is wheel slip on every side and turn
(variance per mm of wheel travel, ``slip_var_per_mm`` on sides and ``spot_turn_slip_var_per_mm`` on
the spot), an extra heading error ``spot_turn_heading_sd_rad`` per on-the-spot turn (scrub), and the
measurement: ``ruler_sd_mm`` per axis and ``angle_gauge_sd_rad``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy import stats

from odocal.coordinator.estimation.target_legs import TargetLegs, Triple
from odocal.schemas.params import STANDARD_COUNTS_PER_REV, RobotParams, datasheet

Direction = Literal["ccw", "cw"]
FloatArray = NDArray[np.float64]
PARAM_NAMES: tuple[str, str, str] = (
    "wheel_radius_left_mm",
    "wheel_radius_right_mm",
    "half_wheelbase_mm",
)

NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
PosLen = Annotated[float, msgspec.Meta(gt=0.0)]
Count = Annotated[int, msgspec.Meta(ge=0)]

_FROZEN = {"frozen": True, "kw_only": True, "forbid_unknown_fields": True}


def direction_sign(direction: Direction) -> float:
    """+1 for ``ccw`` (left turns), −1 for ``cw``."""
    if direction not in ("ccw", "cw"):
        raise ValueError(f"direction: expected 'ccw' or 'cw', got {direction!r}")
    return 1.0 if direction == "ccw" else -1.0


class SegmentCounts(msgspec.Struct, **_FROZEN):
    """Encoder counts of each wheel between two tick rising edges (``Segment`` message)."""

    left: float
    right: float


class CircuitRun(msgspec.Struct, **_FROZEN):
    """One run of the calibration circuit (straight, 180° arc, straight).

    Attributes
    ----------
    direction
        ``ccw`` (turn left) or ``cw`` (turn right).
    straight0, turn, straight1
        Encoder deltas of the three sections (T0→T1, T1→T2, T2→T3), counts, as the firmware
        reports them. Only ``straight0`` and the sum ``turn + straight1`` (:attr:`turn_span`)
        are clean measurements: the tick sensors lead the axle, so at T2 the robot is still
        turning (see the module docstring).
    counts_per_rev
        C, counts per wheel revolution of this robot.
    straight_mm
        Nominal straight length d between ticks, mm (500).
    turn_rad
        Nominal turn angle α (magnitude), rad (π).
    arc_radius_mm
        Nominal centreline radius of the arc, mm (150); informational (the estimators do not use
        the turn's path length, see :mod:`odocal.coordinator.estimation.joint`).
    run_id
        The run's id, carried into provenance.
    """

    direction: Direction
    straight0: SegmentCounts
    turn: SegmentCounts
    straight1: SegmentCounts
    counts_per_rev: PosLen = STANDARD_COUNTS_PER_REV
    straight_mm: PosLen = 500.0
    turn_rad: PosLen = math.pi
    arc_radius_mm: PosLen = 150.0
    run_id: str = ""

    @property
    def turn_span(self) -> SegmentCounts:
        """Counts from the turn's entry tick T1 to the last tick T3 (``turn + straight1``):
        heading change exactly ±``turn_rad``, both ends on straights."""
        return SegmentCounts(
            left=self.turn.left + self.straight1.left, right=self.turn.right + self.straight1.right
        )


class LinearRun(msgspec.Struct, **_FROZEN):
    r"""One linear test: the robot drives across two ticks ``strip_mm`` apart.

    Either the encoder deltas (``counts``) or the firmware's reported distance is given. The
    firmware reports :math:`D = \pi (R^{nom}_l \Delta e_l + R^{nom}_r \Delta e_r)/C`, its own
    odometric forward distance (the seed's :math:`D = 2\pi R N` with N the wheels' mean count
    when the nominal radii are equal), so the mean count is recovered as
    :math:`N = D\,C / (\pi (R^{nom}_l + R^{nom}_r))`.

    Attributes
    ----------
    nominal
        The parameters in force on the robot during the run.
    counts
        Encoder deltas between the two tick rising edges, or ``None``.
    reported_distance_mm
        D, mm, or ``None`` (one of ``counts``/``reported_distance_mm`` is required).
    strip_mm
        True tick-to-tick distance, mm (500).
    """

    nominal: RobotParams
    counts: SegmentCounts | None = None
    reported_distance_mm: float | None = None
    strip_mm: PosLen = 500.0
    run_id: str = ""

    def __post_init__(self) -> None:
        if self.counts is None and self.reported_distance_mm is None:
            raise ValueError("LinearRun: give counts or reported_distance_mm")

    @property
    def mean_counts(self) -> float:
        """N, the mean of the two wheels' counts."""
        if self.counts is not None:
            return 0.5 * (self.counts.left + self.counts.right)
        n = self.nominal
        return (
            float(self.reported_distance_mm)  # type: ignore[arg-type]
            * n.counts_per_rev
            / (math.pi * (n.wheel_radius_left_mm + n.wheel_radius_right_mm))
        )

    @property
    def error_mm(self) -> float:
        """The seed's linear error: reported (or nominal-odometry) distance minus ``strip_mm``."""
        if self.reported_distance_mm is not None:
            return float(self.reported_distance_mm) - self.strip_mm
        n, c = self.nominal, self.counts
        assert c is not None
        d = math.pi * (n.wheel_radius_left_mm * c.left + n.wheel_radius_right_mm * c.right)
        return d / n.counts_per_rev - self.strip_mm


class UmbmarkRun(msgspec.Struct, **_FROZEN):
    r"""One UMBmark run and its measured end pose.

    Frame: the square's track frame (:mod:`odocal.schemas.tracks`), origin at the start,
    ``ccw`` starting heading +x, ``cw`` heading +y. (A bus ``Measurement`` is in the run frame,
    x along the start heading: for ``cw`` rotate by +90°, :math:`(X, Y) = (-y, x)`.)

    Attributes
    ----------
    direction
        ``ccw`` (start heading +x, left turns) or ``cw`` (start heading +y, right turns).
    nominal
        The parameters in force on the robot (the firmware drives by them).
    x_mm, y_mm
        Measured end position minus the start, mm.
    theta_deg
        Measured end heading minus the start heading, degrees, CCW positive.
    laps
        Laps of the square (the seed: 2).
    side_mm
        Side of the square, mm (the seed: 500).
    final_turn
        Whether the firmware turns at the last corner too (ends facing the start heading, as
        :meth:`odocal.schemas.tracks.UMBmarkSquare.sections` says: 4 turns per lap).
    odometry_x_mm, odometry_y_mm, odometry_theta_deg
        The firmware's own final odometry pose relative to the start, same frame (the
        ``Result`` message's pose, rotated for ``cw``), or ``None`` for the nominal end pose
        (the origin, facing the start heading, or ∓90° without the final turn). The error the
        estimators use is measured − odometry (Borenstein's :math:`x_{abs} - x_{calc}`).
    source
        Who measured the end pose: ``operator`` (a ruler and an angle gauge: the
        :class:`NoiseModel`'s ``ruler_sd_mm``, ``angle_gauge_sd_rad``), ``simulator``, or
        ``line_target`` (the robot's own pose fixes,
        :mod:`odocal.coordinator.estimation.line_target`).
    covariance
        The measurement's own covariance of (``x_mm``, ``y_mm``, ``theta_deg``), same frame
        (mm², mm·°, °²), or ``None`` for the ruler model.
    legs
        A ``line_target`` run's partial legs (run frame,
        :mod:`odocal.coordinator.estimation.target_legs`): the joint estimator re-evaluates
        the measured error at its dimensions instead of using ``x_mm``, ``y_mm``,
        ``theta_deg`` (those are at the measuring drive's scales).
    """

    direction: Direction
    nominal: RobotParams
    x_mm: float
    y_mm: float
    theta_deg: float
    laps: Annotated[int, msgspec.Meta(ge=1, le=20)] = 2
    side_mm: PosLen = 500.0
    final_turn: bool = True
    odometry_x_mm: float | None = None
    odometry_y_mm: float | None = None
    odometry_theta_deg: float | None = None
    run_id: str = ""
    source: Literal["operator", "simulator", "line_target"] = "operator"
    covariance: tuple[Triple, Triple, Triple] | None = None
    legs: TargetLegs | None = None

    @property
    def error_covariance(self) -> FloatArray | None:
        """The measurement's covariance in the units of :attr:`error` (mm, mm, rad), or None."""
        if self.covariance is None:
            return None
        d = np.diag([1.0, 1.0, math.pi / 180.0])
        return d @ np.asarray(self.covariance, dtype=float) @ d

    @property
    def nominal_end_heading_rad(self) -> float:
        """Nominal end heading relative to the start: ±(π/2)·(number of turns)."""
        turns = 4 * self.laps - (0 if self.final_turn else 1)
        return direction_sign(self.direction) * (math.pi / 2) * turns

    @property
    def error(self) -> tuple[float, float, float]:
        """(x_mm, y_mm, theta_rad): measured minus odometry end pose, heading wrapped."""
        ox = self.odometry_x_mm or 0.0
        oy = self.odometry_y_mm or 0.0
        oth = (
            math.radians(self.odometry_theta_deg)
            if self.odometry_theta_deg is not None
            else self.nominal_end_heading_rad
        )
        dth = math.remainder(math.radians(self.theta_deg) - oth, 2 * math.pi)
        return (self.x_mm - ox, self.y_mm - oy, dth)


class RobotRuns(msgspec.Struct, **_FROZEN):
    """The runs one robot drove (circuits, linear tests, UMBmark runs): an estimator's input."""

    circuits: tuple[CircuitRun, ...] = ()
    linears: tuple[LinearRun, ...] = ()
    umbmarks: tuple[UmbmarkRun, ...] = ()


class NoiseModel(msgspec.Struct, **_FROZEN):
    """The stated noise model (see the module docstring).

    Defaults: the circuit and linear terms are fitted to 10,000 circuit and 10,000 linear runs
    of simulated robots with known truth under the simulator's default scenario
    (``odocal.simswarm``, arc radius 150 mm; ``notes/readme-estimators.md`` says how); the
    UMBmark terms are this project's estimates (the simulator's UMBmark scatter is
    0.75–1.15× what they give).

    Attributes
    ----------
    tick_sd_mm
        σ_τ, position error of one tick rising-edge detection along the line (0.2 mm; sampling
        at 100 Hz alone gives 0.7/√12 = 0.2 mm at 70 mm/s).
    heading_sd_rad
        σ_ψ, heading relative to the line at a tick (0.03°: the simulated robot is settled on
        the line at the ticks; the heading residuals are dominated by slip).
    wiggle_rms_rad
        RMS heading oscillation while line following (0.67°); lengthens paths by 1 + ψ²/2.
    slip_var_per_mm
        Wheel slip variance per mm of a wheel's travel while driving with heading hold
        (UMBmark sides), mm²/mm (2e-4: the simulator's default 0.002 slip sd redrawn every
        50 mm gives 0.002² × 50).
    line_slip_var_per_mm
        The same while line following (circuit, linear test): 3.8e-4, the simulator's slip
        plus its yaw-rate and acceleration terms excited by the steering.
    spot_turn_slip_var_per_mm
        The same on on-the-spot turns (5e-4).
    spot_turn_heading_sd_rad
        Extra heading error (scrub) per on-the-spot turn, not seen by the encoders (0.3°).
    quantised
        Encoder counts are integers (adds 1/12 count² per tick per wheel).
    ruler_sd_mm
        UMBmark end-position measurement error per axis (1 mm).
    angle_gauge_sd_rad
        UMBmark end-heading measurement error (0.1°).
    """

    tick_sd_mm: NonNeg = 0.2
    heading_sd_rad: NonNeg = math.radians(0.03)
    wiggle_rms_rad: NonNeg = math.radians(0.67)
    slip_var_per_mm: NonNeg = 2e-4
    line_slip_var_per_mm: NonNeg = 3.8e-4
    spot_turn_slip_var_per_mm: NonNeg = 5e-4
    spot_turn_heading_sd_rad: NonNeg = math.radians(0.3)
    quantised: bool = True
    ruler_sd_mm: NonNeg = 1.0
    angle_gauge_sd_rad: NonNeg = math.radians(0.1)

    @property
    def path_factor(self) -> float:
        """κ = 1 + ψ_w²/2: true path length of a line-followed straight over its printed d."""
        return 1.0 + 0.5 * self.wiggle_rms_rad**2

    @property
    def quantisation_var(self) -> float:
        """Variance of one cumulative count's fractional part, counts² (1/12 or 0)."""
        return 1.0 / 12.0 if self.quantised else 0.0


class CircuitTrack(msgspec.Struct, **_FROZEN):
    """Nominal geometry of the calibration circuit (mm, rad)."""

    straight_mm: PosLen = 500.0
    turn_rad: PosLen = math.pi
    arc_radius_mm: PosLen = 150.0


class CampaignDesign(msgspec.Struct, **_FROZEN):
    """What a campaign runs per robot; the defaults are the seed's campaign.

    10 circuit runs (5 per direction), 10 linear runs, 10 UMBmark runs (5 CW + 5 CCW, 2 laps
    of a 500 mm square).
    """

    circuit: CircuitTrack = CircuitTrack()
    circuit_ccw: Count = 5
    circuit_cw: Count = 5
    linear_runs: Count = 10
    strip_mm: PosLen = 500.0
    umbmark_ccw: Count = 5
    umbmark_cw: Count = 5
    umbmark_laps: Annotated[int, msgspec.Meta(ge=1, le=20)] = 2
    umbmark_side_mm: PosLen = 500.0


def default_nominal(counts_per_rev: float = STANDARD_COUNTS_PER_REV) -> RobotParams:
    """The datasheet parameters (what firmware runs before calibration)."""
    return datasheet(counts_per_rev)


class DimensionEstimate(msgspec.Struct, **_FROZEN):
    """An estimator's answer for one robot: (R_l, R_r, L) with uncertainty.

    Attributes
    ----------
    estimator
        ``seed``, ``umbmark`` or ``joint``.
    values
        (R_l, R_r, L), mm.
    se
        Standard errors, mm.
    ci95
        95 % confidence intervals, mm (t-distribution with ``dof`` degrees of freedom, normal
        when ``dof`` is infinite).
    cov
        3 × 3 covariance, mm².
    n_runs
        Runs used.
    dof
        Degrees of freedom of the intervals (``inf`` for model-based covariances).
    info
        Estimator-specific diagnostics (chi², scale factors, UMBmark factors, ...).
    run_ids
        The runs used.
    """

    estimator: str
    values: tuple[float, float, float]
    se: tuple[float, float, float]
    ci95: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    cov: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    n_runs: int
    dof: float = math.inf
    info: dict[str, float] = {}
    run_ids: tuple[str, ...] = ()

    def as_results(self) -> dict[str, dict[str, object]]:
        """``{"wheel_radius_left_mm": {"value", "se", "ci95"}, ...}`` (results.json shape)."""
        return {
            name: {"value": v, "se": s, "ci95": list(ci)}
            for name, v, s, ci in zip(PARAM_NAMES, self.values, self.se, self.ci95, strict=True)
        }

    def covers(self, truth: tuple[float, float, float]) -> tuple[bool, bool, bool]:
        """Whether each 95 % interval contains the corresponding true value."""
        return tuple(lo <= t <= hi for (lo, hi), t in zip(self.ci95, truth, strict=True))  # type: ignore[return-value]


def _quantile_975(nu: float) -> float:
    """The two-sided 95 % quantile with ν degrees of freedom (module doc of make_estimate)."""
    if math.isinf(nu) and nu > 0:
        return float(stats.norm.ppf(0.975))
    if not nu > 0:  # NaN or non-positive: no interval
        return math.nan
    return float(stats.t.ppf(0.975, nu))


def satterthwaite_dof(variances: object, dofs: object) -> float:
    r"""Welch–Satterthwaite degrees of freedom of a sum of independent variance estimates,
    :math:`\nu = (\sum_k v_k)^2 / \sum_k (v_k^2/\nu_k)` (a term with ν_k = ∞ is known and
    adds nothing to the denominator); ∞ when every term is known, NaN when the sum is 0."""
    v = np.asarray(variances, dtype=float).ravel()
    nu = np.asarray(dofs, dtype=float).ravel()
    total = float(v.sum())
    if not total > 0:
        return math.nan
    finite = np.isfinite(nu)
    denom = float(np.sum(v[finite] ** 2 / nu[finite]))
    return math.inf if denom == 0 else total**2 / denom


def make_estimate(
    estimator: str,
    values: object,
    cov: object,
    n_runs: int,
    *,
    dof: float = math.inf,
    info: dict[str, float] | None = None,
    run_ids: tuple[str, ...] = (),
    ci_dof: tuple[float, float, float] | None = None,
) -> DimensionEstimate:
    r"""Build a :class:`DimensionEstimate` from values and a covariance.

    Intervals are :math:`\hat p_j \pm t_{0.975,\nu}\,\mathrm{se}_j` with ν = ``dof``, or per
    parameter ν from ``ci_dof``: Student's t wherever ν is finite (t_{0.975} = 2.26 at ν = 9,
    the seed's ten runs, against the normal 1.96), the normal quantile only for ν = ∞, and
    no interval (NaN) when ν is NaN or not positive (a standard error without degrees of
    freedom, e.g. from one run).
    """
    v = np.asarray(values, dtype=float).reshape(3)
    c = np.asarray(cov, dtype=float).reshape(3, 3)
    se = np.sqrt(np.clip(np.diag(c), 0.0, None))
    nus = ci_dof if ci_dof is not None else (dof, dof, dof)
    q = [_quantile_975(nu) for nu in nus]
    ci = tuple((float(v[j] - q[j] * se[j]), float(v[j] + q[j] * se[j])) for j in range(3))
    return DimensionEstimate(
        estimator=estimator,
        values=tuple(float(x) for x in v),  # type: ignore[arg-type]
        se=tuple(float(x) for x in se),  # type: ignore[arg-type]
        ci95=ci,  # type: ignore[arg-type]
        cov=tuple(tuple(float(x) for x in row) for row in c),  # type: ignore[arg-type]
        n_runs=int(n_runs),
        dof=float(dof),
        info=dict(info or {}),
        run_ids=tuple(run_ids),
    )
