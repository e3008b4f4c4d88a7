"""``run-fleet --sim 3 --adaptive`` stopped by Ctrl-C once a robot is in its post phase, then
``--resume``: the completed runs are kept and replayed (each once, unchanged), the planned
leftovers skipped, the parameters applied once, and every robot calibrated with its
improvement proven (issue 21: the adaptive walk's resume).

A real ``run-fleet`` process over a real Zenoh loopback and SQLite store; a bystander on the
bus watches ``campaign/<cid>/progress`` and sends SIGINT when a robot reaches ``post`` (as
``test_clean_stop.py`` does).
"""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys

import pytest
from tests_support import free_port, progress_watcher, wait_for

from odocal.schemas import bus

TARGETS = "radius=0.006,half_wheelbase=0.04"


def _cmd(out, *extra: str) -> list[str]:
    return [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--quiet",
            "--out", str(out), "--rerun", "off", "--fleet", "e2e", "--sim", "3", "--adaptive",
            "--target-se", TARGETS, "--telemetry-ms", "0", *extra]  # fmt: skip


def _runs(db) -> dict[str, tuple[str, str, bytes | None]]:
    with sqlite3.connect(db) as c:
        rows = c.execute("SELECT run_id, robot_id, status, result FROM runs").fetchall()
    return {r: (rid, s, res) for r, rid, s, res in rows}


def _unfinished_s(runs: dict, rid: str) -> float:
    """Robot seconds of ``rid``'s runs that did not complete but were driven (the run the stop
    interrupted): results.json's robot time counts them, the adaptive record's driving not."""
    ms = 0
    for owner, status, payload in runs.values():
        if owner == rid and status != "completed" and payload:
            r = bus.decode(payload, bus.RunResult)
            ms += r.t_end_ms - r.t_start_ms if r.t_start_ms >= 0 and r.t_end_ms >= 0 else 0
    return ms / 1000.0


def _stop_in_post(out) -> tuple[subprocess.CompletedProcess, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with progress_watcher(endpoint) as progress:
        proc = subprocess.Popen(
            _cmd(out, "--listen", endpoint), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        try:
            seen = wait_for(progress, lambda p: "post" in p.robots.values(), timeout=240)
            proc.send_signal(signal.SIGINT)
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), seen.campaign_id


@pytest.mark.timeout(420)
def test_a_stopped_adaptive_campaign_resumes_from_its_completed_runs(tmp_path) -> None:
    out = tmp_path / "out"
    stopped, cid = _stop_in_post(out)
    assert stopped.returncode == 130, stopped.stdout + stopped.stderr
    assert "Traceback" not in stopped.stderr, stopped.stderr
    store = out / "odocal.sqlite"
    assert f"--resume {cid}" in stopped.stderr
    before = {k: v for k, v in _runs(store).items() if v[1] == "completed"}
    assert before and "failed" not in {s for _, s, _ in _runs(store).values()}
    with sqlite3.connect(store) as c:
        applied_before = c.execute("SELECT COUNT(*) FROM params WHERE campaign_id = ?", (cid,))
        applied_before = applied_before.fetchone()[0]
    assert applied_before >= 1, "no robot had its parameters applied before the stop"

    resumed = subprocess.run(_cmd(out, "--resume", cid, "--store", str(store)),
                             capture_output=True, text=True, timeout=300)  # fmt: skip
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    after = _runs(store)
    for run_id, (rid, _, payload) in before.items():
        assert after[run_id] == (rid, "completed", payload), f"{run_id} was redone or changed"
    assert {s for _, s, _ in after.values()} <= {"completed", "aborted", "skipped"}

    results = json.loads((out / "results.json").read_text())
    assert len(results["robots"]) == 3
    for rid, r in results["robots"].items():
        assert r["status"] == "calibrated" and r["reason"] == "", (rid, r["reason"])
        a = r["adaptive"]
        assert a["improvement"]["decision"] == "improved", (rid, a["improvement"])
        mine = sorted(k for k, v in before.items() if v[0] == rid)
        replayed = sorted(e["run_id"] for e in a["runs"] if e.get("resumed"))
        assert replayed == mine, rid  # every completed run replayed, once
        # ... and still says why it was chosen (the record from before the stop)
        assert all(e["why"] in ("opening", "design", "sequential test") for e in a["runs"])
        assert all("expected_gain" in e for e in a["runs"] if e["why"] == "design")
        completed = [k for k, v in after.items() if v[0] == rid and v[1] == "completed"]
        assert len(a["runs"]) == len(completed) == r["runs"]["completed"]
        driven = a["driving_s"]["total"] + _unfinished_s(after, rid)
        assert driven == pytest.approx(r["robot_time_s"], abs=0.5), (rid, a["driving_s"])
        assert a["stop"] == "targets met" and a["targets_met"], (rid, a["stop"])
    with sqlite3.connect(store) as c:
        versions = c.execute(
            "SELECT robot_id, COUNT(*) FROM params WHERE campaign_id = ? GROUP BY robot_id",
            (cid,),
        ).fetchall()
    assert dict(versions) == {rid: 1 for rid in results["robots"]}, versions
