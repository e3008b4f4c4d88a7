"""Saying what the agent waits for, and why, without repeating it every retry.

A link retries its port every quarter second; the person at the terminal needs one line at
once (``waiting for a robot on /dev/ttyACM0: no such device (is it plugged in and switched
on?)``), the same line again every :data:`NOTICE_PERIOD_S` while the wait lasts, a new line at
once when the reason changes, and nothing more once it is over. :class:`WaitNotice` does the
throttling; :func:`open_failure` turns pyserial's exceptions into reasons a newcomer can act on.
"""

from __future__ import annotations

import errno
import logging
import time
from collections.abc import Callable

#: Seconds between two repetitions of the same notice.
NOTICE_PERIOD_S = 5.0

_ERRNO_REASONS = {
    errno.ENOENT: "no such device (is the robot plugged in, switched on, on this port?)",
    errno.ENODEV: "no such device (is the robot plugged in, switched on, on this port?)",
    errno.ENXIO: "no such device (is the robot plugged in, switched on, on this port?)",
    errno.EACCES: "permission denied (add your user to the dialout group and log in again)",
    errno.EPERM: "permission denied (add your user to the dialout group and log in again)",
    errno.EBUSY: "device busy (another program has the port open)",
    errno.ECONNREFUSED: "connection refused (nothing listens there)",
}

#: The reason given while the port opens but nothing answers the handshake.
NO_HELLO = (
    "the port opens but no robot answers the handshake (is it a 3pi+ running the odocal "
    "firmware, and no other program using the port?)"
)


def open_failure(exc: BaseException) -> str:
    """Why a port did not open, in words: the errno's meaning, else the exception's text."""
    code = getattr(exc, "errno", None)
    if code in _ERRNO_REASONS:
        return _ERRNO_REASONS[code]
    return str(exc) or type(exc).__name__


class WaitNotice:
    """One waiting condition, logged at once, then every ``period_s`` while unchanged.

    Parameters
    ----------
    log
        Where the notice goes (at ``INFO``: the agent's default level shows it).
    what
        What is waited for, e.g. ``"a robot on /dev/ttyACM0"``.
    period_s
        Seconds between repetitions of an unchanged reason.
    clock
        Monotonic seconds (a parameter so that a test can drive it).
    """

    def __init__(
        self,
        log: logging.Logger,
        what: str,
        *,
        period_s: float = NOTICE_PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.log = log
        self.what = what
        self.period_s = period_s
        self.clock = clock
        self.reason = ""
        self.since: float | None = None
        self.last_said: float | None = None

    def say(self, reason: str) -> bool:
        """Note that the wait goes on for ``reason``; True if a line was logged now."""
        now = self.clock()
        if self.since is None:
            self.since = now
        due = self.last_said is None or now - self.last_said >= self.period_s
        if reason == self.reason and not due:
            return False
        waited = now - self.since
        suffix = f" (waiting {waited:.0f} s)" if waited >= 1 else ""
        self.log.info("waiting for %s: %s%s", self.what, reason, suffix)
        self.reason, self.last_said = reason, now
        return True

    def clear(self) -> float | None:
        """The wait is over; how long it lasted (None if there was none)."""
        since, self.since, self.last_said, self.reason = self.since, None, None, ""
        return None if since is None else self.clock() - since
