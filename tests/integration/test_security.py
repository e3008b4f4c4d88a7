"""Authentication and access control from Zenoh itself (mutual TLS + ACL), on loopback.

Everything is the deployment of ``deploy/``: certificates from ``deploy/gen-certs.sh`` (a CA,
one certificate per role, an intruder signed by another CA), configurations from
``deploy/gen-config.py``, the router ``deploy/router.py`` in its own process, a real
``odocal-agent`` process (simulated robot) started with its ``agent-A.json5``, the
coordinator's :class:`FleetBus` and bare sessions of the other roles in this process. No mocks.

"Never arrives" is shown by ordering, not by waiting: the forbidden messages are followed by
an allowed query from the same sender whose reply proves that the router has handled
everything that sender sent before (one transport is processed in order), then by an
authorised message to the same receiving entity (which handles what it receives in order).
Once the authorised message is seen, a forbidden one that got through would have been seen
before it.
"""

from __future__ import annotations

import contextlib
import json
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import msgspec
import pytest
import zenoh
from agent_procs import AgentProc

from odocal.agent import zsession as Z
from odocal.coordinator.fleet_bus import FleetBus
from odocal.schemas import bus as B
from odocal.schemas import keys as K
from odocal.schemas.params import RobotParams

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None,
    reason="openssl is missing: deploy/gen-certs.sh cannot generate the test certificates",
)

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
FLEET = "sec"
KEYS = K.Keys(FLEET)
# the command that produced the example configurations checked in under deploy/
EXAMPLE_ARGS = ["--out", "deploy", "--certs", "/etc/odocal/certs",
                "--router", "tls/router.lab:7447", "A", "B"]  # fmt: skip
NO_AGENT = ("no_agent", "disconnected")  # FleetBus's code for "nobody answered"
SCENARIO = """
seed = 5
fleet = "sec"
[[robot]]
id = "A"
wheel_radius_left_mm = 16.21
wheel_radius_right_mm = 16.27
half_wheelbase_mm = 42.95
"""


# --- fixtures ------------------------------------------------------------------------------
def _run(*cmd: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """Certificates (``certs/``) and configurations (``conf/``) for robots A and B."""
    d = tmp_path_factory.mktemp("pki")
    _run("bash", str(DEPLOY / "gen-certs.sh"), "-o", str(d / "certs"), "A", "B")
    _run(sys.executable, str(DEPLOY / "gen-config.py"), "--out", str(d / "conf"),
         "--certs", str(d / "certs"), "--router", "tls/127.0.0.1:7447", "--fleet", FLEET,
         "A", "B")  # fmt: skip
    return d


class RouterProc:
    """``deploy/router.py`` in its own process; ``endpoint`` once it listens (else ``None``)."""

    def __init__(self, config: Path, *extra: str, timeout: float = 20.0) -> None:
        cmd = [sys.executable, str(DEPLOY / "router.py"), "--config", str(config),
               "--listen", "tls/127.0.0.1:0", *extra]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT
        )
        self.output: list[str] = []
        lines: queue.Queue[str | None] = queue.Queue()

        def pump() -> None:
            for line in self.proc.stdout:
                lines.put(line)
            lines.put(None)

        threading.Thread(target=pump, daemon=True).start()
        self.endpoint: str | None = None
        deadline = time.monotonic() + timeout
        while self.endpoint is None:
            try:
                line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self.output.append(line)
            if m := re.match(r"listening on (tls/\S+)", line):
                self.endpoint = m.group(1)

    def stop(self) -> int:
        """Its exit status (SIGTERM; SIGKILL and a failure if it ignores that)."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            return self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError("router.py ignored SIGTERM") from None


@pytest.fixture(scope="module")
def router(pki):
    r = RouterProc(pki / "conf" / "router.json5")
    try:
        assert r.endpoint, "".join(r.output)
        yield r
    finally:
        status = r.stop()
    assert status == 0, "".join(r.output)


def role_config(pki: Path, role: str, endpoint: str, *cfg: str) -> zenoh.Config:
    """The generated configuration of ``role``, dialling the test router."""
    return Z.make_config(config_file=pki / "conf" / f"{role}.json5", connect=[endpoint], cfg=cfg)


@contextlib.contextmanager
def sessions(pki: Path, endpoint: str, *roles: str):
    opened: list[zenoh.Session] = []
    try:
        for role in roles:
            opened.append(Z.open_session(role_config(pki, role, endpoint)))
        yield opened
    finally:
        for s in reversed(opened):
            Z.close_session(s)


class Recorder:
    """What one callback entity received, in the order it received it."""

    def __init__(self) -> None:
        self._q: queue.Queue = queue.Queue()
        self.items: list = []

    def __call__(self, item) -> None:
        self._q.put(item)

    def until(self, pred, timeout: float = 10.0) -> list:
        """Wait for an item satisfying ``pred`` (or find one already received); everything
        received so far."""
        if any(pred(it) for it in self.items):
            return list(self.items)
        deadline = time.monotonic() + timeout
        while True:
            try:
                item = self._q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"timed out; received so far: {self.items}") from None
            self.items.append(item)
            if pred(item):
                return list(self.items)


def record_samples(rec: Recorder):
    return lambda s: rec((str(s.key_expr), s.payload.to_bytes()))


def serve(rec: Recorder):
    """A queryable callback: record (key, payload), reply ``ok:<payload>`` on the query's key."""

    def on_query(q: zenoh.Query) -> None:
        payload = q.payload.to_bytes() if q.payload is not None else b""
        rec((str(q.key_expr), payload))
        q.reply(q.key_expr, b"ok:" + payload)

    return on_query


def ok_replies(session: zenoh.Session, key: str, payload: bytes) -> list[bytes]:
    return [
        r.ok.payload.to_bytes()
        for r in session.get(key, payload=payload, timeout=5.0)
        if r.ok is not None
    ]


def params(version: int, left: float = 16.1) -> RobotParams:
    return RobotParams(
        wheel_radius_left_mm=left,
        wheel_radius_right_mm=16.3,
        half_wheelbase_mm=43.0,
        counts_per_rev=358.331,
        version=version,
    )


# --- the generated deployment ----------------------------------------------------------------
def test_generated_configs_load_and_examples_are_current(pki, tmp_path):
    for f in sorted((pki / "conf").glob("*.json5")):
        zenoh.Config.from_file(str(f))  # unknown keys or values raise
    acl = json.loads(
        re.sub(r"^//.*$", "", (pki / "conf" / "router.json5").read_text(), flags=re.M)
    )["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    agent_b = next(r for r in acl["rules"] if r["id"] == "agent-B")
    topics = ("alive", "info", "cmd", "telemetry", "event", "result", "truth")
    assert agent_b["key_exprs"] == [f"odocal/{FLEET}/robot/B/{t}" for t in topics]  # no measure
    # the examples under deploy/ are exactly what the documented command writes
    out = tmp_path / "examples"
    args = [a if a != "deploy" else str(out) for a in EXAMPLE_ARGS]
    _run(sys.executable, str(DEPLOY / "gen-config.py"), *args)
    for f in sorted(out.glob("*.json5")):
        text = f.read_text().replace(f"--out {out}", "--out deploy")
        assert (DEPLOY / f.name).read_text() == text, f"deploy/{f.name} is stale: regenerate it"


@pytest.mark.parametrize(
    "cfg",
    [
        'access_control/policies:[{"rules":["no-such-rule"],"subjects":["authenticated"]}]',
        'transport/link/tls/listen_certificate:"/nonexistent/router.pem"',
    ],
    ids=["broken-acl", "missing-certificate"],
)
def test_router_refuses_to_start_on_a_bad_configuration(pki, cfg):
    r = RouterProc(pki / "conf" / "router.json5", "--cfg", cfg)
    status = r.stop()
    assert r.endpoint is None and status == 2, "".join(r.output)
    assert "cannot open the Zenoh router" in "".join(r.output)


# --- authentication ------------------------------------------------------------------------
@pytest.mark.parametrize("who", ["no-certificate", "intruder-ca", "plain-tcp"])
def test_no_connection_without_a_certificate_of_the_ca(pki, router, who):
    certs = pki / "certs"
    if who == "no-certificate":  # trusts the router, offers no certificate of its own
        conf = role_config(pki, "observer", router.endpoint,
                           "transport/link/tls/enable_mtls:false",
                           "transport/link/tls/connect_certificate:null",
                           "transport/link/tls/connect_private_key:null")  # fmt: skip
    elif who == "intruder-ca":  # claims CN=coordinator, signed by another CA
        fake = certs / "intruder" / "coordinator"
        conf = role_config(pki, "coordinator", router.endpoint,
                           f'transport/link/tls/connect_certificate:"{fake}.pem"',
                           f'transport/link/tls/connect_private_key:"{fake}-key.pem"')  # fmt: skip
    else:
        conf = Z.make_config(mode="client", connect=[router.endpoint.replace("tls/", "tcp/")])
    # a client that cannot complete the handshake has no session at all: nothing it could
    # publish or query ever leaves it
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        Z.close_session(zenoh.open(conf))
    # and the router still serves the others
    with sessions(pki, router.endpoint, "observer") as (obs,):
        assert obs.info.routers_zid()


# --- access control --------------------------------------------------------------------------
@pytest.fixture
def bus(pki, router):
    """Bare sessions of every role; A and B serve their robot's keys, A and the observer record
    everything they receive, the coordinator serves parameters."""
    with sessions(pki, router.endpoint, "coordinator", "agent-A", "agent-B", "observer") as (
        co,
        a,
        b,
        obs,
    ):
        rec = {name: Recorder() for name in ("at_a", "witness", "qa", "qb", "alive")}
        entities = [
            a.declare_subscriber(KEYS.everything(), record_samples(rec["at_a"])),
            # as the real agents: one queryable per served key (the ACL names each topic)
            *(a.declare_queryable(k, serve(rec["qa"])) for k in (KEYS.info("A"), KEYS.cmd("A"))),
            *(b.declare_queryable(k, serve(rec["qb"])) for k in (KEYS.info("B"), KEYS.cmd("B"))),
            obs.declare_subscriber(KEYS.everything(), record_samples(rec["witness"])),
            co.declare_queryable(KEYS.all_params(), lambda q: q.reply(q.key_expr, b"approved")),
            co.liveliness().declare_subscriber(
                KEYS.all_robots("alive"),
                lambda s: rec["alive"]((str(s.key_expr), s.kind)),
                history=True,
            ),
        ]
        # declared after the entities above, on the same transports: once the coordinator sees
        # both tokens, every client knows where to send
        entities += [a.liveliness().declare_token(KEYS.alive(r)) for r in "A"]
        entities += [b.liveliness().declare_token(KEYS.alive(r)) for r in "B"]
        rec["alive"].until(lambda it: it[0] == KEYS.alive("A"))
        rec["alive"].until(lambda it: it[0] == KEYS.alive("B"))
        yield {"coordinator": co, "agent-A": a, "agent-B": b, "observer": obs, **rec}
        for e in entities:
            e.undeclare()


def test_authorised_path(bus):
    co, obs = bus["coordinator"], bus["observer"]
    tag = uuid.uuid4().hex.encode()
    co.put(KEYS.params("A"), b"params " + tag, congestion_control=zenoh.CongestionControl.BLOCK)
    bus["at_a"].until(lambda it: it == (KEYS.params("A"), b"params " + tag))
    bus["witness"].until(lambda it: it == (KEYS.params("A"), b"params " + tag))  # all may read
    assert ok_replies(co, KEYS.cmd("A"), b"run " + tag) == [b"ok:run " + tag]
    bus["qa"].until(lambda it: it == (KEYS.cmd("A"), b"run " + tag))
    # operator measurements, their acknowledgements and campaign progress come from the
    # coordinator too
    for key in (KEYS.measure("A"), KEYS.measure_ack("A"), KEYS.progress("c1")):
        co.put(key, b"coordinator " + tag, congestion_control=zenoh.CongestionControl.BLOCK)
        bus["at_a"].until(lambda it, key=key: it == (key, b"coordinator " + tag))
    # the agent fetches its approved parameters from the coordinator's queryable
    assert ok_replies(bus["agent-A"], KEYS.params("A"), b"") == [b"approved"]
    # and everyone may query robot status
    assert ok_replies(obs, KEYS.info("B"), b"status " + tag) == [b"ok:status " + tag]


FORGERIES = {
    # sender: (forged puts, forged command queries, allowed query that follows them)
    "agent-B": ([KEYS.params("A"), KEYS.result("A"), KEYS.measure_ack("A")], [KEYS.cmd("A")],
                KEYS.info("A")),
    "observer": ([KEYS.params("A"), KEYS.event("A"), KEYS.measure_ack("A")],
                 [KEYS.cmd("A"), KEYS.cmd("B")], KEYS.info("A")),
    "agent-A": ([KEYS.params("A"), KEYS.params("B"), KEYS.result("B"), KEYS.measure("A"),
                 KEYS.measure_ack("A")],
                [KEYS.cmd("B")],
                KEYS.info("B")),
    "coordinator": ([KEYS.result("A"), KEYS.telemetry("B")], [], KEYS.info("A")),
}  # fmt: skip


@pytest.mark.parametrize("sender", list(FORGERIES))
def test_forbidden_puts_and_commands_never_arrive(bus, sender):
    puts, cmds, probe = FORGERIES[sender]
    s, co = bus[sender], bus["coordinator"]
    tag = uuid.uuid4().hex.encode()
    forged = b"forged by " + sender.encode() + b" " + tag
    for key in puts:
        s.put(key, forged, congestion_control=zenoh.CongestionControl.BLOCK)
    for key in cmds:
        assert ok_replies(s, key, forged) == [], f"{sender} got a reply on {key}"
    # the reply to an allowed query proves the router has handled all of the above ...
    probe_payload = b"probe " + tag
    assert ok_replies(s, probe, probe_payload) == [b"ok:" + probe_payload]
    # ... and an authorised message sent now reaches each receiver after anything forwarded
    approved = b"params " + tag
    co.put(KEYS.params("A"), approved, congestion_control=zenoh.CongestionControl.BLOCK)
    # (a session hears its own publications locally: A's and the observer's subscribers
    # witness the others)
    for name in {"agent-A": ["witness"], "observer": ["at_a"]}.get(sender, ["witness", "at_a"]):
        seen = bus[name].until(lambda it: it == (KEYS.params("A"), approved))
        assert not [it for it in seen if it[1] == forged], f"{name} received {sender}'s forgery"
    target = bus["qb"] if probe == KEYS.info("B") else bus["qa"]
    seen = target.until(lambda it: it == (probe, probe_payload))
    assert not [it for it in seen if it[1] == forged], f"a forged command reached {probe}"


def test_a_certificate_of_the_ca_with_an_unknown_name_is_denied_everything(pki, router, bus):
    """The router's own certificate used by a client: TLS succeeds, every message is denied."""
    cert = pki / "certs" / "router"
    conf = role_config(pki, "observer", router.endpoint,
                       f'transport/link/tls/connect_certificate:"{cert}.pem"',
                       f'transport/link/tls/connect_private_key:"{cert}-key.pem"')  # fmt: skip
    s = Z.open_session(conf)
    try:
        assert s.info.routers_zid()
        sub = s.declare_subscriber(KEYS.everything())  # a FIFO channel, filled on arrival
        tag = uuid.uuid4().hex.encode()
        s.put(KEYS.params("A"), b"forged " + tag, congestion_control=zenoh.CongestionControl.BLOCK)
        assert ok_replies(s, KEYS.info("A"), b"probe") == []  # not even read-only queries
        approved = b"params " + tag
        bus["coordinator"].put(KEYS.params("A"), approved)
        seen = bus["at_a"].until(lambda it: it == (KEYS.params("A"), approved))
        assert (KEYS.params("A"), b"forged " + tag) not in seen
        # had the router accepted the subscription, it forwarded `approved` to this client
        # before answering a query sent after A got it
        assert ok_replies(s, KEYS.info("A"), b"probe") == []
        got = list(iter(sub.try_recv, None))
        assert [smp.payload.to_bytes() for smp in got] == [b"forged " + tag]  # only its own
    finally:
        Z.close_session(s)


def test_an_agent_cannot_pose_as_another_robot_or_the_coordinator(pki, router):
    """Agent B declares A's liveliness token, a queryable on A's ``cmd`` (to capture runs) and
    one on ``params/A`` (to feed A parameters): all refused by the router."""
    with sessions(pki, router.endpoint, "coordinator", "agent-B", "agent-A") as (co, b, a):
        alive, captured, real = Recorder(), Recorder(), Recorder()
        sub = co.liveliness().declare_subscriber(
            KEYS.all_robots("alive"), lambda smp: alive((str(smp.key_expr), smp.kind)),
            history=True,
        )  # fmt: skip
        fakes = [
            b.liveliness().declare_token(KEYS.alive("A")),
            b.declare_queryable(KEYS.cmd("A"), serve(captured)),
            b.declare_queryable(KEYS.params("A"), serve(captured)),
            b.liveliness().declare_token(KEYS.alive("B")),  # allowed, declared last
        ]
        seen = alive.until(lambda it: it[0] == KEYS.alive("B"))
        assert KEYS.alive("A") not in [k for k, _ in seen], "B's token for A got through"
        # the real agent A, and the coordinator's parameter service, are unaffected
        qbl = a.declare_queryable(KEYS.cmd("A"), serve(real))
        token = a.liveliness().declare_token(KEYS.alive("A"))
        alive.until(lambda it: it[0] == KEYS.alive("A"))
        params_qbl = co.declare_queryable(KEYS.params("A"), lambda q: q.reply(q.key_expr, b"co"))
        assert ok_replies(co, KEYS.cmd("A"), b"run") == [b"ok:run"]
        real.until(lambda it: it == (KEYS.cmd("A"), b"run"))
        assert ok_replies(a, KEYS.params("A"), b"") == [b"co"]
        # a get completes only after every queryable it reached has answered: B's saw nothing
        assert captured.items == [] and captured._q.empty()
        for e in [*fakes, qbl, token, params_qbl, sub]:
            e.undeclare()


# --- the real programs -------------------------------------------------------------------------
def test_real_agent_obeys_only_the_coordinator(pki, router, tmp_path):
    """``odocal-agent --config agent-A.json5`` and the coordinator's FleetBus: parameters are
    served, pushed, written and read back, runs complete; the same FleetBus code on an agent's
    or the observer's identity can neither push parameters nor start runs."""
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO)
    ep = router.endpoint
    with sessions(pki, ep, "coordinator", "observer") as (co, obs):
        served = {"A": params(7)}
        fb = FleetBus(co, FLEET, params_source=served.get)
        in_force: list[int] = []
        run_ids: set[str] = set()
        fb.on_event.append(
            lambda ev, _raw: (
                in_force.append(ev.params.version)
                if ev.kind == "params_in_force" and ev.params is not None
                else run_ids.add(ev.run_id)
            )
        )
        fb.on_result.append(lambda res, _raw: run_ids.add(res.run_id))
        seen_by_observer = Recorder()
        obs_sub = obs.declare_subscriber(
            KEYS.all_robots("result"), record_samples(seen_by_observer)
        )
        agent = AgentProc(f"sim://A?scenario={scenario}&clock=virtual", ep, fleet=FLEET,
                          args=("--config", str(pki / "conf" / "agent-A.json5")))  # fmt: skip
        try:
            assert fb.wait_for_robots(robots=["A"], timeout=20) == {"A"}, agent.output()[-3000:]
            # v7 fetched from the coordinator's queryable at the handshake, written, read back
            assert fb.wait_params_in_force("A", 7, timeout=10) == served["A"]
            run = B.RunCmd(run_id="ok-1", procedure="linear", size_mm=200, speed_mm_s=200,
                           telemetry_period_ms=0)  # fmt: skip
            assert fb.run("A", run).status == "accepted"
            assert fb.wait_result("ok-1", "A", timeout=30).status == "completed"
            seen_by_observer.until(lambda it: it[0] == KEYS.result("A"))

            for role in ("agent-B", "observer"):
                with sessions(pki, ep, role) as (s,):
                    forger = FleetBus(s, FLEET)
                    forger.publish_params("A", params(99, left=16.9))
                    reply = forger.run("A", B.RunCmd(run_id=f"forged-{role}", procedure="linear"))
                    # the router answered the query itself: no agent behind it
                    assert reply.status == "error" and reply.code in NO_AGENT, reply
                    assert forger.info("A") is not None  # allowed: after the forgeries
                    forger.close()

            served["A"] = params(8)
            fb.publish_params("A", served["A"])
            assert fb.wait_params_in_force("A", 8, timeout=10) == served["A"]
            assert fb.run("A", msgspec.structs.replace(run, run_id="ok-2")).status == "accepted"
            assert fb.wait_result("ok-2", "A", timeout=30).status == "completed"
            info = fb.info("A")
            # announced: the robot's own set at the handshake (v0), v7, v8; never the forged v99
            assert set(in_force) <= {0, 7, 8} and in_force[-1] == 8, in_force
            assert {r for r in run_ids if r.startswith("forged")} == set()
            assert info.params == served["A"] and info.runs_completed == 2
        finally:
            obs_sub.undeclare()
            fb.close()
            status = agent.terminate()
        assert status == 0, agent.output()[-3000:]
