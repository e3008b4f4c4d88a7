"""The serial messages: one msgspec Struct per frame type, encoded as ``[type, seq, ...fields]``,
and the integer codes their fields carry. :mod:`odocal.schemas.serial_protocol` frames them and
is the module every side imports them from.

Fixed-point units on the wire: lengths in micrometres (µm), angles in microradians (µrad,
counter-clockwise positive, unwrapped: a robot that turned two laps CCW reports ≈ 4π·10⁶),
times in milliseconds since the robot booted, counts per revolution in thousandths of a count
(358.331 → 358331), speeds in mm/s, encoder counts as int32 cumulative since power-up.

Messages (``type`` code, then the fields after ``seq``)
-------------------------------------------------------
Host → robot:

==  ==========  ======================================================================
1   HelloReq    protocol_version
2   ParamsGet   —
3   ParamsSet   version, wheel_radius_left_um, wheel_radius_right_um, half_wheelbase_um,
                counts_per_rev_milli (validated by the robot before storing)
4   Run         run_id (uint32), procedure (:class:`Procedure` 0..4; 5 decodes but is refused
                ``bad_argument``: a ``move`` comes as a ``Move``), direction
                (:class:`Direction`; ``turn_around``: which way it turns), laps, speed_mm_s,
                size_mm (square side, strip or circuit straight length; ``umbmark_target``:
                the square side, at least
                :data:`TARGET_MIN_SIDE_MM`; ``turn_around``: the most line it follows),
                telemetry_period_ms (0 = no telemetry), start_on_button (0 now, 1 wait for
                button A)
5   Stop        —
6   SetId       robot_id (≤ 8 chars of ``[A-Za-z0-9_-]``)
7   Move        run_id (uint32), turn_cdeg (−18000..18000: the first turn on the spot,
                centidegrees, CCW positive), distance_mm (0..5000: the straight leg),
                final_turn_cdeg (−18000..18000), speed_mm_s (10..1000), telemetry_period_ms,
                start_on_button (the ``move`` procedure, below)
==  ==========  ======================================================================

Robot → host:

==  ==========  ======================================================================
16  Hello       protocol_version, firmware_version, robot_id, edition (:class:`Edition`),
                state (:class:`RobotState`), params_version, wheel_radius_left_um,
                wheel_radius_right_um, half_wheelbase_um, counts_per_rev_milli
17  Params      ref_seq, version, wheel_radius_left_um, wheel_radius_right_um,
                half_wheelbase_um, counts_per_rev_milli — what is **stored now** (the answer
                to ParamsGet and to ParamsSet: the host compares it with what it sent)
18  Accept      ref_seq, run_id
19  Reject      ref_seq, reason (:class:`RejectReason`)
20  Telemetry   t_ms, counts_left, counts_right, x_um, y_um, theta_urad (odometry with the
                parameters in force), sensors (5 calibrated readings 0–1000, DN1..DN5)
21  Event       run_id, kind (:class:`EventKind`), t_ms, counts_left, counts_right, arg
                (tick: bitmask of the outer sensors whose reading rose, 1 = DN1, 2 = DN5;
                segment_end: segment index; run_abort: :class:`AbortReason`; else 0)
22  Segment     run_id, index, kind (:class:`SegmentKind`), delta_left, delta_right (encoder
                counts between the two tick rising edges that bound the section),
                duration_ms
23  Result      run_id, procedure (0..5), status (:class:`RunStatus`), n_segments, x_um, y_um,
                theta_urad (final odometry pose, relative to the run's start pose),
                distance_um (linear test: the odometric forward distance between the two
                tick rising edges, D = π(R_l Δe_l + R_r Δe_r)/C with the radii in force —
                the seed's D = 2πRN/C for equal radii; else 0)
24  Error       ref_seq, code (:class:`ErrorCode`); for ``bad_frame``/``unknown_type`` the
                request could not be trusted, so ``ref_seq`` is 0 (hosts must not match
                frame errors to requests; they time out and retry)
25  Ack         ref_seq (for Stop and SetId)
26  Crossing    run_id, fix (:class:`Fix`), line (the k-th rising edge of this sensor within
                the fix, from 0), sensor (0..4 = DN1..DN5), counts_left, counts_right (int32
                cumulative counts of the control period whose sample fired the edge)
==  ==========  ======================================================================

The pose-target procedure (``umbmark_target``)
-----------------------------------------------
The robot stands at the station's UMBmark start S facing the pose target
(:mod:`odocal.schemas.station`; target frame: S at the origin, x towards the target). It drives
the blind UMBmark square as ``umbmark`` does, except on its first leg: from
:data:`TARGET_SLOW_FROM_MM` of odometric progress to the leg's end it drives at
:data:`TARGET_SPEED_MM_S` and reports every rising edge of each of the five sensors as a
``Crossing`` with ``fix`` 0 (the *start* fix). After the last turn (back at S by odometry, facing
the target) it **searches**: forward at :data:`TARGET_SPEED_MM_S` under heading hold, reporting
rising edges with ``fix`` 1, until every sensor has seen :data:`TARGET_LINES` lines (then it
stops: ``Result`` ok) or it has travelled :data:`SEARCH_MAX_MM` (then ``Result`` aborted and
``Event(run_abort, target_not_found)``). Edges follow the tick rule: a reading rises through the
threshold, re-arms at or below threshold − hysteresis, and the first sample of each fix sets the
state without an edge. Why these numbers: the default target's first leading edge is 270.5 mm
past S and its last 470.5 mm; a sensor 38 mm ahead of the axle meets them at 232.5 mm and
432.5 mm of axle travel, so a robot slowing from 70 mm/s (10 mm at 200 mm/s²) from 180 mm has
crossed 40 mm at 30 mm/s before the first edge, and the 500 mm leg ends 67 mm past the last one
(the square must be at least :data:`TARGET_MIN_SIDE_MM`). From any search start the target
serves (|x|, |y| ≤ 200 mm, |θ| ≤ 15°) the last line is at most 690 mm of travel away, so
750 mm is enough, and short of wandering off the station. The pose fix needs 30 mm/s
(``notes/station.md``).

Transitions between runs on the station (``turn_around``, ``move``)
-------------------------------------------------------------------
``turn_around`` (a ``Run`` with procedure 4): the robot follows the line at ``speed_mm_s`` with
the circuit's line follower (ticks are crossed as on the circuit but send no ``Event(tick)``
and no ``Segment``). When the line ends — the line follower's *line lost* condition, the rule
by which a circuit aborts — it ramps down, stops, settles, turns on the spot by 180° in
``direction`` (odometric, as a UMBmark turn; ccw = to the left), settles, and sends ``Result``
ok (the odometry pose relative to the run's start) and ``Event(run_end)``. The line not seen
at the first sample aborts with ``line_lost``; more than ``size_mm`` of travel without the
line's end aborts with :attr:`AbortReason.LINE_END_NOT_FOUND`.

``move`` (a ``Move``, tag 7; accepted, refused and reported exactly like a ``Run``:
``Accept``, ``Event(run_start)``, telemetry, ``Result`` with procedure 5, ``Event(run_end)``):
odometry only, no line sensing. The robot turns on the spot by ``turn_cdeg``, settles, drives
``distance_mm`` straight along its new heading under heading hold with a UMBmark leg's
trapezoid at ``speed_mm_s``, settles, turns by ``final_turn_cdeg`` and settles; a zero part
is skipped. ``Result`` carries the odometry pose relative to the move's start. A ``Run`` with
procedure 5 is refused ``bad_argument``.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated

import msgspec

from odocal.schemas import params as P

PROTOCOL_VERSION = 1

#: ``umbmark_target``: crossing speed over the pose target (start fix on leg 1, and the search).
TARGET_SPEED_MM_S = 30
#: ``umbmark_target``: odometric progress along leg 1 from which the robot slows to
#: :data:`TARGET_SPEED_MM_S` and records the start fix (to the leg's end).
TARGET_SLOW_FROM_MM = 180
#: ``umbmark_target``: the smallest square side (the target must lie within leg 1).
TARGET_MIN_SIDE_MM = 490
#: ``umbmark_target``: lines per sensor that complete the end fix (the target's three).
TARGET_LINES = 3
#: ``umbmark_target``: the search gives up (``target_not_found``) after this much travel.
SEARCH_MAX_MM = 750

U8 = Annotated[int, msgspec.Meta(ge=0, le=0xFF)]
U16 = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]
U32 = Annotated[int, msgspec.Meta(ge=0, le=0xFFFFFFFF)]
I32 = Annotated[int, msgspec.Meta(ge=-(2**31), le=2**31 - 1)]
Flag = Annotated[int, msgspec.Meta(ge=0, le=1)]
Reading = Annotated[int, msgspec.Meta(ge=0, le=1000)]
RobotId = Annotated[str, msgspec.Meta(min_length=1, max_length=8, pattern=r"^[A-Za-z0-9_-]+\Z")]
VersionText = Annotated[str, msgspec.Meta(max_length=12)]
Sensors = Annotated[list[Reading], msgspec.Meta(min_length=5, max_length=5)]
# Parameter fields are plain integers on the wire: the bounds are checked by the receiver
# (``params_from_wire``) so a robot answers an out-of-bounds ``ParamsSet`` with
# ``Error(params_out_of_bounds)`` and a host can still read a ``Hello`` with a corrupt EEPROM.
RadiusUm = I32
HalfWheelbaseUm = I32
CountsMilli = I32
ParamsVersion = Annotated[int, msgspec.Meta(ge=0, le=P.VERSION_MAX)]


class Procedure(IntEnum):
    """``Run.procedure`` (0..4) and ``Result.procedure`` (0..5; 5 = a ``Move``'s run)."""

    CIRCUIT = 0
    LINEAR = 1
    UMBMARK = 2
    UMBMARK_TARGET = 3
    TURN_AROUND = 4
    MOVE = 5  # a ``Move`` message, never a ``Run``


class Direction(IntEnum):
    CCW = 0
    CW = 1


class Edition(IntEnum):
    STANDARD = 0
    TURTLE = 1
    HYPER = 2


class RobotState(IntEnum):
    IDLE = 0
    RUNNING = 1
    WAITING_BUTTON = 2


class RejectReason(IntEnum):
    BUSY = 1
    BAD_ARGUMENT = 2
    UNSUPPORTED = 3
    PROTOCOL_VERSION = 4


class EventKind(IntEnum):
    RUN_START = 0
    TICK = 1
    SEGMENT_END = 2
    RUN_END = 3
    RUN_ABORT = 4
    WAITING_BUTTON = 5


class AbortReason(IntEnum):
    """``Event(run_abort).arg``; 6: ``turn_around`` followed ``size_mm`` of line, no end."""

    STOP = 1
    LINE_LOST = 2
    TIMEOUT = 3
    POWER = 4
    TARGET_NOT_FOUND = 5
    LINE_END_NOT_FOUND = 6


class SegmentKind(IntEnum):
    STRAIGHT = 0
    TURN = 1


class RunStatus(IntEnum):
    OK = 0
    ABORTED = 1


class Fix(IntEnum):
    """Which pose fix a ``Crossing`` belongs to (``umbmark_target``)."""

    START = 0
    END = 1


class ErrorCode(IntEnum):
    BAD_FRAME = 1
    UNKNOWN_TYPE = 2
    PARAMS_OUT_OF_BOUNDS = 3
    EEPROM = 4
    BAD_STATE = 5


class SerialMessage(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """Base of every serial message: encoded as ``[type, seq, ...fields]``."""

    seq: U16


# --- host -> robot ---------------------------------------------------------------------------
class HelloReq(SerialMessage, tag=1):
    protocol_version: U8 = PROTOCOL_VERSION


class ParamsGet(SerialMessage, tag=2):
    pass


class ParamsSet(SerialMessage, tag=3):
    version: ParamsVersion
    wheel_radius_left_um: RadiusUm
    wheel_radius_right_um: RadiusUm
    half_wheelbase_um: HalfWheelbaseUm
    counts_per_rev_milli: CountsMilli


class Run(SerialMessage, tag=4):
    """A run request. ``procedure`` 0..4 are run; 5 (``move``) decodes but is refused
    ``Reject(bad_argument)`` (a move comes as a :class:`Move`); 6 and above are a bad payload."""

    run_id: U32
    procedure: Annotated[int, msgspec.Meta(ge=0, le=5)]
    direction: Annotated[int, msgspec.Meta(ge=0, le=1)]
    laps: Annotated[int, msgspec.Meta(ge=1, le=10)] = 1
    speed_mm_s: Annotated[int, msgspec.Meta(ge=10, le=1000)] = 70
    size_mm: Annotated[int, msgspec.Meta(ge=100, le=5000)] = 500
    telemetry_period_ms: Annotated[int, msgspec.Meta(ge=0, le=60000)] = 100
    start_on_button: Flag = 0


class Stop(SerialMessage, tag=5):
    pass


class SetId(SerialMessage, tag=6):
    robot_id: RobotId


#: A turn of a ``Move``: centidegrees, CCW positive, at most half a turn either way.
TurnCdeg = Annotated[int, msgspec.Meta(ge=-18000, le=18000)]


class Move(SerialMessage, tag=7):
    """The ``move`` procedure: turn, straight leg, final turn (module docstring).

    On the wire ``[7, seq, run_id, turn_cdeg, distance_mm, final_turn_cdeg, speed_mm_s,
    telemetry_period_ms, start_on_button]``, at most 26 bytes of MessagePack. The golden vector
    ``move_turn_leg_turn`` (seq 20, run 70004, −90°, 250 mm, +45.5°, 70 mm/s, 100 ms, 0) is the
    payload ``99 07 14 ce00011174 d1dcd8 ccfa cd11c6 46 64 00`` (fixarray 9, fixint 7, fixint 20,
    uint32, int16 −9000, uint8 250, uint16 4550, fixints), CRC ``5d0c``, framed
    ``05 99 07 14 ce 0e 01 11 74 d1 dc d8 cc fa cd 11 c6 46 64 03 5d 0c 00``.
    """

    run_id: U32
    turn_cdeg: TurnCdeg
    distance_mm: Annotated[int, msgspec.Meta(ge=0, le=5000)]
    final_turn_cdeg: TurnCdeg
    speed_mm_s: Annotated[int, msgspec.Meta(ge=10, le=1000)] = 70
    telemetry_period_ms: Annotated[int, msgspec.Meta(ge=0, le=60000)] = 100
    start_on_button: Flag = 0


# --- robot -> host ---------------------------------------------------------------------------
class Hello(SerialMessage, tag=16):
    protocol_version: U8
    firmware_version: VersionText
    robot_id: RobotId
    edition: Annotated[int, msgspec.Meta(ge=0, le=2)]
    state: Annotated[int, msgspec.Meta(ge=0, le=2)]
    params_version: ParamsVersion
    wheel_radius_left_um: RadiusUm
    wheel_radius_right_um: RadiusUm
    half_wheelbase_um: HalfWheelbaseUm
    counts_per_rev_milli: CountsMilli


class Params(SerialMessage, tag=17):
    ref_seq: U16
    version: ParamsVersion
    wheel_radius_left_um: RadiusUm
    wheel_radius_right_um: RadiusUm
    half_wheelbase_um: HalfWheelbaseUm
    counts_per_rev_milli: CountsMilli


class Accept(SerialMessage, tag=18):
    ref_seq: U16
    run_id: U32


class Reject(SerialMessage, tag=19):
    ref_seq: U16
    reason: U8


class Telemetry(SerialMessage, tag=20):
    t_ms: U32
    counts_left: I32
    counts_right: I32
    x_um: I32
    y_um: I32
    theta_urad: I32
    sensors: Sensors


class Event(SerialMessage, tag=21):
    run_id: U32
    kind: Annotated[int, msgspec.Meta(ge=0, le=5)]
    t_ms: U32
    counts_left: I32
    counts_right: I32
    arg: I32 = 0


class Segment(SerialMessage, tag=22):
    run_id: U32
    index: U8
    kind: Annotated[int, msgspec.Meta(ge=0, le=1)]
    delta_left: I32
    delta_right: I32
    duration_ms: U32


class Result(SerialMessage, tag=23):
    run_id: U32
    procedure: Annotated[int, msgspec.Meta(ge=0, le=5)]
    status: Annotated[int, msgspec.Meta(ge=0, le=1)]
    n_segments: U8
    x_um: I32
    y_um: I32
    theta_urad: I32
    distance_um: I32 = 0


class Error(SerialMessage, tag=24):
    ref_seq: U16
    code: U8


class Ack(SerialMessage, tag=25):
    ref_seq: U16


class Crossing(SerialMessage, tag=26):
    run_id: U32
    fix: Annotated[int, msgspec.Meta(ge=0, le=1)]
    line: Annotated[int, msgspec.Meta(ge=0, le=15)]
    sensor: Annotated[int, msgspec.Meta(ge=0, le=4)]
    counts_left: I32
    counts_right: I32


HostMessage = HelloReq | ParamsGet | ParamsSet | Run | Stop | SetId | Move
RobotMessage = (
    Hello | Params | Accept | Reject | Telemetry | Event | Segment | Result | Error | Ack | Crossing
)
Message = HostMessage | RobotMessage
MESSAGE_TYPES: tuple[type[SerialMessage], ...] = (
    HelloReq,
    ParamsGet,
    ParamsSet,
    Run,
    Stop,
    SetId,
    Move,
    Hello,
    Params,
    Accept,
    Reject,
    Telemetry,
    Event,
    Segment,
    Result,
    Error,
    Ack,
    Crossing,
)
