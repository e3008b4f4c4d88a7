"""The agent on a real bus: agents in separate processes (sim:// robots), real Zenoh sessions on
loopback, the test process as the hub (what the coordinator will be)."""

from __future__ import annotations

import queue
import signal
import time
import uuid

import msgspec
import pytest
from agent_procs import AgentProc
from tests_support import free_port, wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.schemas import bus as B
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp

FLEET = "t-bus"
SIM = "sim://{rid}?scenario=default&clock=virtual"


class Hub:
    def __init__(self) -> None:
        self.session = Z.open_session(Z.loopback_config())
        self.endpoint = Z.listen_locators(self.session)[0]
        self.bus = BC.BusClient(self.session, FLEET, name="test-hub")
        self.served: dict[str, B.ApprovedParams] = {}
        self.bus.serve_params(self.served.get)
        self.alive: queue.Queue[tuple[str, bool, float]] = queue.Queue()
        self.results: queue.Queue[B.RunResult] = queue.Queue()
        self.events: queue.Queue[B.RunEvent] = queue.Queue()
        self.telemetry: queue.Queue[B.TelemetryBatch] = queue.Queue()
        self.bus.watch_robots(lambda rid, up: self.alive.put((rid, up, time.monotonic())))
        self.bus.subscribe("result", B.RunResult, self.results.put)
        self.bus.subscribe("event", B.RunEvent, self.events.put)
        self.bus.subscribe("telemetry", B.TelemetryBatch, self.telemetry.put)

    def start_agent(self, rid: str, *args: str, url: str = SIM) -> AgentProc:
        proc = AgentProc(url.format(rid=rid), self.endpoint, fleet=FLEET, args=args)
        try:
            wait_for(self.alive, lambda a: a[0] == rid and a[1], timeout=30)
        except AssertionError:
            proc.terminate()
            raise AssertionError(f"agent {rid} never appeared:\n{proc.output()[-3000:]}") from None
        return proc

    def close(self) -> None:
        self.bus.close()
        Z.close_session(self.session)


@pytest.fixture(scope="module")
def hub():
    h = Hub()
    yield h
    h.close()


@pytest.fixture(scope="module")
def r00(hub: Hub):
    proc = hub.start_agent("r00")
    yield proc
    assert proc.terminate() == 0
    wait_for(hub.alive, lambda a: a[0] == "r00" and not a[1], timeout=5)


def run_id() -> str:
    return f"t-{uuid.uuid4().hex[:10]}"


def test_discovery_through_liveliness_and_info(hub: Hub, r00: AgentProc) -> None:
    assert "r00" in hub.bus.robots()
    info = hub.bus.info("r00")
    assert info is not None, r00.output()[-2000:]
    assert info.robot_id == "r00" and info.fleet == FLEET
    assert info.state == "idle" and info.link.state == "connected"
    assert info.protocol_version == sp.PROTOCOL_VERSION and info.edition == "standard"
    assert info.params is not None and info.params.half_wheelbase_mm == pytest.approx(42.7)
    assert info.link.port.startswith("sim://r00")


def test_run_requested_through_cmd_ends_in_a_result(hub: Hub, r00: AgentProc) -> None:
    rid = run_id()
    reply = hub.bus.run("r00", B.RunCmd(run_id=rid, procedure="linear", telemetry_period_ms=50))
    assert reply.status == "accepted", reply
    assert reply.run_id == rid and reply.serial_run_id > 0
    result = wait_for(hub.results, lambda r: r.run_id == rid)
    assert result.status == "completed", result
    assert result.robot_id == "r00" and result.procedure == "linear"
    assert result.serial_run_id == reply.serial_run_id
    assert result.distance_mm == pytest.approx(500, rel=0.05)
    assert len(result.ticks) == 2 and result.frames_dropped == 0
    assert result.params is not None and result.params_version == result.params.version
    assert result.counts_end_left > result.counts_start_left
    # the run's lifecycle arrived as events, in order, and telemetry was batched
    kinds: list[str] = []  # events and results come on separate subscribers: wait for the end
    wait_for(
        hub.events, lambda ev: ev.run_id == rid and (kinds.append(ev.kind) or ev.kind == "run_end")
    )
    assert kinds[0] == "run_start" and kinds[-1] == "run_end" and kinds.count("tick") == 2
    batches = []
    while not hub.telemetry.empty():
        b = hub.telemetry.get()
        if b.run_id == rid:
            batches.append(b)
    assert batches and all(len(b.t_ms) == len(b.x_mm) == len(b.sensors) for b in batches)
    assert max(max(b.x_mm) for b in batches) > 400  # the odometry pose moved ~500 mm


def test_busy_and_stop_while_a_run_drives(hub: Hub, r00: AgentProc) -> None:
    # 10 laps of a 2 m square at 10 mm/s: 8,000 s of robot time, seconds of wall time even on
    # the virtual clock, so the commands below find it driving however loaded the machine is
    rid = run_id()
    long_run = B.RunCmd(run_id=rid, procedure="umbmark", laps=10, speed_mm_s=10, size_mm=2000)
    assert hub.bus.run("r00", long_run).status == "accepted"
    busy = hub.bus.run("r00", B.RunCmd(run_id=run_id(), procedure="linear"))
    assert (busy.status, busy.code) == ("error", "busy") and rid in busy.reason, busy
    stop = hub.bus.stop("r00", reason="test")
    assert stop.status == "accepted" and stop.run_id == rid, stop
    result = wait_for(hub.results, lambda r: r.run_id == rid)
    assert (result.status, result.abort_reason) == ("aborted", "stop")


def test_malformed_commands_are_refused_and_counted(hub: Hub, r00: AgentProc) -> None:
    assert hub.bus.stop("r00").code == "not_running"
    # payloads that are not commands: refused with a readable reason, agent keeps serving
    key = hub.bus.keys.cmd("r00")
    wrong = {**msgspec.msgpack.decode(B.encode(B.StopCmd())), "schema": "StopCmd/7"}
    for payload, needle in [
        (b"\xc1junk", "malformed"),
        (msgspec.msgpack.encode(wrong), "wrong_version"),
        (B.encode(B.Measurement(robot_id="r00", run_id="x", x_mm=0, y_mm=0, theta_deg=0,
                                source="operator")), "unexpected"),
        (None, "empty query"),
    ]:  # fmt: skip
        replies = list(hub.session.get(key, payload=payload, timeout=5))
        assert len(replies) == 1 and replies[0].err is not None
        msg = B.decode(replies[0].err.payload.to_bytes(), B.CmdReply)
        assert msg.code == "bad_request" and needle in msg.reason, msg
    info = hub.bus.info("r00")
    assert info is not None and info.bus_errors >= 3 and info.state == "idle"


def _calibrated(version: int, L: float = 43.012) -> P.RobotParams:
    return P.RobotParams.build(
        wheel_radius_left_mm=16.2134,
        wheel_radius_right_mm=16.2871,
        half_wheelbase_mm=L,
        counts_per_rev=358.331,
        version=version,
        provenance=P.Provenance(source="calibration", estimator="joint", campaign="c-test"),
    )


def test_parameter_push_written_read_back_and_announced(hub: Hub, r00: AgentProc) -> None:
    approved = B.ApprovedParams(robot_id="r00", params=_calibrated(3), campaign_id="c-test")
    hub.served["r00"] = approved
    pub = hub.bus.publisher(hub.bus.keys.params("r00"), B.ApprovedParams)
    assert pub.wait_matching(5)  # the agent subscribes to params/r00
    assert hub.bus.publish_params(approved)
    ev = wait_for(
        hub.events,
        lambda e: e.kind == "params_in_force" and e.params is not None and e.params.version == 3,
    )
    assert ev.robot_id == "r00" and ev.detail == "written and read back"
    want = sp.quantize_params(approved.params)
    assert ev.params == want and ev.params.provenance.estimator == "joint"
    info = hub.bus.info("r00")
    assert info is not None and info.params == want
    # a run after the push runs with the new set
    rid = run_id()
    assert hub.bus.run("r00", B.RunCmd(run_id=rid, procedure="linear")).status == "accepted"
    result = wait_for(hub.results, lambda r: r.run_id == rid)
    assert result.params_version == 3 and result.params == want


def test_out_of_bounds_parameters_are_refused_with_the_reason(hub: Hub, r00: AgentProc) -> None:
    before = hub.bus.info("r00")
    assert before is not None
    wide = P.RobotParams(  # built without validation, as a careless client would
        wheel_radius_left_mm=16.0, wheel_radius_right_mm=16.0, half_wheelbase_mm=70.0,
        counts_per_rev=358.3, version=9,
    )  # fmt: skip
    reply = hub.bus.set_params("r00", wide)
    assert (reply.status, reply.code) == ("error", "out_of_bounds")
    assert "half_wheelbase_mm" in reply.reason and "60.0" in reply.reason
    raw = msgspec.msgpack.decode(B.encode(B.SetParamsCmd(params=_calibrated(9))))
    raw["params"]["wheel_radius_right_mm"] = 19.9  # 3.7 mm more than the left wheel
    replies = list(hub.session.get(hub.bus.keys.cmd("r00"), payload=msgspec.msgpack.encode(raw)))
    msg = B.decode(replies[0].err.payload.to_bytes(), B.CmdReply)
    assert msg.code == "out_of_bounds" and "differs" in msg.reason
    # an out-of-bounds publication is not written either; a valid SetParamsCmd still is
    bad = B.ApprovedParams(robot_id="r00", params=wide)
    hub.bus.publish_params(bad)
    good = _calibrated(4, L=42.95)
    ok = hub.bus.set_params("r00", good)
    assert ok.status == "accepted" and ok.params == sp.quantize_params(good)
    ev = wait_for(hub.events, lambda e: e.kind == "params_in_force" and e.detail != "handshake")
    assert ev.params is not None and ev.params.version == 4  # nothing in between
    info = hub.bus.info("r00")
    assert info is not None and info.params == sp.quantize_params(good)


def test_agent_fetches_approved_parameters_at_its_handshake(hub: Hub) -> None:
    approved = B.ApprovedParams(robot_id="r01", params=_calibrated(5), campaign_id="c-test")
    hub.served["r01"] = approved
    proc = hub.start_agent("r01")
    try:
        ev = wait_for(
            hub.events,
            lambda e: e.robot_id == "r01" and e.kind == "params_in_force" and e.params.version == 5,
        )
        assert ev.params == sp.quantize_params(approved.params)
    finally:
        assert proc.terminate(signal.SIGINT) == 0  # Ctrl-C: clean shutdown, session closed
    wait_for(hub.alive, lambda a: a[0] == "r01" and not a[1], timeout=5)
    assert "session closed" in proc.output()


def test_agent_killed_with_sigkill_is_seen_gone_within_a_second(hub: Hub) -> None:
    proc = hub.start_agent("r02")
    t_kill = time.monotonic()
    proc.kill()
    _, _, t_gone = wait_for(hub.alive, lambda a: a[0] == "r02" and not a[1], timeout=5)
    assert t_gone - t_kill < 1.0
    assert "r02" not in hub.bus.robots()
    reply = hub.bus.info("r02")
    assert reply is None
    assert hub.bus.command("r02", B.StopCmd()).code == "no_agent"


def test_agent_survives_a_router_restart() -> None:
    """The hub (a router here) goes away and comes back on the same port: the agent's session
    reconnects by itself, re-declares its token and queryables, and serves commands again."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def router():
        s = Z.open_session(Z.make_config(mode="router", listen=[endpoint]))
        bus = BC.BusClient(s, "restart", name="router")
        alive: queue.Queue = queue.Queue()
        results: queue.Queue = queue.Queue()
        bus.watch_robots(lambda rid, up: alive.put((rid, up)))
        bus.subscribe("result", B.RunResult, results.put)  # known before the agent reconnects
        return s, bus, alive, results

    s, bus, alive, results = router()
    proc = AgentProc(SIM.format(rid="r00"), endpoint, fleet="restart")
    try:
        wait_for(alive, lambda a: a == ("r00", True))
        bus.close()
        Z.close_session(s)
        s, bus, alive, results = router()  # same port, fresh state: nothing remembered
        wait_for(alive, lambda a: a == ("r00", True), timeout=15)
        info = bus.info("r00")
        assert info is not None and info.link.state == "connected"
        assert bus.run("r00", B.RunCmd(run_id="after-restart", procedure="linear")).status == (
            "accepted"
        )
        assert wait_for(results, lambda r: r.run_id == "after-restart").status == "completed"
    finally:
        assert proc.terminate() == 0
        bus.close()
        Z.close_session(s)


def test_queryables_end_their_queries_even_when_a_reference_outlives_the_callback():
    """A log record keeping the failed callback's traceback (and so its ``query``) alive must
    not leave the querier waiting its whole timeout: the callback finalises the query."""
    import logging

    kept: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            kept.append(record)  # exc_info → traceback → the callback's frame → the query

    def provider(_rid: str):
        raise RuntimeError("store gone")

    handler = Keep()
    logging.getLogger("odocal.agent.busclient").addHandler(handler)
    a = Z.open_session(Z.loopback_config())
    b = Z.open_session(Z.loopback_config(listen=(), connect=Z.listen_locators(a)))
    bus = BC.BusClient(a, FLEET, name="test-params")
    try:
        bus.serve_params(provider)
        key = BC.BusClient(b, FLEET, name="probe").keys.params("r00")
        deadline = time.monotonic() + 20.0
        while True:  # until the queryable is known to b (no route: an empty answer at once)
            t0 = time.monotonic()
            replies = list(b.get(key, timeout=10.0))
            if kept or t0 > deadline:
                break
        elapsed = time.monotonic() - t0
        assert kept and kept[-1].exc_info is not None  # the provider failed and was logged
        assert replies == []  # no answer, as documented...
        assert elapsed < 5.0  # ...and at once, not after the 10 s timeout
    finally:
        logging.getLogger("odocal.agent.busclient").removeHandler(handler)
        bus.close()
        Z.close_session(b)
        Z.close_session(a)
