"""The serial link to one robot: open, handshake, match replies, resync, reconnect.

:class:`SerialLink` owns one background thread that

1. opens the port with :func:`serial.serial_for_url` (so ``/dev/ttyACM0``, ``/dev/pts/N``,
   ``socket://``, ``loop://`` and the simulator's ``sim://`` URL, whose handler package is in
   :data:`~odocal.agent.ports.URL_HANDLER_PACKAGES`, all work) at
   :data:`~odocal.agent.ports.DEFAULT_BAUD`; **1200 baud is refused**: opening a 3pi+
   (ATmega32U4, Caterina bootloader) at 1200 baud resets it into the bootloader;
2. handshakes: sends ``HelloReq`` and waits for ``Hello`` (re-sent a few times); a robot that
   speaks another protocol version (``Hello.protocol_version`` or a ``Reject(protocol_version)``)
   is refused: the link goes to state ``incompatible`` and stops;
3. reads frames (:class:`~odocal.schemas.serial_protocol.FrameDecoder`: garbage and corrupted
   frames are dropped and counted, reading resynchronises at the next 0x00), completes pending
   requests by ``ref_seq`` and hands every other message to ``on_message``, its robot time
   ``t_ms`` unwrapped (:class:`~odocal.agent.robot_clock.RobotClock`: the robot's ``millis()``
   wraps every 49.7 days; one monotonic time per session, restarted at every handshake and at
   an unsolicited ``Hello``);
4. on a read/write error (the robot unplugged) fails the pending requests, reports
   ``on_disconnected`` and reopens the port every ``reconnect_interval_s`` until it comes back,
   then handshakes again and reports ``on_connected``.

While it waits for a robot (the port does not open, or nothing answers the handshake) it says
so, and why, at ``INFO`` at once and then every few seconds (:attr:`SerialLink.waiting`, a
:class:`~odocal.agent.waiting.WaitNotice`), not at every retry.

Callbacks run on the link thread (``served``: the port's) and must not block on the link (no
:meth:`request` from inside them: the thread that would read the reply is the one waiting).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import serial

from odocal.agent.ports import DEFAULT_BAUD, FORBIDDEN_BAUD, open_port
from odocal.agent.robot_clock import RobotClock
from odocal.agent.waiting import NO_HELLO, WaitNotice, open_failure
from odocal.schemas import serial_protocol as sp

log = logging.getLogger(__name__)

_REPLY_TYPES = (sp.Params, sp.Accept, sp.Reject, sp.Error, sp.Ack)


class LinkError(RuntimeError):
    """Base of the link's errors."""


class LinkDown(LinkError):
    """The link is not connected (or dropped while waiting)."""


class NoHello(LinkDown):
    """The port opened but nothing answered the handshake."""


class RequestTimeout(LinkError):
    """The robot did not answer in time."""


class IncompatibleRobot(LinkError):
    """The robot speaks another serial protocol version."""


@dataclass
class _Pending:
    event: threading.Event = field(default_factory=threading.Event)
    reply: sp.Message | None = None
    error: Exception | None = None


@dataclass
class LinkStats:
    """Counters of a link over its whole life (all connections)."""

    frames_rx: int = 0
    frames_tx: int = 0
    connects: int = 0
    disconnects: int = 0
    late_replies: int = 0
    dropped: dict[str, int] = field(default_factory=dict)


class SerialLink:
    """One robot's serial link (see the module docstring).

    Parameters
    ----------
    url
        Anything :func:`serial.serial_for_url` opens.
    on_connected
        ``f(hello)`` after every successful handshake.
    on_disconnected
        ``f(reason)`` when an established link drops.
    on_message
        ``f(msg)`` for every robot message that is not a reply (Telemetry, Event, Segment,
        Result, unsolicited Hello).
    on_idle
        ``f()`` on every pass of the read loop (about every ``read_timeout_s``).
    served
        Once connected, let a port that can (``serve(on_bytes, on_lost)``: a simulated one on
        the virtual clock) hand over its bytes to :meth:`feed` instead of this thread reading.
    """

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = DEFAULT_BAUD,
        on_connected: Callable[[sp.Hello], None] | None = None,
        on_disconnected: Callable[[str], None] | None = None,
        on_message: Callable[[sp.Message], None] | None = None,
        on_idle: Callable[[], None] | None = None,
        hello_timeout_s: float = 0.5,
        hello_attempts: int = 4,
        reconnect_interval_s: float = 0.25,
        read_timeout_s: float = 0.02,
        served: bool = False,
    ) -> None:
        if baudrate == FORBIDDEN_BAUD:
            raise ValueError("1200 baud resets a 3pi+ into its bootloader: refusing")
        self.url = url
        self.baudrate = baudrate
        self.on_connected = on_connected
        self.on_disconnected = on_disconnected
        self.on_message = on_message
        self.on_idle = on_idle
        self.hello_timeout_s = hello_timeout_s
        self.hello_attempts = hello_attempts
        self.reconnect_interval_s = reconnect_interval_s
        self.read_timeout_s = read_timeout_s
        self.served = served

        self.state = "disconnected"  # connected | disconnected | incompatible
        self.hello: sp.Hello | None = None
        self.last_error = ""
        self.stats = LinkStats()
        #: what the link waits for and why, said at once and then every few seconds
        self.waiting = WaitNotice(log, f"a robot on {url}")
        self.connected = threading.Event()
        self.stopped = threading.Event()  # the thread has ended (stop() or incompatible)
        self._stop = threading.Event()
        self._seq = sp.SeqCounter()
        self._port: serial.SerialBase | None = None
        self._write_lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._hello_waiters: list[_Pending] = []
        self._lock = threading.Lock()
        self._decoder = sp.FrameDecoder()
        self._thread: threading.Thread | None = None
        self.clock = RobotClock()

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self) -> SerialLink:
        """Start the link thread (returns at once; wait on :attr:`connected`)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"link {self.url}", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the port. A read in progress is cancelled (pyserial's
        ``cancel_read``), so the thread ends now rather than at its read timeout (a simulated
        fleet of 100 agents took 100 × 2 s to close)."""
        self._stop.set()
        port = self._port
        if port is not None and hasattr(port, "cancel_read"):
            with contextlib.suppress(Exception):  # a port without it, or already closed
                port.cancel_read()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._close_port()

    def wait_connected(self, timeout: float | None = None) -> sp.Hello:
        """Block until a handshake succeeded; the robot's Hello.

        Raises
        ------
        IncompatibleRobot, LinkDown
            If the link gave up, or on timeout.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.connected.is_set():
            if self.state == "incompatible":
                raise IncompatibleRobot(self.last_error)
            if self.stopped.is_set():
                raise LinkDown(f"link stopped: {self.last_error}")
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise LinkDown(
                    f"no handshake with {self.url} within {timeout} s: {self.last_error}"
                )
            self.connected.wait(0.05 if left is None else min(0.05, left))
        assert self.hello is not None
        return self.hello

    # --- requests ----------------------------------------------------------------------------
    def send(self, build: Callable[[int], sp.Message]) -> int:
        """Encode and write one message (``build(seq)``) expecting no reply; its ``seq``.

        Raises
        ------
        LinkDown
            If not connected or the write fails.
        """
        with self._lock:
            seq = self._seq()
        self._write_registered(seq, build)
        return seq

    def request(
        self, build: Callable[[int], sp.Message], timeout: float = 1.0, retries: int = 0
    ) -> sp.Message:
        """Send ``build(seq)`` and wait for the reply naming that ``seq`` (Params, Accept,
        Reject, Error or Ack). ``retries`` re-sends (new seq) after a timeout: use it only for
        idempotent requests.

        Raises
        ------
        LinkDown, RequestTimeout
        """
        for attempt in range(retries + 1):
            pending = _Pending()
            seq = self._seq_peek_register(pending)
            try:
                self._write_registered(seq, build)
                if pending.event.wait(timeout):
                    if pending.error is not None:
                        raise pending.error
                    assert pending.reply is not None
                    return pending.reply
            finally:
                with self._lock:
                    self._pending.pop(seq, None)
            log.debug("%s: no reply to seq %d (attempt %d)", self.url, seq, attempt + 1)
        raise RequestTimeout(f"{self.url}: no reply within {timeout} s ({retries + 1} attempts)")

    def request_hello(self, timeout: float = 0.5, retries: int = 1) -> sp.Hello:
        """Send ``HelloReq`` and wait for a ``Hello`` (which carries the robot's state)."""
        for _ in range(retries + 1):
            pending = _Pending()
            with self._lock:
                self._hello_waiters.append(pending)
            try:
                self.send(lambda s: sp.HelloReq(seq=s))
                if pending.event.wait(timeout):
                    if pending.error is not None:
                        raise pending.error
                    assert isinstance(pending.reply, sp.Hello)
                    return pending.reply
            finally:
                with self._lock:
                    if pending in self._hello_waiters:
                        self._hello_waiters.remove(pending)
        raise RequestTimeout(f"{self.url}: no Hello within {timeout} s")

    def _seq_peek_register(self, pending: _Pending) -> int:
        with self._lock:
            seq = self._seq()
            self._pending[seq] = pending
        return seq

    def _write_registered(self, seq: int, build: Callable[[int], sp.Message]) -> None:
        port = self._port
        if port is None or not self.connected.is_set():
            raise LinkDown(f"{self.url}: not connected")
        frame = sp.encode(build(seq))
        try:
            with self._write_lock:
                port.write(frame)
        except (serial.SerialException, OSError, AttributeError, TypeError) as exc:
            raise LinkDown(f"{self.url}: write failed: {exc}") from None
        self.stats.frames_tx += 1

    # --- statistics --------------------------------------------------------------------------
    def dropped(self) -> dict[str, int]:
        """Dropped incoming frames by cause, over the link's life."""
        out = dict(self.stats.dropped)
        cur = self._decoder.stats
        for name in ("oversize", "bad_cobs", "truncated", "bad_crc", "unknown_type", "bad_payload"):
            out[name] = out.get(name, 0) + getattr(cur, name)
        return {k: v for k, v in out.items() if v}

    # --- the thread --------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    self._port = open_port(self.url, self.baudrate, self.read_timeout_s)
                except (serial.SerialException, OSError, ValueError) as exc:
                    self.last_error = f"cannot open {self.url}: {exc}"
                    log.debug(self.last_error)
                    self.waiting.say(open_failure(exc))
                    self._stop.wait(self.reconnect_interval_s)
                    continue
                try:
                    self._serve()
                except IncompatibleRobot as exc:
                    self.state = "incompatible"
                    self.last_error = str(exc)
                    log.error("%s", exc)
                    return
                except (
                    serial.SerialException,
                    OSError,
                    LinkDown,
                    TypeError,
                    AttributeError,
                ) as exc:
                    self.last_error = f"{self.url}: {exc}"
                    if self.connected.is_set():
                        log.warning("link lost: %s", self.last_error)
                    elif not self._stop.is_set():
                        self.waiting.say(NO_HELLO if isinstance(exc, NoHello) else str(exc))
                finally:
                    self._drop_connection()
                self._stop.wait(self.reconnect_interval_s)
        finally:
            self._close_port()
            self.stopped.set()

    def _new_decoder(self) -> None:
        cur = self._decoder.stats
        for name in ("oversize", "bad_cobs", "truncated", "bad_crc", "unknown_type", "bad_payload"):
            self.stats.dropped[name] = self.stats.dropped.get(name, 0) + getattr(cur, name)
        self._decoder = sp.FrameDecoder()

    def _read(self) -> list[sp.Message]:
        port = self._port
        assert port is not None
        data = port.read(max(1, port.in_waiting))
        if not data:
            return []
        msgs = self._decoder.feed(data)
        self.stats.frames_rx += len(msgs)
        return msgs

    def _handshake(self) -> sp.Hello:
        port = self._port
        assert port is not None
        self._new_decoder()
        for _ in range(self.hello_attempts):
            with self._lock:
                seq = self._seq()
            with self._write_lock:
                port.write(sp.encode(sp.HelloReq(seq=seq)))
            self.stats.frames_tx += 1
            deadline = time.monotonic() + self.hello_timeout_s
            while time.monotonic() < deadline and not self._stop.is_set():
                for msg in self._read():
                    if isinstance(msg, sp.Hello):
                        if msg.protocol_version != sp.PROTOCOL_VERSION:
                            raise IncompatibleRobot(
                                f"{self.url}: robot {msg.robot_id!r} (firmware "
                                f"{msg.firmware_version}) speaks serial protocol version "
                                f"{msg.protocol_version}, this agent speaks "
                                f"{sp.PROTOCOL_VERSION}: update the firmware or the agent"
                            )
                        return msg
                    refused = isinstance(msg, sp.Reject) and msg.ref_seq == seq
                    if refused and msg.reason == sp.RejectReason.PROTOCOL_VERSION:
                        raise IncompatibleRobot(
                            f"{self.url}: the robot rejected serial protocol version "
                            f"{sp.PROTOCOL_VERSION}: update the firmware or the agent"
                        )
            if self._stop.is_set():
                raise LinkDown("stopping")
        raise NoHello(f"no Hello after {self.hello_attempts} HelloReq")

    def _serve(self) -> None:
        hello = self._handshake()
        self.hello = hello
        self.clock.reset()
        self.state = "connected"
        self.last_error = ""
        self.stats.connects += 1
        self.waiting.clear()
        self.connected.set()
        log.info(
            "%s: robot %s, firmware %s, protocol %d",
            self.url,
            hello.robot_id,
            hello.firmware_version,
            hello.protocol_version,
        )
        self._call(self.on_connected, hello)
        if self.served and self._serve_from_port():
            return
        while not self._stop.is_set():
            for msg in self._read():
                self._dispatch(msg)
            self._call(self.on_idle)

    def _serve_from_port(self) -> bool:
        """Served until stop or the cable goes (then raises as a read would); or ``False``."""
        port, lost = self._port, threading.Event()
        serve = getattr(port, "serve", None)
        if serve is None or not serve(self.feed, lost.set):
            return False
        try:
            while not self._stop.wait(0.5) and not lost.is_set():
                pass
        finally:
            port.unserve()
        if lost.is_set():
            raise serial.SerialException("read failed: device disconnected")
        return True

    def feed(self, data: bytes) -> None:
        """Bytes the port handed over (served): decoded and dispatched as read ones, idle."""
        if data:
            msgs = self._decoder.feed(data)
            self.stats.frames_rx += len(msgs)
            for msg in msgs:
                self._dispatch(msg)
        self._call(self.on_idle)

    def _dispatch(self, msg: sp.Message) -> None:
        if isinstance(msg, _REPLY_TYPES):
            with self._lock:
                pending = self._pending.pop(msg.ref_seq, None)
            if pending is not None:
                pending.reply = msg
                pending.event.set()
                return
            self.stats.late_replies += 1
            log.debug("%s: unmatched reply %r", self.url, msg)
            return
        if isinstance(msg, sp.Hello):
            self.hello = msg
            with self._lock:
                waiters, self._hello_waiters = self._hello_waiters, []
            if waiters:
                for w in waiters:
                    w.reply = msg
                    w.event.set()
                return
            self.clock.reset()  # unsolicited: the robot (re)booted, its millis() from 0
        self._call(self.on_message, self.clock.stamp(msg))

    def _call(self, fn: Callable | None, *args: object) -> None:
        if fn is None:
            return
        try:
            fn(*args)
        except Exception:  # a callback bug must not kill the link
            log.exception("%s: callback %s failed", self.url, getattr(fn, "__name__", fn))

    def _drop_connection(self) -> None:
        was_connected = self.connected.is_set()
        self.connected.clear()
        if self.state != "incompatible":
            self.state = "disconnected"
        with self._lock:
            pending = list(self._pending.values()) + self._hello_waiters
            self._pending.clear()
            self._hello_waiters = []
        for p in pending:
            p.error = LinkDown(f"{self.url}: link lost")
            p.event.set()
        self._close_port()
        if was_connected:
            self.stats.disconnects += 1
            self._call(self.on_disconnected, self.last_error or "link lost")

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):  # closing a vanished port may fail any way
                port.close()
