"""How the agent refuses a command: :class:`Refused`, and the robot answers that become one.

A refusal carries a bus code (:data:`~odocal.schemas.bus.CMD_CODES`) and a reason; the command
server answers it as a ``CmdReply`` with ``status="error"``. :func:`request` is a serial request
whose link failures are refusals (``timeout``, ``disconnected``), :func:`robot_error` the
refusal of a robot's ``Error`` frame.
"""

from __future__ import annotations

from collections.abc import Callable

from odocal.agent.assembly import ERROR_TEXT
from odocal.agent.link import LinkDown, RequestTimeout, SerialLink
from odocal.schemas import serial_protocol as sp


class Refused(Exception):
    """A command the agent refuses: ``code`` (:data:`~odocal.schemas.bus.CMD_CODES`), reason."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


def request(
    link: SerialLink, build: Callable[[int], sp.Message], timeout: float, retries: int = 0
) -> sp.Message:
    """:meth:`SerialLink.request <odocal.agent.link.SerialLink.request>`, its failures refused.

    Raises
    ------
    Refused
        ``timeout`` when the robot did not answer, ``disconnected`` when the link is down.
    """
    try:
        return link.request(build, timeout, retries)
    except RequestTimeout as exc:
        raise Refused("timeout", str(exc)) from None
    except LinkDown as exc:
        raise Refused("disconnected", str(exc)) from None


def robot_error(reply: sp.Error) -> Refused:
    """The refusal (``robot_error``) of a robot's ``Error`` frame, naming its code."""
    return Refused("robot_error", f"robot error {ERROR_TEXT.get(reply.code, reply.code)}")
