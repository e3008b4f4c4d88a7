"""One simulated robot's USB link as its fleet's host sees it (:mod:`.transport`)."""

from __future__ import annotations

import threading

import numpy as np


class UsbLink:
    """One robot's USB link as the host sees it: the handle a ``sim://`` port does I/O with.
    Its fields belong to the :class:`FleetHost` and change only under the host's lock."""

    def __init__(
        self, index: int, robot_id: str, rng: np.random.Generator, lock: threading.RLock
    ) -> None:
        self.index = index
        self.robot_id = robot_id
        self.rng = rng
        self.port: object | None = None  # the open protocol_sim.Serial
        self.to_host = bytearray()
        self.plugged = True
        self.unplug_at: float | None = None
        self.replug_at: float | None = None
        self.loss = self.flip = 0.0
        # virtual clock: the reader blocks on its own condition (the host's lock): an advance
        # wakes only the readers it satisfies
        self.wake = threading.Condition(lock)
        self.waiting = False
        self.polled = False  # the last call was an empty in_waiting poll
        self.need = 0
        self.deadline = 0  # control step at which the pending read times out
        self.cancelled = False  # cancel_read(): the current or next read returns at once
