"""The agent's serial link against the simulated robot (sim://) and a socket:// robot whose
bytes the test controls (protocol version, garbage, silence, hang-ups)."""

from __future__ import annotations

import contextlib
import queue
import socket
import subprocess
import sys
import threading

import pytest

from odocal.agent import link as L
from odocal.agent import ports
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport

SIM = "sim://r00?scenario=default&clock=virtual"


@pytest.fixture(autouse=True)
def _fresh_sim():
    yield
    transport.forget_hosts()


def _hello(version: int = sp.PROTOCOL_VERSION, robot_id: str = "T1") -> bytes:
    return sp.encode(
        sp.Hello(
            seq=0, protocol_version=version, firmware_version="t", robot_id=robot_id, edition=0,
            state=0, params_version=0, wheel_radius_left_um=16000, wheel_radius_right_um=16000,
            half_wheelbase_um=42700, counts_per_rev_milli=358331,
        )
    )  # fmt: skip


class SocketRobot:
    """A TCP endpoint for ``socket://``: answers HelloReq with ``hello`` bytes, hands every
    other decoded frame to ``on_frame(msg, conn)``; ``hang_up()`` drops the connection."""

    def __init__(self, hello: bytes, on_frame=None) -> None:
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.srv.getsockname()[1]}"
        self.hello = hello
        self.on_frame = on_frame
        self.conns: queue.Queue[socket.socket] = queue.Queue()
        self.frames: queue.Queue[sp.Message] = queue.Queue()
        self._conn: socket.socket | None = None
        self._stop = False
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while not self._stop:
            try:
                conn, _ = self.srv.accept()
            except OSError:
                return
            self._conn = conn
            self.conns.put(conn)
            dec = sp.FrameDecoder()
            while True:
                try:
                    data = conn.recv(4096)
                except OSError:
                    break
                if not data:
                    break
                for msg in dec.feed(data):
                    self.frames.put(msg)
                    if isinstance(msg, sp.HelloReq):
                        conn.sendall(self.hello)
                    elif self.on_frame is not None:
                        self.on_frame(msg, conn)
            conn.close()

    def send(self, data: bytes) -> None:
        assert self._conn is not None
        self._conn.sendall(data)

    def hang_up(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(OSError):  # the peer may have closed it already
                conn.shutdown(socket.SHUT_RDWR)
            conn.close()

    def close(self) -> None:
        self._stop = True
        self.hang_up()
        self.srv.close()


def test_1200_baud_is_never_used() -> None:
    with pytest.raises(ValueError, match="bootloader"):
        ports.open_port(SIM, baudrate=1200)
    with pytest.raises(ValueError, match="bootloader"):
        L.SerialLink(SIM, baudrate=1200)
    port = ports.open_port(SIM)
    try:
        assert port.baudrate == ports.DEFAULT_BAUD == 115200
    finally:
        port.close()


def test_handshake_and_request_matching_with_the_simulated_robot() -> None:
    link = L.SerialLink(SIM).start()
    try:
        hello = link.wait_connected(10)
        assert hello.robot_id == "r00" and hello.protocol_version == sp.PROTOCOL_VERSION
        assert link.state == "connected"
        for _ in range(3):
            reply = link.request(lambda s: sp.ParamsGet(seq=s), timeout=2)
            assert isinstance(reply, sp.Params)
            assert reply.half_wheelbase_um == hello.half_wheelbase_um
        state = link.request_hello(timeout=2)
        assert state.state == sp.RobotState.IDLE
        # a parameter set outside the bounds: the robot answers Error(params_out_of_bounds)
        bad = sp.ParamsSet(
            seq=0, version=1, wheel_radius_left_um=9000, wheel_radius_right_um=9000,
            half_wheelbase_um=42700, counts_per_rev_milli=358331,
        )  # fmt: skip
        err = link.request(lambda s: sp.ParamsSet(**{**_fields(bad), "seq": s}), timeout=2)
        assert isinstance(err, sp.Error) and err.code == sp.ErrorCode.PARAMS_OUT_OF_BOUNDS
        assert link.stats.frames_tx >= 6 and link.stats.frames_rx >= 6
    finally:
        link.stop()
    assert link.stopped.wait(2)


def _fields(msg: sp.Message) -> dict:
    return {f: getattr(msg, f) for f in msg.__struct_fields__}


def test_unplug_and_replug_reconnects_and_rehandshakes() -> None:
    events: queue.Queue[tuple[str, object]] = queue.Queue()
    link = L.SerialLink(
        SIM,
        on_connected=lambda h: events.put(("up", h.robot_id)),
        on_disconnected=lambda r: events.put(("down", r)),
        reconnect_interval_s=0.05,
    ).start()
    try:
        assert events.get(timeout=10) == ("up", "r00")
        host = transport.host_for(SIM)
        host.unplug("r00")
        kind, reason = events.get(timeout=5)
        assert kind == "down" and "disconnected" in str(reason)
        with pytest.raises(L.LinkDown):
            link.request(lambda s: sp.ParamsGet(seq=s), timeout=0.5)
        host.replug("r00")
        assert events.get(timeout=10) == ("up", "r00")
        assert isinstance(link.request(lambda s: sp.ParamsGet(seq=s), timeout=2), sp.Params)
        assert link.stats.connects == 2 and link.stats.disconnects == 1
    finally:
        link.stop()


def test_incompatible_protocol_version_is_refused_clearly() -> None:
    robot = SocketRobot(_hello(version=sp.PROTOCOL_VERSION + 1))
    link = L.SerialLink(robot.url).start()
    try:
        with pytest.raises(L.IncompatibleRobot, match="protocol version 2"):
            link.wait_connected(5)
        assert link.state == "incompatible"
        assert "update the firmware or the agent" in link.last_error
        assert link.stopped.wait(2)  # it gives up instead of retrying forever
    finally:
        link.stop()
        robot.close()


def test_garbage_and_corrupt_frames_are_dropped_and_the_stream_resyncs() -> None:
    got: queue.Queue[sp.Message] = queue.Queue()
    robot = SocketRobot(_hello())
    link = L.SerialLink(robot.url, on_message=got.put).start()
    try:
        link.wait_connected(5)
        telemetry = sp.encode(
            sp.Telemetry(seq=1, t_ms=5, counts_left=1, counts_right=2, x_um=3, y_um=4,
                         theta_urad=5, sensors=[0, 1, 2, 3, 4])
        )  # fmt: skip
        flipped = bytearray(telemetry)
        flipped[5] ^= 0x10
        robot.send(b"\x13\x37garbage-without-delimiter" + b"\x00" + bytes(flipped) + telemetry)
        msg = got.get(timeout=5)
        assert isinstance(msg, sp.Telemetry) and msg.t_ms == 5
        assert got.empty()
        dropped = link.dropped()
        assert sum(dropped.values()) == 2, dropped
    finally:
        link.stop()
        robot.close()


def test_unanswered_request_times_out_and_retries_with_new_seq() -> None:
    robot = SocketRobot(_hello())  # answers nothing but HelloReq
    link = L.SerialLink(robot.url).start()
    try:
        link.wait_connected(5)
        with pytest.raises(L.RequestTimeout):
            link.request(lambda s: sp.ParamsGet(seq=s), timeout=0.1, retries=2)
        seqs = []
        while len(seqs) < 3:
            msg = robot.frames.get(timeout=2)
            if isinstance(msg, sp.ParamsGet):
                seqs.append(msg.seq)
        assert len(set(seqs)) == 3
    finally:
        link.stop()
        robot.close()


def test_late_reply_is_not_taken_for_the_next_request() -> None:
    """A reply names its request's seq: a stale one never completes another request."""
    pending: list[sp.ParamsGet] = []

    def on_frame(msg: sp.Message, conn: socket.socket) -> None:
        if isinstance(msg, sp.ParamsGet):
            pending.append(msg)
            if len(pending) == 2:  # answer the first (late) and then the second
                for i, m in enumerate(pending):
                    conn.sendall(
                        sp.encode(sp.Params(seq=10 + i, ref_seq=m.seq, version=i,
                                            wheel_radius_left_um=16000, wheel_radius_right_um=16000,
                                            half_wheelbase_um=42700, counts_per_rev_milli=358331))
                    )  # fmt: skip

    robot = SocketRobot(_hello(), on_frame)
    link = L.SerialLink(robot.url).start()
    try:
        link.wait_connected(5)
        with pytest.raises(L.RequestTimeout):
            link.request(lambda s: sp.ParamsGet(seq=s), timeout=0.05)
        reply = link.request(lambda s: sp.ParamsGet(seq=s), timeout=5)
        assert isinstance(reply, sp.Params) and reply.version == 1
    finally:
        link.stop()
        robot.close()


def test_hang_up_fails_pending_requests_and_reconnects() -> None:
    down = threading.Event()
    robot = SocketRobot(_hello())
    ups: queue.Queue[str] = queue.Queue()
    link = L.SerialLink(
        robot.url,
        on_connected=lambda h: ups.put(h.robot_id),
        on_disconnected=lambda r: down.set(),
        reconnect_interval_s=0.05,
    ).start()
    try:
        assert ups.get(timeout=5) == "T1"
        result: queue.Queue[BaseException] = queue.Queue()

        def waiter() -> None:
            try:
                link.request(lambda s: sp.ParamsGet(seq=s), timeout=10)
            except BaseException as exc:  # noqa: BLE001 - handed to the test thread
                result.put(exc)

        threading.Thread(target=waiter, daemon=True).start()
        assert isinstance(robot.frames.get(timeout=5), sp.HelloReq)
        assert isinstance(robot.frames.get(timeout=5), sp.ParamsGet)
        robot.hang_up()
        assert isinstance(result.get(timeout=5), L.LinkDown)
        assert down.wait(5)
        assert ups.get(timeout=5) == "T1"  # the server accepts again: a replug
    finally:
        link.stop()
        robot.close()


def test_odocal_agent_exits_3_with_a_clear_message_for_another_protocol_version() -> None:
    robot = SocketRobot(_hello(version=sp.PROTOCOL_VERSION + 1, robot_id="OLD"))
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "odocal.agent.cli", "--port", robot.url,
             "--listen", "tcp/127.0.0.1:0", "--log-level", "error"],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    finally:
        robot.close()
    assert proc.returncode == 3, proc.stderr
    assert "speaks serial protocol version 2" in proc.stderr
    assert "update the firmware or the agent" in proc.stderr


def test_odocal_agent_refuses_1200_baud_on_the_command_line() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "odocal.agent.cli", "--port", "/dev/ttyACM0", "--baud", "1200"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert proc.returncode == 2 and "bootloader" in proc.stderr
