"""The serial protocol between an agent (host) and a 3pi+ robot (or the simulated one).

Wire format
-----------
Every message is one frame::

    COBS( payload || crc_hi || crc_lo ) || 0x00

* ``payload`` is a MessagePack array ``[type, seq, field, ...]``. Every number is an integer in
  its **shortest** MessagePack form (positive/negative fixint, uint8/16/32, int8/16/32), every
  text a ``str`` (fixstr/str8); no floats ever cross the link, so the Python codec and the
  firmware's C++ codec produce identical bytes (see ``serial_vectors.json``).
* ``crc`` is CRC-16/CCITT-FALSE (a.k.a. CRC-16/IBM-3740): polynomial 0x1021, initial value
  0xFFFF, no reflection, no final XOR; check value 0x29B1 for ``b"123456789"``; transmitted
  big-endian. (Python: ``binascii.crc_hqx(payload, 0xFFFF)``; avr-libc:
  ``_crc_xmodem_update`` seeded with 0xFFFF.)
* COBS (consistent overhead byte stuffing) removes every 0x00 from the frame body, so 0x00 only
  ever delimits frames and a receiver resynchronises at the next 0x00 after garbage.
* A whole frame, delimiter included, is at most :data:`MAX_FRAME_BYTES` = 64 bytes: the 32U4's
  USB CDC endpoint buffer. The encoder refuses larger messages.
* ``seq`` is a per-sender uint16 counter (wrapping); replies name the request's ``seq`` in
  ``ref_seq``.
* ``t_ms`` (Telemetry, Event) is the robot's clock as the 3pi+'s ``millis()`` gives it: a uint32
  that wraps to 0 every :data:`CLOCK_WRAP_MS` = 2³² ms (49.7 days of uptime). A host unwraps it
  into a monotonic robot time per link session (the agent: :mod:`odocal.agent.robot_clock`).

The messages, their fields and their fixed-point units are in
:mod:`odocal.schemas.serial_messages`; import them from here.

Retransmission: a host that missed the ``Accept`` sends the same ``Run`` again (new ``seq``,
same ``run_id``); a robot already running that ``run_id`` answers ``Accept`` again (it does not
restart the run), and ``Reject(busy)`` only for a *different* ``run_id``. ``Stop`` is answered
with ``Ack`` whether or not a run is in progress.

A run: ``Run`` → ``Accept`` | ``Reject`` → ``Event(run_start)`` → ``Telemetry``… and
``Event(tick)``… → per circuit section one ``Segment`` (straight 0, turn 1, straight 2) and an
``Event(segment_end)`` → ``Result`` → ``Event(run_end)``. An aborted run ends with
``Event(run_abort)`` and a ``Result`` with status ``aborted``. The pose-target procedure
(``umbmark_target``) adds a ``Crossing`` per rising edge of a sensor over the target, sent as it
happens, between ``Event(run_start)`` and ``Result``. A ``Move`` (``move``: turn, straight,
turn, odometry only) is a run request like a ``Run``: the same ``Accept`` / ``Reject``,
retransmission rule and frames (no ticks, no segments), its ``Result`` with procedure 5.

Robustness: :class:`FrameDecoder` never raises on input. Bad COBS, bad CRC, truncated, oversize,
unknown type or a payload that does not match its message's schema are dropped and counted in
:attr:`FrameDecoder.stats` (and logged at debug level).
"""

from __future__ import annotations

import binascii
import logging
from dataclasses import dataclass, fields

import msgspec
from cobs import cobs

from odocal.schemas import params as P
from odocal.schemas.serial_messages import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    SEARCH_MAX_MM,
    TARGET_LINES,
    TARGET_MIN_SIDE_MM,
    TARGET_SLOW_FROM_MM,
    TARGET_SPEED_MM_S,
    AbortReason,
    Accept,
    Ack,
    Crossing,
    Direction,
    Edition,
    Error,
    ErrorCode,
    Event,
    EventKind,
    Fix,
    Hello,
    HelloReq,
    HostMessage,
    Message,
    Move,
    Params,
    ParamsGet,
    ParamsSet,
    Procedure,
    Reject,
    RejectReason,
    Result,
    RobotMessage,
    RobotState,
    Run,
    RunStatus,
    Segment,
    SegmentKind,
    SerialMessage,
    SetId,
    Stop,
    Telemetry,
)

__all__ = [
    "AbortReason",
    "Accept",
    "Ack",
    "Crossing",
    "CLOCK_WRAP_MS",
    "DELIMITER",
    "DecoderStats",
    "Direction",
    "Edition",
    "Error",
    "ErrorCode",
    "Event",
    "EventKind",
    "Fix",
    "FrameDecoder",
    "FrameError",
    "Hello",
    "HelloReq",
    "HostMessage",
    "MAX_FRAME_BYTES",
    "MESSAGE_TYPES",
    "Message",
    "Move",
    "PROTOCOL_VERSION",
    "Params",
    "ParamsGet",
    "ParamsSet",
    "Procedure",
    "Reject",
    "RejectReason",
    "Result",
    "RobotMessage",
    "RobotState",
    "Run",
    "RunStatus",
    "SEARCH_MAX_MM",
    "Segment",
    "SegmentKind",
    "SeqCounter",
    "SerialMessage",
    "SetId",
    "Stop",
    "TARGET_LINES",
    "TARGET_MIN_SIDE_MM",
    "TARGET_SLOW_FROM_MM",
    "TARGET_SPEED_MM_S",
    "Telemetry",
    "crc16",
    "decode_frame",
    "encode",
    "encode_payload",
    "params_from_wire",
    "params_to_wire",
    "quantize_params",
]

log = logging.getLogger(__name__)

MAX_FRAME_BYTES = 64
DELIMITER = b"\x00"
#: The robot clock's period: ``t_ms`` on the wire is ``millis() mod 2**32``.
CLOCK_WRAP_MS = 1 << 32

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(Message)


class FrameError(ValueError):
    """A frame that cannot be decoded; ``kind`` is the :class:`DecoderStats` counter name."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, unreflected, no xorout)."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_payload(msg: SerialMessage) -> bytes:
    """The MessagePack array ``[type, seq, ...]`` of ``msg`` (no CRC, no framing)."""
    return _encoder.encode(msg)


def encode(msg: SerialMessage) -> bytes:
    """One complete frame for ``msg``, delimiter included.

    Raises
    ------
    ValueError
        If the frame would exceed :data:`MAX_FRAME_BYTES` (a message with too long a string).
    """
    payload = encode_payload(msg)
    body = cobs.encode(payload + crc16(payload).to_bytes(2, "big"))
    if len(body) + 1 > MAX_FRAME_BYTES:
        raise ValueError(f"{type(msg).__name__} frame is {len(body) + 1} bytes > {MAX_FRAME_BYTES}")
    return body + DELIMITER


def decode_frame(body: bytes) -> Message:
    """Decode one frame body (without its 0x00 delimiter).

    Raises
    ------
    FrameError
        ``oversize``, ``bad_cobs``, ``truncated``, ``bad_crc``, ``unknown_type`` or
        ``bad_payload``.
    """
    if len(body) + 1 > MAX_FRAME_BYTES:
        raise FrameError("oversize", f"{len(body) + 1} bytes")
    try:
        raw = cobs.decode(body)
    except cobs.DecodeError as exc:
        raise FrameError("bad_cobs", str(exc)) from None
    if len(raw) < 4:  # smallest payload [t, s] is 3 bytes, plus 2 of CRC
        raise FrameError("truncated", f"{len(raw)} bytes after COBS")
    payload, crc = raw[:-2], int.from_bytes(raw[-2:], "big")
    if crc16(payload) != crc:
        raise FrameError("bad_crc", f"got {crc:#06x}, computed {crc16(payload):#06x}")
    try:
        return _decoder.decode(payload)
    except msgspec.ValidationError as exc:
        text = str(exc)
        kind = "unknown_type" if text.startswith("Invalid value") and "$[0]" in text else None
        raise FrameError(kind or "bad_payload", text) from None
    except msgspec.DecodeError as exc:
        raise FrameError("bad_payload", str(exc)) from None


@dataclass
class DecoderStats:
    """Counters of a :class:`FrameDecoder`; every dropped frame increments exactly one."""

    frames: int = 0
    oversize: int = 0
    bad_cobs: int = 0
    truncated: int = 0
    bad_crc: int = 0
    unknown_type: int = 0
    bad_payload: int = 0

    @property
    def dropped(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self) if f.name != "frames")


class FrameDecoder:
    """Incremental decoder: feed it whatever the port returned, get whole messages back.

    Bytes are buffered until a 0x00 delimiter. A frame body longer than the limit is discarded
    up to the next delimiter (counted once as ``oversize``); empty frames (two delimiters in a
    row, e.g. a sender flushing the line) are ignored silently.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.stats = DecoderStats()

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:])
                return out
            self._append(data[start:end])
            body, overflow = bytes(self._buf), self._overflow
            self._buf.clear()
            self._overflow = False
            start = end + 1
            if overflow:
                self.stats.oversize += 1
                log.debug("dropped oversize frame")
                continue
            if not body:
                continue
            try:
                out.append(decode_frame(body))
                self.stats.frames += 1
            except FrameError as exc:
                setattr(self.stats, exc.kind, getattr(self.stats, exc.kind) + 1)
                log.debug("dropped frame: %s", exc)

    def _append(self, chunk: bytes) -> None:
        if self._overflow:
            return
        self._buf += chunk
        if len(self._buf) + 1 > MAX_FRAME_BYTES:
            self._buf.clear()
            self._overflow = True


class SeqCounter:
    """A sender's wrapping uint16 sequence counter."""

    def __init__(self, start: int = 0) -> None:
        self._next = start & 0xFFFF

    def __call__(self) -> int:
        value = self._next
        self._next = (value + 1) & 0xFFFF
        return value


# --- parameter conversions -------------------------------------------------------------------
def params_to_wire(p: P.RobotParams) -> dict[str, int]:
    """The integer fields of ``ParamsSet``/``Params``/``Hello`` for a parameter set."""
    return {
        "version": p.version,
        "wheel_radius_left_um": round(p.wheel_radius_left_mm * 1000),
        "wheel_radius_right_um": round(p.wheel_radius_right_mm * 1000),
        "half_wheelbase_um": round(p.half_wheelbase_mm * 1000),
        "counts_per_rev_milli": round(p.counts_per_rev * 1000),
    }


def params_from_wire(msg: Params | Hello | ParamsSet, provenance: P.Provenance | None = None):
    """The :class:`~odocal.schemas.params.RobotParams` a wire message carries (validated).

    Raises
    ------
    odocal.schemas.params.ParamsError
        If the robot reports a set outside the bounds (e.g. a corrupt EEPROM).
    """
    version = msg.params_version if isinstance(msg, Hello) else msg.version
    return P.validate(
        {
            "wheel_radius_left_mm": msg.wheel_radius_left_um / 1000,
            "wheel_radius_right_mm": msg.wheel_radius_right_um / 1000,
            "half_wheelbase_mm": msg.half_wheelbase_um / 1000,
            "counts_per_rev": msg.counts_per_rev_milli / 1000,
            "version": version,
            "provenance": msgspec.to_builtins(provenance or P.Provenance(source="robot")),
        }
    )


def quantize_params(p: P.RobotParams) -> P.RobotParams:
    """``p`` rounded to what the wire (and so the robot) can hold: µm and milli-counts."""
    w = params_to_wire(p)
    return P.validate(
        {
            "wheel_radius_left_mm": w["wheel_radius_left_um"] / 1000,
            "wheel_radius_right_mm": w["wheel_radius_right_um"] / 1000,
            "half_wheelbase_mm": w["half_wheelbase_um"] / 1000,
            "counts_per_rev": w["counts_per_rev_milli"] / 1000,
            "version": p.version,
            "provenance": msgspec.to_builtins(p.provenance),
        }
    )
