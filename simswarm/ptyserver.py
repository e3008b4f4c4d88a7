"""Serve a simulated fleet behind pseudo-terminals: one ``/dev/pts/N`` per robot.

Any serial client (the agent with ``--port /dev/pts/N``, ``pyserial-miniterm``, ``screen``)
talks to the robot as to ``/dev/ttyACM0``. The pty is in raw mode. A robot counts as
connected while some process has its pty open (the master sees no hang-up); what it sends
while nobody has the pty open is dropped, as a real robot drops its output while DTR is low.

Simulated time is paced to the wall clock times ``speed`` (``0`` = as fast as possible;
default: real time if the scenario's ``motion.realtime`` is set, else as fast as possible).
Byte loss and bit flips apply as on ``sim://`` ports (:mod:`odocal.simswarm.sim_url`).
"""

from __future__ import annotations

import contextlib
import os
import select
import time
import tty
from collections.abc import Callable

from odocal.schemas import scenario as S
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.sim_url import corrupt, default_speed, fault_rng


class PtyServer:
    """One pty per robot of ``scenario``, served by :meth:`serve`.

    Attributes
    ----------
    fleet
        The simulated fleet.
    paths
        Robot id -> slave device path (``/dev/pts/N``).
    """

    def __init__(
        self,
        scenario: S.Scenario,
        *,
        speed: float | None = None,
        loss: float = 0.0,
        flip: float = 0.0,
        fault_seed: int | None = None,
    ) -> None:
        self.fleet = Fleet(scenario)
        self.speed = default_speed(scenario) if speed is None else speed
        self.loss, self.flip = loss, flip
        seed = scenario.seed if fault_seed is None else fault_seed
        self._rng = [fault_rng(seed, i) for i in range(self.fleet.n)]
        self.masters: list[int] = []
        self.paths: dict[str, str] = {}
        for rid in self.fleet.ids:
            master, slave = os.openpty()
            tty.setraw(slave)
            self.paths[rid] = os.ttyname(slave)
            os.close(slave)  # the master now reports a hang-up until a client opens the pty
            os.set_blocking(master, False)
            self.masters.append(master)
        self._poll = select.poll()
        for m in self.masters:
            self._poll.register(m, select.POLLIN)
        self._fd_index = {m: i for i, m in enumerate(self.masters)}

    def close(self) -> None:
        for m in self.masters:
            os.close(m)
        self.masters = []

    def _io(self, timeout_s: float) -> None:
        """Update who is connected, then wait up to ``timeout_s`` for host bytes."""
        fleet = self.fleet
        ready = dict(self._poll.poll(0))  # a hang-up is level-triggered: no client
        for i, m in enumerate(self.masters):
            connected = not ready.get(m, 0) & select.POLLHUP
            if connected != bool(fleet.connected[i]):
                fleet.connect(i, connected)
        live = [m for i, m in enumerate(self.masters) if fleet.connected[i]]
        if not any(ready.get(m, 0) & select.POLLIN for m in live) and timeout_s > 0:
            if live:
                wait = select.poll()
                for m in live:
                    wait.register(m, select.POLLIN)
                ready.update(wait.poll(int(timeout_s * 1000)))
            else:
                time.sleep(timeout_s)  # pacing only: nobody is connected
        for m in live:
            if ready.get(m, 0) & select.POLLIN:
                try:
                    data = os.read(m, 4096)
                except (BlockingIOError, OSError):
                    continue
                i = self._fd_index[m]
                fleet.write(i, corrupt(data, self._rng[i], self.loss, self.flip))

    def _send(self) -> None:
        fleet = self.fleet
        for i in fleet.connected.nonzero()[0].tolist():
            data = fleet.read(i)
            if data:
                data = corrupt(data, self._rng[i], self.loss, self.flip)
                # nobody reading: the buffer overflows and the bytes are lost
                with contextlib.suppress(BlockingIOError, OSError):
                    os.write(self.masters[i], data)

    def serve(self, duration_s: float | None = None, stop: Callable[[], bool] | None = None):
        """Run until ``duration_s`` of simulated time passed or ``stop()`` is true."""
        fleet = self.fleet
        period = fleet.control_ms / 1000.0
        end = None if duration_s is None else fleet.step_index + round(duration_s / period)
        wall0, step0 = time.monotonic(), fleet.step_index
        while (end is None or fleet.step_index < end) and not (stop and stop()):
            if self.speed > 0:
                due = step0 + int((time.monotonic() - wall0) * self.speed / period)
                todo = due - fleet.step_index
                if todo <= 0:
                    wait = wall0 + (fleet.step_index + 1 - step0) * period / self.speed
                    self._io(max(0.0, wait - time.monotonic()))
                    continue
                self._io(0)
                fleet.step(min(todo, 20))
            else:
                self._io(0)
                fleet.step(5)
            self._send()
