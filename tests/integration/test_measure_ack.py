"""``odocal-coordinator measure`` is answered by the coordinator running the campaign (issue 18).

The coordinator's parts as ``run-fleet`` wires them — a :class:`FleetBus` on a real Zenoh
session listening on loopback, the :class:`CampaignRunner` of a planned campaign (its bus hook
stores measurements) on a real SQLite store, and the :class:`MeasurementDesk` after it — and
real ``measure`` processes dialling it: stored for an open run of the robot (exit 0), refused
with the reason for an unknown or finished run (exit 3), no answer for a campaign nobody runs
(exit 4). A bare client sends what the command refuses to send (another robot's run, a field
out of bounds): answered all the same. The acknowledgement says what the store holds.
"""

from __future__ import annotations

import queue
import subprocess
import sys
import time

import msgspec
import pytest
from tests_support import wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.coordinator.campaign.measure_ack import MeasurementDesk
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.runner import CampaignRunner
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus

FLEET, CID = "acks", "c-20261217-0007"
CFG = CampaignConfig(linear_runs=1, umbmark_runs_per_direction=1, circuit_runs_per_direction=1)
OPEN, DONE = f"{CID}.A.baseline.umbmark.ccw.00", f"{CID}.A.baseline.umbmark.cw.00"


@pytest.fixture(scope="module")
def coordinator(tmp_path_factory):
    session = Z.open_session(Z.loopback_config())
    store = Store(tmp_path_factory.mktemp("acks") / "odocal.sqlite")
    fb = FleetBus(session, FLEET, params_source=lambda _rid: None)
    runner = CampaignRunner(store, fb, CID, FLEET, ["A", "B"], CFG)
    runner.start()  # every run planned, none driven: the robots are not needed here
    desk = MeasurementDesk(store, fb, CID)
    store.start_run(DONE, None)
    store.complete_run(DONE, b"")
    yield Z.listen_locators(session)[0], store, desk
    desk.close()
    fb.close()
    store.close()
    Z.close_session(session)


def _measure(endpoint: str, robot: str, run_id: str, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "measure", robot, run_id,
           "--x", "1.5", "--y", "-2.0", "--theta", "0.4", "--fleet", FLEET,
           "--connect", endpoint, *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def test_measure_waits_for_the_answer_and_exits_by_it(coordinator) -> None:
    endpoint, store, desk = coordinator
    stored = _measure(endpoint, "A", OPEN)
    assert stored.returncode == 0, stored.stdout + stored.stderr
    assert f"{OPEN}: x 1.5 mm, y -2.0 mm, theta 0.4 deg: stored by campaign {CID}" in stored.stdout
    assert store.measurement(OPEN) == {"x_mm": 1.5, "y_mm": -2.0, "theta_deg": 0.4,
                                       "source": "operator"}  # fmt: skip
    late = _measure(endpoint, "A", DONE)
    assert late.returncode == 3, late.stdout + late.stderr
    assert f"refused by campaign {CID} (not_open): run {DONE} is completed" in late.stderr
    unknown = _measure(endpoint, "A", f"{CID}.A.post.umbmark.ccw.07")
    assert unknown.returncode == 3 and "(unknown_run)" in unknown.stderr, unknown.stderr
    nobody = _measure(endpoint, "A", "c-nobody.A.post.umbmark.ccw.00", "--timeout", "1")
    assert nobody.returncode == 4, nobody.stdout + nobody.stderr
    assert "no acknowledgement within 1 s" in nobody.stderr
    assert store.measurement(DONE) is None
    assert desk.answered == {"stored": 1, "not_open": 1, "unknown_run": 1}


def test_what_the_command_refuses_to_send_is_answered_too(coordinator) -> None:
    endpoint, store, _ = coordinator
    session = Z.open_session(Z.make_config(connect=[endpoint], listen=[]))
    client = BC.BusClient(session, FLEET, name="bare")
    acks: queue.Queue[bus.MeasurementAck] = queue.Queue()
    client.subscribe("measure_ack", bus.MeasurementAck, acks.put)
    try:
        fields = dict(x_mm=5.0, y_mm=2.0, theta_deg=0.5, source="operator", t_unix_s=time.time())
        theirs = bus.Measurement(robot_id="B", run_id=f"{CID}.A.post.umbmark.cw.00", **fields)
        pub = client.publisher(client.keys.measure("B"), bus.Measurement)
        assert pub.wait_matching(10) and pub.put(theirs)
        ack = wait_for(acks, lambda a: a.run_id == theirs.run_id, timeout=10)
        assert (ack.robot_id, ack.status, ack.code) == ("B", "refused", "wrong_robot")
        assert ack.measured_unix_s == theirs.t_unix_s and ack.campaign_id == CID

        huge = bus.encode(msgspec.structs.replace(theirs, robot_id="A"))
        huge = huge.replace(msgspec.msgpack.encode(5.0), msgspec.msgpack.encode(5e9))  # > 10 m
        session.put(client.keys.measure("A"), huge, encoding=bus.encoding_of(bus.Measurement))
        ack = wait_for(acks, lambda a: a.code == "invalid", timeout=10)
        assert (ack.robot_id, ack.status) == ("A", "refused") and "$.x_mm" in ack.reason
        assert store.measurement(theirs.run_id) is None
    finally:
        client.close()
        Z.close_session(session)


def test_answers_do_not_stall_the_coordinators_subscriber(coordinator) -> None:
    """A burst of telemetry queued behind a measurement: the answer (a reliable put that the
    coordinator's own ``robot/*/*`` subscriber also receives) must not wait inside that
    subscriber's callback for room in its own full queue, or nothing behind it is handled."""
    endpoint, _, desk = coordinator
    seen: list[int] = []
    hook = lambda b: (time.sleep(0.001), seen.append(b.batch_seq))  # noqa: E731 - a slow hook
    desk.bus.on_telemetry.append(hook)
    session = Z.open_session(Z.make_config(connect=[endpoint], listen=[]))
    client = BC.BusClient(session, FLEET, name="burst")
    acks: queue.Queue[bus.MeasurementAck] = queue.Queue()
    client.subscribe("measure_ack", bus.MeasurementAck, acks.put)
    try:
        meas = client.publisher(client.keys.measure("A"), bus.Measurement)
        zero = [0.0]
        batch = dict(robot_id="A", t_ms=[1], counts_left=[0], counts_right=[0], x_mm=zero,
                     y_mm=zero, theta_rad=zero, sensors=[[0, 0, 0, 0, 0]])  # fmt: skip
        reliable = BC.TypedPublisher(session, client.keys.telemetry("A"), bus.TelemetryBatch, True)
        assert reliable.wait_matching(10) and meas.wait_matching(10)
        for k in range(1500):  # reliable, so none is dropped on the way
            if k == 300:
                assert meas.put(bus.Measurement(
                    robot_id="A", run_id=f"{CID}.A.post.umbmark.ccw.09", x_mm=1.0, y_mm=1.0,
                    theta_deg=0.0, source="operator", t_unix_s=time.time()))  # fmt: skip
            reliable.put(bus.TelemetryBatch(batch_seq=k, **batch))
        ack = wait_for(acks, lambda a: a.run_id.endswith("ccw.09"), timeout=20)
        assert ack.code == "unknown_run"
        deadline = time.monotonic() + 20
        while len(seen) < 1500 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(seen) == 1500
        reliable.undeclare()
    finally:
        desk.bus.on_telemetry.remove(hook)
        client.close()
        Z.close_session(session)
