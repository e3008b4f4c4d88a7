"""One robot's entities on the bus, as its agent declares them once the robot id is known.

:class:`RobotEndpoints` declares the publishers of ``telemetry`` (DROP), ``event`` and
``result`` (BLOCK), the ``info`` and ``cmd`` queryables, the ``params`` subscriber and the
liveliness token ``robot/<id>/alive``; it numbers the events (``event_seq``) and undeclares
everything on :meth:`close`. Until it is declared, publications are dropped.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import time
from collections.abc import Callable

import zenoh

from odocal.agent import busclient as BC
from odocal.agent.assembly import event_to_bus
from odocal.schemas import bus as B
from odocal.schemas import keys as K
from odocal.schemas import serial_protocol as sp

log = logging.getLogger("odocal.agent.bridge")


class RobotEndpoints:
    """Publishers, queryables, subscriber and liveliness token of one robot (module docstring).

    Parameters
    ----------
    session
        The agent's Zenoh session (its owner closes it).
    keys
        The fleet's key expressions.
    """

    def __init__(self, session: zenoh.Session, keys: K.Keys) -> None:
        self.session = session
        self.keys = keys
        self.robot_id = ""
        self._event_seq = itertools.count()
        self._pubs: dict[str, BC.TypedPublisher] = {}
        self._entities: list = []
        self._token = None
        self._declared = False

    @property
    def declared(self) -> bool:
        """Whether the robot's entities are on the bus."""
        return self._declared

    def declare(
        self,
        robot_id: str,
        *,
        on_info: Callable[[zenoh.Query], None],
        on_cmd: Callable[[zenoh.Query], None],
        on_params: Callable[[zenoh.Sample], None],
    ) -> None:
        """Declare the entities of ``robot_id``, the queryables and subscriber calling back."""
        k = self.keys
        self.robot_id = robot_id
        self._pubs = {
            "telemetry": BC.TypedPublisher(self.session, k.telemetry(robot_id), B.TelemetryBatch),
            "event": BC.TypedPublisher(self.session, k.event(robot_id), B.RunEvent),
            "result": BC.TypedPublisher(self.session, k.result(robot_id), B.RunResult),
        }
        self._entities += [
            self.session.declare_queryable(k.info(robot_id), on_info),
            self.session.declare_queryable(k.cmd(robot_id), on_cmd),
            self.session.declare_subscriber(k.params(robot_id), on_params),
        ]
        self._token = self.session.liveliness().declare_token(k.alive(robot_id))
        self._declared = True

    def close(self) -> None:
        """Undeclare everything (idempotent); publications are dropped from now on."""
        self._declared = False
        for ent in self._entities:
            with contextlib.suppress(zenoh.ZError):
                ent.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        if self._token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
        self._entities.clear()
        self._token = None

    # --- publishing --------------------------------------------------------------------------
    def telemetry(self, batch: B.TelemetryBatch | None) -> None:
        """Publish one telemetry batch (nothing for ``None``)."""
        if batch is not None and self._declared:
            self._pubs["telemetry"].put(batch)

    def event(self, kind: str, run_id: str = "", **fields: object) -> None:
        """Publish an agent-side :class:`~odocal.schemas.bus.RunEvent` of ``kind``."""
        if not self._declared:
            return
        ev = B.RunEvent(
            robot_id=self.robot_id,
            run_id=run_id,
            kind=kind,  # type: ignore[arg-type]
            event_seq=next(self._event_seq),
            t_unix_s=time.time(),
            **fields,  # type: ignore[arg-type]
        )
        self._pubs["event"].put(ev)

    def robot_event(self, ev: sp.Event, run_id: str, now: float) -> None:
        """Publish the RunEvent of the robot's serial ``Event`` frame."""
        if self._declared:
            seq = next(self._event_seq)
            self._pubs["event"].put(event_to_bus(ev, self.robot_id, run_id, seq, now))

    def result(self, result: B.RunResult) -> None:
        """Publish a run's result."""
        if self._declared:
            self._pubs["result"].put(result)
