"""pyserial URL handler for ``sim://``: the serial port of one simulated robot.

When a ``sim://`` URL is opened, pyserial imports ``<package>.protocol_sim`` for the packages in
``serial.protocol_handler_packages`` and uses its ``Serial`` class; ``odocal.simswarm`` is put
in that list by :func:`odocal.simswarm.transport.register` (importing
:mod:`odocal.simswarm.transport` does it) and by the agent's link. The URL syntax and the faults
are described in :mod:`odocal.simswarm.sim_url`, the clocks in :mod:`odocal.simswarm.transport`.
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from odocal.simswarm.sim_url import SimUrl
from odocal.simswarm.transport import FleetHost, host_for
from odocal.simswarm.usb_link import UsbLink

__all__ = ["Serial"]


class Serial(SerialBase):
    """A pyserial port onto one simulated robot (``sim://`` URLs)."""

    def __init__(self, *args, **kwargs) -> None:
        self._host: FleetHost | None = None
        self._link: UsbLink | None = None
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        url = SimUrl.parse(self._port)
        self._host = host_for(url)
        self._link = self._host.attach(self, url)
        self.is_open = True
        self._reconfigure_port()
        if not self._dsrdtr:
            self._update_dtr_state()

    def close(self) -> None:
        if self.is_open and self._host is not None and self._link is not None:
            self._host.detach(self._link)
        self.is_open = False
        self._link = None

    @property
    def fleet_host(self) -> FleetHost:
        """The shared fleet host behind this port."""
        if self._host is None:
            raise PortNotOpenError()
        return self._host

    def _reconfigure_port(self) -> None:
        if self.is_open and self._baudrate == 1200 and self._host and self._link:
            self._host.bootloader_reset(self._link)

    def _update_dtr_state(self) -> None:
        if self.is_open and self._host and self._link:
            self._host.set_dtr(self._link, bool(self._dtr_state))

    def _update_rts_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    @property
    def in_waiting(self) -> int:
        if not self.is_open or self._host is None or self._link is None:
            raise PortNotOpenError()
        return self._host.in_waiting(self._link)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open or self._host is None or self._link is None:
            raise PortNotOpenError()
        if size <= 0:
            return b""
        return self._host.read(self._link, size, self._timeout)

    def write(self, data: bytes) -> int:
        if not self.is_open or self._host is None or self._link is None:
            raise PortNotOpenError()
        data = bytes(data)
        self._host.write(self._link, data)
        return len(data)

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        if self._host is not None and self._link is not None:
            self._host.clear_input(self._link)

    def reset_output_buffer(self) -> None:
        pass

    def serve(self, on_bytes, on_lost) -> bool:
        """Have the fleet's pump hand this port's bytes to ``on_bytes`` instead of ``read``
        (:meth:`FleetHost.serve`; ``False``: not on this port, keep reading)."""
        if not self.is_open or self._host is None or self._link is None:
            return False
        return self._host.serve(self._link, on_bytes, on_lost)

    def unserve(self) -> None:
        """Back to ``read``."""
        if self._host is not None and self._link is not None:
            self._host.unserve(self._link)

    def cancel_read(self) -> None:
        if self._host is not None and self._link is not None:
            self._host.cancel_read(self._link)

    def unplug(self) -> None:
        """Pull this robot's USB cable (the port raises on I/O until reopened after replug)."""
        if self._host is not None and self._link is not None:
            self._host.unplug(self._link.robot_id)

    def replug(self) -> None:
        """Plug the cable back in; reopen the port to talk again."""
        if self._host is not None and self._link is not None:
            self._host.replug(self._link.robot_id)

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
