"""Pure pieces of the bridge: assembling a run's frames into a RunResult, batching telemetry,
converting serial enums and units to the bus's (and a ``RunCmd`` to its serial request).

No I/O here: :class:`RunAssembly` and :class:`TelemetryBuffer` are fed serial messages and a
wall-clock time and return bus messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp
from odocal.schemas.params import RobotParams

PROCEDURE = {
    sp.Procedure.CIRCUIT: "circuit",
    sp.Procedure.LINEAR: "linear",
    sp.Procedure.UMBMARK: "umbmark",
    sp.Procedure.UMBMARK_TARGET: "umbmark_target",
    sp.Procedure.TURN_AROUND: "turn_around",
    sp.Procedure.MOVE: "move",
}
PROCEDURE_CODE = {v: k for k, v in PROCEDURE.items()}
DIRECTION = {sp.Direction.CCW: "ccw", sp.Direction.CW: "cw"}
DIRECTION_CODE = {v: k for k, v in DIRECTION.items()}
EDITION = {sp.Edition.STANDARD: "standard", sp.Edition.TURTLE: "turtle", sp.Edition.HYPER: "hyper"}
STATE = {
    sp.RobotState.IDLE: "idle",
    sp.RobotState.RUNNING: "running",
    sp.RobotState.WAITING_BUTTON: "waiting_button",
}
EVENT_KIND = {
    sp.EventKind.RUN_START: "run_start",
    sp.EventKind.TICK: "tick",
    sp.EventKind.SEGMENT_END: "segment_end",
    sp.EventKind.RUN_END: "run_end",
    sp.EventKind.RUN_ABORT: "run_abort",
    sp.EventKind.WAITING_BUTTON: "waiting_button",
}
ABORT_REASON = {
    sp.AbortReason.STOP: "stop",
    sp.AbortReason.LINE_LOST: "line_lost",
    sp.AbortReason.TIMEOUT: "timeout",
    sp.AbortReason.POWER: "power",
    sp.AbortReason.TARGET_NOT_FOUND: "target_not_found",
    sp.AbortReason.LINE_END_NOT_FOUND: "line_end_not_found",
}
SEGMENT_KIND = {sp.SegmentKind.STRAIGHT: "straight", sp.SegmentKind.TURN: "turn"}
REJECT_CODE = {
    sp.RejectReason.BUSY: "busy",
    sp.RejectReason.BAD_ARGUMENT: "bad_argument",
    sp.RejectReason.UNSUPPORTED: "unsupported",
    sp.RejectReason.PROTOCOL_VERSION: "protocol_version",
}
ERROR_TEXT = {
    sp.ErrorCode.BAD_FRAME: "bad_frame",
    sp.ErrorCode.UNKNOWN_TYPE: "unknown_type",
    sp.ErrorCode.PARAMS_OUT_OF_BOUNDS: "params_out_of_bounds",
    sp.ErrorCode.EEPROM: "eeprom",
    sp.ErrorCode.BAD_STATE: "bad_state",
}


def _name(table: dict, code: int, what: str) -> str:
    try:
        return table[code]
    except KeyError:
        return f"{what}_{code}"


def abort_reason_name(code: int) -> str:
    """Bus name of a serial :class:`~odocal.schemas.serial_protocol.AbortReason`."""
    return _name(ABORT_REASON, code, "reason")


def run_request(cmd: B.RunCmd, seq: int, serial_run_id: int) -> sp.Run | sp.Move:
    """The serial request of a ``RunCmd``: a ``Move`` for ``move`` (turns rounded to
    centidegrees), else a ``Run``."""
    if cmd.procedure == "move":
        return sp.Move(
            seq=seq,
            run_id=serial_run_id,
            turn_cdeg=round(cmd.turn_deg * 100),
            distance_mm=cmd.distance_mm,
            final_turn_cdeg=round(cmd.final_turn_deg * 100),
            speed_mm_s=cmd.speed_mm_s,
            telemetry_period_ms=cmd.telemetry_period_ms,
            start_on_button=int(cmd.start_on_button),
        )
    return sp.Run(
        seq=seq,
        run_id=serial_run_id,
        procedure=PROCEDURE_CODE[cmd.procedure],
        direction=DIRECTION_CODE[cmd.direction],
        laps=cmd.laps,
        speed_mm_s=cmd.speed_mm_s,
        size_mm=cmd.size_mm,
        telemetry_period_ms=cmd.telemetry_period_ms,
        start_on_button=int(cmd.start_on_button),
    )


def event_to_bus(
    ev: sp.Event, robot_id: str, run_id: str, event_seq: int, now: float
) -> B.RunEvent:
    """The :class:`~odocal.schemas.bus.RunEvent` of a serial ``Event`` frame."""
    kind = EVENT_KIND.get(ev.kind)
    return B.RunEvent(
        robot_id=robot_id,
        run_id=run_id,
        kind=kind or "run_abort",
        event_seq=event_seq,
        t_ms=ev.t_ms,
        counts_left=ev.counts_left,
        counts_right=ev.counts_right,
        tick_mask=ev.arg if ev.kind == sp.EventKind.TICK else 0,
        segment_index=ev.arg if ev.kind == sp.EventKind.SEGMENT_END else -1,
        abort_reason=abort_reason_name(ev.arg) if ev.kind == sp.EventKind.RUN_ABORT else "",
        detail="" if kind else f"unknown event kind {ev.kind}",
        t_unix_s=now,
    )


@dataclass
class RunAssembly:
    """Collects one run's frames (by serial run id) until it can be published as a RunResult.

    The robot sends ``Event(run_start)``, ticks, ``Segment``\\ s with ``Event(segment_end)``
    (``umbmark_target``: ``Crossing``\\ s), then ``Result`` and ``Event(run_end)`` (an aborted
    run: ``Event(run_abort)``, ``Result`` aborted). :meth:`finish` builds the
    :class:`~odocal.schemas.bus.RunResult`: ``completed`` only if the Result said ok and every
    segment it announced arrived. Crossings are kept in arrival order whatever the fixes hold
    (a fix with fewer than the target's lines, or an aborted search, is the host's to judge).
    A transition (``turn_around``, ``move``) sends none of these: its result is the final
    odometry pose, with no segments, ticks or crossings.
    """

    robot_id: str
    fleet: str
    cmd: B.RunCmd
    serial_run_id: int
    params: RobotParams | None
    requested_unix_s: float
    dropped_at_start: int = 0
    started_unix_s: float = 0.0
    t_start_ms: int = -1
    t_end_ms: int = -1
    counts_start: tuple[int, int] | None = None
    counts_end: tuple[int, int] | None = None
    ticks: list[B.TickRecord] = field(default_factory=list)
    segments: dict[int, B.SegmentRecord] = field(default_factory=dict)
    crossings: list[B.CrossingRecord] = field(default_factory=list)
    result: sp.Result | None = None
    robot_abort: str = ""
    ended: bool = False  # run_end or run_abort seen
    result_unix_s: float = 0.0
    last_frame_unix_s: float = 0.0
    accepted: bool = False
    waiting_button: bool = False

    @property
    def run_id(self) -> str:
        return self.cmd.run_id

    @property
    def seen_frames(self) -> bool:
        """Whether any frame of this run arrived (proof the robot accepted it)."""
        return self.last_frame_unix_s > 0

    def on_event(self, ev: sp.Event, now: float) -> None:
        self.last_frame_unix_s = now
        self.waiting_button = ev.kind == sp.EventKind.WAITING_BUTTON
        if ev.kind == sp.EventKind.RUN_START:
            self.t_start_ms = ev.t_ms
            self.counts_start = (ev.counts_left, ev.counts_right)
            self.started_unix_s = now
        elif ev.kind == sp.EventKind.TICK:
            self.ticks.append(
                B.TickRecord(
                    t_ms=ev.t_ms,
                    counts_left=ev.counts_left,
                    counts_right=ev.counts_right,
                    mask=ev.arg,
                )
            )
        elif ev.kind in (sp.EventKind.RUN_END, sp.EventKind.RUN_ABORT):
            self.ended = True
            self.t_end_ms = ev.t_ms
            self.counts_end = (ev.counts_left, ev.counts_right)
            if ev.kind == sp.EventKind.RUN_ABORT:
                self.robot_abort = abort_reason_name(ev.arg)

    def on_segment(self, seg: sp.Segment, now: float) -> None:
        self.last_frame_unix_s = now
        self.segments[seg.index] = B.SegmentRecord(
            index=seg.index,
            kind=_name(SEGMENT_KIND, seg.kind, "kind"),  # type: ignore[arg-type]
            delta_left=seg.delta_left,
            delta_right=seg.delta_right,
            duration_ms=seg.duration_ms,
        )

    def on_crossing(self, c: sp.Crossing, now: float) -> None:
        self.last_frame_unix_s = now
        self.crossings.append(
            B.CrossingRecord(
                fix=c.fix,
                line=c.line,
                sensor=c.sensor,
                counts_left=c.counts_left,
                counts_right=c.counts_right,
            )
        )

    def on_result(self, res: sp.Result, now: float) -> None:
        self.last_frame_unix_s = now
        self.result = res
        self.result_unix_s = now

    def missing(self) -> str:
        """What is missing for a complete run (``""`` if nothing)."""
        if self.result is None:
            return "no Result frame"
        gone = [i for i in range(self.result.n_segments) if i not in self.segments]
        if gone:
            return f"segment(s) {', '.join(map(str, gone))} lost"
        return ""

    def finish(
        self, now: float, abort_reason: str = "", frames_dropped: int = 0, detail: str = ""
    ) -> B.RunResult:
        """The RunResult; ``abort_reason`` (agent-side, e.g. ``link_lost``) forces ``aborted``;
        ``detail`` explains an abort (default: what is missing)."""
        res = self.result
        status = "completed"
        reason = ""
        if abort_reason:
            status, reason = "aborted", abort_reason
        elif res is None or res.status != sp.RunStatus.OK or self.robot_abort:
            status = "aborted"
            reason = self.robot_abort or ("frames_lost" if res is None else "robot_aborted")
        elif self.missing():
            status, reason = "aborted", "frames_lost"
        return B.RunResult(
            robot_id=self.robot_id,
            fleet=self.fleet,
            run_id=self.run_id,
            serial_run_id=self.serial_run_id,
            procedure=self.cmd.procedure,
            direction=self.cmd.direction,
            laps=self.cmd.laps,
            speed_mm_s=self.cmd.speed_mm_s,
            size_mm=self.cmd.size_mm,
            status=status,  # type: ignore[arg-type]
            abort_reason=reason,
            detail=detail or (self.missing() if status == "aborted" else ""),
            segments=[self.segments[i] for i in sorted(self.segments)],
            ticks=list(self.ticks),
            crossings=list(self.crossings),
            n_segments_reported=res.n_segments if res is not None else -1,
            x_mm=res.x_um / 1000 if res is not None else None,
            y_mm=res.y_um / 1000 if res is not None else None,
            theta_rad=res.theta_urad / 1e6 if res is not None else None,
            distance_mm=res.distance_um / 1000 if res is not None else 0.0,
            counts_start_left=self.counts_start[0] if self.counts_start else None,
            counts_start_right=self.counts_start[1] if self.counts_start else None,
            counts_end_left=self.counts_end[0] if self.counts_end else None,
            counts_end_right=self.counts_end[1] if self.counts_end else None,
            params=self.params,
            params_version=self.params.version if self.params is not None else -1,
            t_start_ms=self.t_start_ms,
            t_end_ms=self.t_end_ms,
            frames_dropped=frames_dropped,
            requested_unix_s=self.requested_unix_s,
            started_unix_s=self.started_unix_s,
            ended_unix_s=now,
        )


class TelemetryBuffer:
    """Columnar batches of telemetry: flushed at ``max_samples``, after ``max_age_s`` of wall
    time, or when the run changes."""

    def __init__(self, robot_id: str, max_samples: int = 50, max_age_s: float = 0.2) -> None:
        self.robot_id = robot_id
        self.max_samples = max_samples
        self.max_age_s = max_age_s
        self.batch_seq = 0
        self.samples = 0
        self._run_id = ""
        self._first_unix_s = 0.0
        self._clear()

    def _clear(self) -> None:
        self._t: list[int] = []
        self._cl: list[int] = []
        self._cr: list[int] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._th: list[float] = []
        self._s: list[list[int]] = []

    def __len__(self) -> int:
        return len(self._t)

    def add(self, msg: sp.Telemetry, run_id: str, now: float) -> list[B.TelemetryBatch]:
        """Append one sample; the batches that became ready (0, 1 or 2)."""
        out = []
        if self._t and run_id != self._run_id:
            out.append(self.flush(now))
        if not self._t:
            self._first_unix_s = now
            self._run_id = run_id
        self._t.append(msg.t_ms)
        self._cl.append(msg.counts_left)
        self._cr.append(msg.counts_right)
        self._x.append(msg.x_um / 1000)
        self._y.append(msg.y_um / 1000)
        self._th.append(msg.theta_urad / 1e6)
        self._s.append(list(msg.sensors))
        self.samples += 1
        if len(self._t) >= self.max_samples:
            out.append(self.flush(now))
        return [b for b in out if b is not None]

    def due(self, now: float) -> bool:
        """Whether the oldest buffered sample is older than ``max_age_s``."""
        return bool(self._t) and now - self._first_unix_s >= self.max_age_s

    def flush(self, now: float) -> B.TelemetryBatch | None:
        """The buffered samples as one batch (``None`` if empty)."""
        if not self._t:
            return None
        batch = B.TelemetryBatch(
            robot_id=self.robot_id,
            run_id=self._run_id,
            batch_seq=self.batch_seq,
            t_ms=self._t,
            counts_left=self._cl,
            counts_right=self._cr,
            x_mm=self._x,
            y_mm=self._y,
            theta_rad=self._th,
            sensors=self._s,
            t_unix_s=now,
        )
        self.batch_seq += 1
        self._clear()
        return batch
