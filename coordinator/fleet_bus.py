"""The coordinator's side of the bus: discovery, commands, results, measurements, parameters.

One :class:`FleetBus` per coordinator session, built on the agent package's
:class:`~odocal.agent.busclient.BusClient` (the one bus client of the project). It subscribes
once, through a single ordered subscriber, to the whole fleet's
``robot/*/{event,result,measure,telemetry,truth}`` (so a run's telemetry and events are
handled before its result), watches liveliness, serves ``params/*`` from a callback (the
store), and lets campaign workers wait on what they need with timeouts:

* :meth:`FleetBus.discover` — liveliness tokens as candidates, adopted when ``info`` answers;
* :meth:`FleetBus.run` — a ``RunCmd`` query to ``robot/<id>/cmd``, answered ``accepted`` or an
  error :class:`~odocal.schemas.bus.CmdReply`;
* :meth:`FleetBus.wait_result` / :meth:`FleetBus.wait_measurement` — the run's
  ``RunResult`` and (UMBmark) its end-pose ``Measurement``; a robot whose liveliness token
  disappears wakes its waiters with :class:`RobotLost`;
* :meth:`FleetBus.publish_params` / :meth:`FleetBus.wait_params_in_force` — a new approved set
  published on ``params/<id>`` and the agent's ``params_in_force`` announcement after its
  read-back.

Hooks (:attr:`FleetBus.on_result`, ...) run **before** waiters are woken, in Zenoh's callback
thread, so a result is persisted before anything acts on it (``raw`` is the payload as it
arrived, once it validated). Payloads that do not decode are logged and counted
(:attr:`FleetBus.decoder`), never raised.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import zenoh

from odocal.agent import busclient as BC
from odocal.agent.busclient import BusClient
from odocal.schemas import bus
from odocal.schemas.params import RobotParams

log = logging.getLogger(__name__)


#: How long a run command waits for the agent's answer (s). The agent answers once the robot
#: accepted, after up to two serial tries of ``serial_timeout_s`` (5 s each on the simulator's
#: virtual clock); a loaded bus adds to it. A healthy robot answers in well under a second, so
#: the wait matters only when something is slow, and then a late acceptance must not become a
#: second run (``runner._accepted_late``).
RUN_COMMAND_TIMEOUT_S = 15.0


class RobotLost(RuntimeError):
    """The robot's agent left the bus (liveliness token gone) while we waited on it."""


@dataclass
class Adoption:
    """What :meth:`FleetBus.adopt` found: robots adopted, tokens with no robot behind them
    (no valid ``info``), and real or unasked candidates beyond the limit."""

    adopted: list[str] = field(default_factory=list)
    not_robots: list[str] = field(default_factory=list)
    left_out: list[str] = field(default_factory=list)


#: Results and measurements kept for runners that have not asked for them yet; beyond this the
#: oldest are dropped (a flood of messages for runs nobody waits for stays bounded).
PENDING_LIMIT = 4096


def _keep(table: dict, key: tuple[str, str], msg: object) -> None:
    """``table[key] = msg``, dropping the oldest entries beyond :data:`PENDING_LIMIT`."""
    table.pop(key, None)
    table[key] = msg
    while len(table) > PENDING_LIMIT:
        table.pop(next(iter(table)))


class FleetBus:
    """Coordinator bus client.

    Parameters
    ----------
    session
        An open Zenoh session (the caller closes it after :meth:`close`).
    fleet
        Fleet name (key prefix ``odocal/<fleet>/``).
    params_source
        ``robot_id -> RobotParams | None``: the latest approved set, served on ``params/<id>``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        params_source: Callable[[str], RobotParams | None] | None = None,
        command_timeout_s: float = RUN_COMMAND_TIMEOUT_S,
    ) -> None:
        self.command_timeout_s = command_timeout_s
        self.session = session
        self.client = BusClient(session, fleet, name="coordinator")
        self.keys = self.client.keys
        self.decoder = self.client.decoder
        self.fleet = fleet
        self._params_source = params_source or (lambda _rid: None)
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)  # robots, parameters in force, closing
        self._robot_conds: dict[str, threading.Condition] = {}  # a robot's results, measures
        self._open = True
        self._cancelled = False  # cancel_waits(): every waiter returns at once
        self.alive: set[str] = set()
        self._gone_epoch: dict[str, int] = {}
        # by (robot, run): a message is only ever handed to the runner of the robot it came from
        self._results: dict[tuple[str, str], bus.RunResult] = {}
        self._measures: dict[tuple[str, str], bus.Measurement] = {}
        self._in_force: dict[str, RobotParams] = {}
        self.on_result: list[Callable[[bus.RunResult, bytes], None]] = []
        self.on_event: list[Callable[[bus.RunEvent, bytes], None]] = []
        self.on_measurement: list[Callable[[bus.Measurement], None]] = []
        self.on_telemetry: list[Callable[[bus.TelemetryBatch], None]] = []
        self.on_truth: list[Callable[[bus.TruthBatch], None]] = []
        #: ``f(topic, key, payload, encoding)`` for every telemetry and truth sample, undecoded
        #: (the recording's own process decodes them; nothing here does unless it must)
        self.on_bulk: list[Callable[[str, str, bytes, str], None]] = []
        self.client.watch_robots(self._on_alive)
        self.client.subscribe_ordered(
            {
                "result": (None, self._on_result),
                "event": (None, self._on_event),
                "measure": (bus.Measurement, self._on_measure),
                "telemetry": (None, self._on_telemetry),
                "truth": (None, self._on_truth),
            },
        )
        self.client.serve_params(self._approved)

    def cancel_waits(self) -> None:
        """Make every wait of this bus return now (its "nothing came" value); sending commands
        still works (a stopping campaign stops its robots)."""
        with self._cond:
            self._cancelled = True
            self._cond.notify_all()
            for cond in self._robot_conds.values():
                cond.notify_all()

    @property
    def waiting(self) -> bool:
        """Whether waits may still block (open and not cancelled)."""
        return self._open and not self._cancelled

    def close(self) -> None:
        """Undeclare everything (the session stays open)."""
        self.client.close()
        with self._cond:
            self._open = False
            self._cond.notify_all()
            for cond in self._robot_conds.values():
                cond.notify_all()

    def _robot_cond(self, robot: str) -> threading.Condition:
        """The condition a robot's keyed waiters wait on (lock held): a result wakes only the
        runner of its robot, not every runner of the fleet."""
        cond = self._robot_conds.get(robot)
        if cond is None:
            cond = self._robot_conds[robot] = threading.Condition(self._lock)
        return cond

    # --- callbacks (Zenoh threads) -----------------------------------------------------------
    def _on_alive(self, robot: str, up: bool) -> None:
        with self._cond:
            if up:
                self.alive.add(robot)
            else:
                self.alive.discard(robot)
                self._gone_epoch[robot] = self._gone_epoch.get(robot, 0) + 1
                self._robot_cond(robot).notify_all()
            self._cond.notify_all()
        log.info("robot %s %s", robot, "joined" if up else "left")

    def _hooks(self, hooks: list, *args) -> None:
        """Run hooks; one that raises (e.g. a full store) is logged and does not keep the
        message from its waiters, who then meet the same error themselves."""
        for hook in hooks:
            try:
                hook(*args)
            except Exception:  # noqa: BLE001 - never raise into Zenoh, never drop the message
                log.exception("hook %r failed", hook)

    def _on_result(self, key: str, data: bytes, encoding: str) -> None:
        # taken undecoded (like telemetry) so that hooks get the payload as it arrived
        msg = BC.decode_payload(self.decoder, key, data, encoding, bus.RunResult)
        if msg is None:
            return
        self._hooks(self.on_result, msg, data)
        with self._cond:
            _keep(self._results, (msg.robot_id, msg.run_id), msg)
            self._robot_cond(msg.robot_id).notify_all()

    def _on_event(self, key: str, data: bytes, encoding: str) -> None:
        msg = BC.decode_payload(self.decoder, key, data, encoding, bus.RunEvent)
        if msg is None:
            return
        self._hooks(self.on_event, msg, data)
        if msg.kind == "params_in_force" and msg.params is not None:
            with self._cond:
                self._in_force[msg.robot_id] = msg.params
                self._cond.notify_all()

    def _on_measure(self, msg: bus.Measurement) -> None:
        self._hooks(self.on_measurement, msg)
        with self._cond:
            _keep(self._measures, (msg.robot_id, msg.run_id), msg)
            self._robot_cond(msg.robot_id).notify_all()

    def _bulk(self, topic, cls, hooks, key: str, data: bytes, encoding: str) -> None:
        """A telemetry or truth sample: handed on undecoded, decoded only for typed hooks
        (nobody hooked, no recording: dropped as it is)."""
        for hook in self.on_bulk:
            hook(topic, key, data, encoding)
        if hooks:
            msg = BC.decode_payload(self.decoder, key, data, encoding, cls)
            if msg is not None:
                for hook in hooks:
                    hook(msg)

    def _on_telemetry(self, key: str, data: bytes, encoding: str) -> None:
        self._bulk("telemetry", bus.TelemetryBatch, self.on_telemetry, key, data, encoding)

    def _on_truth(self, key: str, data: bytes, encoding: str) -> None:
        self._bulk("truth", bus.TruthBatch, self.on_truth, key, data, encoding)

    def _approved(self, robot: str) -> bus.ApprovedParams | None:
        params = self._params_source(robot)
        return None if params is None else self._approval(robot, params)

    @staticmethod
    def _approval(robot: str, params: RobotParams) -> bus.ApprovedParams:
        return bus.ApprovedParams(
            robot_id=robot,
            params=params,
            campaign_id=params.provenance.campaign,
            approved_unix_s=time.time(),
        )

    # --- waiting -----------------------------------------------------------------------------
    def wait_for_robots(
        self, *, expect: int | None = None, robots: Iterable[str] | None = None, timeout: float
    ) -> set[str]:
        """Wait until ``expect`` tokens (or every one of ``robots``) are alive; return who is.
        Tokens only: :meth:`discover` is what adopts robots for a campaign."""
        wanted = set(robots or ())

        def enough() -> bool:
            if wanted:
                return wanted <= self.alive
            return expect is not None and len(self.alive) >= expect

        with self._cond:
            self._cond.wait_for(enough, timeout)
            return set(self.alive)

    def discover(
        self,
        *,
        timeout: float,
        robots: Iterable[str] | None = None,
        expect: int | None = None,
        limit: int = 1000,
    ) -> Adoption:
        """Adopt robots as their liveliness tokens appear, until done or ``timeout``.

        Done: every one of ``robots`` adopted (only those are candidates), or ``expect`` (at
        most ``limit``) adopted; with neither, the whole ``timeout`` is waited and whoever
        answered is adopted, up to ``limit``. Each token is asked once (:meth:`adopt`).
        """
        wanted = set(robots or ())
        goal = min(expect or limit, limit)
        deadline = time.monotonic() + timeout
        seen: set[str] = set()
        found = Adoption()
        while self.waiting:
            with self._cond:
                self._cond.wait_for(
                    lambda: bool(self._candidates(wanted) - seen) or not self.waiting,
                    max(0.0, deadline - time.monotonic()),
                )
                fresh = sorted(self._candidates(wanted) - seen)
            seen.update(fresh)
            part = self.adopt(fresh, goal - len(found.adopted))
            found.adopted += part.adopted
            found.not_robots += part.not_robots
            found.left_out += part.left_out
            if wanted:
                done = wanted <= set(found.adopted)
            else:
                done = expect is not None and len(found.adopted) >= goal
            if done or len(found.adopted) >= goal or time.monotonic() >= deadline:
                break
        return found

    def _candidates(self, wanted: set[str]) -> set[str]:
        return self.alive & wanted if wanted else set(self.alive)

    def adopt(
        self, candidates: Iterable[str], limit: int, timeout: float = 3.0, workers: int = 16
    ) -> Adoption:
        """Which candidates are real robots (see :class:`Adoption`).

        A liveliness token is only a candidate; a robot is adopted when its ``info`` answers
        with a valid :class:`~odocal.schemas.bus.RobotInfo` for that id (the bus client drops a
        reply that names another robot). Candidates are asked in order, ``workers`` at a time,
        until ``limit`` are adopted: thousands of tokens cost at most ``workers`` threads, and
        the candidates not asked once the limit is reached are left out.
        """
        queue = list(candidates)
        result = Adoption()
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="adopt") as pool:
            while queue and len(result.adopted) < limit and self.waiting:
                batch, queue = queue[:workers], queue[workers:]
                infos = pool.map(lambda r: self.info(r, timeout), batch)
                for rid, info in zip(batch, infos, strict=True):
                    if info is None or info.robot_id != rid:
                        result.not_robots.append(rid)
                    elif len(result.adopted) < limit:
                        result.adopted.append(rid)
                    else:
                        result.left_out.append(rid)
        result.left_out += queue
        return result

    def wait_alive(self, robot: str, timeout: float) -> bool:
        with self._cond:
            self._cond.wait_for(lambda: robot in self.alive or not self.waiting, timeout)
            return robot in self.alive

    def gone_epoch(self, robot: str) -> int:
        """How many times ``robot`` has left the bus (to detect a loss while waiting)."""
        with self._cond:
            return self._gone_epoch.get(robot, 0)

    def run(self, robot: str, cmd: bus.RunCmd, timeout: float | None = None) -> bus.CmdReply:
        """Send a run command; the reply, or an error reply (``timeout``, ``no_agent``) after
        ``timeout`` (default :attr:`command_timeout_s`)."""
        return self.client.run(robot, cmd, self.command_timeout_s if timeout is None else timeout)

    def stop(self, robot: str, reason: str = "", timeout: float = 5.0) -> bus.CmdReply:
        return self.client.stop(robot, reason, timeout)

    def info(self, robot: str, timeout: float = 3.0) -> bus.RobotInfo | None:
        return self.client.info(robot, timeout)

    def _wait_keyed(self, table: dict, run_id: str, robot: str, timeout: float, accept=None):
        epoch = self.gone_epoch(robot)
        deadline = time.monotonic() + timeout
        with self._cond:
            cond = self._robot_cond(robot)
            while True:
                if (robot, run_id) in table:
                    item = table.pop((robot, run_id))
                    if accept is None or accept(item):
                        return item
                    log.info("%s: discarded a stale message of an earlier attempt", run_id)
                    continue
                if self._gone_epoch.get(robot, 0) != epoch:
                    raise RobotLost(f"{robot} left the bus")
                left = deadline - time.monotonic()
                if left <= 0 or not self.waiting:
                    return None
                cond.wait(left)

    def wait_result(
        self, run_id: str, robot: str, timeout: float, serial_run_id: int | None = None
    ) -> bus.RunResult | None:
        """The run's result; ``None`` on timeout; :class:`RobotLost` if the agent left.

        With ``serial_run_id`` (from the accepting :class:`~odocal.schemas.bus.CmdReply`), a
        late result of an earlier attempt of the same run is discarded.
        """
        accept = None
        if serial_run_id is not None:
            accept = lambda r: r.serial_run_id == serial_run_id  # noqa: E731
        return self._wait_keyed(self._results, run_id, robot, timeout, accept)

    def wait_idle(self, robot: str, timeout: float) -> bool:
        """Poll ``info`` until the robot reports ``idle`` (after a stop)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.waiting:
            info = self.info(robot, timeout=min(2.0, max(0.1, deadline - time.monotonic())))
            if info is not None and info.state == "idle":
                return True
            with self._cond:
                self._cond.wait(0.2)
        return False

    def wait_measurement(self, run_id: str, robot: str, timeout: float) -> bus.Measurement | None:
        """The run's end-pose measurement (already received ones are returned at once)."""
        return self._wait_keyed(self._measures, run_id, robot, timeout)

    # --- parameters ----------------------------------------------------------------------------
    def publish_params(self, robot: str, params: RobotParams) -> None:
        """Publish an approved set on ``params/<id>`` (reliable; the queryable serves it too)."""
        self.client.publish_params(self._approval(robot, params))

    def params_in_force(self, robot: str) -> RobotParams | None:
        with self._cond:
            return self._in_force.get(robot)

    def wait_params_in_force(self, robot: str, version: int, timeout: float) -> RobotParams | None:
        """Wait for the agent to announce ``version`` in force (after its read-back)."""
        with self._cond:

            def confirmed() -> bool:
                p = self._in_force.get(robot)
                return p is not None and p.version >= version

            self._cond.wait_for(lambda: confirmed() or not self.waiting, timeout)
            return self._in_force.get(robot) if confirmed() else None

    def publish_progress(self, progress: bus.CampaignProgress) -> None:
        self.client.publish_progress(progress)
