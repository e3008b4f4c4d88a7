"""An idle simulated fleet on the virtual clock rests at real-time pace (issue 18, item 5).

With every robot idle and the host only polling its port (reads with a timeout, as an agent's
link thread does), nothing can happen until the host writes: the clock must not free-run
(which burns a core), and a write is still answered at once.
"""

from __future__ import annotations

import threading
import time

import serial

from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport

SCENARIO = """seed = 5
[[robot]]
id = "A"
wheel_radius_left_mm = 16.2
wheel_radius_right_mm = 16.3
half_wheelbase_mm = 42.9
"""


def test_an_idle_fleet_costs_no_cpu_and_a_write_is_answered_at_once(tmp_path) -> None:
    path = tmp_path / "one.toml"
    path.write_text(SCENARIO)
    url = f"sim://A?scenario={path}&clock=virtual"
    port = serial.serial_for_url(url, timeout=0.2)
    fleet = transport.host_for(url).fleet
    stop = threading.Event()
    replies: list[sp.Message] = []
    got_reply = threading.Event()

    def poll() -> None:  # the agent's link thread: read, time out, read again
        dec = sp.FrameDecoder()
        while not stop.is_set():
            for msg in dec.feed(port.read(64)):
                replies.append(msg)
                if isinstance(msg, sp.Hello):
                    got_reply.set()

    reader = threading.Thread(target=poll, daemon=True)
    reader.start()
    try:
        stop.wait(0.5)  # the port's open and first reads settle
        t_sim, cpu = fleet.t, time.process_time()
        stop.wait(2.0)  # a measurement window of 2 s of wall time, not a synchronisation
        cpu, sim_s = time.process_time() - cpu, fleet.t - t_sim
        assert cpu < 0.4, f"an idle fleet used {cpu:.2f} s of CPU in 2 s"
        assert sim_s < 4.0, f"the idle clock ran {sim_s:.1f} simulated s in 2 wall s"
        t0 = time.monotonic()
        port.write(sp.encode(sp.HelloReq(seq=1)))
        assert got_reply.wait(2.0), "no Hello"
        assert time.monotonic() - t0 < 0.5
    finally:
        stop.set()
        port.cancel_read()
        reader.join(5)
        port.close()
        transport.forget_hosts()
