"""``odocal-agent`` in its own process: ``sim://`` found the pyserial way, clean exits."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import threading

from tests_support import wait_for

SIM_REGISTRATION = """
import sys
import serial
from odocal.agent import link
link.register_url_handlers()
link.register_url_handlers()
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
