"""A robot speaks only for itself; only what belongs to an open run is stored (issue 18).

A plain Zenoh session on loopback plays the forger: it publishes under robot A's keys messages
that claim robot B, results for B's runs, events for runs that do not exist and a flood of
events for one run. The coordinator's FleetBus and CampaignRunner, on a real SQLite store,
must drop and count them. Every message of one publisher reaches the coordinator's single
subscriber in order, so a legitimate *sentinel* event published last tells when all before it
were handled.
"""

from __future__ import annotations

import threading

import msgspec
import pytest

from odocal.agent import zsession as Z
from odocal.coordinator.campaign.inbox import EVENTS_PER_RUN
from odocal.coordinator.campaign.plan import CampaignConfig, phase_runs
from odocal.coordinator.campaign.runner import CampaignRunner
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus

CID = "c-20261217-0042"
CFG = CampaignConfig(linear_runs=1, umbmark_runs_per_direction=1, circuit_runs_per_direction=1)
EXAMPLES = bus.examples()
RESULT = next(m for m in EXAMPLES if isinstance(m, bus.RunResult))
EVENT = next(m for m in EXAMPLES if isinstance(m, bus.RunEvent))
MEASURE = next(m for m in EXAMPLES if isinstance(m, bus.Measurement))


class Bench:
    def __init__(self, tmp_path) -> None:
        self.session = Z.open_session(Z.make_config(listen=[], connect=[]))
        self.store = Store(tmp_path / "store.sqlite")
        self.fb = FleetBus(self.session, "idtest")
        self.runner = CampaignRunner(self.store, self.fb, CID, "idtest", ["A", "B"], CFG)
        self.runner.start()
        self.run_a = phase_runs(CFG, CID, "A", "baseline")[0].run_id
        self.run_b = phase_runs(CFG, CID, "B", "baseline")[0].run_id
        self.sentinel = threading.Event()
        self.fb.on_event.append(self._maybe_sentinel)

    def _maybe_sentinel(self, msg: bus.RunEvent, _raw: bytes) -> None:
        if msg.detail == "sentinel":
            self.sentinel.set()

    def put(self, robot: str, topic: str, msg: bus.BusMessage) -> None:
        self.session.put(self.fb.keys.robot(robot, topic), bus.encode(msg))

    def settle(self) -> None:
        """Publish a legitimate event of A's run last and wait until it has been handled."""
        self.sentinel.clear()
        ev = msgspec.structs.replace(EVENT, robot_id="A", run_id=self.run_a, detail="sentinel")
        self.put("A", "event", ev)
        assert self.sentinel.wait(10.0), "the sentinel never arrived"
        self.runner.inbox.flush()  # events are written in batches (RunInbox)

    def close(self) -> None:
        self.fb.close()
        self.store.close()
        Z.close_session(self.session)


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    yield b
    b.close()


def test_a_message_under_a_robots_key_claiming_another_robot_is_dropped(bench) -> None:
    before = bench.fb.decoder.stats["identity"]
    forged = msgspec.structs.replace(MEASURE, robot_id="B", run_id=bench.run_b)
    bench.put("A", "measure", forged)
    bench.put("A", "result", msgspec.structs.replace(RESULT, robot_id="B", run_id=bench.run_b))
    bench.settle()
    assert bench.fb.decoder.stats["identity"] - before == 2
    assert bench.store.measurement(bench.run_b) is None
    assert not bench.store.run(bench.run_b).result
    assert bench.fb.wait_measurement(bench.run_b, "B", 0.2) is None


def test_a_robot_cannot_file_a_result_or_measurement_for_another_robots_run(bench) -> None:
    """The key and the payload agree (robot A), but the run is B's: not stored, not handed to
    B's runner, counted."""
    bench.put("A", "result", msgspec.structs.replace(RESULT, robot_id="A", run_id=bench.run_b))
    bench.put("A", "measure", msgspec.structs.replace(MEASURE, robot_id="A", run_id=bench.run_b))
    bench.settle()
    assert not bench.store.run(bench.run_b).result
    assert bench.store.measurement(bench.run_b) is None
    assert bench.runner.refused["result"] == 1 and bench.runner.refused["measurement"] == 1
    assert bench.fb.wait_result(bench.run_b, "B", 0.2) is None


def test_events_for_runs_that_do_not_exist_are_not_stored(bench) -> None:
    size = (bench.store.path.stat().st_size, len(bench.store.events(bench.run_a)))
    for k in range(500):
        fake = f"{CID}.A.baseline.linear.ccw.{900 + k}"
        bench.put("A", "event", msgspec.structs.replace(EVENT, robot_id="A", run_id=fake))
    bench.settle()
    assert bench.runner.refused["event"] == 500
    assert len(bench.store.events(bench.run_a)) == size[1] + 1  # the sentinel only
    assert bench.store.path.stat().st_size <= size[0] + 64 * 1024


def test_a_flood_of_events_for_one_run_is_capped(bench) -> None:
    ev = msgspec.structs.replace(EVENT, robot_id="A", run_id=bench.run_a)
    for _ in range(EVENTS_PER_RUN + 200):
        bench.put("A", "event", ev)
    bench.settle()
    assert len(bench.store.events(bench.run_a)) == EVENTS_PER_RUN
    assert bench.runner.refused["event over the per-run cap"] == 201  # the sentinel too
