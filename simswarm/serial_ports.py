"""The USB serial ports of a simulated fleet: host bytes in, framed robot messages out.

One port per robot. The host side writes bytes at any time (:meth:`SerialPorts.write`); the
fleet takes them at its next control step (:meth:`SerialPorts.take_input`) and decodes them
with the robot's own frame decoder (:meth:`SerialPorts.decode`), so a frame split across two
writes is still one frame. What the firmware sends is framed onto the robot's TX buffer only
while a host holds the port open (DTR high, :meth:`SerialPorts.connect`): the real robot drops
what it writes to a closed port.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable

import numpy as np

from odocal.schemas import serial_protocol as sp

#: ``on_frame(robot, message, frame)``: every frame a robot sends, connected or not.
FrameHook = Callable[[int, sp.RobotMessage, bytes], None]


class SerialPorts:
    """The serial ports of ``n`` robots.

    Attributes
    ----------
    connected
        (n,) bool: a host holds the port open.
    tx
        Per robot, the bytes sent and not yet :meth:`read`.
    on_frame
        Optional :data:`FrameHook` (fault injection, tests).
    """

    def __init__(self, n: int) -> None:
        self.connected = np.zeros(n, dtype=bool)
        self.tx: list[bytearray] = [bytearray() for _ in range(n)]
        self.on_frame: FrameHook | None = None
        self._tx_ready: set[int] = set()  # robots whose tx holds bytes
        self._rx: dict[int, bytearray] = {}
        self._decoders = [sp.FrameDecoder() for _ in range(n)]

    def connect(self, i: int, connected: bool = True) -> None:
        """A host opens (DTR high) or closes robot ``i``'s port; closing drops unread bytes."""
        self.connected[i] = connected
        if not connected:
            self.tx[i].clear()
            self._tx_ready.discard(i)

    def write(self, i: int, data: bytes) -> None:
        """Bytes from the host to robot ``i``."""
        if data:
            self._rx.setdefault(i, bytearray()).extend(data)

    def read(self, i: int) -> bytes:
        """Everything robot ``i`` sent since the last read."""
        buf = self.tx[i]
        out = bytes(buf)
        buf.clear()
        self._tx_ready.discard(i)
        return out

    def tx_pending(self) -> set[int]:
        """The robots that sent bytes not yet :meth:`read` (do not modify)."""
        return self._tx_ready

    def has_input(self) -> bool:
        """Host bytes are waiting to be taken."""
        return bool(self._rx)

    def take_input(self) -> dict[int, bytearray]:
        """The host bytes written since the last call, per robot (in the order first written)."""
        rx, self._rx = self._rx, {}
        return rx

    def decode(self, i: int, data: bytes) -> tuple[list[sp.Message], list[str]]:
        """Feed robot ``i``'s decoder: the messages completed, then one error kind (a
        :class:`~odocal.schemas.serial_protocol.FrameDecoder` stats field) per dropped frame."""
        dec = self._decoders[i]
        before = dataclasses.asdict(dec.stats)
        messages = dec.feed(data)
        errors = []
        for kind, v in dataclasses.asdict(dec.stats).items():
            if kind != "frames" and v > before[kind]:
                errors += [kind] * (v - before[kind])
        return messages, errors

    def transmit(self, robots: Iterable[int], outboxes: list[list[sp.RobotMessage]]) -> None:
        """Frame and send, in order, what each of ``robots`` has in its outbox, emptying it."""
        for i in robots:
            box = outboxes[i]
            if not box:
                continue
            connected = self.connected[i]
            if self.on_frame is None:
                if connected:  # the common case: every frame straight onto the TX buffer
                    self.tx[i] += b"".join(map(sp.encode, box))
                    self._tx_ready.add(i)
            else:
                for msg in box:
                    frame = sp.encode(msg)
                    if connected:
                        self.tx[i] += frame
                        self._tx_ready.add(i)
                    self.on_frame(i, msg, frame)
            box.clear()
