"""Served links: one pump thread hands every robot's bytes to its host (the agent's link in
``served`` mode) instead of a thread per robot blocking in ``read``; the same frames arrive, a
request is answered, an unplugged cable is noticed."""

from __future__ import annotations

import queue
import threading

import msgspec
import pytest

from odocal.agent.link import SerialLink
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport
from odocal.simswarm.busfleet import sim_url

SCENARIO = 'seed = 9\nfleet = "served"\ngenerate = 2\n'


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    yield path
    transport.forget_hosts()


def _link(url: str, served: bool, got: queue.Queue) -> SerialLink:
    return SerialLink(url, on_message=got.put, served=served, read_timeout_s=5.0).start()


def _run(link: SerialLink, run_id: int) -> sp.Message:
    return link.request(lambda s: sp.Run(seq=s, run_id=run_id, procedure=1, direction=0,
                        laps=1, speed_mm_s=100, size_mm=500, telemetry_period_ms=100,
                        start_on_button=0), timeout=5.0)  # fmt: skip


def test_a_served_link_gets_the_frames_a_reading_one_gets(scenario):
    frames = {}
    for served in (False, True):
        transport.forget_hosts()
        got: queue.Queue = queue.Queue()
        links = [_link(sim_url(r, scenario, clock="virtual", quantum_ms=1000), served, got)
                 for r in ("r00", "r01")]  # fmt: skip
        try:
            for lk in links:
                lk.wait_connected(10)
            pumps = [t for t in threading.enumerate() if t.name == "sim-pump"]
            assert bool(pumps) == served  # the pump serves, not a thread per link
            assert isinstance(_run(links[0], 7), sp.Accept)
            seen = []
            while not any(isinstance(m, sp.Result) for m in seen):
                seen.append(got.get(timeout=30))
            run = [m for m in seen if isinstance(m, sp.Telemetry | sp.Result)]
            t0 = run[0].t_ms  # when the run started depends on how fast the idle clock ran
            frames[served] = [
                msgspec.structs.replace(m, t_ms=m.t_ms - t0) if isinstance(m, sp.Telemetry) else m
                for m in run
            ]
        finally:
            for lk in links:
                lk.stop()
    assert len(frames[True]) > 10 and frames[True] == frames[False]


def test_a_served_link_hears_of_its_cable(scenario):
    url = sim_url("r00", scenario, clock="virtual", quantum_ms=1000)
    lost = threading.Event()
    link = SerialLink(url, served=True, on_disconnected=lambda _r: lost.set(),
                      reconnect_interval_s=0.05).start()  # fmt: skip
    try:
        link.wait_connected(10)
        transport.host_for(url).unplug("r00")
        assert lost.wait(10)
        transport.host_for(url).replug("r00")
        link.wait_connected(20)  # reopened, handshaken, served again
        assert isinstance(_run(link, 8), sp.Accept)
    finally:
        link.stop()
