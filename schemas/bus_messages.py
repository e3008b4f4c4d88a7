"""The bus messages: one frozen msgspec Struct per schema, and the records and field types they
are made of. Import them from :mod:`odocal.schemas.bus`, which encodes and decodes them and
names the key each one travels on.

Units are in the field names: ``_mm`` millimetres, ``_rad`` radians (counter-clockwise
positive), ``_deg`` degrees, ``_ms`` milliseconds, ``_s`` seconds, ``_mm_s`` mm per second;
``counts_*`` are int32 encoder counts cumulative since the robot powered up. Wall-clock times
``*_unix_s`` are seconds since the Unix epoch (float) on the publisher's clock; ``t_ms`` is the
robot's clock (ms since it booted). The odometry pose of a run (``x_mm``, ``y_mm``,
``theta_rad`` of :class:`RunResult` and :class:`TelemetryBatch`) is relative to the robot's
start pose: x along the start heading, y to its left, θ the unwrapped heading change.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from odocal.schemas.params import RobotParams

RunId = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
#: A measured end offset: finite, within ±10 m (NaN and infinities are refused).
EndOffsetMM = Annotated[float, msgspec.Meta(ge=-10_000.0, le=10_000.0)]
#: A measured heading change, degrees, wrapped to (−180, 180].
HeadingDeg = Annotated[float, msgspec.Meta(gt=-180.0, le=180.0)]
Procedure = Literal["circuit", "linear", "umbmark", "umbmark_target", "turn_around", "move"]
#: A turn of a ``move``, degrees, CCW positive, at most half a turn either way.
TurnDeg = Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
Direction = Literal["ccw", "cw"]
Edition = Literal["standard", "turtle", "hyper", ""]
Reading = Annotated[int, msgspec.Meta(ge=0, le=1000)]


class BusMessage(msgspec.Struct, tag_field="schema", frozen=True, kw_only=True):
    """Base of every bus message: a MessagePack map with a ``schema`` entry ``Name/version``."""


def _tag(name: str, version: int) -> dict[str, Any]:
    return {"tag": f"{name}/{version}", "forbid_unknown_fields": True, "kw_only": True}


# --- nested records (no schema tag of their own) ----------------------------------------------
class LinkInfo(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The agent's serial link.

    ``state``: ``connected`` (handshake done), ``disconnected`` (port lost or not opened yet,
    the agent keeps retrying) or ``incompatible`` (the robot speaks another protocol version).
    ``frames_rx``/``frames_tx`` count good frames; ``dropped`` counts dropped incoming frames by
    cause (``bad_crc``, ``bad_cobs``, ``truncated``, ``oversize``, ``unknown_type``,
    ``bad_payload``); ``reconnects`` counts successful re-handshakes after a loss.
    """

    port: str
    state: Literal["connected", "disconnected", "incompatible"]
    frames_rx: int = 0
    frames_tx: int = 0
    dropped: dict[str, int] = {}
    reconnects: int = 0
    last_error: str = ""


class SegmentRecord(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One circuit section: encoder counts between the two tick rising edges that bound it."""

    index: int
    kind: Literal["straight", "turn"]
    delta_left: int
    delta_right: int
    duration_ms: int


class TickRecord(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A tick crossing: robot time, both cumulative encoder counts, and the outer sensors that
    rose (``mask`` bit 1 = DN1, left; bit 2 = DN5, right)."""

    t_ms: int
    counts_left: int
    counts_right: int
    mask: int


class CrossingRecord(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One rising edge of one line sensor over the pose target (``umbmark_target``).

    ``fix`` 0 the start fix (leg 1), 1 the end fix (the search after the square); ``line`` the
    k-th rising edge of this sensor within the fix (from 0); ``sensor`` 0..4 = DN1..DN5;
    ``counts_left``/``counts_right`` the cumulative encoder counts of the control period whose
    sample fired the edge (:class:`odocal.schemas.station.Crossing` once split by ``fix``).
    """

    fix: Annotated[int, msgspec.Meta(ge=0, le=1)]
    line: Annotated[int, msgspec.Meta(ge=0, le=15)]
    sensor: Annotated[int, msgspec.Meta(ge=0, le=4)]
    counts_left: int
    counts_right: int


# --- robot/<id>/info ---------------------------------------------------------------------------
class RobotInfo(BusMessage, **_tag("RobotInfo", 1)):
    """Reply of ``robot/<id>/info``: who the robot is and what it runs now.

    ``state``: the robot's own state (``idle``, ``running``, ``waiting_button``) or
    ``disconnected`` while the link is down. ``params``: the parameter set **in force** on the
    robot (read back from it; ``None`` before the first handshake). ``current_run_id``: the bus
    run id of the run in progress (``""`` if none). ``bus_errors``: incoming bus payloads the
    agent rejected (malformed or wrong version).
    """

    robot_id: str
    fleet: str
    agent_version: str
    firmware_version: str = ""
    protocol_version: int = 0
    edition: Edition = ""
    state: Literal["idle", "running", "waiting_button", "disconnected"]
    params: RobotParams | None = None
    link: LinkInfo
    current_run_id: str = ""
    runs_completed: int = 0
    runs_aborted: int = 0
    bus_errors: int = 0
    t_unix_s: float = 0.0


# --- robot/<id>/cmd ----------------------------------------------------------------------------
class RunCmd(BusMessage, **_tag("RunCmd", 1)):
    """Drive one run. ``run_id`` is chosen by the caller and names the run on the bus.

    ``procedure``: ``circuit`` (the calibration circuit), ``linear`` (the straight strip),
    ``umbmark`` (odometry-driven squares) or ``umbmark_target`` (the square from the station's
    start S, crossing the pose target slowly on leg 1 and searching for it afterwards; ``size_mm``
    at least 490), ``turn_around`` (follow the line to its end, stop, turn 180° on the spot
    towards ``direction``: ccw = left; ``size_mm`` the most line it follows before giving up,
    ``line_end_not_found``) or ``move`` (odometry only: turn on the spot by ``turn_deg``, drive
    ``distance_mm`` straight, turn by ``final_turn_deg``; a zero part is skipped; the agent sends
    a serial ``Move``, ``turn_deg`` × 100 rounded to centidegrees). ``laps``: circuit laps /
    UMBmark squares (1–10). ``speed_mm_s``: 10–1000. ``size_mm``: square side, strip length or
    circuit straight, 100–5000 mm. ``telemetry_period_ms``: 0 (none) to 60000.
    ``start_on_button``: wait for the robot's button A before driving. ``turn_deg``,
    ``final_turn_deg`` (−180–180, CCW positive) and ``distance_mm`` (0–5000): ``move`` only.
    """

    run_id: RunId
    procedure: Procedure
    direction: Direction = "ccw"
    laps: Annotated[int, msgspec.Meta(ge=1, le=10)] = 1
    speed_mm_s: Annotated[int, msgspec.Meta(ge=10, le=1000)] = 70
    size_mm: Annotated[int, msgspec.Meta(ge=100, le=5000)] = 500
    telemetry_period_ms: Annotated[int, msgspec.Meta(ge=0, le=60000)] = 100
    start_on_button: bool = False
    turn_deg: TurnDeg = 0.0
    final_turn_deg: TurnDeg = 0.0
    distance_mm: Annotated[int, msgspec.Meta(ge=0, le=5000)] = 0


class StopCmd(BusMessage, **_tag("StopCmd", 1)):
    """Abort the run in progress (the run then ends with a RunResult ``aborted``/``stop``)."""

    reason: str = ""


class SetParamsCmd(BusMessage, **_tag("SetParamsCmd", 1)):
    """Write a parameter set to the robot, read it back, announce it (bounds enforced)."""

    params: RobotParams


Cmd = RunCmd | StopCmd | SetParamsCmd

#: ``CmdReply.code`` values.
CMD_CODES = (
    "busy",  # a run is in progress (or the robot said busy)
    "bad_request",  # the query payload is not a valid command
    "bad_argument",  # the robot rejected an argument
    "unsupported",  # the robot does not support the procedure
    "protocol_version",
    "out_of_bounds",  # parameters outside the physical bounds: nothing was written
    "readback_mismatch",  # the robot stored something else than what was written
    "disconnected",  # the serial link is down
    "timeout",  # the robot did not answer in time
    "robot_error",  # the robot answered with an Error frame
    "not_running",  # stop without a run in progress
    "wrong_robot",  # another robot than the agent's was plugged into its port
    "internal",  # the agent failed (a bug): the reason says how
    # synthesised by clients, never sent by an agent:
    "no_agent",  # nobody serves robot/<id>/cmd
    "bad_reply",  # the reply could not be decoded
)


class CmdReply(BusMessage, **_tag("CmdReply", 1)):
    """Answer to a command: ``status`` ``accepted`` (sent as a Zenoh ``reply``) or ``error``
    (sent with ``reply_err``) with a ``code`` from :data:`CMD_CODES` and a human-readable
    ``reason``. ``run_id``/``serial_run_id``: the run accepted (RunCmd, StopCmd);
    ``params``: the set read back from the robot (SetParamsCmd).
    """

    status: Literal["accepted", "error"]
    command: str
    robot_id: str
    code: str = ""
    reason: str = ""
    run_id: str = ""
    serial_run_id: int = 0
    params: RobotParams | None = None
    t_unix_s: float = 0.0


# --- robot/<id>/telemetry ----------------------------------------------------------------------
class TelemetryBatch(BusMessage, **_tag("TelemetryBatch", 1)):
    """Telemetry samples, columnar: element *i* of every list is sample *i*.

    ``t_ms`` robot clock; ``counts_left``/``counts_right`` cumulative encoder counts;
    ``x_mm``/``y_mm``/``theta_rad`` the robot's own odometry (parameters in force, relative to
    the run's start, θ unwrapped); ``sensors`` five calibrated line-sensor readings 0–1000
    (DN1..DN5, left to right) per sample. ``batch_seq`` counts batches per agent (a gap means a
    batch was dropped: telemetry is best effort). ``run_id``: bus run id, ``""`` between runs.
    """

    robot_id: str
    run_id: str = ""
    batch_seq: int
    t_ms: list[int]
    counts_left: list[int]
    counts_right: list[int]
    x_mm: list[float]
    y_mm: list[float]
    theta_rad: list[float]
    sensors: list[list[Reading]]
    t_unix_s: float = 0.0


# --- robot/<id>/event --------------------------------------------------------------------------
EventKind = Literal[
    "run_start",
    "tick",
    "segment_end",
    "run_end",
    "run_abort",
    "waiting_button",
    "params_in_force",
    "link_lost",
    "link_restored",
]


class RunEvent(BusMessage, **_tag("RunEvent", 1)):
    """A run lifecycle event, a tick crossing, or an agent announcement.

    Robot events (``run_start``, ``tick``, ``segment_end``, ``run_end``, ``run_abort``,
    ``waiting_button``) carry the robot time ``t_ms`` and both cumulative encoder counts; a
    ``tick`` its ``tick_mask`` (1 = DN1, 2 = DN5), a ``segment_end`` its ``segment_index``, a
    ``run_abort`` its ``abort_reason`` (``stop``, ``line_lost``, ``timeout``, ``power``,
    ``target_not_found``, ``line_end_not_found``).
    Agent announcements: ``params_in_force`` (``params`` = the set read back from the robot after
    a write, or found at a handshake), ``link_lost`` / ``link_restored`` (``detail`` says why).
    ``event_seq`` counts events per agent.
    """

    robot_id: str
    run_id: str = ""
    kind: EventKind
    event_seq: int = 0
    t_ms: int = 0
    counts_left: int = 0
    counts_right: int = 0
    tick_mask: int = 0
    segment_index: int = -1
    abort_reason: str = ""
    params: RobotParams | None = None
    detail: str = ""
    t_unix_s: float = 0.0


# --- robot/<id>/result -------------------------------------------------------------------------
class RunResult(BusMessage, **_tag("RunResult", 1)):
    """One finished run, assembled by the agent from the robot's Segment/Event/Result frames.

    ``status`` ``completed`` only if the robot reported success **and** every frame of the run
    arrived; otherwise ``aborted`` with ``abort_reason``: the robot's (``stop``, ``line_lost``,
    ``timeout``, ``power``, ``target_not_found``, ``line_end_not_found``) or the agent's
    (``link_lost``: the serial link dropped mid-run; ``frames_lost``: segments or the result
    frame were lost to corruption; ``robot_reset``: the robot rebooted mid-run); ``detail`` says
    more. The partial data is kept. ``frames_dropped``: corrupted serial frames the agent
    dropped while the run was open (a completed run with ``frames_dropped > 0`` may miss ticks).
    ``segments``: circuit sections (empty for the other procedures). ``ticks``: every tick
    crossing (none for ``umbmark``, ``umbmark_target``, ``turn_around``, ``move``).
    ``crossings``: ``umbmark_target`` only, every rising edge over the pose target in arrival
    order (both fixes; a fix may be incomplete: the host decides what it can use). ``x_mm``,
    ``y_mm``, ``theta_rad``: the robot's final odometry pose relative to its start pose
    (``turn_around``, ``move``: after the last turn; ``None`` if the Result frame never
    arrived). ``distance_mm``: linear test only, the odometric forward
    distance between the two ticks, D = π(R_l Δe_l + R_r Δe_r)/C with the parameters in force
    (0 otherwise). ``counts_start_*``/``counts_end_*``:
    cumulative counts at run start/end (``None`` if unknown). ``params``: the set in force
    during the run (its ``version`` is ``params_version``). ``t_start_ms``/``t_end_ms``: robot
    clock; ``*_unix_s``: the agent's wall clock at request, start and end.
    """

    robot_id: str
    fleet: str
    run_id: str
    serial_run_id: int
    procedure: Procedure
    direction: Direction
    laps: int
    speed_mm_s: int
    size_mm: int
    status: Literal["completed", "aborted"]
    abort_reason: str = ""
    detail: str = ""
    segments: list[SegmentRecord] = []
    ticks: list[TickRecord] = []
    crossings: list[CrossingRecord] = []
    n_segments_reported: int = -1
    x_mm: float | None = None
    y_mm: float | None = None
    theta_rad: float | None = None
    distance_mm: float = 0.0
    counts_start_left: int | None = None
    counts_start_right: int | None = None
    counts_end_left: int | None = None
    counts_end_right: int | None = None
    params: RobotParams | None = None
    params_version: int = -1
    t_start_ms: int = -1
    t_end_ms: int = -1
    frames_dropped: int = 0
    requested_unix_s: float = 0.0
    started_unix_s: float = 0.0
    ended_unix_s: float = 0.0


# --- robot/<id>/measure ------------------------------------------------------------------------
class Measurement(BusMessage, **_tag("Measurement", 1)):
    """An external measurement of where a robot really ended a run (UMBmark), in the run frame.

    Run frame: origin at the track's start mark, x along the nominal start heading, y to its
    left, so a perfect run ends at (0, 0, 0°) in either direction. ``x_mm``, ``y_mm``: end
    position of the axle centre; ``theta_deg``: end heading minus the nominal start heading,
    wrapped to (−180, 180], CCW positive (degrees, as an angle gauge reads them).
    ``run_id``: the bus run id of the measured run. ``source``: ``simulator`` (ground truth
    plus ruler noise; a hands-off simulator also reports, for each completed
    ``umbmark_target``, the noise-free truth of its classic UMBmark error in the run's true
    start frame, with ``sd_xy_mm`` = ``sd_theta_deg`` = 0 and ``note`` ``truth``), ``operator``
    (a person's ruler), or ``line_target`` (the robot's own pose fixes on the hands-off
    station's pose target, ``umbmark_target``). ``sd_xy_mm``/``sd_theta_deg``: the
    measurement's standard deviation per axis, if known.
    """

    robot_id: RunId
    run_id: RunId
    x_mm: EndOffsetMM
    y_mm: EndOffsetMM
    theta_deg: HeadingDeg
    source: Literal["simulator", "operator", "line_target"]
    sd_xy_mm: float | None = None
    sd_theta_deg: float | None = None
    note: str = ""
    t_unix_s: float = 0.0


#: ``MeasurementAck.code`` values (why a measurement was not stored).
MEASUREMENT_REFUSALS = (
    "unknown_run",  # the campaign has no run of that id
    "wrong_robot",  # the run is another robot's
    "not_open",  # the run is not planned or running (completed, aborted, failed): too late
    "invalid",  # the payload is not a valid Measurement (a field out of bounds, ...)
    "not_stored",  # the store did not take it (a full or read-only disk: the coordinator's log)
)


# --- robot/<id>/measure_ack -------------------------------------------------------------------
class MeasurementAck(BusMessage, **_tag("MeasurementAck", 1)):
    """The coordinator's answer to a :class:`Measurement`: ``stored`` (durably, for that run)
    or ``refused`` with a ``code`` from :data:`MEASUREMENT_REFUSALS` and a human-readable
    ``reason``. Published on ``robot/<id>/measure_ack`` by the coordinator running the campaign
    the run id names (``<campaign_id>.…``), once per measurement it receives; ``robot_id``,
    ``run_id`` and ``measured_unix_s`` (the measurement's ``t_unix_s``) say which one.
    """

    robot_id: str
    run_id: str
    status: Literal["stored", "refused"]
    code: str = ""
    reason: str = ""
    campaign_id: str = ""
    measured_unix_s: float = 0.0
    t_unix_s: float = 0.0


# --- robot/<id>/truth --------------------------------------------------------------------------
class TruthBatch(BusMessage, **_tag("TruthBatch", 1)):
    """Simulator ground truth, columnar: ``t_ms`` simulated time (ms since the fleet started);
    ``x_mm``, ``y_mm``, ``theta_rad`` the true pose of the axle centre in the frame of
    ``track`` (``circuit``, ``linear``, ``umbmark``, ``station``; ``""``: not on a track), x right,
    y up, θ CCW. ``run_id``: bus run id of the run in progress, ``""`` between runs."""

    robot_id: str
    run_id: str = ""
    batch_seq: int
    track: str = ""
    t_ms: list[int]
    x_mm: list[float]
    y_mm: list[float]
    theta_rad: list[float]
    t_unix_s: float = 0.0


# --- params/<id> -------------------------------------------------------------------------------
class ApprovedParams(BusMessage, **_tag("ApprovedParams", 1)):
    """The latest approved parameter set of one robot (served and published by the
    coordinator on ``params/<id>``); agents write it to their robot when its version or values
    differ from what is in force."""

    robot_id: str
    params: RobotParams
    campaign_id: str = ""
    note: str = ""
    approved_unix_s: float = 0.0


# --- campaign/<cid>/progress -------------------------------------------------------------------
class CampaignProgress(BusMessage, **_tag("CampaignProgress", 1)):
    """Where a campaign is: ``phase`` (e.g. ``baseline``, ``calibration``, ``estimate``,
    ``publish``, ``confirm``, ``post``, ``done``), ``state`` (``running``, ``done``,
    ``failed``), runs done of total, per-robot phase in ``robots``."""

    campaign_id: str
    fleet: str
    phase: str
    state: Literal["running", "done", "failed"] = "running"
    runs_done: int = 0
    runs_total: int = 0
    robots: dict[str, str] = {}
    message: str = ""
    t_unix_s: float = 0.0


MESSAGE_TYPES: tuple[type[BusMessage], ...] = (
    RobotInfo,
    RunCmd,
    StopCmd,
    SetParamsCmd,
    CmdReply,
    TelemetryBatch,
    RunEvent,
    RunResult,
    Measurement,
    MeasurementAck,
    TruthBatch,
    ApprovedParams,
    CampaignProgress,
)
AnyMessage = (
    RobotInfo
    | RunCmd
    | StopCmd
    | SetParamsCmd
    | CmdReply
    | TelemetryBatch
    | RunEvent
    | RunResult
    | Measurement
    | MeasurementAck
    | TruthBatch
    | ApprovedParams
    | CampaignProgress
)
