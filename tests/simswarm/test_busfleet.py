"""A simulated fleet on the bus (the ``odocal-sim run`` logic) in this process: one agent per
robot on one session; ground truth and UMBmark measurements published beside the agents'."""

from __future__ import annotations

import queue

import numpy as np
import pytest
from tests_support import wait_for as support_wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.schemas import bus as B
from odocal.simswarm import transport
from odocal.simswarm.busfleet import TRUTH_PERIOD_MS, BusFleet, sim_url
from odocal.simswarm.sim_url import SimUrl


def wait_for(q, pred, timeout: float = 60.0):
    return support_wait_for(q, pred, timeout)


@pytest.fixture
def rig():
    hub = Z.open_session(Z.loopback_config())
    bus = BC.BusClient(hub, "bf", name="busfleet-test")
    arrivals: queue.Queue = queue.Queue()  # one subscriber: arrival order is publication order
    bus.subscribe_ordered({
        t: (cls, arrivals.put)
        for t, cls in [("telemetry", B.TelemetryBatch), ("event", B.RunEvent),
                       ("result", B.RunResult), ("measure", B.Measurement),
                       ("truth", B.TruthBatch)]
    })  # fmt: skip
    alive: queue.Queue = queue.Queue()
    bus.watch_robots(lambda rid, up: alive.put(rid) if up else None)
    session = Z.open_session(Z.loopback_config(listen=[], connect=Z.listen_locators(hub)))
    fleet = BusFleet(session, "default", fleet="bf", robots=["r00", "r01"]).start()
    try:
        assert fleet.wait_ready(30) == ["r00", "r01"]
        seen = set()
        while seen != {"r00", "r01"}:
            seen.add(alive.get(timeout=30))
        yield bus, fleet, arrivals
    finally:
        fleet.close()
        Z.close_session(session)
        bus.close()
        Z.close_session(hub)
        transport.forget_hosts()


def test_sim_url_round_trips_through_the_transport_parser() -> None:
    url = sim_url("r01", "default", clock="virtual", speed=0, loss=0.01, fault_seed=3)
    parsed = SimUrl.parse(url)
    got = (parsed.robot_id, parsed.clock, parsed.loss, parsed.fault_seed)
    assert got == ("r01", "virtual", 0.01, 3)
    with pytest.raises(ValueError, match="not in the scenario"):
        BusFleet(None, "default", robots=["zz"])


def test_runs_truth_and_measurements_arrive_in_order(rig) -> None:
    bus, fleet, arrivals = rig
    assert bus.run("r00", B.RunCmd(run_id="u1", procedure="umbmark", laps=1)).status == "accepted"
    assert bus.run("r01", B.RunCmd(run_id="l1", procedure="linear")).status == "accepted"
    got: dict[str, list] = {"u1": [], "l1": []}
    results: dict[str, B.RunResult] = {}
    measured: dict[str, B.Measurement] = {}
    while len(results) < 2 or "u1" not in measured:
        msg = arrivals.get(timeout=60)
        if isinstance(msg, B.Measurement):
            measured[msg.run_id] = msg
        elif msg.run_id in got:
            assert msg.run_id not in results, (
                f"{type(msg).__name__} after the result of {msg.run_id}"
            )
            got[msg.run_id].append(msg)
            if isinstance(msg, B.RunResult):
                results[msg.run_id] = msg
    for run_id, track in [("u1", "umbmark"), ("l1", "linear")]:
        assert results[run_id].status == "completed"
        truth = [m for m in got[run_id] if isinstance(m, B.TruthBatch)]
        tele = [m for m in got[run_id] if isinstance(m, B.TelemetryBatch)]
        assert truth and tele, run_id
        assert {b.track for b in truth} == {track}
        t = [x for b in truth for x in b.t_ms]
        assert t == sorted(t) and len(t) == len(set(t))
        # the truth covers the run: sampled every TRUTH_PERIOD_MS over the robot's run time
        dur_ms = results[run_id].t_end_ms - results[run_id].t_start_ms
        assert len(t) >= 0.8 * dur_ms / TRUTH_PERIOD_MS
        assert set(np.diff(t)) == {TRUTH_PERIOD_MS}
    m = measured["u1"]
    assert m.robot_id == "r00" and m.source == "simulator"
    scn = fleet.scenario.noise
    assert (m.sd_xy_mm, m.sd_theta_deg) == (scn.ruler_sd_mm, scn.angle_gauge_sd_deg)
    assert "l1" not in measured  # only UMBmark runs are measured
    assert fleet.truth_batches_published > 0
