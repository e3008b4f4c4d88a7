"""The firmware's serial side: boot, EEPROM, identity, parameters and run requests.

A mixin of :class:`odocal.simswarm.firmware.Firmware`; every method acts on one robot ``i``
(Python-level: messages are rare next to control periods).

* ``HelloReq`` → ``Hello`` (and ``Reject(protocol_version)`` first if the versions differ);
  a ``Hello`` is also sent at every boot.
* ``ParamsGet`` → ``Params`` (what is stored); ``ParamsSet`` → bounds check with
  :mod:`odocal.schemas.params` (``Error(params_out_of_bounds)``), refused while not idle
  (``Error(bad_state)``), else written to EEPROM (only changed bytes), applied at once and
  answered with ``Params`` read back from EEPROM.
* ``Run`` and ``Move`` → ``Reject(busy)`` unless idle — but a retransmission (the ``run_id`` of
  the run in progress) is answered with ``Accept`` again and the run goes on —
  ``Reject(bad_argument)`` for ``laps != 1`` on the circuit or the strip, for
  ``umbmark_target`` with a side shorter than
  :data:`~odocal.schemas.serial_protocol.TARGET_MIN_SIDE_MM` (the target would not lie within
  leg 1) and for a ``Run`` with procedure 5 (a move comes as a ``Move``), else ``Accept`` then
  ``Event(run_start)`` (or ``Event(waiting_button)`` until button A).
* ``Stop`` → ``Ack`` (and the run in progress aborts); ``SetId`` → stored, ``Ack``.
* A robot→host message sent to the robot → ``Error(unknown_type)``; an undecodable frame →
  ``Error(bad_frame)``; both with ``ref_seq`` 0 (the request cannot be trusted).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.eeprom import EepromError
from odocal.simswarm.procedures import IDLE, WAITING, RunContext, RunRequest

FIRMWARE_VERSION = "sim-0.1.0"
EDITION_CODE = {"standard": 0, "turtle": 1, "hyper": 2}


class HostLink:
    """Mixin: what the firmware does with host messages and at power-up."""

    # ------------------------------------------------------------------ boot, EEPROM, sending
    def boot(self, i: int, step: int, hw_counts: NDArray[np.int64]) -> None:
        """Power-up of robot ``i`` at control step ``step``: RAM cleared, EEPROM loaded, Hello."""
        self.boot_step[i] = step
        self.millis0[i] = 0  # millis() starts at 0 at every power-up
        self.c_off[:, i] = hw_counts
        self.c_prev[:, i] = 0
        self._seq[i] = sp.SeqCounter()
        self.ctx[i] = None
        self._idle(i)
        self.v_meas[:, i] = 0.0
        self.edge_c[:, i] = 0
        self.edge_t[:, i] = 0.0
        self.ox[i] = self.oy[i] = self.oth[i] = 0.0
        self.out[i].clear()
        self._load_eeprom(i)
        self.send(i, self._hello(i))

    def _load_eeprom(self, i: int) -> None:
        try:
            rid, version, rl, rr, hl, c = self.eeprom[i].load()
            P.validate(_wire_to_mm(version, rl, rr, hl, c))
        except (EepromError, P.ParamsError):
            d = sp.params_to_wire(P.datasheet())
            rid, version = self.ids[i] if self.ids[i] else "unknown", 0
            rl, rr, hl, c = (
                d["wheel_radius_left_um"],
                d["wheel_radius_right_um"],
                d["half_wheelbase_um"],
                d["counts_per_rev_milli"],
            )
            self.send(i, sp.Error(seq=self._next_seq(i), ref_seq=0, code=sp.ErrorCode.EEPROM))
        self.ids[i] = rid
        self.stored[i] = (version, rl, rr, hl, c)
        self._apply_params(i)

    def _apply_params(self, i: int) -> None:
        version, rl, rr, hl, c = self.stored[i]
        self.params_version[i] = version
        self.radius[0, i], self.radius[1, i] = rl / 1000.0, rr / 1000.0
        self.half_wheelbase[i] = hl / 1000.0
        self.cpr[i] = c / 1000.0
        self.k_mm[:, i] = 2.0 * math.pi * self.radius[:, i] / self.cpr[i]
        self.inv_2l[i] = 0.5 / self.half_wheelbase[i]

    def millis(self, i: int) -> int:
        """Robot ``i``'s ``millis()`` at its last control period, as the wire carries it:
        ``(t_ms + millis0) mod 2**32`` (it wraps every 49.7 days, :data:`~odocal.schemas.
        serial_protocol.CLOCK_WRAP_MS`)."""
        return int(self.t_ms[i] + self.millis0[i]) % sp.CLOCK_WRAP_MS

    def set_millis(self, i: int, ms: int, step: int) -> None:
        """Make robot ``i``'s ``millis()`` read ``ms`` at control step ``step``, as if it had
        been powered up ``ms`` milliseconds earlier (a test reaches the 2³² ms wrap without
        simulating 49.7 days). Its time since boot, which drives the firmware, is unchanged."""
        self.millis0[i] = int(ms) - (step - int(self.boot_step[i])) * self.config.control_period_ms

    def send(self, i: int, msg: sp.RobotMessage) -> None:
        self.out[i].append(msg)
        self.pending.add(i)

    def _next_seq(self, i: int) -> int:
        return self._seq[i]()

    def _hello(self, i: int, ref: int | None = None) -> sp.Hello:
        version, rl, rr, hl, c = self.stored[i]
        return sp.Hello(
            seq=self._next_seq(i),
            protocol_version=sp.PROTOCOL_VERSION,
            firmware_version=FIRMWARE_VERSION,
            robot_id=self.ids[i],
            edition=EDITION_CODE[self.config.edition],
            state=int(self.mode[i]),
            params_version=version,
            wheel_radius_left_um=rl,
            wheel_radius_right_um=rr,
            half_wheelbase_um=hl,
            counts_per_rev_milli=c,
        )

    def _params_msg(self, i: int, ref_seq: int) -> sp.Params:
        version, rl, rr, hl, c = self.stored[i]
        return sp.Params(
            seq=self._next_seq(i),
            ref_seq=ref_seq,
            version=version,
            wheel_radius_left_um=rl,
            wheel_radius_right_um=rr,
            half_wheelbase_um=hl,
            counts_per_rev_milli=c,
        )

    # ------------------------------------------------------------------------ host messages
    def frame_error(self, i: int, kind: str) -> None:
        """A frame from the host could not be decoded (bad CRC, COBS, oversize...)."""
        code = sp.ErrorCode.UNKNOWN_TYPE if kind == "unknown_type" else sp.ErrorCode.BAD_FRAME
        self.send(i, sp.Error(seq=self._next_seq(i), ref_seq=0, code=code))

    def receive(self, i: int, msg: sp.Message, step: int) -> None:
        """Handle one decoded host message for robot ``i`` at control step ``step``."""
        self.t_ms[i] = (step - self.boot_step[i]) * self.config.control_period_ms
        seq = msg.seq
        if isinstance(msg, sp.HelloReq):
            if msg.protocol_version != sp.PROTOCOL_VERSION:
                self.send(
                    i,
                    sp.Reject(
                        seq=self._next_seq(i),
                        ref_seq=seq,
                        reason=sp.RejectReason.PROTOCOL_VERSION,
                    ),
                )
            self.send(i, self._hello(i))
        elif isinstance(msg, sp.ParamsGet):
            self.send(i, self._params_msg(i, seq))
        elif isinstance(msg, sp.ParamsSet):
            self._params_set(i, msg)
        elif isinstance(msg, sp.Run | sp.Move):
            self._run(i, msg)
        elif isinstance(msg, sp.Stop):
            self.send(i, sp.Ack(seq=self._next_seq(i), ref_seq=seq))
            if self.mode[i] != IDLE:
                self._abort(i, sp.AbortReason.STOP)
        elif isinstance(msg, sp.SetId):
            version, rl, rr, hl, c = self.stored[i]
            self.eeprom[i].store(msg.robot_id, version, rl, rr, hl, c)
            self.ids[i] = msg.robot_id
            self.send(i, sp.Ack(seq=self._next_seq(i), ref_seq=seq))
        else:  # a robot->host message sent to the robot
            self.send(i, sp.Error(seq=self._next_seq(i), ref_seq=0, code=sp.ErrorCode.UNKNOWN_TYPE))

    def _params_set(self, i: int, msg: sp.ParamsSet) -> None:
        if self.mode[i] != IDLE:
            self.send(
                i, sp.Error(seq=self._next_seq(i), ref_seq=msg.seq, code=sp.ErrorCode.BAD_STATE)
            )
            return
        values = (
            msg.version,
            msg.wheel_radius_left_um,
            msg.wheel_radius_right_um,
            msg.half_wheelbase_um,
            msg.counts_per_rev_milli,
        )
        try:
            P.validate(_wire_to_mm(*values))
        except P.ParamsError:
            self.send(
                i,
                sp.Error(
                    seq=self._next_seq(i), ref_seq=msg.seq, code=sp.ErrorCode.PARAMS_OUT_OF_BOUNDS
                ),
            )
            return
        self.eeprom[i].store(self.ids[i], *values)
        _, *stored = self.eeprom[i].load()
        self.stored[i] = tuple(stored)  # type: ignore[assignment]
        self._apply_params(i)
        self.send(i, self._params_msg(i, msg.seq))

    def _run(self, i: int, run: RunRequest) -> None:
        def reject(reason: int) -> None:
            self.send(i, sp.Reject(seq=self._next_seq(i), ref_seq=run.seq, reason=reason))

        if self.mode[i] != IDLE:
            ctx = self.ctx[i]
            if ctx is not None and ctx.run.run_id == run.run_id:  # a retransmission: re-accept
                self.send(i, sp.Accept(seq=self._next_seq(i), ref_seq=run.seq, run_id=run.run_id))
                return None
            return reject(sp.RejectReason.BUSY)
        if isinstance(run, sp.Run) and not _run_arguments_ok(run):
            return reject(sp.RejectReason.BAD_ARGUMENT)
        self.send(i, sp.Accept(seq=self._next_seq(i), ref_seq=run.seq, run_id=run.run_id))
        t = int(self.t_ms[i])
        self.ctx[i] = RunContext(run=run, accept_ms=t)
        self.hooks.run_accepted(i, run)
        if run.start_on_button:
            self._set_mode(i, WAITING)
            self._event(i, sp.EventKind.WAITING_BUTTON)
        else:
            self._start(i)

    def press_button(self, i: int, step: int) -> None:
        """Button A pressed: a robot waiting for it starts its run."""
        if self.mode[i] == WAITING:
            self.t_ms[i] = (step - self.boot_step[i]) * self.config.control_period_ms
            self._start(i)


def _run_arguments_ok(run: sp.Run) -> bool:
    """Whether the robot can drive ``run`` (what the decoder's bounds leave to the firmware)."""
    if run.procedure in (sp.Procedure.CIRCUIT, sp.Procedure.LINEAR):
        return run.laps == 1
    if run.procedure == sp.Procedure.UMBMARK_TARGET:
        return run.size_mm >= sp.TARGET_MIN_SIDE_MM
    return run.procedure != sp.Procedure.MOVE


def _wire_to_mm(version: int, rl: int, rr: int, hl: int, c: int) -> dict[str, object]:
    return {
        "wheel_radius_left_mm": rl / 1000,
        "wheel_radius_right_mm": rr / 1000,
        "half_wheelbase_mm": hl / 1000,
        "counts_per_rev": c / 1000,
        "version": version,
    }
