r"""Where a hands-off robot stands between runs, how it gets to the next start, and whether the
pose target can catch its UMBmark.

Poses here are axle poses ``(x, y, θ)`` (mm, mm, rad) in the **target frame** of
:mod:`odocal.schemas.station` (origin S, x towards the target, y to the left), unless named
otherwise. The station frame (the circuit's) maps to it by

.. math:: x_t = -(x_s + a), \quad y_t = -y_s, \quad \theta_t = \theta_s - \pi

with a the approach (T0 to S).

A ``move`` is three legs on odometry (:class:`Move`): a turn on the spot to face the goal
point, a straight leg to it, a final turn to the goal heading. From a rest pose
:math:`(x, y, \theta)` to a goal :math:`(x_g, y_g, \theta_g)`:

.. math::

    \beta = \operatorname{atan2}(y_g - y, x_g - x), \quad
    \text{turn} = \operatorname{wrap}(\beta - \theta), \quad
    d = \lVert (x_g - x, y_g - y) \rVert, \quad
    \text{final} = \operatorname{wrap}(\theta_g - \beta).

Below :data:`MIN_LEG_MM` of distance the straight leg is dropped and one turn does it all.
The robot drives it on the parameters in force, so it lands within a few per cent of the goal:
enough, because the next run needs a start only inside the target's capture range (the pose
fix measures where it really starts).

Capture (:func:`capture_check`): a UMBmark started at :data:`UMBMARK_START` with classic
error ε begins its search at :math:`\text{start} \oplus \varepsilon`; the target catches it when
every sensor meets every line ahead, inside the lines' span and within the search's travel, and
none drives onto the approach line first (:class:`Capture`, the exact geometry of
:func:`~odocal.schemas.station.sensor_crossings`). The design's guarantee (|x|, |y| ≤ 200 mm,
|θ| ≤ 15°, :mod:`odocal.schemas.station`) is inside it but for the approach line's end:
an uncalibrated 3pi+ on two laps returns up to ≈ 25° off (the seed's robots in simulation),
which the geometry still catches when the robot returns near the axis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from odocal.coordinator.estimation.pose_fix import MAX_HEADING_RAD
from odocal.schemas import bus
from odocal.schemas.scenario_tables import Sensors
from odocal.schemas.serial_messages import SEARCH_MAX_MM
from odocal.schemas.station import PoseTarget, sensor_crossings, sensor_offsets

#: Where the host sends a robot before an ``umbmark_target``: S itself (target frame). Its
#: sensors, 38 mm ahead, are then clear of the approach line's end at S, and the start fix's slow
#: stretch is the contract's (40 mm at 30 mm/s before the first edge, ``serial_messages``).
UMBMARK_START = (0.0, 0.0, 0.0)
#: Where the host sends a robot before the post circuits: on the approach line, heading +x of
#: the station (target frame; station (−280, 0, 0) with the default approach).
APPROACH_POSE = (-20.0, 0.0, math.pi)
#: A straight leg shorter than this is not driven (mm).
MIN_LEG_MM = 5.0
#: Longest straight leg a ``move`` may have (the bus contract's bound, mm).
MAX_LEG_MM = 5000
#: Overrun past the last tick assumed when a circuit result does not say (mm).
NOMINAL_OVERRUN_MM = 30.0
#: Where the axle is when a tick fires: behind the tick's centre by the sensors' forward offset
#: (38 mm, the default scenario's and the 3pi+'s) plus half the tick's width (9.5 mm).
TICK_LEAD_MM = 47.5


@dataclass(frozen=True)
class Capture:
    """What the pose target catches (see :func:`capture_problem`): its design geometry, the
    sensors' offsets (forward, lateral; mm), the search's travel, a margin inside the lines'
    span and the largest heading error sent."""

    target: PoseTarget = PoseTarget()
    offsets: tuple[tuple[float, float], ...] = tuple(
        (float(f), float(y)) for f, y in sensor_offsets(Sensors())
    )
    search_mm: float = float(SEARCH_MAX_MM)
    margin_mm: float = 10.0
    #: the pose fix's own range less 3° (a move's landing, the runs' spread, the prediction)
    max_heading_deg: float = math.degrees(MAX_HEADING_RAD) - 3.0
    #: the approach line's ink up to S (target frame x ≤ 0): half its width plus a sensor's
    #: footprint and a margin, mm
    approach_band_mm: float = 9.5 + 3.0 + 3.0

    def problem(self, start: Sequence[float]) -> str:
        r"""Why a search from ``start`` (target frame: x mm, y mm, θ **degrees**) would not be
        caught, or ``""``. Caught: every sensor meets every line's leading edge ahead of it
        (:func:`~odocal.schemas.station.sensor_crossings`: travel > 0 to the first), inside the
        line's span less the margin (:math:`|y| \le H - m` there), the last within the
        search's travel, and :math:`|\theta|` at most ``max_heading_deg``."""
        x, y, th = (float(v) for v in start)
        if abs(th) > self.max_heading_deg:
            return f"θ {th:+.1f}° (at most ±{self.max_heading_deg:.0f}° sent)"
        travel, ys = sensor_crossings(self.target, (x, y, math.radians(th)), self.offsets)
        out = []
        if travel.min() <= 0.0:
            out.append(f"x {x:+.0f} mm: a sensor already past the first line")
        if travel.max() > self.search_mm:
            out.append(f"the last line {travel.max():.0f} mm away (search {self.search_mm:.0f})")
        out += self._onto_the_approach((x, y, math.radians(th)))
        reach = float(np.abs(ys).max())
        if reach > self.target.half_span_mm - self.margin_mm:
            span = self.target.half_span_mm
            out.append(f"y {y:+.0f} mm, θ {th:+.1f}°: a sensor {reach:.0f} mm off the axis "
                       f"(lines span ±{span:.0f})")  # fmt: skip
        return "; ".join(out)

    def _onto_the_approach(self, pose: tuple[float, float, float]) -> list[str]:
        """A sensor that starts the search beside the approach line (x < 0) and drives onto
        it: a rising edge before the target, which the fix would take for line 0."""
        x, y, th = pose
        c, s, h = math.cos(th), math.sin(th), self.approach_band_mm
        out = []
        for j, (f, lat) in enumerate(self.offsets):
            xs, ys = x + c * f - s * lat, y + s * f + c * lat
            if xs >= 0.0 or abs(ys) <= h:
                continue
            y0 = ys - xs * math.tan(th)  # where its path reaches x = 0
            if ys * y0 <= 0.0 or min(abs(ys), abs(y0)) <= h:
                out.append(f"sensor DN{j + 1} drives onto the approach line before the target")
        return out[:1]


CAPTURE = Capture()


@dataclass(frozen=True)
class Move:
    """The three legs of a ``move`` run: degrees CCW positive, millimetres forward."""

    turn_deg: float
    distance_mm: int
    final_turn_deg: float

    @property
    def needed(self) -> bool:
        """Anything to drive at all (a zero part is skipped by the robot)."""
        return bool(self.distance_mm) or abs(self.turn_deg) + abs(self.final_turn_deg) >= 0.01


def wrap_deg(a: float) -> float:
    """An angle in degrees wrapped to (−180, 180]."""
    w = math.fmod(a, 360.0)
    if w <= -180.0:
        w += 360.0
    elif w > 180.0:
        w -= 360.0
    return w


@dataclass(frozen=True)
class DriveScale:
    r"""How a robot's true motion differs from its odometry (from an estimate of its dimensions
    and the set in force): ``turn`` the true over the odometric rotation of a turn on the spot,
    :math:`k = \frac{(R_l + R_r)/2L}{(R_l' + R_r')/2L'}`; ``stretch`` the true over the odometric
    length of a straight, :math:`(a_l + a_r)/2` with :math:`a = R/R'`; ``curvature`` the true
    rotation per true mm of a straight under heading hold, :math:`(a_r - a_l)/(L(a_l + a_r))`
    (rad/mm). The identity when the robot is calibrated."""

    turn: float = 1.0
    stretch: float = 1.0
    curvature: float = 0.0

    @classmethod
    def of(cls, true_dims: Sequence[float], in_force: Sequence[float]) -> DriveScale:
        """From ``(R_l, R_r, L)`` estimated and in force."""
        rl, rr, lb = (float(v) for v in true_dims)
        pl, pr, pb = (float(v) for v in in_force)
        al, ar = rl / pl, rr / pr
        turn = ((rl + rr) / (2 * lb)) / ((pl + pr) / (2 * pb))
        return cls(turn, 0.5 * (al + ar), (ar - al) / (lb * (al + ar)))


def _commanded(true_deg: float, k: float) -> tuple[float, float]:
    """The commanded turn (within ±180°) for a true turn of ``true_deg`` (or its other way
    round), and the true rotation it misses."""
    best = None
    for want in (true_deg, true_deg - 360.0 if true_deg > 0 else true_deg + 360.0):
        cmd = max(-180.0, min(180.0, want / k))
        miss = want - k * cmd
        if best is None or abs(miss) < abs(best[1]):
            best = (cmd, miss)
    return best


def plan_move(
    rest: Sequence[float], goal: Sequence[float], scale: DriveScale | None = None
) -> Move:
    r"""The :class:`Move` from ``rest`` to ``goal`` (see the module docstring; centidegrees and
    whole millimetres, as the robot takes them).

    With ``scale`` (the robot's :class:`DriveScale`) the legs are commanded so that the *true*
    motion lands on the goal: the straight is an arc of true rotation
    :math:`\Delta\psi = \kappa s` whose chord :math:`s\,\mathrm{sinc}(\Delta\psi/2)` is the
    distance, so the first turn aims :math:`\Delta\psi/2` short of the bearing; each turn is
    divided by k; what a turn cannot reach within ±180° is carried into the final one.
    """
    sc = scale or DriveScale()
    x, y, th = (float(v) for v in rest)
    gx, gy, gth = (float(v) for v in goal)
    d = math.hypot(gx - x, gy - y)
    if d < MIN_LEG_MM:
        cmd, _ = _commanded(wrap_deg(math.degrees(gth - th)), sc.turn)
        return Move(0.0, 0, round(cmd, 2))
    beta = math.atan2(gy - y, gx - x)
    arc = d
    for _ in range(3):  # s = d / sinc(κ s / 2), a fixed point reached in a few steps
        half = 0.5 * sc.curvature * arc
        arc = d * half / math.sin(half) if abs(half) > 1e-9 else d
    half = 0.5 * sc.curvature * arc
    turn, miss = _commanded(wrap_deg(math.degrees(beta - half - th)), sc.turn)
    final, _ = _commanded(wrap_deg(math.degrees(gth - beta - half) + miss), sc.turn)
    return Move(round(turn, 2), min(MAX_LEG_MM, round(arc / sc.stretch)), round(final, 2))


def move_end(
    start: Sequence[float], move: Move, scale: DriveScale | None = None
) -> tuple[float, float, float]:
    """Where ``move`` takes a robot from ``start``: exactly, or (``scale``) as a robot with that
    :class:`DriveScale` drives it (turns × k, the straight an arc of ``stretch`` × its length
    turning by ``curvature``)."""
    sc = scale or DriveScale()
    x, y, th = (float(v) for v in start)
    th += sc.turn * math.radians(move.turn_deg)
    s = move.distance_mm * sc.stretch
    dpsi = sc.curvature * s
    chord = s * (math.sin(dpsi / 2) / (dpsi / 2) if abs(dpsi) > 1e-12 else 1.0)
    x, y = x + chord * math.cos(th + dpsi / 2), y + chord * math.sin(th + dpsi / 2)
    th += dpsi + sc.turn * math.radians(move.final_turn_deg)
    return x, y, math.atan2(math.sin(th), math.cos(th))


def station_to_target(pose: Sequence[float], approach_mm: float) -> tuple[float, float, float]:
    """A station-frame pose in the target frame (module docstring)."""
    x, y, th = (float(v) for v in pose)
    t = th - math.pi
    return -(x + approach_mm), -y, math.atan2(math.sin(t), math.cos(t))


def overrun_mm(result: bus.RunResult) -> float | None:
    """How far the robot drove past the circuit's last tick (odometry on the parameters in
    force: the mean of both wheels' counts since the tick), or ``None`` if the result lacks
    the ticks, the final counts or the parameters."""
    p = result.params
    if not result.ticks or result.counts_end_left is None or result.counts_end_right is None:
        return None
    if p is None:
        return None
    last = result.ticks[-1]
    dl = (result.counts_end_left - last.counts_left) * p.wheel_radius_left_mm
    dr = (result.counts_end_right - last.counts_right) * p.wheel_radius_right_mm
    return math.pi * (dl + dr) / p.counts_per_rev


def after_circuit(
    direction: str, overrun: float | None, approach_mm: float, circuit_y_mm: float
) -> tuple[float, float, float]:
    """Where a circuit leaves the robot (target frame): past its last tick, heading −x of the
    station — past T0 on straight 1 (``cw``) or past T3 on straight 2 at ``circuit_y_mm``
    (``ccw``). The sensors fire the tick :data:`TICK_LEAD_MM` ahead of the axle; a few
    millimetres either way do not matter (a ``move`` only has to land inside the capture
    range)."""
    run = NOMINAL_OVERRUN_MM if overrun is None else max(0.0, overrun)
    y = 0.0 if direction == "cw" else circuit_y_mm
    return station_to_target((TICK_LEAD_MM - run, y, math.pi), approach_mm)


@dataclass(frozen=True)
class CaptureCheck:
    """Whether the pose target can catch a robot's UMBmarks, from a prediction.

    ``predicted``: direction → the classic end error ε (x mm, y mm, θ degrees) predicted for
    the parameters in force; ``search_start``: where that leaves the robot (target frame,
    x mm, y mm, θ degrees); ``reason``: why not, ``""`` when every direction is caught.
    """

    predicted: Mapping[str, tuple[float, float, float]]
    search_start: Mapping[str, tuple[float, float, float]]
    reason: str

    @property
    def measurable(self) -> bool:
        return not self.reason

    def as_dict(self) -> dict:
        return {
            "measurable": self.measurable,
            "reason": self.reason,
            "predicted_error": {d: list(v) for d, v in self.predicted.items()},
            "predicted_search_start": {d: list(v) for d, v in self.search_start.items()},
            "capture": {"search_mm": CAPTURE.search_mm, "margin_mm": CAPTURE.margin_mm,
                        "max_heading_deg": CAPTURE.max_heading_deg,
                        "half_span_mm": CAPTURE.target.half_span_mm},
            "start": list(UMBMARK_START[:2]) + [math.degrees(UMBMARK_START[2])],
        }  # fmt: skip


def capture_check(
    predicted: Mapping[str, Sequence[float]],
    start: Sequence[float] = UMBMARK_START,
    capture: Capture = CAPTURE,
) -> CaptureCheck:
    r"""Compose each direction's predicted ε with ``start`` and ask ``capture`` about it.

    The search starts at :math:`s \oplus \varepsilon`:
    :math:`x = s_x + \varepsilon_x\cos s_\theta - \varepsilon_y\sin s_\theta`, likewise y, and
    :math:`\theta = s_\theta + \varepsilon_\theta`.
    """
    sx, sy, sth = (float(v) for v in start)
    ends: dict[str, tuple[float, float, float]] = {}
    bad = []
    for d, eps in predicted.items():
        ex, ey, eth = (float(v) for v in eps)
        x = sx + ex * math.cos(sth) - ey * math.sin(sth)
        y = sy + ex * math.sin(sth) + ey * math.cos(sth)
        ends[d] = (x, y, wrap_deg(math.degrees(sth) + eth))
        problem = capture.problem(ends[d])
        if problem:
            bad.append(f"{d.upper()}: {problem}")
    reason = ""
    if bad:
        reason = (
            "not measurable hands-off: the pose target would not catch the predicted search "
            f"start; {'; '.join(bad)}"
        )
    return CaptureCheck({d: tuple(float(v) for v in e) for d, e in predicted.items()}, ends, reason)
