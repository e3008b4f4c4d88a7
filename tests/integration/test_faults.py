"""Fault injection over a simulated fleet through the real bus, every process its own.

Each campaign-level case (``tests/faults_support.py``: coordinator, one ``odocal-sim run`` per
robot, optionally a Zenoh router) injects one fault, waits for the campaign to end and checks
what was kept: no completed run lost or changed, every planned run completed (unless its robot
was marked failed with a reason), and the parameters in force on every robot, read back through
the bus, equal the store's latest approved version. Only the byte-loss case with the shortest
campaign runs in the default suite; the rest are ``slow``:

    ./dev test-slow -k faults          # or: python -m pytest -m slow
    tests/integration/test_faults.py

Two store-level cases (disk full, read-only file) are fast and run by default.
``python -m benchmarks.faults_table`` runs every case once and prints the README table.
"""

from __future__ import annotations

import contextlib
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time

import faults_support as F
import msgspec
import pytest

from odocal.agent import zsession as Z
from odocal.agent.bridge import Agent
from odocal.coordinator.campaign.plan import CampaignConfig, phase_runs
from odocal.coordinator.campaign.runner import CampaignRunner, RobotFailed
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store, StoreError
from odocal.schemas import bus
from odocal.simswarm import transport


def _assert_kept(out: F.Outcome) -> None:
    assert out.runs_lost == 0, out.details
    assert out.wrong_params == 0, out.details


def _assert_completed(out: F.Outcome) -> None:
    _assert_kept(out)
    assert out.robots_failed == {}, out.robots_failed
    assert out.runs_completed == out.runs_planned > 0
    assert out.exit_codes and out.exit_codes[-1] == 0, out.exit_codes


# --- the default suite: one quick representative case --------------------------------------------
@pytest.mark.timeout(240)
def test_byte_loss_1e3_on_two_robots_loses_nothing(tmp_path) -> None:
    out = F.run_case("loss-1e-3", tmp_path, campaign=F.QUICK)
    _assert_completed(out)
    assert out.frames_dropped > 0  # the fault really happened


# --- the retry policy, in process and deterministic (the cause of the unplug/router failures) ----
ONE = """
seed = 41
fleet = "retry"
[[robot]]
id = "A"
wheel_radius_left_mm = 16.2
wheel_radius_right_mm = 16.3
half_wheelbase_mm = 42.9
"""
CFG = CampaignConfig(linear_runs=1, umbmark_runs_per_direction=1, circuit_runs_per_direction=1)


class Bench:
    """A coordinator's runner, store and FleetBus on one loopback Zenoh session (no sockets)."""

    def __init__(self, tmp, robots: list[str], reconnect_timeout_s: float) -> None:
        self.session = Z.open_session(Z.make_config(listen=[], connect=[]))
        self.store = Store(tmp / "store.sqlite")
        self.fb = FleetBus(self.session, "retry")
        self.runner = CampaignRunner(self.store, self.fb, "c-retry", "retry", robots, CFG,
                                     reconnect_timeout_s=reconnect_timeout_s)  # fmt: skip
        self.agent: Agent | None = None

    def linear_run(self, robot: str):
        spec = next(s for s in phase_runs(CFG, "c-retry", robot, "baseline") if s.track == "strip")
        return spec, self.runner.pool.acquire([spec.track], 5.0)

    def close(self) -> None:
        if self.agent is not None:
            self.agent.close()
        self.fb.close()
        self.store.close()
        Z.close_session(self.session)
        transport.forget_hosts()


@pytest.mark.timeout(90)
def test_runner_waits_for_an_unplugged_robot_to_be_plugged_back(tmp_path) -> None:
    scenario = tmp_path / "one.toml"
    scenario.write_text(ONE)
    url = f"sim://A?scenario={scenario}&clock=virtual"
    bench = Bench(tmp_path, ["A"], reconnect_timeout_s=30)
    try:
        bench.agent = Agent(bench.session, url, fleet="retry", robot_id="A").start()
        bench.agent.wait_ready(30)
        assert bench.fb.wait_for_robots(robots=["A"], timeout=10) == {"A"}
        bench.runner.start()
        host = transport.host_for(url)
        host.unplug("A")
        deadline = time.monotonic() + 10
        while bench.agent.info().state != "disconnected":  # the agent noticed
            assert time.monotonic() < deadline
            bench.agent.link.connected.wait(0.01)
        threading.Timer(1.0, host.replug, ("A",)).start()  # the cable back in 1 s
        spec, slot = bench.linear_run("A")
        bench.runner.do_run(spec, slot)
        assert bench.store.run(spec.run_id).status == "completed"
    finally:
        bench.close()


@pytest.mark.timeout(60)
def test_runner_does_not_spend_its_attempts_at_once_on_an_unreachable_agent(tmp_path) -> None:
    bench = Bench(tmp_path, ["Z"], reconnect_timeout_s=2)
    token = bench.session.liveliness().declare_token(bench.fb.keys.alive("Z"))
    try:
        assert bench.fb.wait_for_robots(robots=["Z"], timeout=10) == {"Z"}
        bench.runner.start()
        spec, slot = bench.linear_run("Z")
        t = time.monotonic()
        with pytest.raises(RobotFailed):
            bench.runner.do_run(spec, slot)
        assert time.monotonic() - t >= 1.5  # it waited for Z to answer (reconnect_timeout_s)
    finally:
        token.undeclare()
        bench.close()


@pytest.mark.timeout(90)
def test_runner_finding_the_robot_busy_stops_it_and_retries_without_spending_an_attempt(
    tmp_path,
) -> None:
    """A loaded bus can deliver a ``RunCmd``'s acceptance after the coordinator gave up on it;
    the retry then finds the robot busy with that run. Here the robot is busy with a long run
    someone else started: with one attempt allowed the run must still complete (the robot is
    stopped, waited for, the run retried), not fail the robot."""
    scenario = tmp_path / "one.toml"
    scenario.write_text(ONE)
    url = f"sim://A?scenario={scenario}&clock=virtual"
    bench = Bench(tmp_path, ["A"], reconnect_timeout_s=30)
    bench.runner.cfg = msgspec.structs.replace(CFG, max_attempts=1)
    try:
        bench.agent = Agent(bench.session, url, fleet="retry", robot_id="A").start()
        bench.agent.wait_ready(30)
        assert bench.fb.wait_for_robots(robots=["A"], timeout=10) == {"A"}
        bench.runner.start()
        other = bus.RunCmd(run_id="someone-else.A.umbmark", procedure="umbmark", laps=10)
        assert bench.fb.run("A", other).status == "accepted"  # a ~7-minute run (simulated)
        spec, slot = bench.linear_run("A")
        bench.runner.do_run(spec, slot)
        row = bench.store.run(spec.run_id)
        assert row.status == "completed" and row.attempt == 2  # the refused one and the retry
    finally:
        bench.close()


# --- slow: serial faults at several rates ---------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("name", ["loss-1e-4", "loss-1e-3", "loss-3e-3", "flip-1e-4", "flip-1e-3"])
def test_serial_faults(tmp_path, name: str) -> None:
    out = F.run_case(name, tmp_path)
    _assert_completed(out)
    if name.endswith(("1e-3", "3e-3")):
        assert out.frames_dropped > 0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_robot_unplugged_mid_run_and_replugged(tmp_path) -> None:
    out = F.run_case("unplug", tmp_path)
    _assert_completed(out)


# --- slow: processes killed, frozen, restarted --------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_agent_sigkilled_mid_run_and_restarted(tmp_path) -> None:
    out = F.run_case("agent-kill", tmp_path)
    _assert_completed(out)
    assert out.retries >= 1  # the killed run was redone


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_coordinator_sigkilled_and_resumed(tmp_path) -> None:
    out = F.run_case("coordinator-kill", tmp_path)
    _assert_completed(out)
    assert out.exit_codes[0] == -9


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_router_killed_and_restarted_mid_campaign(tmp_path) -> None:
    """Killed while every robot is mid-run. (A robot that sends a command in the milliseconds
    between the router's death and its liveliness DELETE gets ``no_agent`` while still seen
    alive: test_runner_does_not_spend_its_attempts_at_once_on_an_unreachable_agent.)"""
    out = F.run_case("router-restart", tmp_path)
    _assert_completed(out)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_agent_frozen_past_its_lease_then_resumed(tmp_path) -> None:
    out = F.run_case("agent-frozen", tmp_path)
    _assert_completed(out)
    assert out.retries >= 1


# --- the store's disk full or read-only ---------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_disk_full_mid_campaign_then_read_only_then_resumed(tmp_path) -> None:
    out = F.run_case("disk-full", tmp_path)
    x = out.extra
    assert x["exit"] == 2 and "odocal.sqlite" in x["message"], x
    assert "disk I/O error" in x["message"] or "disk is full" in x["message"], x
    assert x["integrity"] == "ok" and x["half_written"] == 0
    assert x["kept"] == x["completed_before"] >= 4
    if "readonly_exit" in x:  # chattr available
        assert x["readonly_exit"] == 2 and "readonly database" in x["readonly_message"], x
        assert x["readonly_unchanged"]
    _assert_completed(out)  # resumed once there is space again: nothing lost


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_disk_full_is_reported_at_once(tmp_path) -> None:
    out = F.run_case("disk-full", tmp_path)
    assert out.extra["exit_after_s"] < 10, out.extra
    assert out.extra["thread_tracebacks"] == 0, out.extra


FILL = textwrap.dedent(
    """
    import resource, sys
    from odocal.coordinator.store import Store, StoreError
    path = sys.argv[1]
    with Store(path) as s:
        s.create_campaign("c1", "f", {})
        for k in range(2000):
            s.plan_run(f"r{k}", "c1", "A", "baseline", "linear", "ccw", k)
        for k in range(5):
            s.complete_run(f"r{k}", bytes([k]) * 3000)
        import glob, os
        limit = max(os.path.getsize(p) for p in glob.glob(path + "*"))
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        k = 5
        try:
            while k < 2000:
                s.complete_run(f"r{k}", bytes([k % 256]) * 3000)
                k += 1
            print("never full")
        except StoreError as exc:
            print(k, exc)
    """
)


def test_store_disk_full_is_a_store_error_and_keeps_every_commit(tmp_path) -> None:
    db = tmp_path / "s.sqlite"
    proc = subprocess.run([sys.executable, "-c", FILL, str(db)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    first_failed, message = proc.stdout.strip().split(" ", 1)
    assert str(db) in message and ("disk" in message), message
    n = int(first_failed)
    assert n > 5
    with contextlib.closing(sqlite3.connect(db)) as c:
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        rows = dict(c.execute("SELECT run_id, result FROM runs WHERE status='completed'"))
    assert set(rows) == {f"r{k}" for k in range(n)}  # the failed commit left nothing behind
    assert all(rows[f"r{k}"] == bytes([k % 256]) * 3000 for k in range(n))


def _chattr(flag: str, *paths) -> bool:
    return all(
        subprocess.run(["chattr", flag, str(p)], capture_output=True).returncode == 0 for p in paths
    )


def test_read_only_store_refuses_writes_with_a_clear_error(tmp_path) -> None:
    db = tmp_path / "s.sqlite"
    with Store(db) as s:
        s.create_campaign("c1", "f", {})
        s.plan_run("r0", "c1", "A", "baseline", "linear", "ccw", 0)
        s.complete_run("r0", b"kept")
    files = sorted(tmp_path.glob("s.sqlite*"))
    before = {p.name: p.read_bytes() for p in files}
    if not _chattr("+i", *files):  # root ignores file modes; without chattr nothing to test
        pytest.skip("chattr +i not permitted here")
    try:
        with Store(db) as s:
            with pytest.raises(StoreError, match=r"s\.sqlite: attempt to write a readonly"):
                s.plan_run("r1", "c1", "A", "baseline", "linear", "ccw", 1)
            assert s.run("r0").result == b"kept"
    finally:
        _chattr("-i", *files)
    assert {p.name: p.read_bytes() for p in files} == before
