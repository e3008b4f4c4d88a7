r"""The firmware's transition procedures between runs on the station: ``turn_around`` and ``move``.

A mixin of :class:`odocal.simswarm.firmware.Firmware`, beside
:class:`~odocal.simswarm.procedures.Procedures` (whose run lifecycle, turns and settling it
uses). Both procedures end with the robot at rest after an on-the-spot turn, ``Result`` ok with
the odometry pose relative to the run's start, then ``Event(run_end)``; neither sends a tick
``Event``, a ``Segment`` or a ``Crossing``.

Turn around (``Run.procedure`` 4)
---------------------------------
Line following at the run's speed with the circuit's line follower (the ticks it crosses are
not reported). The line is **seen** at a sample when an inner sensor (DN2..DN4) reads above
:attr:`~odocal.simswarm.firmware.FirmwareConfig.line_seen`, the line follower's own rule:

* not seen at the run's first sample: abort ``line_lost`` at once (the robot has not moved);
* not seen for :attr:`~odocal.simswarm.firmware.FirmwareConfig.line_lost_ms` (the condition on
  which a circuit aborts ``line_lost``): **the line's end**. The robot holds the odometric
  heading :math:`\psi_e` it had then (heading hold along that line), ramps down at the
  acceleration limit, stops, settles, turns on the spot to :math:`\psi_e \pm \pi` (``+`` ccw:
  to the left, ``-`` cw), settles and finishes;
* more than ``size_mm`` of travel (the odometry's :math:`\sum |s|` since the start) before the
  end: abort ``line_end_not_found``.

With the default firmware (70 mm/s, 200 mm/s², 500 ms, sensors 38 mm ahead of the axle) the
axle stops :math:`\approx -38 + 35 + 12 \approx 9` mm past the line's end and turns there: its
sensors are back over the line, 29 mm from its end.

Move (a ``Move`` message; ``Result.procedure`` 5)
-------------------------------------------------
Odometry only, in the frame of the move's start (the odometry is zeroed there): turn on the spot
to :math:`\psi_1 = ` ``turn_cdeg``, settle; drive the leg from the start point along
:math:`\psi_1` for ``distance_mm`` under heading hold with a UMBmark leg's trapezoid at
``speed_mm_s`` (cross-track error measured from the line through the start point), settle; turn
to :math:`\psi_1 + ` ``final_turn_cdeg``, settle; finish. A zero part is skipped (a move of
nothing finishes at once). Headings are absolute targets in the move's frame, as a UMBmark's
corners are, so a turn's small error is taken out by the next part rather than carried.
"""

from __future__ import annotations

import math

from odocal.schemas import serial_protocol as sp
from odocal.simswarm.procedures import (
    CHECK_LEG,
    CHECK_NONE,
    STEER_HEADING,
    STEER_LINE,
    STEER_NONE,
    V_CRUISE,
    V_LEG,
)

#: Nominal half wheelbase and turn speed the expected duration is reckoned with (as UMBmark's).
_L_MM, _TURN_MM_S = 42.7, 40.0


class Transitions:
    """Mixin of :class:`~odocal.simswarm.firmware.Firmware`: ``turn_around`` and ``move``."""

    def _start_transition(self, i: int) -> float:
        """Set up the run of robot ``i`` (``turn_around`` or ``move``); its expected duration,
        s (the deadline is three times it plus 10 s, as for every run)."""
        ctx = self.ctx[i]
        assert ctx is not None
        self.uses_ticks[i] = False
        if ctx.procedure == sp.Procedure.TURN_AROUND:
            run = ctx.run
            # the first sample must see the line: as if it had been lost line_lost_ms ago
            self.last_seen_ms[i] = int(self.t_ms[i]) - self.config.line_lost_ms
            self.travel_max[i] = float(run.size_mm)
            self._set_phase(i, STEER_LINE, V_CRUISE, CHECK_NONE)
            return run.size_mm / max(run.speed_mm_s, 1) + math.pi * _L_MM / _TURN_MM_S + 6.0
        move = ctx.run
        first = math.radians(move.turn_cdeg / 100)
        final = first + math.radians(move.final_turn_cdeg / 100)
        parts: list[tuple[str, float]] = []
        if move.turn_cdeg:
            parts.append(("turn", first))
        if move.distance_mm:
            parts.append(("leg", first))
        if move.final_turn_cdeg:
            parts.append(("turn", final))
        ctx.parts = parts  # the first part starts once the run_start event is out
        turns = (abs(move.turn_cdeg) + abs(move.final_turn_cdeg)) / 100
        return (
            math.radians(turns) * _L_MM / _TURN_MM_S
            + move.distance_mm / max(move.speed_mm_s, 1)
            + 2.0 * len(parts)
        )

    def _next_part(self, i: int) -> None:
        """Robot ``i`` is at rest: the next part of its transition, or its ``Result``."""
        ctx = self.ctx[i]
        assert ctx is not None and ctx.parts is not None
        if not ctx.parts:
            self._finish(i)
            return
        kind, heading = ctx.parts.pop(0)
        if kind == "turn":
            self._turn_to(i, heading)
            return
        # the leg from the move's start point along ``heading``
        self.leg_x0[i] = self.leg_y0[i] = 0.0
        self.leg_dx[i], self.leg_dy[i] = math.cos(heading), math.sin(heading)
        self.leg_len[i] = float(ctx.run.distance_mm)
        self.h_target[i] = heading
        self._set_phase(i, STEER_HEADING, V_LEG, CHECK_LEG)

    def _on_line_lost(self, i: int) -> None:
        """The line follower lost the line: a ``turn_around`` has found the line's end (or, at
        its first sample, never had the line); any other run aborts ``line_lost``."""
        ctx = self.ctx[i]
        assert ctx is not None
        first_sample = int(self.t_ms[i]) - ctx.start_ms < self.config.line_lost_ms
        if ctx.procedure != sp.Procedure.TURN_AROUND or first_sample:
            self._abort(i, sp.AbortReason.LINE_LOST)
            return
        self.travel_max[i] = math.inf
        heading = float(self.oth[i])
        sgn = 1.0 if ctx.run.direction == sp.Direction.CCW else -1.0
        ctx.parts = [("turn", heading + sgn * math.pi)]
        # stop on the heading it had when the line ended: heading hold along that line
        self.leg_x0[i], self.leg_y0[i] = self.ox[i], self.oy[i]
        self.leg_dx[i], self.leg_dy[i] = math.cos(heading), math.sin(heading)
        self.h_target[i] = heading
        self._settle(i, "part", STEER_HEADING)

    def _on_travel_limit(self, i: int) -> None:
        """A ``turn_around`` followed ``size_mm`` of line without finding its end."""
        self.travel_max[i] = math.inf
        self._abort(i, sp.AbortReason.LINE_END_NOT_FOUND)

    def _after_transition_turn(self, i: int) -> None:
        """A turn of a transition is done: settle, then the next part."""
        self._settle(i, "part", STEER_NONE)

    def _after_transition_leg(self, i: int) -> None:
        """A move's leg is done: settle on its heading, then the next part."""
        self._settle(i, "part", STEER_HEADING)
