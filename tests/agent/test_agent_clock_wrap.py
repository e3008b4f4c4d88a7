"""A run across the robot clock's 2**32 ms wrap, through the real agent (issue 18).

A simulated robot whose millis() is set a minute before the wrap (as after 49.7 days of
uptime) just before it is asked for a slow circuit run: the agent drops no frame, and every
robot time it publishes — telemetry, events, the result's ``t_start_ms``/``t_end_ms``, ticks —
is one monotonic clock that runs on past 2**32, whose steps are the robot's own durations.
"""

from __future__ import annotations

import queue

import numpy as np
import pytest
from tests_support import wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.agent.bridge import Agent
from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport

WRAP = sp.CLOCK_WRAP_MS
URL = "sim://r00?scenario=default&clock=virtual&seed=5"
SPEED = 20  # mm/s: the circuit takes about two minutes on the robot's clock
AHEAD_MS = 60_000  # the wrap comes this long after millis() is set, mid-run


@pytest.fixture()
def wrapped():
    """The hub's ordered view of everything r00's agent publishes, and the agent."""
    hub = Z.open_session(Z.loopback_config())
    bus = BC.BusClient(hub, "wrap", name="wrap-test")
    seen: queue.Queue = queue.Queue()
    types = {"telemetry": B.TelemetryBatch, "event": B.RunEvent, "result": B.RunResult}
    bus.subscribe_ordered({topic: (cls, seen.put) for topic, cls in types.items()})
    alive: queue.Queue[str] = queue.Queue()
    bus.watch_robots(lambda rid, up: alive.put(rid) if up else None)
    session = Z.open_session(Z.loopback_config(listen=[], connect=Z.listen_locators(hub)))
    agent = Agent(session, URL, fleet="wrap")
    try:
        agent.start()
        wait_for(alive, lambda rid: rid == agent.wait_ready(20))
        yield bus, seen, transport.host_for(URL).fleet
    finally:
        agent.close()
        Z.close_session(session)
        bus.close()
        Z.close_session(hub)
        transport.forget_hosts()


def test_a_run_across_the_wrap_keeps_one_monotonic_robot_time(wrapped) -> None:
    bus, seen, fleet = wrapped
    # the robot has sent no timed frame yet (telemetry and events come with runs): to the
    # agent this is a robot that has been on for 49.7 days. The run starts a few simulated
    # seconds later (the virtual clock runs while the query travels), well before the wrap.
    fleet.set_millis("r00", WRAP - AHEAD_MS)
    cmd = B.RunCmd(run_id="wrap-1", procedure="circuit", speed_mm_s=SPEED)
    assert bus.run("r00", cmd).status == "accepted"
    got: list = []
    result = wait_for(seen, lambda m: got.append(m) or isinstance(m, B.RunResult), 120)
    assert result.status == "completed", result
    assert result.t_start_ms < WRAP < result.t_end_ms, "the run did not cross the wrap"
    assert result.t_end_ms - result.t_start_ms > AHEAD_MS
    # durations: from the first tick to each section's end, what the robot itself counted
    ticks = [k.t_ms for k in result.ticks]
    assert ticks == sorted(ticks) and result.t_start_ms < ticks[0] < ticks[-1] < result.t_end_ms
    events = [m for m in got if isinstance(m, B.RunEvent) and m.run_id == "wrap-1"]
    bounds = [ticks[0]] + [e.t_ms for e in events if e.kind == "segment_end"]
    assert [s.duration_ms for s in result.segments] == list(np.diff(bounds))
    assert bounds[0] < WRAP < bounds[-1]  # sections timed across the wrap

    tel = np.concatenate([m.t_ms for m in got if isinstance(m, B.TelemetryBatch)
                          and m.run_id == "wrap-1"])  # fmt: skip
    assert tel.min() < WRAP < tel.max()
    assert set(np.diff(tel)) == {100}  # every sample, one period apart, across the wrap
    times = [e.t_ms for e in events]
    assert times == sorted(times)
    assert (times[0], times[-1]) == (result.t_start_ms, result.t_end_ms)
    assert [e.kind for e in events][:: len(events) - 1] == ["run_start", "run_end"]

    info = bus.info("r00")
    assert info is not None and info.link.dropped == {}, info.link  # no bad_payload
