r"""Bus messages: every publication, query and reply on odocal's Zenoh key space.

Every payload is a **MessagePack map** whose ``"schema"`` entry names the message and its
version, ``"<Name>/<version>"`` (e.g. ``"RunResult/1"``); the Zenoh sample's encoding says the
same, ``application/msgpack;schema=RunResult/1``. A receiver that does not know the name, or
knows it at another version, rejects the payload (see :class:`BusDecoder`). A change to a
message's fields is a new version.

=====================  ==========================  ==============================  ========
message                key (``odocal/<fleet>/...``)  how                             QoS
=====================  ==========================  ==============================  ========
:class:`RobotInfo`     ``robot/<id>/info``         reply to a query (no payload)   —
:class:`RunCmd`,       ``robot/<id>/cmd``          query payload                   —
:class:`StopCmd`,
:class:`SetParamsCmd`
:class:`CmdReply`      ``robot/<id>/cmd``          reply (``ok``: accepted,        —
                                                   ``err``: refused)
:class:`TelemetryBatch`  ``robot/<id>/telemetry``  put                             DROP
:class:`RunEvent`      ``robot/<id>/event``        put                             BLOCK
:class:`RunResult`     ``robot/<id>/result``       put                             BLOCK
:class:`Measurement`   ``robot/<id>/measure``      put                             BLOCK
:class:`MeasurementAck`  ``robot/<id>/measure_ack``  put (the coordinator)         BLOCK
:class:`TruthBatch`    ``robot/<id>/truth``        put (simulator only)            DROP
:class:`ApprovedParams`  ``params/<id>``           reply to a query, and put       BLOCK
:class:`CampaignProgress`  ``campaign/<cid>/progress``  put                        DROP
=====================  ==========================  ==============================  ========
"""

from __future__ import annotations

import functools
import logging
from collections import Counter
from pathlib import Path

import msgspec

from odocal.schemas.bus_messages import (
    CMD_CODES,
    MEASUREMENT_REFUSALS,
    MESSAGE_TYPES,
    AnyMessage,
    ApprovedParams,
    BusMessage,
    CampaignProgress,
    Cmd,
    CmdReply,
    CrossingRecord,
    Direction,
    Edition,
    EndOffsetMM,
    EventKind,
    HeadingDeg,
    LinkInfo,
    Measurement,
    MeasurementAck,
    Procedure,
    Reading,
    RobotInfo,
    RunCmd,
    RunEvent,
    RunId,
    RunResult,
    SegmentRecord,
    SetParamsCmd,
    StopCmd,
    TelemetryBatch,
    TickRecord,
    TruthBatch,
)

__all__ = [
    "AnyMessage",
    "ApprovedParams",
    "BusDecodeError",
    "BusDecoder",
    "BusMessage",
    "CMD_CODES",
    "CampaignProgress",
    "Cmd",
    "CmdReply",
    "CrossingRecord",
    "Direction",
    "ENCODING_PREFIX",
    "EXAMPLES_PATH",
    "Edition",
    "EndOffsetMM",
    "EventKind",
    "HeadingDeg",
    "LinkInfo",
    "MEASUREMENT_REFUSALS",
    "MESSAGE_TYPES",
    "Measurement",
    "MeasurementAck",
    "Procedure",
    "Reading",
    "RobotInfo",
    "RunCmd",
    "RunEvent",
    "RunId",
    "RunResult",
    "SCHEMA_VERSIONS",
    "SegmentRecord",
    "SetParamsCmd",
    "StopCmd",
    "TelemetryBatch",
    "TickRecord",
    "TruthBatch",
    "decode",
    "encode",
    "encoding_of",
    "examples",
    "schema_of",
]

log = logging.getLogger(__name__)

ENCODING_PREFIX = "application/msgpack"
EXAMPLES_PATH = Path(__file__).with_name("bus_examples.json")


def schema_of(msg: BusMessage | type[BusMessage]) -> str:
    """``"<Name>/<version>"`` of a message or message class."""
    cls = msg if isinstance(msg, type) else type(msg)
    return cls.__struct_config__.tag


#: name -> version of every schema this module knows.
SCHEMA_VERSIONS: dict[str, int] = {
    schema_of(c).split("/")[0]: int(schema_of(c).split("/")[1]) for c in MESSAGE_TYPES
}


def encoding_of(msg: BusMessage | type[BusMessage]) -> str:
    """The Zenoh encoding string, ``application/msgpack;schema=<Name>/<version>``."""
    return f"{ENCODING_PREFIX};schema={schema_of(msg)}"


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(AnyMessage)
_raw_decoder = msgspec.msgpack.Decoder()


def encode(msg: BusMessage) -> bytes:
    """MessagePack map of ``msg`` (its ``schema`` entry included)."""
    return _encoder.encode(msg)


class BusDecodeError(ValueError):
    """A payload that is not a valid bus message.

    ``kind``: ``malformed`` (not MessagePack, not a map, or no ``schema``), ``unknown_schema``,
    ``wrong_version`` (a known name at another version), ``invalid`` (a field missing, of the
    wrong type or out of range; ``detail`` names the path, e.g. ``$.params.half_wheelbase_mm``),
    ``unexpected`` (a valid message of a type the receiver does not take here) or
    ``encoding_mismatch`` (the sample's encoding names another schema than the payload).
    ``schema`` is the payload's schema entry when it could be read.
    """

    def __init__(self, kind: str, detail: str, schema: str = "") -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail
        self.schema = schema


def _classify(data: bytes, exc: Exception) -> BusDecodeError:
    try:
        raw = _raw_decoder.decode(data)
    except msgspec.DecodeError as err:
        return BusDecodeError("malformed", f"not MessagePack: {err}")
    if not isinstance(raw, dict):
        return BusDecodeError("malformed", f"a MessagePack {type(raw).__name__}, not a map")
    schema = raw.get("schema")
    if not isinstance(schema, str):
        return BusDecodeError("malformed", "no 'schema' entry")
    name, _, version = schema.partition("/")
    if name not in SCHEMA_VERSIONS:
        return BusDecodeError("unknown_schema", f"unknown schema {schema!r}", schema)
    if version != str(SCHEMA_VERSIONS[name]):
        want = f"{name}/{SCHEMA_VERSIONS[name]}"
        return BusDecodeError(
            "wrong_version", f"schema {schema!r}, this receiver reads {want}", schema
        )
    return BusDecodeError("invalid", f"{schema}: {exc}", schema)


def decode(
    data: bytes | bytearray | memoryview,
    expected: type[BusMessage] | tuple[type[BusMessage], ...] | None = None,
    encoding: str | None = None,
) -> AnyMessage:
    """Decode one bus payload.

    Parameters
    ----------
    data
        The payload bytes.
    expected
        Message class(es) acceptable here (``None``: any bus message).
    encoding
        The Zenoh sample's encoding string, if any: when it carries a ``schema=`` it must name
        the payload's schema.

    Raises
    ------
    BusDecodeError
        See its ``kind``.
    """
    if type(data) is not bytes:
        data = bytes(data)
    try:
        msg = _decoder.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise _classify(data, exc) from None
    if expected is not None and not isinstance(msg, expected):
        names = expected if isinstance(expected, tuple) else (expected,)
        want = ", ".join(schema_of(c) for c in names)
        raise BusDecodeError("unexpected", f"got {schema_of(msg)}, expected {want}", schema_of(msg))
    if encoding:
        declared = declared_schema(encoding)
        if declared and declared != msg.__struct_config__.tag:
            raise BusDecodeError(
                "encoding_mismatch",
                f"encoding says {declared!r}, payload is {schema_of(msg)!r}",
                schema_of(msg),
            )
    return msg


@functools.lru_cache(maxsize=256)
def declared_schema(encoding: str) -> str:
    """The schema an encoding string names (``application/msgpack;schema=RunEvent/1`` ->
    ``RunEvent/1``; ``""`` if it names none). Cached: a fleet sends a handful of encodings."""
    return encoding.split(";schema=", 1)[1] if ";schema=" in encoding else ""


class BusDecoder:
    """A receiver's decoder: never raises, logs and counts every rejected payload.

    ``stats`` counts rejections by :class:`BusDecodeError` kind (``stats.total()`` all of them);
    ``decoded`` counts accepted payloads. Use it inside subscriber and queryable callbacks::

        dec = BusDecoder("coordinator")
        msg = dec.decode(sample.payload.to_bytes(), RunResult, str(sample.encoding))
        if msg is None:
            return          # logged and counted
    """

    def __init__(self, name: str = "bus", logger: logging.Logger | None = None) -> None:
        self.name = name
        self.stats: Counter[str] = Counter()
        self.decoded = 0
        self.last_error: BusDecodeError | None = None
        self._log = logger or log

    @property
    def errors(self) -> int:
        """Total rejected payloads."""
        return sum(self.stats.values())

    def decode(
        self,
        data: bytes | bytearray | memoryview,
        expected: type[BusMessage] | tuple[type[BusMessage], ...] | None = None,
        encoding: str | None = None,
        *,
        source: str = "",
    ) -> AnyMessage | None:
        """The decoded message, or ``None`` (logged at warning level, counted) if rejected."""
        try:
            msg = decode(data, expected, encoding)
        except BusDecodeError as exc:
            self.stats[exc.kind] += 1
            self.last_error = exc
            self._log.warning(
                "%s: rejected payload%s: %s", self.name, f" on {source}" * bool(source), exc
            )
            return None
        except Exception as exc:  # noqa: BLE001 - a receiver must never raise into Zenoh
            self.stats["malformed"] += 1
            self._log.warning("%s: rejected payload: %r", self.name, exc)
            return None
        self.decoded += 1
        return msg


def examples() -> list[BusMessage]:
    """One valid instance of every message type, read from ``bus_examples.json`` beside this
    module (for documentation and client tests)."""
    return msgspec.json.decode(EXAMPLES_PATH.read_bytes(), type=list[AnyMessage])
