"""Ctrl-C and SIGTERM stop a campaign in order, and ``--resume`` finishes it (issue 18).

A real ``run-fleet --sim`` process; a bystander on the bus watches ``campaign/<cid>/progress``
and sends the signal once some runs are done. Then: exit 130 (143), no traceback, the exact
resume command, no robot or run marked failed, and the resumed campaign calibrates everyone.
"""

from __future__ import annotations

import os
import select
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from tests_support import SCENARIO_TWO, SHORT, free_port, progress_watcher, wait_for


def _cmd(tmp_path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--quiet",
            "--out", str(tmp_path / "out"), "--rerun", "off", "--fleet", "e2e", *extra]  # fmt: skip


def _stop_midway(tmp_path, sig: signal.Signals) -> tuple[subprocess.CompletedProcess, str]:
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO_TWO)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with progress_watcher(endpoint) as progress:
        proc = subprocess.Popen(
            _cmd(tmp_path, "--sim", str(scenario), "--listen", endpoint, *SHORT),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            seen = wait_for(progress, lambda p: p.runs_done >= 3, timeout=120)
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err), seen.campaign_id


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)], ids=str
)
def test_a_signal_stops_in_order_and_the_resume_finishes(tmp_path, sig) -> None:
    stopped, cid = _stop_midway(tmp_path, sig)
    assert stopped.returncode == 128 + sig, stopped.stdout + stopped.stderr
    assert "Traceback" not in stopped.stderr, stopped.stderr
    store = tmp_path / "out" / "odocal.sqlite"
    hint = f"odocal-coordinator run-fleet --resume {cid} --store {store}"
    assert hint in stopped.stderr
    with sqlite3.connect(store) as db:
        robots = dict(db.execute("SELECT robot_id, status FROM robots"))
        runs = dict(db.execute("SELECT status, count(*) FROM runs GROUP BY status"))
    assert "failed" not in robots.values() and "failed" not in runs, (robots, runs)
    assert runs.get("completed", 0) >= 3

    again = _cmd(
        tmp_path, "--resume", cid, "--store", str(store), "--sim", str(tmp_path / "fleet.toml")
    )
    resumed = subprocess.run(again, capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "2/2 robots calibrated" in resumed.stdout


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.timeout(180)
def test_a_sigkilled_coordinator_leaves_no_simulator_behind(tmp_path) -> None:
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO_TWO)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with progress_watcher(endpoint) as progress:
        cmd = _cmd(tmp_path, "--sim", str(scenario), "--listen", endpoint, *SHORT)
        proc = subprocess.Popen(cmd)
        try:
            wait_for(progress, lambda p: p.runs_done >= 1, timeout=120)
            sims = _children(proc.pid)
            assert sims, "no simulator child found"
            exits = [os.pidfd_open(pid) for pid in sims]  # readable once the process has ended
            proc.kill()
            proc.wait(10)
            for pid, fd in zip(sims, exits, strict=True):
                ready, _, _ = select.select([fd], [], [], 15.0)
                os.close(fd)
                assert ready, f"simulator {pid} still running 15 s after its coordinator died"
        finally:
            if proc.poll() is None:
                proc.kill()
