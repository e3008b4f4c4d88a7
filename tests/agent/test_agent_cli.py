"""``odocal-agent`` in its own process: ``sim://`` found the pyserial way, clean exits, first
contact (``--list-ports``, ``--port auto``, saying what it waits for), one-line usage errors."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import threading

import pytest
from serial.tools.list_ports_common import ListPortInfo
from tests_support import wait_for

import odocal
from odocal.agent import ports

SIM_REGISTRATION = """
import sys
import serial
from odocal.agent import ports
ports.register_url_handlers()
ports.register_url_handlers()
assert serial.protocol_handler_packages.count("odocal.simswarm") == 1
assert not any(m.startswith("odocal.simswarm") for m in sys.modules), "imported too early"
port = serial.serial_for_url("sim://r00?scenario=default&clock=virtual", do_not_open=True)
assert type(port).__module__ == "odocal.simswarm.protocol_sim", type(port)
"""


def test_the_agent_names_the_sim_handler_package_and_pyserial_imports_it_on_open() -> None:
    proc = subprocess.run([sys.executable, "-c", SIM_REGISTRATION], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr


def test_odocal_agent_on_a_realtime_sim_port_exits_cleanly_on_sigterm() -> None:
    """The simulated fleet's clock thread runs in the agent's process; the simulator stops it
    at exit (the agent does not know it is there)."""
    cmd = [sys.executable, "-m", "odocal.agent.cli", "--port", "sim://r00?scenario=default",
           "--listen", "tcp/127.0.0.1:0", "--connect", "tcp/127.0.0.1:9", "--log-level",
           "warning"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True)
    reader.start()
    try:
        announced = wait_for(lines, lambda ln: ln.startswith("odocal-agent: robot r00"), 60)
        assert "via sim://r00" in announced
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    stderr = proc.stderr.read()
    assert rc == 0, stderr
    assert "Fatal" not in stderr and "Traceback" not in stderr, stderr


def _port(device: str, vid: int | None = None, pid: int | None = None, product: str = ""):
    """A port as pyserial's list_ports describes one (its own class, filled as on Linux)."""
    info = ListPortInfo(device, skip_link_detection=True)
    info.vid, info.pid, info.product = vid, pid, product or None
    return info


def test_port_auto_picks_the_one_3pi_and_refuses_none_or_several() -> None:
    three_pi = _port("/dev/ttyACM1", ports.POLOLU_VID, ports.THREEPI_PLUS_PID, "3pi+ 32U4")
    other = _port("/dev/ttyUSB0", 0x0403, 0x6001, "FT232R")
    assert ports.robot_port([other, three_pi, _port("/dev/ttyS0")]) == "/dev/ttyACM1"
    with pytest.raises(ports.PortNotFound, match=r"no 3pi\+ found .*ports seen: /dev/ttyUSB0"):
        ports.robot_port([other])
    twin = _port("/dev/ttyACM2", ports.POLOLU_VID, ports.THREEPI_PLUS_PID)
    with pytest.raises(ports.PortNotFound, match=r"2 3pi\+ robots .*/dev/ttyACM1, /dev/ttyACM2"):
        ports.robot_port([three_pi, twin])
    lines = ports.listing([other, three_pi]).splitlines()
    assert lines[0].startswith("/dev/ttyUSB0") and "0403:6001" in lines[0] and "<-" not in lines[0]
    assert "1ffb:2300" in lines[1] and lines[1].endswith("<- a 3pi+ (Pololu USB id)")
    assert "no serial ports found" in ports.listing([])


def _agent(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "odocal.agent.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_list_ports_and_port_auto_on_this_machine() -> None:
    """What pyserial sees here (no 3pi+ on a test machine): listed, and auto refuses clearly."""
    seen = [p for p in ports.serial_ports() if ports.is_3pi(p)]
    listed = _agent("--list-ports")
    assert listed.returncode == 0, listed.stderr
    assert listed.stdout.strip(), "--list-ports printed nothing"
    for p in ports.serial_ports():
        assert p.device in listed.stdout
    if not seen:
        auto = _agent("--port", "auto", "--connect", "tcp/127.0.0.1:9")
        assert auto.returncode == 2
        assert auto.stderr.startswith("odocal-agent: --port auto: no 3pi+ found"), auto.stderr
        assert "Traceback" not in auto.stderr


def test_bad_options_are_one_line_errors_and_version_is_the_packages() -> None:
    bad = _agent("--port", "/dev/null", "--log-level", "verbose")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "unknown level 'verbose'" in bad.stderr
    missing = _agent()
    assert missing.returncode == 2 and "--port" in missing.stderr
    assert missing.stderr.count("\n") == 1, missing.stderr
    version = _agent("--version")
    assert version.stdout == f"odocal-agent {odocal.__version__}\n"


def test_a_missing_robot_is_said_at_the_default_level_at_once(tmp_path) -> None:
    """``odocal-agent --port /dev/ttyACM…`` with nothing plugged in says so, unasked."""
    missing = str(tmp_path / "ttyACM0")
    cmd = [sys.executable, "-m", "odocal.agent.cli", "--port", missing,
           "--listen", "tcp/127.0.0.1:0"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stderr], daemon=True).start()
    try:
        said = wait_for(lines, lambda ln: "waiting for a robot" in ln, 60)
        assert f"waiting for a robot on {missing}: no such device" in said
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
