"""The realtime clock of a simulated fleet: a thread stepping it paced to the wall clock."""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from odocal.simswarm.transport import FleetHost


class RealtimeClock:
    """Steps ``host``'s fleet at ``host.speed`` times real time (0: as fast as possible while
    a robot is busy; an idle fleet rests at real-time pace until a host writes)."""

    def __init__(self, host: FleetHost) -> None:
        self.host = host
        self._thread: threading.Thread | None = None
        self._stop = False

    def start(self) -> None:
        """Start the thread (lock held by the caller or not; idempotent)."""
        if self._thread is None or not self._thread.is_alive():
            self._stop = False
            self._thread = threading.Thread(target=self._run, daemon=True, name="simclock")
            self._thread.start()

    def stop(self) -> None:
        """Stop the thread (ports stay usable in virtual mode only)."""
        with self.host.cond:
            self._stop = True
            self.host.cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        host = self.host
        fleet, cond = host.fleet, host.cond
        period = fleet.control_ms / 1000.0
        with cond:
            wall0, step0 = time.monotonic(), fleet.step_index
            while not self._stop:
                if not any(lk.port is not None for lk in host.links):
                    cond.wait(0.5)
                    wall0, step0 = time.monotonic(), fleet.step_index
                    continue
                if host.speed <= 0:  # as fast as possible; resting at real-time pace while
                    idle = fleet.idle() and not fleet.has_input()  # nothing can happen
                    fleet.step(1 if idle else 10)
                    host.pump_output()
                    cond.notify_all()
                    cond.wait(period if idle else 0)
                    wall0, step0 = time.monotonic(), fleet.step_index
                    continue
                due = step0 + int((time.monotonic() - wall0) * host.speed / period)
                todo = due - fleet.step_index
                if todo > 0:
                    fleet.step(min(todo, 50))
                    host.pump_output()
                    cond.notify_all()
                    continue
                next_wall = wall0 + (fleet.step_index + 1 - step0) * period / host.speed
                cond.wait(max(0.0, next_wall - time.monotonic()))
