"""Which serial port is the robot: pyserial's port list and the 3pi+'s USB identity.

A 3pi+ 32U4 enumerates as a USB CDC serial port with Pololu's vendor id :data:`POLOLU_VID`
(0x1ffb; product id 0x2300 for the A-Star 32U4 board definition the firmware is built with).
:func:`serial_ports` lists what :func:`serial.tools.list_ports.comports` finds, each marked
when its vendor id is Pololu's; :func:`robot_port` is ``--port auto``: the one such port, or
:class:`PortNotFound` saying why not (none, or several: which ones) and what to do.

:func:`open_port` opens one with pyserial's ``serial_for_url`` (device paths and URLs alike,
the simulator's ``sim://`` included) and never at 1200 baud.
"""

from __future__ import annotations

from collections.abc import Sequence

import serial
from serial.tools import list_ports
from serial.tools.list_ports_common import ListPortInfo

#: Pololu's USB vendor id (every 3pi+ 32U4, in its firmware and in its bootloader).
POLOLU_VID = 0x1FFB
#: The product id of the A-Star 32U4 board definition (the 3pi+ firmware's USB identity).
THREEPI_PLUS_PID = 0x2300
#: The ``--port`` value that asks for :func:`robot_port`.
AUTO = "auto"

DEFAULT_BAUD = 115200
FORBIDDEN_BAUD = 1200

#: Packages holding pyserial URL handlers beyond pyserial's own: ``odocal.simswarm`` serves
#: ``sim://`` (its ``protocol_sim`` module, imported by pyserial when such a URL is opened).
URL_HANDLER_PACKAGES = ("odocal.simswarm",)


def register_url_handlers(packages: tuple[str, ...] = URL_HANDLER_PACKAGES) -> None:
    """Add ``packages`` to :data:`serial.protocol_handler_packages` (idempotent).

    pyserial imports ``<package>.protocol_<scheme>`` only when a ``<scheme>://`` URL is opened,
    so naming a package here imports nothing; a package that is not installed is skipped.
    """
    for name in packages:
        if name not in serial.protocol_handler_packages:
            serial.protocol_handler_packages.append(name)


def open_port(url: str, baudrate: int = DEFAULT_BAUD, timeout: float = 0.05) -> serial.SerialBase:
    """Open ``url`` with pyserial, never at 1200 baud.

    Raises
    ------
    ValueError
        For ``baudrate == 1200``.
    serial.SerialException
        If the port cannot be opened.
    """
    if baudrate == FORBIDDEN_BAUD:
        raise ValueError("1200 baud resets a 3pi+ into its bootloader: refusing to open at 1200")
    register_url_handlers()
    port = serial.serial_for_url(url, do_not_open=True)
    port.baudrate = baudrate
    port.timeout = timeout
    port.write_timeout = 1.0
    port.open()
    return port


class PortNotFound(LookupError):
    """``--port auto`` found no 3pi+, or more than one; the message says which and what to do."""


def serial_ports() -> list[ListPortInfo]:
    """Every serial port pyserial sees on this machine, sorted by device name."""
    return sorted(list_ports.comports(), key=lambda p: p.device)


def is_3pi(port: ListPortInfo) -> bool:
    """Does the port carry Pololu's USB vendor id (a 3pi+, or its bootloader)?"""
    return port.vid == POLOLU_VID


def describe(port: ListPortInfo) -> str:
    """One line for ``--list-ports``: device, USB ids, what the port says it is."""
    ids = f"{port.vid:04x}:{port.pid:04x}" if port.vid is not None else "----:----"
    text = " ".join(dict.fromkeys(t for t in (port.manufacturer, port.product) if t))
    text = text or (port.description if port.description != "n/a" else "")
    serial = f" serial {port.serial_number}" if port.serial_number else ""
    mark = "  <- a 3pi+ (Pololu USB id)" if is_3pi(port) else ""
    return f"{port.device:<16} {ids}  {text or '-'}{serial}{mark}"


def listing(ports: Sequence[ListPortInfo]) -> str:
    """``--list-ports``'s text: one line per port, or a sentence when there is none."""
    if not ports:
        return "no serial ports found (is the robot plugged in and switched on?)\n"
    return "".join(describe(p) + "\n" for p in ports)


def robot_port(ports: Sequence[ListPortInfo] | None = None) -> str:
    """The device of the one 3pi+ among ``ports`` (default: :func:`serial_ports`).

    Raises
    ------
    PortNotFound
        With no 3pi+ (naming the ports seen) or several (naming them: pick one with
        ``--port``).
    """
    ports = serial_ports() if ports is None else list(ports)
    robots = [p for p in ports if is_3pi(p)]
    if len(robots) == 1:
        return robots[0].device
    if robots:
        names = ", ".join(p.device for p in robots)
        raise PortNotFound(
            f"--port auto: {len(robots)} 3pi+ robots are plugged in ({names}); run one agent "
            "per robot, each with its own --port DEVICE"
        )
    seen = ", ".join(p.device for p in ports) or "none"
    raise PortNotFound(
        f"--port auto: no 3pi+ found (no serial port with Pololu's USB vendor id "
        f"{POLOLU_VID:04x}; ports seen: {seen}). Plug the robot in and switch it on, or give "
        "--port DEVICE; --list-ports shows what this machine sees"
    )
