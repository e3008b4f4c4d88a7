"""Served links: one pump thread hands every served robot's output to its host.

A host thread blocking in ``read`` per robot costs a thread hand-off per robot and quantum (at
100 robots, the virtual clock's largest cost after the simulation itself). A served link
(:meth:`~odocal.simswarm.transport.FleetHost.serve`) instead has its bytes handed to a callback
from this one thread, every quantum, decoded and dispatched there by the same code that would
have read them (``agent/link.py``'s ``served`` mode). The pump is one reader of the virtual
clock's lockstep: the fleet advances while it waits for its next turn.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from odocal.simswarm.transport import FleetHost

log = logging.getLogger(__name__)


class ServedLinks:
    """The pump thread of ``host``'s served links."""

    def __init__(self, host: FleetHost) -> None:
        self.host = host
        self._thread: threading.Thread | None = None

    def start(self) -> bool:
        """Start the pump (lock held); whether it was started now (not already running)."""
        if self._thread is not None:
            return False
        self._thread = threading.Thread(target=self._run, name="sim-pump", daemon=True)
        self._thread.start()
        return True

    def stop(self) -> None:
        """Wait for the pump to end (after :meth:`FleetHost.stop` told it to)."""
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def _run(self) -> None:
        while (batch := self.host.wait_served()) is not None:
            for on_bytes, data in batch:
                try:
                    on_bytes(data)
                except Exception:  # noqa: BLE001 - one host's bug must not stop the others
                    log.exception("a served link's callback failed")
