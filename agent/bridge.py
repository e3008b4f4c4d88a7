"""The agent: one robot's serial link bridged onto the bus.

:class:`Agent` takes an open Zenoh session and a port URL. Once the robot has said hello it

* declares the liveliness token ``robot/<id>/alive`` and serves ``robot/<id>/info`` and
  ``robot/<id>/cmd`` (RunCmd, StopCmd, SetParamsCmd; validated; ``reply`` on acceptance,
  ``reply_err`` with a code and a reason otherwise);
* forwards telemetry in batches (DROP), events and results (BLOCK);
* maps the caller's string run ids to uint32 serial run ids and assembles each run's frames
  into one :class:`~odocal.schemas.bus.RunResult` (:mod:`odocal.agent.assembly`);
* at every handshake, and whenever ``params/<id>`` is published, fetches the approved
  parameters, writes them to the robot, reads them back and only then announces them in force
  (``RunEvent params_in_force``); parameters outside the bounds are refused, never written;
* survives the robot being unplugged (the open run is reported ``aborted``/``link_lost``;
  the link reopens, re-handshakes, stops an orphaned run on the robot) and corrupted frames.

The agent is composed of parts, each with a small public interface, constructed here and
talking to the agent only through its public attributes and methods:

* :attr:`Agent.link` (:class:`~odocal.agent.link.SerialLink`): frames to and from the robot;
* :attr:`Agent.runs` (:class:`~odocal.agent.runs.RunTracker`): the open run, the serial run
  ids, the telemetry batches;
* :attr:`Agent.params` (:class:`~odocal.agent.params_sync.ParamsSync`): the parameter flow;
* :attr:`Agent.commands` (:class:`~odocal.agent.commands.CommandServer`): the ``info`` and
  ``cmd`` queryables;
* :attr:`Agent.endpoints` (:class:`~odocal.agent.endpoints.RobotEndpoints`): the robot's
  entities on the bus.

This module holds the lifecycle, the handshake follow-up and the link callbacks.

Threads and locks: the link thread (frames, link callbacks), one worker thread (handshake
follow-up, parameter pushes, stale-run checks; :meth:`Agent.submit`) and Zenoh's callback
threads (queries, the ``params`` subscriber). Two locks:

* :attr:`Agent.control` (re-entrant) is held for every conversation with the robot that changes
  what it does: the handshake follow-up, a parameter write with its read-back, a run start until
  the robot accepts or refuses it. So a run never starts between a write and its read-back. It
  is held across serial requests and therefore never taken on the link thread, which must stay
  free to read the replies.
* the :class:`~odocal.agent.runs.RunTracker`'s lock guards the open run, the serial-run-id map
  and the telemetry buffer; it is held only for that bookkeeping and nothing is locked inside it.

Everything else has one writing thread and is read whole. The agent never closes the session:
its owner does.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

import zenoh

from odocal.agent import refusals
from odocal.agent.assembly import RunAssembly
from odocal.agent.commands import AGENT_VERSION, CommandServer
from odocal.agent.endpoints import RobotEndpoints
from odocal.agent.link import DEFAULT_BAUD, LinkDown, RequestTimeout, SerialLink
from odocal.agent.params_sync import ParamsSync
from odocal.agent.refusals import Refused
from odocal.agent.runs import RunTracker
from odocal.schemas import bus as B
from odocal.schemas import keys as K
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp

log = logging.getLogger(__name__)

__all__ = ["AGENT_VERSION", "Agent", "Refused"]


class Agent:
    """Bridge one robot (``port``) onto ``session`` (see the module docstring).

    Parameters
    ----------
    session
        An open Zenoh session (shared by several agents in a simulated fleet).
    port
        Anything pyserial opens.
    fleet
        Fleet key chunk.
    robot_id
        Serve under this id; default: the id in the robot's Hello.
    telemetry_max_samples, telemetry_max_age_s
        A telemetry batch is published at this many samples or this age, whichever first.
    serial_timeout_s
        Reply timeout of one serial request.
    params_query_timeout_s
        Timeout of the ``params/<id>`` query at a handshake.
    stale_run_s
        Without frames of an open run for this long, ask the robot whether it still runs.
    result_grace_s
        After a run's Result, wait this long for its ``run_end`` event before finishing it.
    link_options
        Extra keyword arguments of the :class:`~odocal.agent.link.SerialLink`.
    on_run_finished
        ``f(result)`` just before a RunResult is published (e.g. the simulator flushing the
        run's ground truth so it arrives first).
    """

    def __init__(
        self,
        session: zenoh.Session,
        port: str,
        *,
        fleet: str = K.DEFAULT_FLEET,
        robot_id: str | None = None,
        baudrate: int = DEFAULT_BAUD,
        telemetry_max_samples: int = 50,
        telemetry_max_age_s: float = 0.2,
        serial_timeout_s: float = 0.5,
        params_query_timeout_s: float = 1.0,
        stale_run_s: float = 2.0,
        result_grace_s: float = 0.3,
        link_options: dict | None = None,
        on_run_finished: Callable[[B.RunResult], None] | None = None,
    ) -> None:
        self.session = session
        self.port = port
        self.keys = K.Keys(fleet)
        self._fixed_id = robot_id is not None
        self._robot_id = K.check_chunk(robot_id, "robot id") if robot_id is not None else None
        self.serial_timeout_s = serial_timeout_s
        self.stale_run_s = stale_run_s
        self.result_grace_s = result_grace_s
        self.on_run_finished = on_run_finished
        self.decoder = B.BusDecoder(f"agent {robot_id or port}")
        self.control = threading.RLock()
        self.ready = threading.Event()
        self.link = SerialLink(
            port,
            baudrate=baudrate,
            on_connected=self._on_connected,
            on_disconnected=self._on_disconnected,
            on_message=self._on_message,
            on_idle=self._on_idle,
            **(link_options or {}),
        )
        self.runs = RunTracker(telemetry_max_samples, telemetry_max_age_s)
        self.params = ParamsSync(self, params_query_timeout_s)
        self.commands = CommandServer(self)
        self.endpoints = RobotEndpoints(session, self.keys)
        self._foreign = ""
        self._handshakes = 0
        self._polling = False
        self._work: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._worker = threading.Thread(target=self._work_loop, name=f"agent {port}", daemon=True)
        self._closed = False

    # --- lifecycle ---------------------------------------------------------------------------
    @property
    def robot_id(self) -> str | None:
        """The id the robot is served under (``None`` until known)."""
        return self._robot_id

    @property
    def foreign(self) -> str:
        """Id of another robot plugged in where this agent's was (``""`` if none): not served."""
        return self._foreign

    def start(self) -> Agent:
        """Start the worker and the link (returns at once; :meth:`wait_ready` to wait)."""
        self._worker.start()
        if self._robot_id is not None:
            self.submit(self._declare)
        self.link.start()
        return self

    def wait_ready(self, timeout: float | None = None) -> str:
        """Wait for the first handshake and parameter fetch; the robot id.

        Raises
        ------
        TimeoutError
            Naming the link's last error.
        """
        if not self.ready.wait(timeout):
            raise TimeoutError(
                f"{self.port}: not ready after {timeout} s "
                f"({self.link.state}: {self.link.last_error})"
            )
        assert self._robot_id is not None
        return self._robot_id

    def close(self) -> None:
        """Stop the link and the worker, undeclare the bus entities (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.link.stop()
        self._work.put(None)
        if self._worker.is_alive() and self._worker is not threading.current_thread():
            self._worker.join(2.0)
        self.endpoints.close()

    def submit(self, job: Callable[[], None]) -> None:
        """Run ``job`` on the agent's worker thread (in order; an exception is logged)."""
        self._work.put(job)

    def publish_event(self, kind: str, **fields: object) -> None:
        """Publish an agent-side RunEvent of ``kind``, under the open run's id."""
        self.endpoints.event(kind, self.runs.run_id, **fields)

    # --- the parts' public faces -------------------------------------------------------------
    def info(self) -> B.RobotInfo:
        """The RobotInfo this agent serves now."""
        return self.commands.info()

    def handle(self, cmd: B.Cmd) -> B.CmdReply:
        """Execute one command in-process (:meth:`CommandServer.handle
        <odocal.agent.commands.CommandServer.handle>`)."""
        return self.commands.handle(cmd)

    def write_params(self, params: P.RobotParams) -> P.RobotParams:
        """Validate, write, read back and announce ``params``; the set now in force
        (:meth:`ParamsSync.write <odocal.agent.params_sync.ParamsSync.write>`)."""
        return self.params.write(params)

    def run_id_for_serial(self, serial_run_id: int) -> str | None:
        """The bus run id of a serial run id this agent issued (recent runs)."""
        return self.runs.run_id_for_serial(serial_run_id)

    @property
    def params_in_force(self) -> P.RobotParams | None:
        """The parameter set read back from the robot (``None`` before the first hello)."""
        return self.params.in_force

    @property
    def current_run_id(self) -> str:
        """Bus run id of the run in progress (``""`` if none)."""
        return self.runs.run_id

    @property
    def runs_completed(self) -> int:
        """Runs that ended ``completed``."""
        return self.runs.completed

    @property
    def runs_aborted(self) -> int:
        """Runs that ended ``aborted``."""
        return self.runs.aborted

    # --- worker ------------------------------------------------------------------------------
    def _work_loop(self) -> None:
        while True:
            job = self._work.get()
            if job is None or self._closed:
                return
            try:
                job()
            except Exception:
                log.exception("%s: agent job failed", self.port)

    def _declare(self) -> None:
        if self.endpoints.declared or self._closed:
            return
        rid = self._robot_id
        assert rid is not None
        self.runs.start_telemetry(rid)
        self.endpoints.declare(
            rid,
            on_info=self.commands.on_info_query,
            on_cmd=self.commands.on_cmd_query,
            on_params=self.params.on_sample,
        )
        log.info("agent for %s on %s serving %s", rid, self.port, self.keys.robot(rid, "cmd"))

    # --- link callbacks (link thread: never block on the link here) ---------------------------
    def _on_connected(self, hello: sp.Hello) -> None:
        self.submit(lambda: self._after_handshake(hello))

    def _after_handshake(self, hello: sp.Hello) -> None:
        now = time.time()
        if not self._accept_robot(hello):
            return
        with self.control:  # no run starts and no other write until this is done
            in_force = self.params.adopt(hello)
            self._declare()
            self._handshakes += 1
            self.publish_event("params_in_force", params=in_force, detail="handshake")
            if self._handshakes > 1:
                self.publish_event("link_restored", detail=f"handshake {self._handshakes}")
            if hello.state != sp.RobotState.IDLE and self.runs.current is None:
                log.warning(
                    "%s: robot busy with a run the agent does not know: stopping", self.port
                )
                self._stop_robot()
            self.params.sync()
        self.ready.set()
        log.debug("%s: handshake done in %.3f s", self.port, time.time() - now)

    def _accept_robot(self, hello: sp.Hello) -> bool:
        """Whether to serve the robot that said ``hello`` (learning its id on the first)."""
        if self._robot_id is None:
            try:
                self._robot_id = K.check_chunk(hello.robot_id, "robot id")
            except K.KeyExprError as exc:
                log.error("%s: robot id from Hello unusable (%s): pass --robot-id", self.port, exc)
                return False
            self.decoder.name = f"agent {self._robot_id}"
        elif hello.robot_id != self._robot_id and not self._fixed_id:
            self._foreign = hello.robot_id
            log.error(
                "%s: robot %r plugged in where %r was: not serving it",
                self.port,
                hello.robot_id,
                self._robot_id,
            )
            return False
        self._foreign = ""
        return True

    def _stop_robot(self) -> None:
        try:
            refusals.request(self.link, lambda s: sp.Stop(seq=s), self.serial_timeout_s, retries=2)
        except Refused as exc:
            log.warning("%s: stop failed: %s", self.port, exc)

    def _on_disconnected(self, reason: str) -> None:
        if not self.endpoints.declared:
            return
        self._finish_run(abort_reason="link_lost", detail=reason)
        self.publish_event("link_lost", detail=reason)

    def _on_message(self, msg: sp.Message) -> None:
        if not self.endpoints.declared or self._foreign:
            return
        now = time.time()
        if isinstance(msg, sp.Telemetry):
            for batch in self.runs.add_telemetry(msg, now):
                self.endpoints.telemetry(batch)
        elif isinstance(msg, sp.Event):
            self._handle_event(msg, now)
        elif isinstance(msg, sp.Segment):
            run = self.runs.for_serial(msg.run_id)
            if run is not None:
                run.on_segment(msg, now)
        elif isinstance(msg, sp.Crossing):
            run = self.runs.for_serial(msg.run_id)
            if run is not None:
                run.on_crossing(msg, now)
        elif isinstance(msg, sp.Result):
            run = self.runs.for_serial(msg.run_id)
            if run is not None:
                run.on_result(msg, now)
                if run.ended:
                    self._finish_run()
            else:
                log.info("%s: Result of unknown serial run %d ignored", self.port, msg.run_id)
        elif (  # an unsolicited Hello: the robot rebooted
            isinstance(msg, sp.Hello)
            and self.runs.current is not None
            and msg.state == sp.RobotState.IDLE
        ):
            self._finish_run(abort_reason="robot_reset", detail="the robot said hello again")

    def _handle_event(self, ev: sp.Event, now: float) -> None:
        run = self.runs.for_serial(ev.run_id)
        run_id = run.run_id if run is not None else (self.runs.run_id_for_serial(ev.run_id) or "")
        if ev.kind == sp.EventKind.RUN_START:
            self.endpoints.telemetry(self.runs.flush_telemetry(now))
        if run is not None:
            run.on_event(ev, now)
        self.endpoints.robot_event(ev, run_id, now)
        if run is not None and (
            ev.kind == sp.EventKind.RUN_END
            or (ev.kind == sp.EventKind.RUN_ABORT and run.result is not None)
        ):
            self._finish_run()

    def _on_idle(self) -> None:
        if not self.endpoints.declared:
            return
        now = time.time()
        if self.runs.telemetry_due(now):
            self.endpoints.telemetry(self.runs.flush_telemetry(now))
        run = self.runs.current
        if run is None:
            return
        if run.result is not None and now - run.result_unix_s > self.result_grace_s:
            self._finish_run()  # the run_end event was lost
        elif run.accepted and not self._polling:
            last = max(run.last_frame_unix_s, run.requested_unix_s)
            if now - last > self.stale_run_s:
                self._polling = True
                self.submit(lambda: self._poll_stale(run))

    def _poll_stale(self, run: RunAssembly) -> None:
        try:
            hello = self.link.request_hello(self.serial_timeout_s)
        except (LinkDown, RequestTimeout):
            return
        finally:
            self._polling = False
        if self.runs.current is run and hello.state == sp.RobotState.IDLE:
            self._finish_run(detail="the robot is idle but the run never ended (frames lost)")
        elif self.runs.current is run:
            run.last_frame_unix_s = time.time()

    # --- finishing a run -----------------------------------------------------------------------
    def _finish_run(self, abort_reason: str = "", detail: str = "") -> None:
        now = time.time()
        run, batch = self.runs.close(now)
        if run is None:
            return
        self.endpoints.telemetry(batch)
        dropped = sum(self.link.dropped().values()) - run.dropped_at_start
        result = run.finish(now, abort_reason, frames_dropped=dropped, detail=detail)
        self.runs.count(result)
        log.info(
            "%s: run %s %s%s",
            self._robot_id,
            result.run_id,
            result.status,
            f" ({result.abort_reason}: {result.detail})" if result.abort_reason else "",
        )
        if self.on_run_finished is not None:
            try:
                self.on_run_finished(result)
            except Exception:
                log.exception("%s: on_run_finished hook failed", self.port)
        self.endpoints.result(result)
        deferred = self.params.take_deferred()
        if deferred is not None:
            self.submit(lambda: self.params.apply(deferred, "deferred push"))
