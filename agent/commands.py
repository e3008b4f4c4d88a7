"""The agent's queryables: ``robot/<id>/info`` and ``robot/<id>/cmd``.

:class:`CommandServer` is a part of :class:`~odocal.agent.bridge.Agent`. Commands are decoded
strictly (a payload that is not a valid ``RunCmd``/``StopCmd``/``SetParamsCmd`` is refused
``bad_request`` with the decoder's reason; parameters outside the bounds ``out_of_bounds``),
executed against the robot, and answered with a :class:`~odocal.schemas.bus.CmdReply`: a Zenoh
``reply`` when accepted, ``reply_err`` when refused, always on the queryable's own key. A run
starts under the agent's :attr:`~odocal.agent.bridge.Agent.control` lock, so never during a
parameter write.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import zenoh

from odocal.agent import busclient as BC
from odocal.agent import refusals
from odocal.agent.assembly import EDITION, REJECT_CODE, run_request
from odocal.agent.link import LinkDown, RequestTimeout
from odocal.agent.refusals import Refused
from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp

if TYPE_CHECKING:
    from odocal.agent.bridge import Agent

log = logging.getLogger("odocal.agent.bridge")

AGENT_VERSION = "0.1.0"


class CommandServer:
    """``info`` and ``cmd`` serving for the agent it is part of (module docstring)."""

    def __init__(self, agent: Agent) -> None:
        self._agent = agent

    def info(self) -> B.RobotInfo:
        """The RobotInfo the agent serves now."""
        agent = self._agent
        link = agent.link
        hello = link.hello
        connected = link.connected.is_set()
        run = agent.runs.current
        state = "disconnected"
        if connected and hello is not None:
            state = "idle"
            if run is not None:
                state = "waiting_button" if run.waiting_button else "running"
        link_info = B.LinkInfo(
            port=agent.port,
            state="incompatible" if link.state == "incompatible" else (
                "connected" if connected else "disconnected"),
            frames_rx=link.stats.frames_rx,
            frames_tx=link.stats.frames_tx,
            dropped=link.dropped(),
            reconnects=max(0, link.stats.connects - 1),
            last_error=link.last_error
            or (f"foreign robot {agent.foreign}" if agent.foreign else ""),
        )  # fmt: skip
        return B.RobotInfo(
            robot_id=agent.robot_id or "",
            fleet=agent.keys.fleet,
            agent_version=AGENT_VERSION,
            firmware_version=hello.firmware_version if hello else "",
            protocol_version=hello.protocol_version if hello else 0,
            edition=EDITION.get(hello.edition, "") if hello else "",
            state=state,  # type: ignore[arg-type]
            params=agent.params.in_force,
            link=link_info,
            current_run_id=run.run_id if run is not None else "",
            runs_completed=agent.runs.completed,
            runs_aborted=agent.runs.aborted,
            bus_errors=agent.decoder.errors,
            t_unix_s=time.time(),
        )

    def on_info_query(self, query: zenoh.Query) -> None:
        """``info`` queryable: reply the current RobotInfo."""
        try:
            BC.reply(query, self._agent.keys.info(self._agent.robot_id or ""), self.info())
        except Exception:
            log.exception("%s: info reply failed", self._agent.port)
        finally:
            BC.finalize(query)

    def on_cmd_query(self, query: zenoh.Query) -> None:
        """``cmd`` queryable: decode, execute and answer one command."""
        command = "?"
        try:
            cmd = self._decode(query)
            command = type(cmd).__name__
            reply = self.handle(cmd)
        except Refused as exc:
            reply = self._error(command, exc.code, exc.reason)
        except Exception as exc:
            log.exception("%s: command failed", self._agent.port)
            reply = self._error(command, "internal", f"{type(exc).__name__}: {exc}")
        try:
            if reply.status == "accepted":
                BC.reply(query, self._agent.keys.cmd(self._agent.robot_id or ""), reply)
            else:
                BC.reply_error(query, reply)
        except Exception:
            log.exception("%s: command reply failed", self._agent.port)
        finally:
            BC.finalize(query)

    def _error(self, command: str, code: str, reason: str) -> B.CmdReply:
        robot_id = self._agent.robot_id or ""
        log.info("%s: %s refused: %s: %s", robot_id, command, code, reason)
        return B.CmdReply(
            status="error", command=command, robot_id=robot_id, code=code, reason=reason,
            t_unix_s=time.time(),
        )  # fmt: skip

    def _decode(self, query: zenoh.Query) -> B.Cmd:
        payload = query.payload
        if payload is None:
            raise Refused("bad_request", "empty query: send a RunCmd, StopCmd or SetParamsCmd")
        enc = str(query.encoding) if query.encoding is not None else ""
        decoder = self._agent.decoder
        try:
            return B.decode(payload.to_bytes(), (B.RunCmd, B.StopCmd, B.SetParamsCmd), enc)
        except B.BusDecodeError as exc:
            decoder.stats[exc.kind] += 1
            log.warning("%s: rejected command: %s", self._agent.robot_id, exc)
            if (
                exc.kind == "invalid"
                and exc.schema.startswith("SetParamsCmd/")
                and "$.params" in exc.detail
            ):
                raise Refused("out_of_bounds", exc.detail) from None
            raise Refused("bad_request", str(exc)) from None

    def handle(self, cmd: B.Cmd) -> B.CmdReply:
        """Execute one command (also usable in-process); an ``accepted`` reply.

        Raises
        ------
        Refused
        """
        agent = self._agent
        if agent.foreign:
            raise Refused(
                "wrong_robot", f"robot {agent.foreign!r} is plugged in, not {agent.robot_id!r}"
            )
        if not agent.link.connected.is_set():
            raise Refused(
                "disconnected", f"{agent.port}: {agent.link.last_error or 'not connected'}"
            )
        command = type(cmd).__name__
        ok = {"status": "accepted", "command": command, "robot_id": agent.robot_id or ""}
        if isinstance(cmd, B.RunCmd):
            with agent.control:
                serial = self._start_run(cmd)
            return B.CmdReply(**ok, run_id=cmd.run_id, serial_run_id=serial, t_unix_s=time.time())
        if isinstance(cmd, B.StopCmd):
            run = agent.runs.current
            if run is None:
                raise Refused("not_running", "no run in progress")
            reply = refusals.request(
                agent.link, lambda s: sp.Stop(seq=s), agent.serial_timeout_s, retries=2
            )
            if not isinstance(reply, sp.Ack):
                raise Refused("robot_error", f"unexpected answer to Stop: {reply!r}")
            return B.CmdReply(
                **ok, run_id=run.run_id, serial_run_id=run.serial_run_id, t_unix_s=time.time()
            )
        if isinstance(cmd, B.SetParamsCmd):
            in_force = agent.params.write(cmd.params)
            return B.CmdReply(**ok, params=in_force, t_unix_s=time.time())
        raise Refused("bad_request", f"unknown command {command}")

    def _start_run(self, cmd: B.RunCmd) -> int:
        agent = self._agent
        run = agent.runs.open(
            cmd,
            robot_id=agent.robot_id or "",
            fleet=agent.keys.fleet,
            params=agent.params.in_force,
            dropped_at_start=sum(agent.link.dropped().values()),
            now=time.time(),
        )
        serial = run.serial_run_id

        def build(seq: int) -> sp.Run | sp.Move:
            return run_request(cmd, seq, serial)

        reply: sp.Message | None = None
        try:
            for _ in range(2):  # a lost Accept: the run's own frames prove it started
                try:
                    reply = agent.link.request(build, agent.serial_timeout_s)
                except RequestTimeout:
                    reply = None
                if run.seen_frames or isinstance(reply, sp.Accept):
                    run.accepted = True
                    return serial
                if reply is not None:
                    break
        except LinkDown as exc:
            agent.runs.discard(run)
            raise Refused("disconnected", str(exc)) from None
        agent.runs.discard(run)
        if reply is None:
            raise Refused("timeout", "the robot did not answer the Run request")
        if isinstance(reply, sp.Reject):
            code = REJECT_CODE.get(reply.reason, "robot_error")
            raise Refused(code, f"the robot rejected the run ({code})")
        if isinstance(reply, sp.Error):
            raise refusals.robot_error(reply)
        raise Refused("robot_error", f"unexpected answer to Run: {reply!r}")
