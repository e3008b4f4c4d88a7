r"""The robot's clock, unwrapped: ``millis()`` is a uint32 that wraps every 49.7 days.

A 3pi+ stamps its Telemetry and Event frames with ``t_ms``, the uint32 of its ``millis()``
(:data:`~odocal.schemas.serial_protocol.CLOCK_WRAP_MS` = 2³² ms). A robot left on for 49.7 days
wraps to 0 mid-run; the bus and the coordinator want a robot time that only grows.
:class:`RobotClock` turns the wire values into one monotonic integer time per **link session**
(from a handshake, or a robot reset, to the next):

.. math::

    t_k = t_{k-1} + \bigl((r_k - r_{k-1} + 2^{31}) \bmod 2^{32}\bigr) - 2^{31},
    \qquad t_0 = r_0

(the step between two frames, read as a signed 32-bit number: frames arrive in order and
seconds apart, never 24.8 days, so a wrap is a step of a few ms forwards, not a jump of 49.7
days back). Until the first wrap of a session ``t == r``: robot times on the bus are the wire's.
A new session starts at :meth:`RobotClock.reset` (the link calls it at every handshake and at
an unsolicited ``Hello``: a robot that rebooted starts its ``millis()`` at 0 again).
"""

from __future__ import annotations

import threading

import msgspec

from odocal.schemas import serial_protocol as sp

_HALF = sp.CLOCK_WRAP_MS // 2


class RobotClock:
    """Unwraps one robot's ``t_ms`` (see the module docstring). Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._raw: int | None = None
        self._t = 0
        #: how many times the clock wrapped in this session: ``t = raw + epoch * 2**32``
        self.epoch = 0

    def reset(self) -> None:
        """Start a new session: the next value is taken as it is."""
        with self._lock:
            self._raw = None
            self._t = 0
            self.epoch = 0

    def unwrap(self, raw: int) -> int:
        """The monotonic robot time (ms) of the wire value ``raw`` (0 ≤ raw < 2³²)."""
        with self._lock:
            if self._raw is None:
                self._t = int(raw)
            else:
                self._t += (raw - self._raw + _HALF) % sp.CLOCK_WRAP_MS - _HALF
            self._raw = int(raw)
            self.epoch = (self._t - self._raw) // sp.CLOCK_WRAP_MS
            return self._t

    def stamp(self, msg: sp.Message) -> sp.Message:
        """``msg`` with its ``t_ms`` unwrapped (Telemetry, Event; other messages as they are).

        The returned message may hold a ``t_ms`` beyond the wire's uint32: it is robot time,
        no longer a wire value (nothing encodes it again).
        """
        if isinstance(msg, sp.Telemetry | sp.Event):
            t = self.unwrap(msg.t_ms)
            if t != msg.t_ms:
                return msgspec.structs.replace(msg, t_ms=t)
        return msg
