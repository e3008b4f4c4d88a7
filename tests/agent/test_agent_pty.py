"""The exact hardware code path: ``odocal-agent --port /dev/pts/N`` against a simulated robot
served behind a pseudo-terminal by ``odocal-sim pty`` (both in their own processes)."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import termios

import pytest
from agent_procs import AgentProc
from tests_support import wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.schemas import bus as B

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /dev/pts")


@pytest.fixture
def pty_fleet():
    proc = subprocess.Popen(
        [sys.executable, "-m", "odocal.simswarm.cli", "pty", "default", "--speed", "5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    paths = {}
    try:
        while len(paths) < 3:
            line = proc.stdout.readline()
            assert line, f"odocal-sim pty ended: {proc.stderr.read()}"
            rid, path = line.split()
            paths[rid] = path
        yield paths
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_agent_on_a_pty_runs_a_linear_test(pty_fleet: dict[str, str]) -> None:
    path = pty_fleet["r01"]
    assert path.startswith("/dev/pts/")
    session = Z.open_session(Z.loopback_config())
    bus = BC.BusClient(session, "pty", name="pty-test")
    alive: queue.Queue = queue.Queue()
    results: queue.Queue = queue.Queue()
    bus.watch_robots(lambda rid, up: alive.put((rid, up)))
    bus.subscribe("result", B.RunResult, results.put)
    agent = AgentProc(path, Z.listen_locators(session)[0], fleet="pty")
    try:
        wait_for(alive, lambda a: a == ("r01", True))
        info = bus.info("r01")
        assert info is not None and info.link.port == path and info.link.state == "connected"
        # the agent configured the tty at 115200 baud (never 1200: that resets a 32U4)
        fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
        finally:
            os.close(fd)
        assert attrs[4] == attrs[5] == termios.B115200
        reply = bus.run("r01", B.RunCmd(run_id="pty-1", procedure="linear", speed_mm_s=150))
        assert reply.status == "accepted", reply
        result = wait_for(results, lambda r: r.run_id == "pty-1", timeout=40)
        assert result.status == "completed", result
        assert result.distance_mm == pytest.approx(500, rel=0.05)
    finally:
        rc = agent.terminate()
        bus.close()
        Z.close_session(session)
    assert rc == 0, agent.output()[-2000:]
