"""The agent says what it waits for and why: at once, then every few seconds, not every retry
(a real missing device, a real pty nobody answers on, then a robot that answers)."""

from __future__ import annotations

import errno
import logging
import os
import queue
import sys
import threading

import pytest
import serial
from tests_support import wait_for

from odocal.agent import link as L
from odocal.agent import waiting as W
from odocal.schemas import serial_protocol as sp


class Records(logging.Handler):
    """The link logger's records, in a queue; ``retries`` counts the per-retry debug lines."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.queue: queue.Queue[logging.LogRecord] = queue.Queue()
        self.notices: list[str] = []
        self.retries = 0
        self.enough_retries = threading.Event()

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if record.levelno == logging.INFO and text.startswith("waiting for"):
            self.notices.append(text)
        if text.startswith("cannot open"):
            self.retries += 1
            if self.retries >= 20:
                self.enough_retries.set()
        self.queue.put(record)


@pytest.fixture
def records():
    logger = logging.getLogger("odocal.agent.link")
    handler, old = Records(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    yield handler
    logger.removeHandler(handler)
    logger.setLevel(old)


def test_a_notice_is_said_at_once_then_every_period_and_at_once_when_its_reason_changes() -> None:
    now = [100.0]
    handler = Records()
    log = logging.getLogger("test.waiting")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        n = W.WaitNotice(log, "a robot on X", period_s=5.0, clock=lambda: now[0])
        said = []
        for t, reason in [(0, "a"), (0.25, "a"), (4.9, "a"), (5.0, "a"), (6, "b"), (6.5, "b")]:
            now[0] = 100.0 + t
            said.append(n.say(reason))
        assert said == [True, False, False, True, True, False]
        assert handler.notices == [
            "waiting for a robot on X: a",
            "waiting for a robot on X: a (waiting 5 s)",
            "waiting for a robot on X: b (waiting 6 s)",
        ]
        assert n.clear() == pytest.approx(6.5) and n.clear() is None
        assert n.say("a") and handler.notices[-1] == "waiting for a robot on X: a"
    finally:
        log.removeHandler(handler)


def test_a_missing_device_is_said_at_once_with_its_reason_and_not_at_every_retry(
    records, tmp_path
) -> None:
    missing = str(tmp_path / "ttyACM9")
    link = L.SerialLink(missing, reconnect_interval_s=0.005).start()
    try:
        assert records.enough_retries.wait(10), "the link did not retry"
        assert records.notices == [
            f"waiting for a robot on {missing}: no such device (is the robot plugged in, "
            "switched on, on this port?)"
        ]
        assert link.waiting.reason.startswith("no such device")
    finally:
        link.stop()


def _hello() -> bytes:
    return sp.encode(
        sp.Hello(
            seq=0, protocol_version=sp.PROTOCOL_VERSION, firmware_version="t", robot_id="W1",
            edition=0, state=0, params_version=0, wheel_radius_left_um=16000,
            wheel_radius_right_um=16000, half_wheelbase_um=42700, counts_per_rev_milli=358331,
        )
    )  # fmt: skip


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs a pty")
def test_a_silent_port_is_said_and_the_wait_ends_when_the_robot_answers(records) -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    answering = threading.Event()
    done = threading.Event()

    def robot() -> None:  # the far end of the pty: silent until `answering`, then a 3pi+
        dec = sp.FrameDecoder()
        while not done.is_set():
            try:
                data = os.read(master, 256)
            except OSError:
                return
            for msg in dec.feed(data):
                if isinstance(msg, sp.HelloReq) and answering.is_set():
                    os.write(master, _hello())

    threading.Thread(target=robot, daemon=True).start()
    link = L.SerialLink(
        path, hello_timeout_s=0.05, hello_attempts=1, reconnect_interval_s=0.01
    ).start()
    try:
        notice = wait_for(records.queue, lambda r: r.getMessage().startswith("waiting for"), 10)
        assert notice.getMessage() == f"waiting for a robot on {path}: {W.NO_HELLO}"
        assert link.state == "disconnected"
        answering.set()
        assert link.wait_connected(10).robot_id == "W1"
        assert link.waiting.reason == "" and link.waiting.since is None
        assert len(records.notices) == 1  # the same reason, well within one period
    finally:
        done.set()
        link.stop()
        os.close(slave)
        os.close(master)


@pytest.mark.parametrize(
    ("code", "words"),
    [("ENOENT", "no such device"), ("EACCES", "dialout"), ("EBUSY", "another program")],
)
def test_open_failures_are_told_in_words_a_newcomer_can_act_on(code: str, words: str) -> None:
    exc = serial.SerialException(getattr(errno, code), "could not open port /dev/ttyACM0: ...")
    assert words in W.open_failure(exc)
    assert W.open_failure(serial.SerialException("sim://: unknown scenario 'x'")) == (
        "sim://: unknown scenario 'x'"
    )
