"""An agent SIGKILLed mid-run: the run is recorded aborted and retried when the robot returns;
the other robot is not held up. Robots run in their own ``odocal-sim run --robots X``
processes (agent + simulated robot), so killing one is a robot and its agent vanishing."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from tests_support import SCENARIO_TWO, SHORT, free_port


def _rows(db, sql, args=()):
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as c:
            return c.execute(sql, args).fetchall()
    except sqlite3.Error:
        return []


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:  # poll the store on a short period, bounded
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("attempts", [[], ["--max-attempts", "1"]], ids=["default", "one"])
def test_agent_killed_mid_run_is_retried_and_others_carry_on(tmp_path, attempts):
    """With one attempt per run too: a run whose agent left the bus costs none (the link
    failed, not the robot), so A still completes every run once it is back."""
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO_TWO)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "out"
    db = out / "odocal.sqlite"
    coord = subprocess.Popen(
        [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--robots", "A,B"]
        + ["--fleet", "e2e", "--listen", endpoint, "--unattended", "--quiet", "--out", str(out)]
        + ["--discovery-timeout", "60", *SHORT, *attempts],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )

    def sim(robot: str) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "odocal.simswarm.cli", "run", str(scenario), "--robots", robot]
            + ["--fleet", "e2e", "--connect", endpoint],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    procs = {"A": sim("A"), "B": sim("B")}
    try:
        _wait(
            lambda: _rows(db, "SELECT run_id FROM runs WHERE robot_id='A' AND status='running'"),
            120,
            "a run of A in progress",
        )
        procs["A"].send_signal(signal.SIGKILL)
        procs["A"].wait(10)
        killed_at = time.time()
        # the run A was in when it died (or, had that one just completed, the next it was
        # sent): on the virtual clock a run can finish between the query above and the kill
        running = _wait(
            lambda: _rows(db, "SELECT run_id FROM runs WHERE robot_id='A' AND status='aborted'"),
            30,
            "the interrupted run recorded aborted",
        )[0][0]
        # B goes on while A is away
        b_before = len(_rows(db, "SELECT 1 FROM runs WHERE robot_id='B' AND status='completed'"))
        _wait(
            lambda: (
                len(_rows(db, "SELECT 1 FROM runs WHERE robot_id='B' AND status='completed'"))
                > b_before
            ),
            60,
            "robot B completing runs while A is gone",
        )
        procs["A"] = sim("A")
        rc = coord.wait(400)
        log = coord.stdout.read().decode()
        assert rc == 0, log
    finally:
        for p in [*procs.values(), coord]:
            if p.poll() is None:
                p.kill()
                p.wait()
    (attempts, status, reason) = _rows(
        db, "SELECT attempt, status, reason FROM runs WHERE run_id=?", (running,)
    )[0]
    assert status == "completed" and attempts >= 2
    b_done_while_a_away = _rows(
        db,
        "SELECT COUNT(*) FROM runs WHERE robot_id='B' AND status='completed' AND ended_at > ?",
        (killed_at,),
    )[0][0]
    assert b_done_while_a_away >= 1
    results = json.loads((out / "results.json").read_text())
    assert {r["status"] for r in results["robots"].values()} == {"calibrated"}
