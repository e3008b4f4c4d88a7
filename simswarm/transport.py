r"""The simulated fleets behind ``sim://`` serial ports, their clocks and their robots' USB links.

``serial.serial_for_url("sim://<robot-id>?scenario=PATH&...")`` opens the USB serial port of
one simulated robot (:mod:`odocal.simswarm.protocol_sim`, found by pyserial once
``odocal.simswarm`` is in ``serial.protocol_handler_packages``: :func:`register`, run on import).
Every port opened with the same scenario, seed, clock, speed and mode shares one :class:`FleetHost`
(one :class:`~odocal.simswarm.fleet.Fleet` stepping all of the scenario's robots together) and
does its I/O through the host's methods, on the :class:`UsbLink` :meth:`FleetHost.attach` gave
it. URL query parameters, clocks and faults: :mod:`odocal.simswarm.sim_url`.

Opening a port at 1200 baud does what it does to a real 32U4: the robot resets into its
bootloader (power cycle: RAM lost, EEPROM kept) and is gone from USB for 8 simulated seconds.
"""

from __future__ import annotations

import atexit
import collections
import math
import threading
import time

import msgspec
import numpy as np
import serial
from serial.serialutil import SerialException

from odocal.schemas import scenario as S
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.realtime_clock import RealtimeClock
from odocal.simswarm.served import ServedLinks
from odocal.simswarm.sim_url import (
    SimUrl,
    corrupt,
    default_speed,
    fault_rng,
    resolve_scenario,
    shard_ids,
)
from odocal.simswarm.usb_link import UsbLink

BOOTLOADER_S = 8.0


def register() -> None:
    """Make pyserial's ``serial_for_url`` understand ``sim://`` (idempotent)."""
    if "odocal.simswarm" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("odocal.simswarm")


class FleetHost:
    """A :class:`Fleet` with its clock, shared by the ports (and pty) opened on it.

    Parameters
    ----------
    clock
        ``realtime`` or ``virtual`` (:mod:`odocal.simswarm.sim_url`).
    speed
        Real-time factor of ``realtime`` (0: as fast as possible; None: :func:`default_speed`).
    fault_seed
        Seed of the per-robot fault streams (default the scenario seed).
    quantum_ms
        Time quantum of the virtual clock (default one control period; ``sim_url``).
    hands_off
        The fleet's hands-off station mode (:class:`~odocal.simswarm.fleet.Fleet`).
    shard
        ``K/N``: only that shard of the scenario's robots (:func:`~.sim_url.shard_ids`).

    Notes
    -----
    The virtual clock has no thread of its own: the last reader to block while every other
    open port (and the served links' pump, :meth:`serve`) is blocked too drives it
    (:meth:`_advance_virtual`), a quantum at a time until some blocked reader has its bytes or
    its timeout; it wakes only those, one at a time (:meth:`_next_turn`). While the fleet is
    idle it rests at real-time pace until a host writes. The realtime clock: :mod:`.realtime_clock`.
    """

    def __init__(
        self,
        scenario: S.Scenario,
        clock: str = "realtime",
        speed: float | None = None,
        fault_seed: int | None = None,
        quantum_ms: int | None = None,
        hands_off: bool = False,
        shard: str = "",
    ) -> None:
        if clock not in ("realtime", "virtual"):
            raise SerialException(f"sim://: clock must be realtime or virtual, got {clock!r}")
        ids = shard_ids([t.id for t in scenario.robots()], shard) if shard else None
        self.fleet = Fleet(scenario, hands_off=hands_off, robots=ids)
        self.clock = clock
        self.speed = default_speed(scenario) if speed is None else speed
        control_ms = self.fleet.control_ms
        q = control_ms if quantum_ms is None else quantum_ms
        if q <= 0 or q % control_ms:
            raise SerialException(
                f"sim://: quantum_ms must be a positive multiple of the control period "
                f"({control_ms} ms), got {quantum_ms}"
            )
        self.quantum_steps, self._one_s = q // control_ms, 1000 // control_ms
        self._lock = threading.RLock()
        self.cond = threading.Condition(self._lock)
        seed, ids = scenario.seed if fault_seed is None else fault_seed, self.fleet.ids
        at = self.fleet.scenario_index  # fault streams keyed like every other stream
        self.links = [UsbLink(i, r, fault_rng(seed, at[i]), self._lock) for i, r in enumerate(ids)]
        self._open = 0  # virtual clock: ports open ...
        self._waiting = 0  # ... and, of them, readers blocked until the clock moves
        self._awaiting: dict[UsbLink, int] = {}  # written to, reply due by this step
        self._turns: collections.deque[UsbLink] = collections.deque()  # released, not yet woken
        #: virtual clock: advances, fleet.step calls, readers woken, idle rests (benchmarks)
        self.stats = {"advances": 0, "step_calls": 0, "wakeups": 0, "step_s": 0.0, "idle_rests": 0}
        self.realtime = RealtimeClock(self)
        self.served = ServedLinks(self)
        self._served: dict[UsbLink, tuple] = {}  # link: (on_bytes, on_lost)
        self._pump_reader = UsbLink(-1, "(pump)", np.random.default_rng(0), self._lock)
        self._pump_reader.port = self  # never "gone"
        self._stopping = False

    # ---------------------------------------------------------------------- ports and links
    def link(self, robot_id: str) -> UsbLink:
        """The USB link of ``robot_id`` (:class:`SerialException` if there is no such robot)."""
        if robot_id not in self.fleet.index:
            ids = ", ".join(self.fleet.ids[:8]) + (", ..." if self.fleet.n > 8 else "")
            raise SerialException(f"sim://{robot_id}: no such robot in the scenario (ids: {ids})")
        return self.links[self.fleet.index[robot_id]]

    def attach(self, port: object, url: SimUrl) -> UsbLink:
        """Open the robot of ``url`` for ``port``: the link it then does its I/O with."""
        with self.cond:
            link = self.link(url.robot_id)
            self._schedule()
            if not link.plugged:
                raise SerialException(f"sim://{url.robot_id}: device not present (unplugged)")
            if link.port is not None:
                raise SerialException(f"sim://{url.robot_id}: port busy (already open)")
            link.port = port
            self._open += 1
            link.polled = False
            link.loss, link.flip = url.loss, url.flip
            link.unplug_at = link.unplug_at if url.unplug_at is None else url.unplug_at
            link.replug_at = link.replug_at if url.replug_at is None else url.replug_at
            link.to_host.clear()
            self.fleet.connect(link.index, True)
            self.fleet.read(link.index)  # what it sent before the port opened is gone
            if self.clock == "realtime":
                self.realtime.start()
            self.cond.notify_all()
            return link

    def detach(self, link: UsbLink) -> None:
        """Close the port on ``link``."""
        with self.cond:
            self.unserve(link)
            if link.port is not None:
                link.port = None
                self._open -= 1
            self._awaiting.pop(link, None)
            self._release(link)
            self.fleet.connect(link.index, False)
            self.cond.notify_all()
            self._kick()

    def set_dtr(self, link: UsbLink, dtr: bool) -> None:
        """Set the port's DTR line: the robot sends only while it is set (and plugged in)."""
        with self.cond:
            self.fleet.connect(link.index, dtr and link.plugged and link.port is not None)

    def unplug(self, robot_id: str) -> None:
        """Pull the robot's USB cable now."""
        with self.cond:
            self._unplug(self.link(robot_id))

    def replug(self, robot_id: str) -> None:
        """Plug the robot's USB cable back in (ports must be reopened)."""
        with self.cond:
            link = self.link(robot_id)
            link.plugged = True
            link.replug_at = None
            self.cond.notify_all()

    def bootloader_reset(self, link: UsbLink) -> None:
        """What opening at 1200 baud does: power cycle, off USB for :data:`BOOTLOADER_S`."""
        with self.cond:
            self.fleet.power_cycle(link.index)
            self._unplug(link)
            link.replug_at = self.fleet.t + BOOTLOADER_S

    def _unplug(self, link: UsbLink) -> None:
        served = self._served.get(link)
        if served is not None:  # a served link hears of its cable as a read would
            self.unserve(link)
            served[1]()
        link.plugged = False
        link.unplug_at = None
        link.to_host.clear()
        self.fleet.connect(link.index, False)
        self._release(link)
        self.cond.notify_all()

    def _plugs_due(self) -> bool:
        """A cable fault or a bootloader's return is scheduled (simulated time must run)."""
        return any(lk.unplug_at is not None or lk.replug_at is not None for lk in self.links)

    def _schedule(self) -> None:
        t = self.fleet.t
        for link in self.links:
            if link.unplug_at is not None and t >= link.unplug_at:
                self._unplug(link)
            if link.replug_at is not None and t >= link.replug_at and not link.plugged:
                link.plugged = True
                link.replug_at = None

    # ------------------------------------------------------------------------------ data path
    def write(self, link: UsbLink, data: bytes) -> None:
        """Send ``data`` from the host to the robot, through the link's faults."""
        with self.cond:
            if not link.plugged:
                raise SerialException("write failed: device disconnected")
            fleet = self.fleet
            fleet.write(link.index, corrupt(data, link.rng, link.loss, link.flip))
            # the reply delivered exactly; the idle clock never rests before it (≤ quantum or 1 s)
            self._awaiting[link] = fleet.step_index + max(self.quantum_steps, self._one_s)
            self.cond.notify_all()  # a free-running clock resting on an idle fleet wakes up

    def pump_output(self) -> tuple[list[UsbLink], bool]:
        """Move robot output to the open ports (through the faults); apply scheduled faults
        (lock held). Returns the links that received bytes and whether a cable changed state.
        """
        fleet = self.fleet
        got = []
        for i in list(fleet.tx_pending()):
            link = self.links[i]
            if link.port is not None and link.plugged:
                data = fleet.read(i)
                if data:
                    link.to_host += corrupt(data, link.rng, link.loss, link.flip)
                    got.append(link)
        changed = False
        if self._plugs_due():
            plugged = [lk.plugged for lk in self.links]
            self._schedule()
            changed = plugged != [lk.plugged for lk in self.links]
        return got, changed

    def _take(self, link: UsbLink, size: int) -> bytes:
        link.cancelled = False  # a cancel ends one read
        out = bytes(link.to_host[:size])
        del link.to_host[:size]
        return out

    def read(self, link: UsbLink, size: int, timeout: float | None) -> bytes:
        """Block like a serial port: ``size`` bytes, or fewer at the timeout."""
        with self.cond:
            if self.clock == "virtual":
                link.polled = False
                return self._read_virtual(link, size, timeout)
            end = None if timeout is None else time.monotonic() + timeout
            while True:
                if not link.plugged:
                    raise SerialException("read failed: device disconnected")
                if len(link.to_host) >= size or link.port is None or link.cancelled:
                    break
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self.cond.wait(left)
            return self._take(link, size)

    def in_waiting(self, link: UsbLink) -> int:
        """Bytes ready to read. Virtual clock: the first empty poll answers at once (a host
        that polls then reads blocks only in the read); a second empty poll in a row lets one
        quantum pass, so a host that only polls still sees time move."""
        with self.cond:
            if not link.plugged:
                raise SerialException("device disconnected")
            if self.clock == "virtual" and not link.to_host:
                if link.polled:
                    self._read_virtual(link, 1, self.fleet.control_ms / 1000.0, take=False)
                link.polled = True
            return len(link.to_host)

    def clear_input(self, link: UsbLink) -> None:
        """Discard what the robot sent that the host has not read."""
        with self.cond:
            link.to_host.clear()

    def cancel_read(self, link: UsbLink) -> None:
        """End a blocked ``read()`` now with what has arrived, else the next one (pyserial's
        ``cancel_read``: on posix too the cancel waits in a pipe for the next read)."""
        with self.cond:
            link.cancelled = True
            self._release(link)
            self.cond.notify_all()
            self._kick()

    # --------------------------------------------------------------------------- served links
    def serve(self, link: UsbLink, on_bytes, on_lost) -> bool:
        """Hand ``link``'s output to ``on_bytes(data)`` from the pump thread every quantum
        (``b""``: the idle tick) instead of a blocking ``read`` (:mod:`.served`); ``on_lost()``
        when its cable goes. Virtual clock, open port, no faults only (else ``False``)."""
        faults = link.loss or link.flip or (link.unplug_at, link.replug_at) != (None, None)
        with self.cond:
            if self.clock != "virtual" or link.port is None or faults:
                return False
            if link not in self._served:
                self._served[link] = (on_bytes, on_lost)
                self._open -= 1  # it reads no more: the lockstep does not wait for it
                if self.served.start():
                    self._open += 1  # the pump is a reader
                self.cond.notify_all()
                self._kick()
            return True

    def unserve(self, link: UsbLink) -> None:
        """Back to blocking reads."""
        with self.cond:
            if self._served.pop(link, None) is not None and link.port is not None:
                self._open += 1

    def wait_served(self) -> list[tuple] | None:
        """The pump's turn: ``[(on_bytes, data)]`` for every served link once one has bytes or
        a quantum has passed; ``None`` once the host stops."""
        with self.cond:
            k, q = self.fleet.step_index, self.quantum_steps
            timeout = ((k // q + 1) * q - k) * self.fleet.control_ms / 1000.0
            if not self._stopping:
                self._read_virtual(self._pump_reader, 1 << 62, timeout, take=False)
            if self._stopping:
                return None
            take = self._take
            return [(cb, take(lk, len(lk.to_host))) for lk, (cb, _) in self._served.items()]

    # ------------------------------------------------------------------------- virtual clock
    def _ready(self, link: UsbLink) -> bool:
        if link is self._pump_reader:
            due = self._stopping or self.fleet.step_index >= link.deadline
            return due or any(lk.to_host for lk in self._served)
        gone = not link.plugged or link.port is None or link.cancelled
        return gone or len(link.to_host) >= link.need or self.fleet.step_index >= link.deadline

    def _release(self, link: UsbLink, later: bool = False) -> None:
        """Stop counting ``link``'s reader as blocked and wake it (lock held); ``later``: when
        the reader running now blocks again (:meth:`_next_turn`)."""
        if link.waiting:
            link.waiting = False
            self._waiting -= 1
            self.stats["wakeups"] += 1
            if later:
                self._turns.append(link)
            else:
                link.wake.notify()

    def _next_turn(self) -> None:
        """Wake the next released reader (lock held): one reader runs at a time, so a quantum's
        readers take turns instead of all contending for the lock and the GIL at once."""
        while self._turns:
            link = self._turns.popleft()
            if link.port is not None:
                link.wake.notify()
                return

    def _kick(self) -> None:
        """Hand on the turn; if every open port now waits, wake one reader to drive the clock
        (lock held)."""
        self._next_turn()
        if self._waiting and self._waiting >= self._open:
            next(lk for lk in (*self.links, self._pump_reader) if lk.waiting).wake.notify()

    def _read_virtual(
        self, link: UsbLink, size: int, timeout: float | None, take: bool = True
    ) -> bytes:
        fleet = self.fleet
        link.need = size
        if timeout is None:
            link.deadline = 1 << 62
        else:
            link.deadline = fleet.step_index + max(
                0, math.ceil(timeout * 1000 / fleet.control_ms - 1e-9)
            )
        if not self._ready(link):
            link.waiting = True
            self._waiting += 1
            self._next_turn()
            try:
                while link.waiting:
                    if self._waiting >= self._open:  # everyone else is blocked: drive the clock
                        self._advance_virtual(link)
                    else:
                        link.wake.wait()
            finally:
                self._release(link)
        if not link.plugged:
            raise SerialException("read failed: device disconnected")
        return self._take(link, size) if take else b""

    def _advance_virtual(self, own: UsbLink | None = None, max_steps: int = 100_000) -> None:
        """Step until a blocked reader is satisfied; release those. A quantum at a time, except
        while a robot owes a reply to a host write (then one control period at a time, so
        request → reply takes the firmware's own time, as on a wire, while unsolicited output
        is batched per quantum)."""
        fleet = self.fleet
        self.stats["advances"] += 1
        waiting = [lk for lk in (*self.links, self._pump_reader) if lk.waiting]
        first_deadline = min(lk.deadline for lk in waiting)
        q = self.quantum_steps
        awaiting = self._awaiting
        end = fleet.step_index + max_steps
        check = any(self._ready(lk) for lk in waiting)
        while True:
            if check:
                ready = [lk for lk in waiting if self._ready(lk)]
                if ready:
                    # readers take turns: the first now (the driver itself if it is ready),
                    # each next one when the one before blocks again
                    first = own if own in ready else ready[0]
                    self._release(first)
                    for lk in ready:
                        self._release(lk, later=True)
                    self.cond.notify_all()  # observers may wait on ``cond`` for fleet.t
                    return
            k = fleet.step_index
            if k >= end:
                self.cond.notify_all()
                return
            if awaiting:
                for lk in [lk for lk, until in awaiting.items() if until <= k]:
                    del awaiting[lk]  # no reply within a quantum (lost request?)
            n = 1 if awaiting else q - k % q
            idle = not awaiting and k % q == 0 and fleet.idle() and not fleet.has_input()
            if idle and not self._plugs_due():
                # nothing happens until a host writes (which wakes this): rest in real time,
                # not race through the coordinator's thinking (a third of a 100-robot
                # campaign's simulated time was such gaps, each one stepped); only at a
                # quantum's end, when what the robots sent last has been handed over
                n = max(n, min(first_deadline - k, 1000 // fleet.control_ms))
                self.stats["idle_rests"] += 1
                self.cond.wait(n * fleet.control_ms / 1000.0)
                if awaiting or fleet.has_input():
                    continue
            t0 = time.perf_counter()
            fleet.step(n)
            self.stats["step_s"] += time.perf_counter() - t0
            self.stats["step_calls"] += 1
            got, changed = self.pump_output()
            replied = False
            if awaiting and got:
                for lk in got:
                    if awaiting.pop(lk, None) is not None:
                        replied = True
            check = (
                changed
                or replied
                or fleet.step_index >= first_deadline
                or (bool(got) and fleet.step_index % q == 0)
            )

    def stop(self) -> None:
        """Stop the realtime clock's and the served links' threads."""
        self.realtime.stop()
        with self.cond:
            self._stopping = True
            self._release(self._pump_reader)
        self.served.stop()


_HOSTS: dict[tuple, FleetHost] = {}
_HOSTS_LOCK = threading.Lock()


def host_for(url: str | SimUrl) -> FleetHost:
    """The shared :class:`FleetHost` a ``sim://`` URL opens (created on first use); tests reach
    the fleet behind a port with ``host_for(url).fleet``."""
    u = SimUrl.parse(url) if isinstance(url, str) else url
    path = resolve_scenario(u.scenario)
    key = (str(path), u.seed, u.clock, u.speed, u.fault_seed, u.quantum_ms, u.hands_off, u.shard)
    with _HOSTS_LOCK:
        host = _HOSTS.get(key)
        if host is None:
            scn = S.check_runnable(S.load_scenario(path), str(path))
            if u.seed is not None:
                scn = msgspec.structs.replace(scn, seed=u.seed)
            host = FleetHost(
                scn, u.clock, u.speed, u.fault_seed, u.quantum_ms, u.hands_off, u.shard
            )
            _HOSTS[key] = host
        return host


def forget_hosts() -> None:
    """Drop every shared fleet (tests: start the next URL from power-up)."""
    with _HOSTS_LOCK:
        for host in _HOSTS.values():
            host.stop()
        _HOSTS.clear()


register()
# a fleet's clock thread still running while the interpreter finalises aborts the process
atexit.register(forget_hosts)
