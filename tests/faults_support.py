"""Fault-injection harness: a simulated fleet in real processes, faults, and what was kept.

A :class:`Rig` starts, in their own processes and on loopback only,

* ``odocal-coordinator run-fleet --robots A,B --unattended`` (the hub, or a client of a router),
* one ``odocal-sim run SCENARIO --robots X`` per robot (its agent and its simulated robot;
  ``--loss``/``--flip``/``--fault-seed`` for serial faults, ``--cfg`` for Zenoh options), or
  this module's ``unplug-sim`` (the same fleet with a cable pulled mid-run, see :func:`main`),
* optionally a Zenoh router (a Python process in router mode, :data:`ROUTER_SCRIPT`),

lets a case inject its fault (signals, ``prlimit``, ``chattr``), waits on process exits and
polls the store with deadlines (never sleeps to synchronise), and kills every child in
``finally``. :func:`assess` then measures the case (:class:`Outcome`):

* **runs lost**: a run the store ever showed ``completed`` (snapshots are taken all along) that
  is no longer completed with the same result payload, plus a planned run that is not
  completed although its robot was not marked failed with a reason. Must be 0.
* **wrong parameters applied**: per robot, the set in force on the robot at the end (read back
  by its agent, asked through the bus ``info`` query) differs from the store's latest approved
  version (or, with none approved, from the set its baseline ran on); plus every completed
  post-calibration run that ran on another set than the approved one. Must be 0.

The fault cases themselves (:data:`CASES`) are shared by ``tests/integration/test_faults.py``
(which asserts) and ``benchmarks/faults_table.py`` (which tabulates).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import resource
import select
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tests_support import SCENARIO_TWO, free_port  # the e2e pair, plus robot C below

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
FLEET = "e2e"

SCENARIO = (
    SCENARIO_TWO
    + """[[robot]]
id = "C"
wheel_radius_left_mm = 16.18
wheel_radius_right_mm = 16.24
half_wheelbase_mm = 42.70
"""
)

#: The shortest campaign that calibrates: 1 linear test, 1 one-lap UMBmark run per direction,
#: 1 circuit per direction, and the post-calibration tests (9 runs per robot).
QUICK = ["--linear-runs", "1", "--umbmark-runs", "1", "--umbmark-laps", "1", "--circuit-runs", "1"]
#: A short campaign: 2 linear, 1 one-lap UMBmark per direction, 2 circuits per direction, post
#: (12 runs per robot): enough runs in progress for a fault to hit several of them.
MEDIUM = ["--linear-runs", "2", "--umbmark-runs", "1", "--umbmark-laps", "1", "--circuit-runs", "2"]
#: tests_support.SHORT: 22 runs per robot.
SHORT = ["--linear-runs", "4", "--umbmark-runs", "2", "--circuit-runs", "3"]

ROUTER_SCRIPT = """
import signal, sys, threading
from odocal.agent import zsession as Z
stop = threading.Event()
for s in (signal.SIGTERM, signal.SIGINT):
    signal.signal(s, lambda *_: stop.set())
session = Z.open_session(Z.make_config(mode="router", listen=[sys.argv[1]], connect=[]))
print("router ready", flush=True)
stop.wait()
Z.close_session(session)
"""


def _pdeathsig() -> None:
    """In a child: SIGKILL it if the test process dies, so nothing is left behind."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)


class CaseFailed(AssertionError):
    """A case could not run to its end (a deadline passed, a process ended early)."""


# --- the store, read-only -------------------------------------------------------------------
def rows(db: Path, sql: str, args=()) -> list[tuple]:
    """Query the store read-only; ``[]`` while it does not exist or is locked."""
    if not db.exists():
        return []
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)) as c:
            return c.execute(sql, args).fetchall()
    except sqlite3.Error:
        return []


def completed(db: Path) -> dict[str, bytes]:
    return dict(rows(db, "SELECT run_id, result FROM runs WHERE status='completed'"))


# --- processes --------------------------------------------------------------------------------
@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path
    offset: int = 0  # where this process's output starts in its (shared) log file

    def output(self) -> str:
        if not self.log.exists():
            return ""
        with open(self.log, "rb") as fh:
            fh.seek(self.offset)
            return fh.read().decode(errors="replace")


class Rig:
    """One fault case's processes, store and observations (a context manager: kills all)."""

    def __init__(
        self,
        tmp: Path,
        robots: tuple[str, ...] = ("A", "B"),
        campaign: list[str] | None = None,
        *,
        router: bool = False,
    ) -> None:
        self.tmp = Path(tmp)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.robots = robots
        self.campaign = list(MEDIUM if campaign is None else campaign)
        self.scenario = self.tmp / "fleet.toml"
        self.scenario.write_text(SCENARIO)
        self.out = self.tmp / "out"
        self.db = self.out / "odocal.sqlite"
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"  # the hub: coordinator or router
        self.use_router = router
        self.procs: dict[str, Proc] = {}
        self.seen: dict[str, bytes] = {}  # every completed payload ever observed
        self.coordinator: Proc | None = None
        self.coordinator_runs: list[tuple[int, str]] = []  # (exit code, output) of each
        self.t0 = time.monotonic()
        self._immutable: list[Path] = []

    # lifecycle
    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for path in self._immutable:
            subprocess.run(["chattr", "-i", str(path)], check=False, capture_output=True)
        self._immutable.clear()
        for p in self.procs.values():
            if p.popen.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.popen.send_signal(signal.SIGKILL)  # also ends a SIGSTOPped process
                p.popen.wait(10)

    def start(self, name: str, cmd: list[str]) -> Proc:
        log = self.tmp / f"{name}.log"
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}
        offset = log.stat().st_size if log.exists() else 0
        with open(log, "a") as fh:
            popen = subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, preexec_fn=_pdeathsig
            )
        proc = self.procs[name] = Proc(name, popen, log, offset)
        return proc

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs[name].popen
        p.send_signal(sig)
        if sig in (signal.SIGKILL, signal.SIGTERM):
            p.wait(15)

    # the processes of a fleet
    def start_router(self) -> Proc:
        log = self.tmp / "router.log"
        popen = subprocess.Popen(
            [PY, "-c", ROUTER_SCRIPT, self.endpoint],
            stdout=subprocess.PIPE,
            stderr=open(log, "a"),  # noqa: SIM115 - the child owns it
            preexec_fn=_pdeathsig,
        )
        proc = self.procs["router"] = Proc("router", popen, log)
        ready, _, _ = select.select([popen.stdout], [], [], 30)
        line = popen.stdout.readline() if ready else b""
        if b"router ready" not in line:
            raise CaseFailed(f"the Zenoh router did not start: {proc.output()[-2000:]}")
        return proc

    def zenoh_args(self, *, coordinator: bool) -> list[str]:
        if self.use_router:
            # every process a client of the router (two peers connected only to a router do
            # not discover each other with gossip off); the coordinator listens on no fixed port
            extra = ["--listen", "tcp/127.0.0.1:0"] if coordinator else []
            return ["--mode", "client", "--connect", self.endpoint, *extra]
        return ["--listen", self.endpoint] if coordinator else ["--connect", self.endpoint]

    def start_coordinator(self, *extra: str, resume: str | None = None) -> Proc:
        # FAULTS_COORDINATOR_PRELOAD=module: imported first (to try a patch of the coordinator)
        pre = os.environ.get("FAULTS_COORDINATOR_PRELOAD")
        head = ["-m", "odocal.coordinator.cli"]
        if pre:
            head = ["-c", f"import {pre}; from odocal.coordinator.cli import main; "
                          "raise SystemExit(main())"]  # fmt: skip
        cmd = [PY, *head, "run-fleet", "--robots", ",".join(self.robots)]
        cmd += ["--fleet", FLEET, "--unattended", "--quiet", "--out", str(self.out)]
        cmd += ["--rerun", "off", "--discovery-timeout", "60", *self.zenoh_args(coordinator=True)]
        cmd += ["--resume", resume] if resume else self.campaign
        self.coordinator = self.start("coordinator", [*cmd, *extra])
        return self.coordinator

    def start_sim(
        self,
        robots: str | tuple[str, ...],
        *,
        loss: float = 0.0,
        flip: float = 0.0,
        fault_seed: int = 5,
        cfg: tuple[str, ...] = (),
        unplug: dict | None = None,
        name: str | None = None,
    ) -> Proc:
        ids = (robots,) if isinstance(robots, str) else tuple(robots)
        if unplug is None:
            cmd = [PY, "-m", "odocal.simswarm.cli", "run", str(self.scenario)]
        else:
            cmd = [PY, str(Path(__file__)), "unplug-sim", str(self.scenario)]
            cmd += [f"--{k.replace('_', '-')}={v}" for k, v in unplug.items()]
        cmd += ["--robots", ",".join(ids), "--fleet", FLEET, "--no-truth", "--log-level", "info"]
        cmd += ["--fault-seed", str(fault_seed), *self.zenoh_args(coordinator=False)]
        if loss:
            cmd += ["--loss", repr(loss)]
        if flip:
            cmd += ["--flip", repr(flip)]
        for c in cfg:
            cmd += ["--cfg", c]
        return self.start(name or f"sim-{'-'.join(ids)}", cmd)

    # observing
    def snapshot(self) -> dict[str, bytes]:
        now = completed(self.db)
        for run_id, payload in now.items():
            self.seen.setdefault(run_id, payload)
        return now

    def wait_store(
        self, pred: Callable[[], object], timeout: float, what: str, *, coordinator: bool = True
    ):
        """Poll ``pred`` (usually a store query) until truthy; snapshot the store meanwhile.

        The poll period is a wait on the coordinator's exit, so an early exit is seen at once.
        """
        deadline = time.monotonic() + timeout
        while True:
            self.snapshot()
            value = pred()
            if value:
                return value
            if time.monotonic() > deadline:
                raise CaseFailed(f"timed out after {timeout:.0f} s waiting for {what}")
            if coordinator and self.coordinator is not None:
                try:
                    rc = self.coordinator.popen.wait(0.1)
                except subprocess.TimeoutExpired:
                    continue
                raise CaseFailed(
                    f"the coordinator ended (exit {rc}) before {what}:\n"
                    + self.coordinator.output()[-3000:]
                )
            else:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    next(iter(self.procs.values())).popen.wait(0.1)

    def wait_coordinator(self, timeout: float = 300) -> int:
        """Wait for the coordinator to exit (snapshotting the store); its exit code."""
        assert self.coordinator is not None
        deadline = time.monotonic() + timeout
        while True:
            self.snapshot()
            try:
                rc = self.coordinator.popen.wait(0.25)
                break
            except subprocess.TimeoutExpired:
                if time.monotonic() > deadline:
                    raise CaseFailed(
                        f"the coordinator did not finish within {timeout:.0f} s:\n"
                        + self.coordinator.output()[-3000:]
                    ) from None
        self.snapshot()
        self.coordinator_runs.append((rc, self.coordinator.output()))
        return rc

    def campaign_id(self) -> str:
        got = self.wait_store(lambda: rows(self.db, "SELECT id FROM campaigns"), 60, "a campaign")
        return got[0][0]

    def running(self, robot: str) -> str | None:
        """The run id of ``robot``'s run in progress, per the store."""
        r = rows(self.db, "SELECT run_id FROM runs WHERE robot_id=? AND status='running'", (robot,))
        return r[0][0] if r else None

    def driving(self, robot: str) -> str | None:
        """The run id of ``robot``'s run in progress that the robot has started (its
        ``run_start`` event is in the store), i.e. really mid-run, not about to be requested."""
        sql = (
            "SELECT r.run_id FROM runs r WHERE r.robot_id=? AND r.status='running' "
            "AND EXISTS (SELECT 1 FROM events e WHERE e.run_id=r.run_id AND e.received_at >= "
            "r.started_at)"
        )
        r = rows(self.db, sql, (robot,))
        return r[0][0] if r else None

    def n_completed(self, robot: str | None = None) -> int:
        if robot is None:
            return len(completed(self.db))
        sql = "SELECT COUNT(*) FROM runs WHERE status='completed' AND robot_id=?"
        got = rows(self.db, sql, (robot,))  # [] while the store is missing or busy
        return got[0][0] if got else 0

    def make_immutable(self, path: Path) -> bool:
        """``chattr +i`` (root ignores file modes); undone in :meth:`close`."""
        ok = subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
        if ok:
            self._immutable.append(path)
        return ok

    def undo_immutable(self) -> None:
        for path in self._immutable:
            subprocess.run(["chattr", "-i", str(path)], check=True, capture_output=True)
        self._immutable.clear()

    def in_force(self, timeout: float = 30.0) -> dict[str, object]:
        """Ask every agent (through the bus) for its robot's parameters in force and its link.

        The coordinator has exited: this process becomes the hub on its endpoint (the agents'
        sessions reconnect to it), or joins the router.
        """
        from odocal.agent import zsession as Z
        from odocal.coordinator.fleet_bus import FleetBus

        if self.use_router:
            conf = Z.make_config(mode="client", connect=[self.endpoint], listen=[])
        else:
            conf = Z.make_config(listen=[self.endpoint], connect=[])
        session = Z.open_session(conf)
        try:
            fb = FleetBus(session, FLEET)
            fb.wait_for_robots(robots=self.robots, timeout=timeout)
            infos = {rid: fb.info(rid, timeout=5.0) for rid in self.robots}
            fb.close()
        finally:
            Z.close_session(session)
        return infos


# --- measuring a case -------------------------------------------------------------------------
@dataclass
class Outcome:
    """One row of the faults table (see the module docstring for the definitions)."""

    fault: str
    rate: str
    robots: int
    runs_planned: int = 0
    runs_completed: int = 0
    runs_lost: int = 0
    wrong_params: int = 0
    robots_failed: dict[str, str] = field(default_factory=dict)
    retries: int = 0  # attempts beyond the first, over completed runs
    frames_dropped: int = 0  # serial frames the agents dropped (info.link.dropped)
    exit_codes: list[int] = field(default_factory=list)
    wall_s: float = 0.0
    details: list[str] = field(default_factory=list)
    extra: dict = field(default_factory=dict)  # case-specific observations

    def row(self) -> dict:
        return asdict(self)


def assess(rig: Rig, fault: str, rate: str, *, query_agents: bool = True) -> Outcome:
    """Measure a finished case: runs kept, lost, parameters in force vs. approved."""
    from odocal.coordinator.store import Store
    from odocal.schemas import bus
    from odocal.schemas import scenario as S
    from odocal.schemas import serial_protocol as sp

    out = Outcome(fault, rate, len(rig.robots), exit_codes=[rc for rc, _ in rig.coordinator_runs])
    final = completed(rig.db)
    with Store(rig.db) as store:
        (cid,) = rows(rig.db, "SELECT id FROM campaigns")[0]
        robots = {r["robot_id"]: r for r in store.robots(cid)}
        runs = store.runs(cid)
        out.runs_planned = len(runs)
        out.runs_completed = sum(r.status == "completed" for r in runs)
        out.retries = sum(max(0, r.attempt - 1) for r in runs if r.status == "completed")
        out.robots_failed = {
            rid: r["reason"] for rid, r in robots.items() if r["status"] == "failed"
        }
        for run_id, payload in rig.seen.items():
            if final.get(run_id) != payload:
                out.runs_lost += 1
                out.details.append(f"lost: {run_id} was completed, now is not (or changed)")
        for r in runs:
            if r.status == "completed":
                if not r.result:
                    out.runs_lost += 1
                    out.details.append(f"lost: {r.run_id} completed without a result")
                continue
            failed = robots[r.robot_id]
            if failed["status"] == "failed" and failed["reason"]:
                continue
            out.runs_lost += 1
            out.details.append(f"lost: {r.run_id} ended {r.status} ({r.reason})")
        expected: dict[str, dict] = {}
        nominal = S.load_scenario(
            rig.scenario
        ).nominal_params()  # what a simulated robot boots with
        for rid in rig.robots:
            approved = store.latest_params(FLEET, rid)  # nothing approved: nothing written
            expected[rid] = sp.params_to_wire(approved if approved is not None else nominal)
            for r in runs:
                if r.robot_id != rid or r.phase != "post" or r.status != "completed":
                    continue
                ran = bus.decode(r.result, bus.RunResult).params
                if ran is None or sp.params_to_wire(ran) != expected[rid]:
                    out.wrong_params += 1
                    out.details.append(f"wrong params: {r.run_id} ran on {ran}")
    if query_agents:
        for rid, info in rig.in_force().items():
            if info is None or info.params is None:
                out.wrong_params += 1
                out.details.append(f"wrong params: {rid} did not report its parameters")
                continue
            out.frames_dropped += sum(info.link.dropped.values())
            causes = out.extra.setdefault("dropped_by_cause", {})
            for cause, n in info.link.dropped.items():
                causes[cause] = causes.get(cause, 0) + n
            got = sp.params_to_wire(info.params)
            if got != expected[rid]:
                out.wrong_params += 1
                out.details.append(f"wrong params: {rid} has {got}, store says {expected[rid]}")
    out.wall_s = round(time.monotonic() - rig.t0, 1)
    return out


# --- the fault cases --------------------------------------------------------------------------
def case_serial(
    tmp: Path, kind: str, rate: float, robots=("A", "B"), campaign=None, attempts: int = 0
) -> Outcome:
    """Byte loss or bit flips at ``rate`` per byte, both directions, on every robot's line.

    A lost byte shortens (truncates) the frame it was in, a lost delimiter merges two frames:
    the decoders see truncated, bad-COBS, bad-CRC and oversize frames. A run whose Segment or
    Result frame is lost ends ``aborted``/``frames_lost`` and is redone; ``attempts`` (> 0)
    raises ``--max-attempts`` where the default 3 is not enough for the rate: a linear run's
    lifecycle, Segment and Result frames are ≈ 124 bytes, lost with p ≈ 0.12 at 1e-3 per byte,
    so three attempts in a row fail p³ ≈ 0.16 % of the time, a 24-run campaign fails a robot a
    few per cent of the time; at 3e-3 a circuit run is lost ~1 time in 3.
    """
    campaign = list(MEDIUM if campaign is None else campaign)
    if attempts:
        campaign += ["--max-attempts", str(attempts)]
    with Rig(tmp, robots, campaign) as rig:
        rig.start_coordinator()
        for k, rid in enumerate(robots):
            rig.start_sim(rid, **{kind: rate}, fault_seed=100 + k)
        rig.wait_coordinator()
        rate_text = f"{rate:g} /byte" + (f" ({attempts} attempts)" if attempts else "")
        return assess(rig, {"loss": "serial byte loss", "flip": "serial bit flips"}[kind],
                      rate_text)  # fmt: skip


def case_unplug(tmp: Path, robots=("A", "B"), campaign=None, times: int = 2) -> Outcome:
    """Robot A's USB cable pulled 1 s (simulated) into its 2nd and 5th runs, plugged back 5 s
    later; both robots in one ``unplug-sim`` process (see :func:`main`)."""
    with Rig(tmp, robots, campaign) as rig:
        rig.start_coordinator()
        # one process, so the other robot's port keeps the virtual clock going meanwhile
        at_runs = ",".join(str(2 + 3 * k) for k in range(times))  # its 2nd, 5th, ... run
        rig.start_sim(robots, unplug={"robot": robots[0], "at_runs": at_runs, "after_s": 1.0,
                                      "for_s": 5.0})  # fmt: skip
        rig.wait_coordinator()
        out = assess(rig, "robot unplugged mid-run, replugged", f"{times}× 5 s")
        log = rig.procs[f"sim-{'-'.join(robots)}"].output()
        out.details.append(f"unplugs done: {log.count('fault: unplugged')}")
        return out


def case_agent_kill(tmp: Path, robots=("A", "B"), campaign=None) -> Outcome:
    """Robot A's agent process (with its simulated robot) SIGKILLed mid-run (the robot has
    started the run), restarted once the coordinator recorded the run aborted."""
    with Rig(tmp, robots, campaign) as rig:
        rig.start_coordinator()
        for rid in robots:
            rig.start_sim(rid)
        running = rig.wait_store(lambda: rig.driving("A"), 120, "a run of A under way")
        rig.kill("sim-A")
        sql = "SELECT 1 FROM runs WHERE run_id=? AND status='aborted'"
        rig.wait_store(lambda: rows(rig.db, sql, (running,)), 30, "the killed run aborted")
        rig.start_sim("A", name="sim-A")
        rig.wait_coordinator()
        return assess(rig, "agent SIGKILLed mid-run, restarted", "1×")


def case_coordinator_kill(tmp: Path, robots=("A", "B"), campaign=None) -> Outcome:
    """The coordinator SIGKILLed after a third of the runs, then ``run-fleet --resume``."""
    with Rig(tmp, robots, campaign) as rig:
        rig.start_coordinator()
        for rid in robots:
            rig.start_sim(rid)
        cid = rig.campaign_id()
        total = rig.wait_store(lambda: len(rows(rig.db, "SELECT 1 FROM runs")), 60, "a plan")
        rig.wait_store(lambda: rig.n_completed() >= total // 3, 300, "a third of the runs")
        rig.kill("coordinator")
        rig.coordinator_runs.append((rig.coordinator.popen.returncode, rig.coordinator.output()))
        rig.snapshot()
        rig.start_coordinator(resume=cid)
        rig.wait_coordinator()
        return assess(rig, "coordinator SIGKILLed, resumed", "1×")


def case_router_restart(tmp: Path, robots=("A", "B"), campaign=None) -> Outcome:
    """Everything through a Zenoh router process (every program its client), SIGKILLed while
    every robot is mid-run, restarted on the same port at once."""
    with Rig(tmp, robots, campaign, router=True) as rig:
        rig.start_router()
        rig.start_coordinator()
        for rid in robots:
            rig.start_sim(rid)
        rig.wait_store(
            lambda: rig.n_completed() >= 3 and all(rig.driving(r) for r in robots),
            300,
            "every robot mid-run",
        )
        rig.kill("router")
        rig.start_router()
        rig.wait_coordinator()
        return assess(rig, "Zenoh router SIGKILLed mid-run, restarted", "1×")


LEASE_MS = 2000


def case_agent_frozen(tmp: Path, robots=("A", "B"), campaign=None) -> Outcome:
    """Robot A's agent process SIGSTOPped mid-run past its Zenoh lease (2 s), then SIGCONT."""
    with Rig(tmp, robots, campaign) as rig:
        rig.start_coordinator()
        for rid in robots:
            lease = (f"transport/link/tx/lease:{LEASE_MS}",) if rid == "A" else ()
            rig.start_sim(rid, cfg=lease)
        running = rig.wait_store(
            lambda: rig.n_completed("A") >= 2 and rig.driving("A"), 120, "a run of A under way"
        )
        rig.kill("sim-A", signal.SIGSTOP)
        t_stop = time.monotonic()
        sql = "SELECT reason FROM runs WHERE run_id=? AND status='aborted'"
        reason = rig.wait_store(lambda: rows(rig.db, sql, (running,)), 30, "A seen gone")[0][0]
        frozen_s = time.monotonic() - t_stop
        rig.kill("sim-A", signal.SIGCONT)
        rig.wait_coordinator()
        out = assess(rig, "agent SIGSTOPped past its lease, SIGCONT", f"lease {LEASE_MS} ms")
        out.details.append(f"frozen {frozen_s:.1f} s until the coordinator gave up: {reason}")
        return out


DISK_FULL_RUN_TIMEOUT_S = 30


def case_disk_full(tmp: Path, robots=("A", "B"), campaign=None) -> Outcome:
    """The store's disk fills up mid-campaign: the coordinator's RLIMIT_FSIZE is set (prlimit)
    to the size of its largest store file, so the next write that grows a file fails as on a
    full disk. Expected: a clear error naming the store, nothing half-written (integrity check
    ok, every completed run intact). Then a read-only store (``chattr +i``): the resume is
    refused with a clear error and the file is left unchanged. Space back: ``--resume``
    completes the campaign. ``--run-timeout`` is short so a stalled worker gives up soon."""
    extra = ["--run-timeout", str(DISK_FULL_RUN_TIMEOUT_S)]
    with Rig(tmp, robots, [*(MEDIUM if campaign is None else campaign), *extra]) as rig:
        coord = rig.start_coordinator()
        for rid in robots:
            rig.start_sim(rid)
        cid = rig.campaign_id()
        rig.wait_store(lambda: rig.n_completed() >= 4, 300, "4 completed runs")
        files = [p for p in rig.out.glob("odocal.sqlite*") if p.is_file()]
        limit = max(p.stat().st_size for p in files)
        before_full = dict(completed(rig.db))
        resource.prlimit(coord.popen.pid, resource.RLIMIT_FSIZE, (limit, limit))
        t_full = time.monotonic()
        rc = rig.wait_coordinator(DISK_FULL_RUN_TIMEOUT_S * 3 + 120)
        text = coord.output()
        info: dict = {
            "limit_bytes": limit,
            "exit": rc,
            "exit_after_s": round(time.monotonic() - t_full, 1),
            "message": _last_line(text),
            "thread_tracebacks": text.count("Exception in thread"),
            "integrity": integrity(rig.db),
            "completed_before": len(before_full),
            "kept": sum(completed(rig.db).get(k) == v for k, v in before_full.items()),
            "half_written": len(rows(rig.db, "SELECT 1 FROM runs WHERE status='completed' "
                                               "AND (result IS NULL OR ended_at IS NULL)")),
        }  # fmt: skip
        if rig.make_immutable(rig.db):
            for p in rig.out.glob("odocal.sqlite-*"):
                rig.make_immutable(p)
            digest = _digest(rig.db)
            ro = rig.start_coordinator(resume=cid)
            info["readonly_exit"] = rig.wait_coordinator(120)
            info["readonly_message"] = _last_line(ro.output())
            info["readonly_unchanged"] = _digest(rig.db) == digest
            rig.undo_immutable()
        rig.start_coordinator(resume=cid)
        rig.wait_coordinator()
        out = assess(rig, "store disk full mid-campaign, then read-only, then resumed", "1×")
        out.extra.update(info)
        out.details.insert(0, f"disk full: exit {rc} after {info['exit_after_s']} s: "
                              f"{info['message']}")  # fmt: skip
        return out


def integrity(db: Path) -> str:
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as c:
        return c.execute("PRAGMA integrity_check").fetchone()[0]


def _digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


#: name -> (case function, its keyword arguments), in the order of the table.
CASES: dict[str, tuple[Callable[..., Outcome], dict]] = {
    "loss-1e-4": (case_serial, {"kind": "loss", "rate": 1e-4}),
    "loss-1e-3": (case_serial, {"kind": "loss", "rate": 1e-3, "attempts": 5}),
    "loss-3e-3": (case_serial, {"kind": "loss", "rate": 3e-3, "attempts": 8}),
    "flip-1e-4": (case_serial, {"kind": "flip", "rate": 1e-4}),
    "flip-1e-3": (case_serial, {"kind": "flip", "rate": 1e-3}),
    "unplug": (case_unplug, {}),
    "agent-kill": (case_agent_kill, {}),
    "coordinator-kill": (case_coordinator_kill, {"robots": ("A", "B", "C")}),
    "router-restart": (case_router_restart, {"robots": ("A", "B", "C")}),
    "agent-frozen": (case_agent_frozen, {}),
    "disk-full": (case_disk_full, {}),
}
#: The quick table (``faults_table --quick``): one rate per serial fault.
QUICK_CASES = [n for n in CASES if n not in ("loss-1e-4", "loss-3e-3", "flip-1e-4")]


def run_case(name: str, tmp: Path, campaign: list[str] | None = None) -> Outcome:
    fn, kw = CASES[name]
    return fn(Path(tmp), **kw, campaign=campaign)


# --- ``python tests/faults_support.py unplug-sim``: a fleet with a cable pulled mid-run -------
def main(argv: list[str] | None = None) -> int:
    """``unplug-sim SCENARIO --robot A --at-runs 2,5 --after-s 1 --for-s 5 [odocal-sim run
    options]``: ``odocal-sim run`` plus a fault driver that, at the robot's given runs (counted
    from 1 as the agent starts them), pulls its USB cable ``after_s`` simulated seconds into the
    run and plugs it back ``for_s`` simulated seconds later (:meth:`FleetHost.unplug` /
    :meth:`FleetHost.replug`, waiting on the simulated clock)."""
    from odocal import commandline
    from odocal.agent import zsession as Z
    from odocal.simswarm import busfleet as BF
    from odocal.simswarm import transport

    parser = commandline.command_parser(
        "faults_support.py", "odocal-sim run with a fault driver", default_level="info"
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = BF.add_run_arguments(sub.add_parser("unplug-sim"))
    p.add_argument("--robot", required=True)
    p.add_argument("--at-runs", default="2")
    p.add_argument("--after-s", type=float, default=1.0)
    p.add_argument("--for-s", type=float, default=5.0)
    args = parser.parse_args(argv)
    import logging

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s: %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = Z.open_session(Z.config_from_args(args))
    fleet = BF.BusFleet(
        session,
        args.scenario,
        fleet=args.fleet,
        loss=args.loss,
        flip=args.flip,
        fault_seed=args.fault_seed,
        robots=args.robots.split(",") if args.robots else None,
        publish_truth=not args.no_truth,
    ).start()
    at_runs = sorted(int(x) for x in args.at_runs.split(","))

    def drive() -> None:
        host, agent = fleet.host, fleet.agents[args.robot]
        sim = host.fleet
        seen: list[str] = []
        with host.cond:
            for n in at_runs:
                while len(seen) < n and not stop.is_set():
                    host.cond.wait_for(
                        lambda: stop.is_set() or agent.current_run_id not in ("", *seen), 5.0
                    )
                    rid = agent.current_run_id
                    if rid and rid not in seen:
                        seen.append(rid)
                if stop.is_set():
                    return
                t0 = sim.t
                host.cond.wait_for(lambda t0=t0: stop.is_set() or sim.t >= t0 + args.after_s)
                host.unplug(args.robot)
                print(f"fault: unplugged {args.robot} during {seen[-1]} at t={sim.t:.2f}",
                      flush=True)  # fmt: skip
                t1 = sim.t
                host.cond.wait_for(lambda t1=t1: stop.is_set() or sim.t >= t1 + args.for_s)
                host.replug(args.robot)
                print(f"fault: replugged {args.robot} at t={sim.t:.2f}", flush=True)

    driver = threading.Thread(target=drive, daemon=True, name="fault-driver")
    driver.start()
    try:
        fleet.wait_ready(60)
        print(f"odocal-sim: {len(fleet.agents)} robots (fault driver on {args.robot})", flush=True)
        stop.wait()
    finally:
        stop.set()
        with fleet.host.cond:
            fleet.host.cond.notify_all()
        fleet.close()
        Z.close_session(session)
        transport.forget_hosts()
    return 0


def run_cases(
    names: list[str], workdir: Path, campaign: list[str] | None = None, log=print
) -> list[tuple[str, Outcome]]:
    """Run the named cases one after the other (for the table); a case that cannot finish
    becomes a row saying why."""
    results = []
    for name in names:
        t = time.monotonic()
        try:
            out = run_case(name, workdir / name, campaign)
        except CaseFailed as exc:
            out = Outcome(name, "", 0, details=[f"case failed: {exc}"[:2000]])
            out.wall_s = round(time.monotonic() - t, 1)
        log(f"{name}: {json.dumps(out.row())[:600]}")
        results.append((name, out))
    return results


if __name__ == "__main__":
    raise SystemExit(main())
