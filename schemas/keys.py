"""Every Zenoh key expression of odocal, built here and nowhere else.

Key space (prefix ``odocal/<fleet>/``; the fleet defaults to ``default``)::

    odocal/<fleet>/robot/<id>/alive          liveliness token of the robot's agent
    odocal/<fleet>/robot/<id>/info           queryable: RobotInfo
    odocal/<fleet>/robot/<id>/cmd            queryable: RunCmd | StopCmd | SetParamsCmd -> CmdReply
    odocal/<fleet>/robot/<id>/telemetry      publication: TelemetryBatch   (DROP)
    odocal/<fleet>/robot/<id>/event          publication: RunEvent         (BLOCK)
    odocal/<fleet>/robot/<id>/result         publication: RunResult        (BLOCK)
    odocal/<fleet>/robot/<id>/measure        publication: Measurement      (BLOCK)
    odocal/<fleet>/robot/<id>/measure_ack    publication: MeasurementAck   (BLOCK, the coordinator)
    odocal/<fleet>/robot/<id>/truth          publication: TruthBatch       (simulator only)
    odocal/<fleet>/params/<id>               queryable + publication: ApprovedParams
    odocal/<fleet>/campaign/<cid>/progress   publication: CampaignProgress

Every chunk (fleet, robot id, campaign id) is one non-empty run of ``[A-Za-z0-9_.-]``: no
``/``, no Zenoh wildcards (``*``, ``$``), no ``#``/``?``. :func:`check_chunk` enforces that, so
a key built here is always a canonical, wildcard-free key expression; wildcards appear only in
the explicit discovery patterns (:meth:`Keys.all_robots`, ...).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal, get_args

PREFIX = "odocal"
DEFAULT_FLEET = "default"

RobotTopic = Literal[
    "alive", "info", "cmd", "telemetry", "event", "result", "measure", "measure_ack", "truth"
]
ROBOT_TOPICS: tuple[str, ...] = get_args(RobotTopic)

CHUNK_RE = re.compile(r"^[A-Za-z0-9_.-]+$")
MAX_CHUNK = 64


class KeyExprError(ValueError):
    """A key chunk or key expression that is not part of odocal's key space."""


def check_chunk(value: str, what: str = "chunk") -> str:
    """Return ``value`` if it is a valid key chunk (``[A-Za-z0-9_.-]{1,64}``, not ``.``/``..``).

    Raises
    ------
    KeyExprError
        Naming ``what`` and the offending value.
    """
    if not isinstance(value, str) or not CHUNK_RE.match(value) or len(value) > MAX_CHUNK:
        raise KeyExprError(f"{what} {value!r} must be 1-{MAX_CHUNK} characters of [A-Za-z0-9_.-]")
    if value in (".", ".."):
        raise KeyExprError(f"{what} {value!r} is not allowed")
    return value


@dataclass(frozen=True)
class ParsedKey:
    """A key expression taken apart by :func:`parse`.

    ``kind`` is ``robot`` (with ``robot`` and ``topic`` set), ``params`` (``robot`` set) or
    ``campaign`` (``campaign`` set, ``topic`` = ``progress``).
    """

    fleet: str
    kind: Literal["robot", "params", "campaign"]
    robot: str = ""
    topic: str = ""
    campaign: str = ""


@dataclass(frozen=True)
class Keys:
    """Key expressions of one fleet.

    >>> k = Keys("lab")
    >>> k.robot("A", "cmd")
    'odocal/lab/robot/A/cmd'
    >>> k.all_robots("alive")
    'odocal/lab/robot/*/alive'
    """

    fleet: str = DEFAULT_FLEET

    def __post_init__(self) -> None:
        check_chunk(self.fleet, "fleet")

    @property
    def prefix(self) -> str:
        """``odocal/<fleet>``."""
        return f"{PREFIX}/{self.fleet}"

    # --- concrete keys ---------------------------------------------------------------------
    def robot(self, robot_id: str, topic: RobotTopic) -> str:
        """``odocal/<fleet>/robot/<id>/<topic>``."""
        if topic not in ROBOT_TOPICS:
            raise KeyExprError(f"unknown robot topic {topic!r}; one of {', '.join(ROBOT_TOPICS)}")
        return f"{self.prefix}/robot/{check_chunk(robot_id, 'robot id')}/{topic}"

    def alive(self, robot_id: str) -> str:
        return self.robot(robot_id, "alive")

    def info(self, robot_id: str) -> str:
        return self.robot(robot_id, "info")

    def cmd(self, robot_id: str) -> str:
        return self.robot(robot_id, "cmd")

    def telemetry(self, robot_id: str) -> str:
        return self.robot(robot_id, "telemetry")

    def event(self, robot_id: str) -> str:
        return self.robot(robot_id, "event")

    def result(self, robot_id: str) -> str:
        return self.robot(robot_id, "result")

    def measure(self, robot_id: str) -> str:
        return self.robot(robot_id, "measure")

    def measure_ack(self, robot_id: str) -> str:
        return self.robot(robot_id, "measure_ack")

    def truth(self, robot_id: str) -> str:
        return self.robot(robot_id, "truth")

    def params(self, robot_id: str) -> str:
        """``odocal/<fleet>/params/<id>``: the approved parameters of one robot."""
        return f"{self.prefix}/params/{check_chunk(robot_id, 'robot id')}"

    def progress(self, campaign_id: str) -> str:
        """``odocal/<fleet>/campaign/<cid>/progress``."""
        return f"{self.prefix}/campaign/{check_chunk(campaign_id, 'campaign id')}/progress"

    # --- wildcards for discovery and fleet-wide subscriptions ------------------------------
    def all_robots(self, topic: RobotTopic) -> str:
        """``odocal/<fleet>/robot/*/<topic>`` (e.g. every agent's liveliness token)."""
        if topic not in ROBOT_TOPICS:
            raise KeyExprError(f"unknown robot topic {topic!r}")
        return f"{self.prefix}/robot/*/{topic}"

    def all_params(self) -> str:
        """``odocal/<fleet>/params/*``."""
        return f"{self.prefix}/params/*"

    def all_progress(self) -> str:
        """``odocal/<fleet>/campaign/*/progress``."""
        return f"{self.prefix}/campaign/*/progress"

    def everything(self) -> str:
        """``odocal/<fleet>/**``."""
        return f"{self.prefix}/**"


def all_fleets_alive() -> str:
    """``odocal/*/robot/*/alive``: every agent of every fleet."""
    return f"{PREFIX}/*/robot/*/alive"


def parse(key: str) -> ParsedKey:
    """Take a concrete odocal key expression apart.

    >>> parse("odocal/lab/robot/A/result")
    ParsedKey(fleet='lab', kind='robot', robot='A', topic='result', campaign='')

    Raises
    ------
    KeyExprError
        If ``key`` is not one of the shapes of the key space (or holds an invalid chunk).
    """
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != PREFIX:
        raise KeyExprError(f"{key!r} is not an odocal key")
    fleet = check_chunk(parts[1], "fleet")
    kind = parts[2]
    if kind == "robot" and len(parts) == 5 and parts[4] in ROBOT_TOPICS:
        return ParsedKey(fleet, "robot", robot=check_chunk(parts[3], "robot id"), topic=parts[4])
    if kind == "params" and len(parts) == 4:
        return ParsedKey(fleet, "params", robot=check_chunk(parts[3], "robot id"))
    if kind == "campaign" and len(parts) == 5 and parts[4] == "progress":
        return ParsedKey(
            fleet, "campaign", campaign=check_chunk(parts[3], "campaign id"), topic="progress"
        )
    raise KeyExprError(f"{key!r} is not an odocal key")


def robot_of(key: str) -> str:
    """The robot id of a ``robot/<id>/...`` or ``params/<id>`` key."""
    parsed = parse(key)
    if not parsed.robot:
        raise KeyExprError(f"{key!r} names no robot")
    return parsed.robot
