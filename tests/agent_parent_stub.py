"""Test support: the public face of an :class:`~odocal.agent.bridge.Agent`, as its parts see it.

:class:`StubAgent` offers what :class:`~odocal.agent.params_sync.ParamsSync` and
:class:`~odocal.agent.commands.CommandServer` use of their parent, with a scripted link in place
of the serial one, so each part can be tested on its own.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from odocal.agent.commands import CommandServer
from odocal.agent.link import LinkStats
from odocal.agent.params_sync import ParamsSync
from odocal.agent.runs import RunTracker
from odocal.schemas import bus as B
from odocal.schemas import keys as K
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp


class ScriptedLink:
    """Answers each request with the next scripted reply (an exception is raised instead)."""

    def __init__(self, *replies: sp.Message | Exception | Callable[[sp.Message], sp.Message]):
        self.replies = list(replies)
        self.sent: list[sp.Message] = []
        self.connected = threading.Event()
        self.connected.set()
        self.state = "connected"
        self.last_error = ""
        self.hello: sp.Hello | None = None
        self.stats = LinkStats()

    def request(self, build, timeout: float = 1.0, retries: int = 0) -> sp.Message:
        msg = build(len(self.sent))
        self.sent.append(msg)
        reply = self.replies.pop(0)
        if isinstance(reply, Exception):
            raise reply
        return reply(msg) if callable(reply) else reply

    def dropped(self) -> dict[str, int]:
        return {}


class StubAgent:
    """Link, runs, params, commands and the few attributes the parts read."""

    def __init__(self, link: ScriptedLink, robot_id: str = "A") -> None:
        self.link = link
        self.robot_id = robot_id
        self.foreign = ""
        self.port = "stub://A"
        self.keys = K.Keys("stub")
        self.decoder = B.BusDecoder("stub")
        self.serial_timeout_s = 0.1
        self.control = threading.RLock()
        self.runs = RunTracker()
        self.params = ParamsSync(self)
        self.commands = CommandServer(self)
        self.events: list[tuple[str, dict]] = []
        self.jobs: list[Callable[[], None]] = []

    def publish_event(self, kind: str, **fields: object) -> None:
        self.events.append((kind, fields))

    def submit(self, job: Callable[[], None]) -> None:
        self.jobs.append(job)


def params_reply(params: P.RobotParams, seq: int = 0) -> sp.Params:
    """The robot's ``Params`` frame holding ``params``."""
    return sp.Params(seq=0, ref_seq=seq, **sp.params_to_wire(params))
