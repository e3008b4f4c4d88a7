r"""The firmware's run procedures, per robot: what happens at the events of a run.

This is the Python-level half of :class:`odocal.simswarm.firmware.Firmware` (a mixin): the
vectorised control loop detects the events (a tick rising edge, a leg or turn completed, the
robot at rest, the line lost, a timeout) and calls these methods for the few robots concerned,
which emit the serial messages and set the next phase through the per-robot arrays ``steer``,
``vmode`` and ``check`` read by the control loop.

Circuit and linear test
-----------------------
Line following at the run's speed from the start. Every outer-sensor rising edge sends
``Event(tick, arg=bitmask)``. The first edge of a *crossing* (later edges within
``crossing_window_mm`` of travel belong to it) marks a section boundary: crossing ``k >= 1``
closes section ``k - 1`` with ``Segment`` (encoder counts between the first edges of the two
crossings) and ``Event(segment_end)``. After the last crossing (3 on the circuit, 1 on the
strip) the robot stops on the line and reports ``Result`` then ``Event(run_end)``; for the
linear test ``Result.distance_um`` = :math:`\pi(R_l\Delta e_l + R_r\Delta e_r)/C`.

UMBmark
-------
Odometry is zeroed at the start. Corners :math:`(0,0), (S,0), (S,\pm S), (0,\pm S)` (+ ccw,
− cw); leg ``k`` drives from corner ``k mod 4`` to the next with heading hold on the absolute
heading :math:`\pm k\pi/2`, stops at the corner (trapezoidal profile on the odometric distance
along the leg), waits until at rest, turns on the spot to :math:`\pm(k+1)\pi/2`, waits until at
rest. After ``4·laps`` legs and turns it faces its start heading at its internal origin.

UMBmark from the pose target (``umbmark_target``)
-------------------------------------------------
The same square from the station's start S (:mod:`odocal.schemas.station`), with two pose fixes
(:mod:`odocal.schemas.serial_messages` says why the numbers):

* **start fix**, on leg 1 (the run's first leg only): from
  :data:`~odocal.schemas.serial_protocol.TARGET_SLOW_FROM_MM` of progress to the leg's end the
  speed is capped at :data:`~odocal.schemas.serial_protocol.TARGET_SPEED_MM_S` and every rising
  edge of each of the five sensors is sent at once as ``Crossing(fix=0, line=k, sensor=j)``,
  ``k`` counting that sensor's edges in the fix (edges past line 15 are not sent);
* **end fix**, after the last turn has settled: the **search**, a leg from where the odometry
  says the robot is, along its start heading, at the target speed, with ``fix=1`` edges from its
  first sample; when every sensor has seen
  :data:`~odocal.schemas.serial_protocol.TARGET_LINES` lines the robot stops, settles and
  finishes (``Result`` ok, the final odometry pose); a search that reaches
  :data:`~odocal.schemas.serial_protocol.SEARCH_MAX_MM` aborts with ``target_not_found``.

Each fix's edge detectors start fresh (the first sample sets the state without an edge), as the
tick detector does at a run's start.

Transitions (``turn_around``, ``move``)
---------------------------------------
:mod:`odocal.simswarm.transitions` (a sibling mixin): a run whose :attr:`RunContext.parts` is
set is a transition, and its turns, legs and settling continue there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from odocal.schemas import serial_protocol as sp

# steering modes (the control loop's ``steer`` array)
STEER_NONE, STEER_LINE, STEER_HEADING, STEER_TURN = 0, 1, 2, 3
# forward-speed modes (``vmode``)
V_STOP, V_CRUISE, V_LEG = 0, 1, 2
# completion checks (``check``)
CHECK_NONE, CHECK_LEG, CHECK_TURN, CHECK_SETTLE = 0, 1, 2, 3
# robot states as plain ints (IntEnum attribute access is slow in the hot path)
IDLE, RUNNING, WAITING = 0, 1, 2
NEVER = np.iinfo(np.int64).max
MAX_LINE = 15  # the highest line index a Crossing carries


#: What a robot runs: a ``Run``, or a ``Move`` (the ``move`` procedure).
RunRequest = sp.Run | sp.Move


def procedure_of(request: RunRequest) -> int:
    """The :class:`~odocal.schemas.serial_protocol.Procedure` a run request asks for."""
    return sp.Procedure.MOVE if isinstance(request, sp.Move) else request.procedure


@dataclass
class RunContext:
    """Per-robot bookkeeping of the run in progress (Python-level, touched only at events)."""

    run: RunRequest
    accept_ms: int
    start_ms: int = -1
    crossings: list[tuple[int, int, int, float]] = field(default_factory=list)
    n_segments: int = 0
    leg: int = 0
    after_settle: str = ""
    distance_um: int = 0
    fix: int = -1  # the pose fix recording (umbmark_target), -1 none
    searching: bool = False
    lines: list[int] = field(default_factory=lambda: [0] * 5)  # edges per sensor in the fix
    parts: list[tuple[str, float]] | None = None  # a transition's parts still to do

    @property
    def procedure(self) -> int:
        return procedure_of(self.run)


def clamp_i32(v: float) -> int:
    """Round and saturate to int32 (the wire's fixed-point fields)."""
    return max(-(2**31), min(2**31 - 1, round(v)))


class Procedures:
    """Mixin of :class:`~odocal.simswarm.firmware.Firmware`: run lifecycle and procedures."""

    def _set_mode(self, i: int, mode: int) -> None:
        self.mode[i] = mode
        self._dirty = True

    def _set_phase(self, i: int, steer: int, vmode: int, check: int) -> None:
        """What the control loop does for robot ``i`` from its next period on."""
        self.steer[i], self.vmode[i], self.check[i] = steer, vmode, check
        self._dirty = True

    def _counts(self, i: int) -> tuple[int, int]:
        return int(self.counts_now[0, i]), int(self.counts_now[1, i])

    def _event(self, i: int, kind: int, arg: int = 0) -> None:
        cl, cr = self._counts(i)
        ctx = self.ctx[i]
        self.send(
            i,
            sp.Event(
                seq=self._next_seq(i),
                run_id=ctx.run.run_id if ctx else 0,
                kind=kind,
                t_ms=self.millis(i),
                counts_left=cl,
                counts_right=cr,
                arg=arg,
            ),
        )

    # ------------------------------------------------------------------------ run lifecycle
    def _start(self, i: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        run = ctx.run
        t = int(self.t_ms[i])
        ctx.start_ms = t
        self._set_mode(i, RUNNING)
        self.ox[i] = self.oy[i] = self.oth[i] = 0.0
        self.travel[i] = 0.0
        self.speed[i] = float(run.speed_mm_s)
        self.v_sp[i] = self.u_sp[i] = 0.0
        self.integ[:, i] = 0.0
        self.e_prev[:, i] = 0.0
        # the wheels are at rest: the edge-timed speed starts at 0 from this instant, so the
        # run does not depend on how long the robot stood idle before it
        self.v_meas[:, i] = 0.0
        self.edge_c[:, i] = self.counts_now[:, i]
        self.edge_t[:, i] = t * 1e-3
        self.line_integ[i] = self.line_prev[i] = self.line_last[i] = 0.0
        self.settle_cnt[i] = 0
        self.last_seen_ms[i] = t
        self.crossing_end[i] = -1.0
        self.reset_edges(i)  # the first sample sets the state without an edge
        v = max(run.speed_mm_s, 1)
        procedure = ctx.procedure
        if procedure in (sp.Procedure.TURN_AROUND, sp.Procedure.MOVE):
            expect = self._start_transition(i)
        elif procedure in (sp.Procedure.UMBMARK, sp.Procedure.UMBMARK_TARGET):
            expect = run.laps * (4 * run.size_mm / v + 4 * (math.pi / 2) * 42.7 / 40.0 + 8.0)
            if procedure == sp.Procedure.UMBMARK_TARGET:  # the slow stretch, the search
                slow = run.size_mm - sp.TARGET_SLOW_FROM_MM
                expect += (slow + sp.SEARCH_MAX_MM) / sp.TARGET_SPEED_MM_S + 2.0
            self.uses_ticks[i] = False
            self._leg(i, 0)
        else:
            # circuit: two straights and an arc of radius <= the straight
            length = run.size_mm * (2 + math.pi) if procedure == 0 else run.size_mm
            expect = (length + 400.0) / v
            self.uses_ticks[i] = True
            self._set_phase(i, STEER_LINE, V_CRUISE, CHECK_NONE)
        self.deadline_ms[i] = t + int(1000 * (3 * expect + 10))
        self.telem_period[i] = run.telemetry_period_ms
        self.telem_next[i] = t + run.telemetry_period_ms if run.telemetry_period_ms else NEVER
        self._event(i, sp.EventKind.RUN_START)
        self.hooks.run_started(i, run)
        if ctx.parts is not None:  # a move: its first part (a move of nothing: its Result)
            self._next_part(i)

    def _idle(self, i: int) -> None:
        self._record_fix(i, -1)
        self._set_mode(i, IDLE)
        self._set_phase(i, STEER_NONE, V_STOP, CHECK_NONE)
        self.v_sp[i] = self.u_sp[i] = 0.0
        self.integ[:, i] = 0.0
        self.telem_period[i] = 0
        self.telem_next[i] = NEVER
        self.uses_ticks[i] = False
        self.travel_max[i] = math.inf
        self.deadline_ms[i] = NEVER

    def _result(self, i: int, status: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        self.send(
            i,
            sp.Result(
                seq=self._next_seq(i),
                run_id=ctx.run.run_id,
                procedure=ctx.procedure,
                status=status,
                n_segments=ctx.n_segments,
                x_um=clamp_i32(self.ox[i] * 1000),
                y_um=clamp_i32(self.oy[i] * 1000),
                theta_urad=clamp_i32(self.oth[i] * 1e6),
                distance_um=ctx.distance_um,
            ),
        )

    def _finish(self, i: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        self._result(i, sp.RunStatus.OK)
        self._event(i, sp.EventKind.RUN_END)
        self._idle(i)
        self.ctx[i] = None
        self.hooks.run_finished(i, ctx.run, sp.RunStatus.OK)

    def _abort(self, i: int, reason: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        self._result(i, sp.RunStatus.ABORTED)
        self._event(i, sp.EventKind.RUN_ABORT, int(reason))
        self._idle(i)
        self.ctx[i] = None
        self.hooks.run_finished(i, ctx.run, sp.RunStatus.ABORTED)

    # ------------------------------------------------------------------------------- UMBmark
    def _leg(self, i: int, k: int) -> None:
        """Set up UMBmark leg ``k`` (0-based over all laps) in the odometry frame."""
        ctx = self.ctx[i]
        assert ctx is not None
        side = float(ctx.run.size_mm)
        sgn = 1.0 if ctx.run.direction == sp.Direction.CCW else -1.0
        corners = [(0.0, 0.0), (side, 0.0), (side, sgn * side), (0.0, sgn * side)]
        x0, y0 = corners[k % 4]
        x1, y1 = corners[(k + 1) % 4]
        ctx.leg = k
        self.leg_x0[i], self.leg_y0[i] = x0, y0
        self.leg_dx[i], self.leg_dy[i] = (x1 - x0) / side, (y1 - y0) / side
        self.leg_len[i] = side
        self.h_target[i] = sgn * (math.pi / 2) * k
        self._set_phase(i, STEER_HEADING, V_LEG, CHECK_LEG)
        if ctx.procedure == sp.Procedure.UMBMARK_TARGET and k == 0:
            self._record_fix(i, sp.Fix.START, sp.TARGET_SLOW_FROM_MM)

    def _settle(self, i: int, then: str, steer: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        ctx.after_settle = then
        self._set_phase(i, steer, V_STOP, CHECK_SETTLE)
        self.settle_cnt[i] = 0

    def _turn_to(self, i: int, heading: float) -> None:
        self.h_target[i] = heading
        self.turn_sign[i] = 1.0 if heading > self.oth[i] else -1.0
        self._set_phase(i, STEER_TURN, V_STOP, CHECK_TURN)

    def _on_leg_done(self, i: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        if ctx.searching:
            self._abort(i, sp.AbortReason.TARGET_NOT_FOUND)
            return
        if ctx.parts is not None:
            self._after_transition_leg(i)
            return
        self._record_fix(i, -1)
        self._settle(i, "turn", STEER_HEADING)

    def _on_turn_done(self, i: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        if ctx.parts is not None:
            self._after_transition_turn(i)
            return
        last = 4 * ctx.run.laps - 1
        if ctx.leg < last:
            self._settle(i, "leg", STEER_NONE)
        else:
            target = ctx.procedure == sp.Procedure.UMBMARK_TARGET
            self._settle(i, "search" if target else "finish", STEER_NONE)

    def _on_settled(self, i: int) -> None:
        ctx = self.ctx[i]
        assert ctx is not None
        then = ctx.after_settle
        if then == "finish":
            self._finish(i)
        elif then == "turn":
            sgn = 1.0 if ctx.run.direction == sp.Direction.CCW else -1.0
            self._turn_to(i, sgn * (math.pi / 2) * (ctx.leg + 1))
        elif then == "leg":
            self._leg(i, ctx.leg + 1)
        elif then == "search":
            self._search(i)
        elif then == "part":
            self._next_part(i)

    # ------------------------------------------------------------- the pose target's fixes
    def _record_fix(self, i: int, fix: int, slow_from: float = math.inf) -> None:
        """Record pose fix ``fix`` (``-1``: stop recording) on the current leg from
        ``slow_from`` of progress along it, at the target speed; the edge state starts fresh."""
        ctx = self.ctx[i]
        if ctx is not None:
            ctx.fix = fix
            ctx.lines = [0] * 5
        self.xing_on[i] = fix >= 0
        self.xfresh[i] = True
        self.slow_from[i] = slow_from if fix >= 0 else math.inf
        self._dirty = True

    def _search(self, i: int) -> None:
        """The end fix: forward along the start heading from where the odometry says the robot
        is, at the target speed, for at most ``SEARCH_MAX_MM``."""
        ctx = self.ctx[i]
        assert ctx is not None
        ctx.searching = True
        self.hooks.search_started(i, ctx.run)
        self.leg_x0[i], self.leg_y0[i] = self.ox[i], self.oy[i]
        self.leg_dx[i], self.leg_dy[i] = 1.0, 0.0  # the start heading: the odometry's +x
        self.leg_len[i] = float(sp.SEARCH_MAX_MM)
        self._set_phase(i, STEER_HEADING, V_LEG, CHECK_LEG)
        self._record_fix(i, sp.Fix.END, 0.0)

    def _on_crossings(self, i: int, mask: int) -> None:
        """Rising edges of the sensors in ``mask`` (bit j = DN(j+1)) while a fix records."""
        ctx = self.ctx[i]
        if ctx is None or ctx.fix < 0:
            return
        cl, cr = self._counts(i)
        for j in range(5):
            if not mask >> j & 1:
                continue
            k = ctx.lines[j]
            ctx.lines[j] = k + 1
            if k <= MAX_LINE:
                self.send(
                    i,
                    sp.Crossing(
                        seq=self._next_seq(i), run_id=ctx.run.run_id, fix=ctx.fix, line=k,
                        sensor=j, counts_left=cl, counts_right=cr,
                    ),
                )  # fmt: skip
        if ctx.searching and min(ctx.lines) >= sp.TARGET_LINES:
            self._record_fix(i, -1)
            self._settle(i, "finish", STEER_HEADING)

    # -------------------------------------------------------------------------- tick logic
    def _on_tick(self, i: int, mask: int) -> None:
        self._event(i, sp.EventKind.TICK, mask)
        if self.travel[i] < self.crossing_end[i]:
            return  # second sensor of the same crossing
        ctx = self.ctx[i]
        assert ctx is not None
        self.crossing_end[i] = self.travel[i] + self.config.crossing_window_mm
        cl, cr = self._counts(i)
        ctx.crossings.append((cl, cr, int(self.t_ms[i]), float(self.travel[i])))
        k = len(ctx.crossings) - 1
        n_sections = 3 if ctx.procedure == sp.Procedure.CIRCUIT else 1
        if k >= 1:
            pl, pr, pt, _ = ctx.crossings[k - 1]
            kind = sp.SegmentKind.TURN if (n_sections == 3 and k == 2) else sp.SegmentKind.STRAIGHT
            self.send(
                i,
                sp.Segment(
                    seq=self._next_seq(i),
                    run_id=ctx.run.run_id,
                    index=k - 1,
                    kind=kind,
                    delta_left=cl - pl,
                    delta_right=cr - pr,
                    duration_ms=int(self.t_ms[i]) - pt,
                ),
            )
            ctx.n_segments += 1
            self._event(i, sp.EventKind.SEGMENT_END, k - 1)
        if k == n_sections:
            if ctx.procedure == sp.Procedure.LINEAR:
                c0l, c0r, _, _ = ctx.crossings[0]
                # D = pi (R_l de_l + R_r de_r) / C: the odometric forward distance
                d_mm = (
                    math.pi
                    * (self.radius[0, i] * (cl - c0l) + self.radius[1, i] * (cr - c0r))
                    / self.cpr[i]
                )
                ctx.distance_um = clamp_i32(d_mm * 1000)
            self.uses_ticks[i] = False
            self._settle(i, "finish", STEER_LINE)
