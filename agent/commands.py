"""The agent's queryables: ``robot/<id>/info`` and ``robot/<id>/cmd``.

Part of :class:`odocal.agent.bridge.Agent` (a mixin). Commands are decoded strictly (a payload
that is not a valid ``RunCmd``/``StopCmd``/``SetParamsCmd`` is refused ``bad_request`` with the
decoder's reason; parameters outside the bounds ``out_of_bounds``), executed against the
robot, and answered with a :class:`~odocal.schemas.bus.CmdReply`: a Zenoh ``reply`` when
accepted, ``reply_err`` when refused, always on the queryable's own key.
"""

from __future__ import annotations

import logging
import time

import zenoh

from odocal.agent import assembly as A
from odocal.agent import busclient as BC
from odocal.agent.link import LinkDown, RequestTimeout
from odocal.agent.params_sync import Refused
from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp

log = logging.getLogger("odocal.agent.bridge")

AGENT_VERSION = "0.1.0"


class CommandsMixin:
    """``info`` and ``cmd`` serving for :class:`~odocal.agent.bridge.Agent`."""

    def info(self) -> B.RobotInfo:
        """The RobotInfo this agent serves now."""
        hello = self._hello
        connected = self.link.connected.is_set()
        run = self._run
        state = "disconnected"
        if connected and hello is not None:
            state = "idle"
            if run is not None:
                state = "waiting_button" if run.waiting_button else "running"
        link = B.LinkInfo(
            port=self.port,
            state="incompatible" if self.link.state == "incompatible" else (
                "connected" if connected else "disconnected"),
            frames_rx=self.link.stats.frames_rx,
            frames_tx=self.link.stats.frames_tx,
            dropped=self.link.dropped(),
            reconnects=max(0, self.link.stats.connects - 1),
            last_error=self.link.last_error
            or (f"foreign robot {self._foreign}" if self._foreign else ""),
        )  # fmt: skip
        return B.RobotInfo(
            robot_id=self._robot_id or "",
            fleet=self.keys.fleet,
            agent_version=AGENT_VERSION,
            firmware_version=hello.firmware_version if hello else "",
            protocol_version=hello.protocol_version if hello else 0,
            edition=A.EDITION.get(hello.edition, "") if hello else "",
            state=state,  # type: ignore[arg-type]
            params=self._params,
            link=link,
            current_run_id=run.run_id if run is not None else "",
            runs_completed=self.runs_completed,
            runs_aborted=self.runs_aborted,
            bus_errors=self.decoder.errors,
            t_unix_s=time.time(),
        )

    def _on_info_query(self, query: zenoh.Query) -> None:
        try:
            BC.reply(query, self.keys.info(self._robot_id or ""), self.info())
        except Exception:
            log.exception("%s: info reply failed", self.port)
        finally:
            BC.finalize(query)

    def _on_cmd_query(self, query: zenoh.Query) -> None:
        command = "?"
        try:
            cmd = self._decode_cmd(query)
            command = type(cmd).__name__
            reply = self.handle(cmd)
        except Refused as exc:
            reply = self._error(command, exc.code, exc.reason)
        except Exception as exc:
            log.exception("%s: command failed", self.port)
            reply = self._error(command, "internal", f"{type(exc).__name__}: {exc}")
        try:
            if reply.status == "accepted":
                BC.reply(query, self.keys.cmd(self._robot_id or ""), reply)
            else:
                BC.reply_error(query, reply)
        except Exception:
            log.exception("%s: command reply failed", self.port)
        finally:
            BC.finalize(query)

    def _error(self, command: str, code: str, reason: str) -> B.CmdReply:
        log.info("%s: %s refused: %s: %s", self._robot_id, command, code, reason)
        return B.CmdReply(
            status="error", command=command, robot_id=self._robot_id or "", code=code,
            reason=reason, t_unix_s=time.time(),
        )  # fmt: skip

    def _decode_cmd(self, query: zenoh.Query) -> B.Cmd:
        payload = query.payload
        if payload is None:
            raise Refused("bad_request", "empty query: send a RunCmd, StopCmd or SetParamsCmd")
        enc = str(query.encoding) if query.encoding is not None else ""
        try:
            return B.decode(payload.to_bytes(), (B.RunCmd, B.StopCmd, B.SetParamsCmd), enc)
        except B.BusDecodeError as exc:
            self.decoder.stats[exc.kind] += 1
            log.warning("%s: rejected command: %s", self._robot_id, exc)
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
        if self._foreign:
            raise Refused(
                "wrong_robot", f"robot {self._foreign!r} is plugged in, not {self._robot_id!r}"
            )
        if not self.link.connected.is_set():
            raise Refused("disconnected", f"{self.port}: {self.link.last_error or 'not connected'}")
        command = type(cmd).__name__
        ok = {"status": "accepted", "command": command, "robot_id": self._robot_id or ""}
        if isinstance(cmd, B.RunCmd):
            serial = self._start_run(cmd)
            return B.CmdReply(**ok, run_id=cmd.run_id, serial_run_id=serial, t_unix_s=time.time())
        if isinstance(cmd, B.StopCmd):
            run = self._run
            if run is None:
                raise Refused("not_running", "no run in progress")
            reply = self._request(lambda s: sp.Stop(seq=s), retries=2)
            if not isinstance(reply, sp.Ack):
                raise Refused("robot_error", f"unexpected answer to Stop: {reply!r}")
            return B.CmdReply(
                **ok, run_id=run.run_id, serial_run_id=run.serial_run_id, t_unix_s=time.time()
            )
        if isinstance(cmd, B.SetParamsCmd):
            in_force = self.write_params(cmd.params)
            return B.CmdReply(**ok, params=in_force, t_unix_s=time.time())
        raise Refused("bad_request", f"unknown command {command}")

    def _start_run(self, cmd: B.RunCmd) -> int:
        with self._params_lock:
            return self._start_run_locked(cmd)

    def _start_run_locked(self, cmd: B.RunCmd) -> int:
        with self._lock:
            if self._run is not None:
                raise Refused("busy", f"run {self._run.run_id} in progress")
            serial = next(self._serial_ids) & 0xFFFFFFFF
            run = A.RunAssembly(
                robot_id=self._robot_id or "",
                fleet=self.keys.fleet,
                cmd=cmd,
                serial_run_id=serial,
                params=self._params,
                requested_unix_s=time.time(),
                dropped_at_start=sum(self.link.dropped().values()),
            )
            self._run = run
            self._serial_map[serial] = cmd.run_id
            while len(self._serial_map) > 4096:
                self._serial_map.popitem(last=False)

        def build(seq: int) -> sp.Run:
            return sp.Run(
                seq=seq,
                run_id=serial,
                procedure=A.PROCEDURE_CODE[cmd.procedure],
                direction=A.DIRECTION_CODE[cmd.direction],
                laps=cmd.laps,
                speed_mm_s=cmd.speed_mm_s,
                size_mm=cmd.size_mm,
                telemetry_period_ms=cmd.telemetry_period_ms,
                start_on_button=int(cmd.start_on_button),
            )

        reply: sp.Message | None = None
        try:
            for _ in range(2):  # a lost Accept: the run's own frames prove it started
                try:
                    reply = self.link.request(build, self.serial_timeout_s)
                except RequestTimeout:
                    reply = None
                if run.seen_frames or isinstance(reply, sp.Accept):
                    run.accepted = True
                    return serial
                if reply is not None:
                    break
        except LinkDown as exc:
            self._drop_run(run)
            raise Refused("disconnected", str(exc)) from None
        self._drop_run(run)
        if reply is None:
            raise Refused("timeout", "the robot did not answer the Run request")
        if isinstance(reply, sp.Reject):
            code = A.REJECT_CODE.get(reply.reason, "robot_error")
            raise Refused(code, f"the robot rejected the run ({code})")
        if isinstance(reply, sp.Error):
            raise Refused("robot_error", f"robot error {A.ERROR_TEXT.get(reply.code, reply.code)}")
        raise Refused("robot_error", f"unexpected answer to Run: {reply!r}")

    def _drop_run(self, run: A.RunAssembly) -> None:
        with self._lock:
            if self._run is run:
                self._run = None
