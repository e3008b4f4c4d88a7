r"""How long a robot drives each run of its campaign: the procedures' lengths over their speeds.

The robot's own clock from ``Event(run_start)`` to ``Event(run_end)``, which results.json sums
as ``robot_time_s``; a robot that is what its parameters say (calibrated, or nominal) drives
exactly these distances. The motion is the firmware's (``firmware/odocal3pi/src/config.h``,
the simulator's ``FirmwareConfig``): set-points ramp at :math:`a` = 200 mm/s², on-the-spot
turns at :math:`w` = 40 mm/s of wheel speed with :math:`0.8a` of wheel acceleration, and a
robot is *at rest* after a stop when both wheels stay below 2 mm/s for three periods, which
takes :math:`t_s` = 0.16 s after the set-points reach zero (:attr:`Motion.settle_s`, the one
constant read off the simulator: 8 turns and 8 legs of a UMBmark lap give 0.155–0.16 s at 40,
70 and 120 mm/s).

Pieces (:math:`v` the run's speed, :math:`L` the half-wheelbase):

* a straight of :math:`d` from rest to rest, :math:`T(d, v, a) = d/v + v/a` (a triangle
  :math:`2\sqrt{d/a}` when :math:`d < v^2/a`);
* a turn on the spot by :math:`\varphi`: :math:`T(|\varphi| L, w, 0.8a)`, then :math:`t_s`;
* a line-followed run (strip, circuit) from a run-in :math:`r` before its first tick to its
  last tick :math:`P` further: the last tick fires when the axle is
  :math:`\ell = f + w_t/2` = 47.5 mm short of the tick's centre (sensors :math:`f` = 38 mm
  ahead, half the 19 mm tick), so :math:`(r - \ell + P)/v + v/2a`, then the ramp-down
  :math:`v/a` and :math:`t_s`. The circuit's :math:`P = 2S + \pi\sqrt{R^2 - f^2}`: the axle
  of a line follower whose sensors are :math:`f` ahead rides inside the arc;
* UMBmark: :math:`4n` legs :math:`T(S, v, a) + t_s` and :math:`4n` quarter turns;
* ``umbmark_target``: the same square, but leg 1 slows to 30 mm/s from 180 mm of progress
  (the start fix), and after the last turn the **search** drives at 30 mm/s until every sensor
  has crossed the target's last line (:func:`~odocal.schemas.station.sensor_crossings` from
  the UMBmark start), then stops;
* ``turn_around``: follows the line from where the circuit stopped to the line's end, 0.5 s
  more (the line-lost rule), ramps down, settles, turns 180°, settles;
* ``move``: its turn, straight and final turn, each followed by :math:`t_s`; the legs are what
  the coordinator plans (:func:`~odocal.coordinator.campaign.moves.plan_move`) from where the
  chain leaves the robot nominally (past the last tick by the ramp-down; beyond the target by
  the search's stop).

Against the simulator with nominal robots: linear 9.29 s predicted (9.24–9.38 measured), circuit
22.95 (22.89–22.99), one UMBmark lap 38.96 (38.91–39.05), ``umbmark_target`` of two laps 98.5
(98.4–98.9) at 70 mm/s, 136.9 (136.9–137.0) at 40, 83.6 (83.4–84.3) at 100; ``turn_around``
7.77 / 9.20 (7.70–7.81 / 9.09); a move of 180°, 435 mm, −180°: 14.25 (14.20–14.29). An
uncalibrated robot whose wheels are 1.6 % larger than it believes drives its straights that much
faster (the default simulated fleet: its baseline and calibration runs ≈ 1.5 % shorter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec

from odocal.coordinator.campaign import moves as M
from odocal.coordinator.campaign.plan import CampaignConfig, RunSpec, campaign_runs
from odocal.schemas.scenario_tables import Sensors
from odocal.schemas.serial_messages import TARGET_SLOW_FROM_MM, TARGET_SPEED_MM_S
from odocal.schemas.station import PoseTarget, sensor_crossings, sensor_offsets
from odocal.schemas.tracks import Circuit, LinearStrip


class Motion(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The firmware's motion constants (module docstring) and the robot's geometry."""

    accel_mm_s2: float = 200.0
    turn_speed_mm_s: float = 40.0
    #: wheel acceleration of a turn on the spot, as a fraction of ``accel_mm_s2``
    turn_accel_ratio: float = 0.8
    half_wheelbase_mm: float = 42.7
    settle_s: float = 0.16
    #: a line is lost after this long without it (circuit rule; ``turn_around``'s line end)
    line_lost_s: float = 0.5
    sensors: Sensors = Sensors()


#: The firmware's motion (``config.h``) and the default sensor bar.
FIRMWARE = Motion()


def trapezoid_s(d: float, v: float, a: float) -> float:
    """Rest to rest over ``d`` mm at cruise ``v`` mm/s, ramps at ``a`` mm/s² (module docstring)."""
    d = abs(d)
    if d <= 0.0:
        return 0.0
    if d < v * v / a:
        return 2.0 * math.sqrt(d / a)
    return d / v + v / a


@dataclass(frozen=True)
class Geometry:
    """What the drive times need of the printed tracks (the campaign's sizes)."""

    circuit: Circuit
    strip: LinearStrip
    approach_mm: float
    target: PoseTarget = PoseTarget()

    @classmethod
    def of(cls, cfg: CampaignConfig, arc_radius_mm: float = 150.0) -> Geometry:
        return cls(
            Circuit(straight_mm=cfg.circuit_straight_mm, arc_radius_mm=arc_radius_mm),
            LinearStrip(length_mm=cfg.strip_length_mm),
            float(cfg.station_approach_mm),
        )


class DriveTimes:
    """Each procedure's robot time (s) at one speed (module docstring)."""

    def __init__(self, cfg: CampaignConfig, motion: Motion = FIRMWARE, geometry=None) -> None:
        self.cfg = cfg
        self.m = motion
        self.g = geometry or Geometry.of(cfg)
        self.v = float(cfg.speed_mm_s)
        self.f = motion.sensors.forward_offset_mm
        self.lead = self.f + self.g.circuit.tick_width_mm / 2.0  # axle short of a firing tick

    # --- pieces ------------------------------------------------------------------------------
    def straight(self, d: float, v: float | None = None) -> float:
        return trapezoid_s(d, v or self.v, self.m.accel_mm_s2)

    def turn(self, deg: float) -> float:
        """A turn on the spot by ``deg``, settled."""
        if abs(deg) < 0.01:
            return 0.0
        m = self.m
        arc = math.radians(abs(deg)) * m.half_wheelbase_mm
        return trapezoid_s(arc, m.turn_speed_mm_s, m.turn_accel_ratio * m.accel_mm_s2) + m.settle_s

    def stop(self, v: float | None = None) -> float:
        """Ramp-down from ``v`` and settle."""
        return (v or self.v) / self.m.accel_mm_s2 + self.m.settle_s

    def line_run(self, run_in: float, path: float) -> float:
        """A line-followed run: from rest ``run_in`` before the first tick to the last tick."""
        v, a = self.v, self.m.accel_mm_s2
        return (run_in - self.lead + path) / v + v / (2 * a) + self.stop()

    # --- procedures --------------------------------------------------------------------------
    def linear(self) -> float:
        return self.line_run(self.g.strip.start_offset_mm, self.g.strip.length_mm)

    def circuit(self, run_in: float | None = None) -> float:
        c = self.g.circuit
        inside = math.sqrt(max(c.arc_radius_mm**2 - self.f**2, 0.0))
        r = c.start_offset_mm if run_in is None else run_in
        return self.line_run(r, 2 * c.straight_mm + math.pi * inside)

    def umbmark(self, laps: int | None = None, side: float | None = None) -> float:
        n = 4 * (laps or self.cfg.umbmark_laps)
        s = float(side or self.cfg.square_side_mm)
        return n * (self.straight(s) + self.m.settle_s + self.turn(90.0))

    def umbmark_target(self) -> float:
        """The square from S with the start fix's slow stretch and the search (docstring)."""
        side = float(self.cfg.square_side_mm)
        return self.umbmark() - self.straight(side) + self.slow_leg(side) + self.search()

    def slow_leg(self, side: float) -> float:
        """Leg 1 of ``umbmark_target``: ``v`` to 180 mm, then 30 mm/s to its end."""
        v, a = self.v, self.m.accel_mm_s2
        vs = min(float(TARGET_SPEED_MM_S), v)
        d1 = float(TARGET_SLOW_FROM_MM)
        t1 = v / a + (d1 - v * v / (2 * a)) / v  # from rest to the slow point at v
        slow = (v - vs) / a  # the cap's ramp down, distance (v² − vs²)/2a
        rest = side - d1 - (v * v - vs * vs) / (2 * a) - vs * vs / (2 * a)
        return t1 + slow + rest / vs + vs / a

    def search_travel(self) -> float:
        """Axle travel of the search from S until every sensor has crossed every line."""
        offsets = sensor_offsets(self.m.sensors)
        travel, _ = sensor_crossings(self.g.target, M.UMBMARK_START, offsets)
        return float(travel.max())

    def search(self) -> float:
        vs = min(float(TARGET_SPEED_MM_S), self.v)
        return self.straight(self.search_travel(), vs) + self.m.settle_s

    def turn_around(self, line_left: float) -> float:
        """``line_left``: line ahead of the axle to the line's end when it starts (mm)."""
        v, m = self.v, self.m
        travel = line_left - self.f + m.line_lost_s * v
        return travel / v + v / (2 * m.accel_mm_s2) + self.stop() + self.turn(180.0)

    def move(self, move: M.Move) -> float:
        st = self.straight(move.distance_mm) + self.m.settle_s if move.distance_mm else 0.0
        return self.turn(move.turn_deg) + st + self.turn(move.final_turn_deg)

    def attended(self, spec: RunSpec) -> float:
        """One run of the attended protocol."""
        return {"linear": self.linear, "circuit": self.circuit, "umbmark": self.umbmark}[
            spec.procedure
        ]()


class _Chain:
    """Where a hands-off robot stands along its chain (station frame x on its line, heading
    +x before a circuit), and each run's time from there."""

    def __init__(self, t: DriveTimes) -> None:
        self.t = t
        self.run_in = t.g.circuit.start_offset_mm  # placed at the circuit's ccw start
        self.rest = M.UMBMARK_START  # target frame, after a run on the square
        self.last_circuit = "ccw"

    def time(self, spec: RunSpec, next_procedure: str = "") -> float:
        """``spec``'s time from where the chain stands; a ``move`` leads to ``next_procedure``'s
        start (the UMBmark start, or the approach line before a circuit)."""
        t, g = self.t, self.t.g
        stop_mm = t.v * t.v / (2 * t.m.accel_mm_s2)
        if spec.procedure == "circuit":
            self.last_circuit = spec.direction
            self.rest = M.after_circuit(spec.direction, stop_mm, g.approach_mm,
                                        2 * g.circuit.arc_radius_mm)  # fmt: skip
            return t.circuit(self.run_in)
        if spec.procedure == "turn_around":
            # stopped past the last tick (sensors just over it), heading -x on its line,
            # whose end is the circuit's lead (after ccw) or S (after cw)
            end = g.circuit.lead_mm if self.last_circuit == "ccw" else g.approach_mm
            x_stop = t.lead - stop_mm
            line_end_x = -end + t.f - t.m.line_lost_s * t.v - stop_mm
            self.run_in = -line_end_x
            return t.turn_around(x_stop + end)
        if spec.procedure == "umbmark_target":
            vs = min(float(TARGET_SPEED_MM_S), t.v)
            self.rest = (t.search_travel() + vs * vs / (2 * t.m.accel_mm_s2), 0.0, 0.0)
            return t.umbmark_target()
        # a move: to the UMBmark start, or (before the post circuits) to the approach line
        goal = M.APPROACH_POSE if next_procedure == "circuit" else M.UMBMARK_START
        move = M.plan_move(self.rest, goal)
        self.rest = M.move_end(self.rest, move)
        if goal is M.APPROACH_POSE:
            self.run_in = self.rest[0] + g.approach_mm  # station x = -(x_t + a), heading +x
        return t.move(move)


def run_times(
    cfg: CampaignConfig, campaign_id: str = "plan", robot_id: str = "robot", motion=FIRMWARE
) -> list[tuple[RunSpec, float]]:
    """Every run of one robot's campaign with its predicted robot time (s), in order."""
    t = DriveTimes(cfg, motion)
    runs = campaign_runs(cfg, campaign_id, robot_id)
    if not cfg.hands_off:
        return [(s, t.attended(s)) for s in runs]
    chain = _Chain(t)
    following = [r.procedure for r in runs[1:]] + [""]
    return [(s, chain.time(s, nxt)) for s, nxt in zip(runs, following, strict=True)]
