"""The coordinator SIGKILLed mid-campaign and resumed: completed runs are kept, exactly once."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from tests_support import SCENARIO_TWO, SHORT


def _completed(db) -> dict[str, bytes]:
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as c:
            rows = c.execute("SELECT run_id, result FROM runs WHERE status='completed'").fetchall()
    except sqlite3.Error:
        return {}
    return dict(rows)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_coordinator_killed_and_resumed(tmp_path):
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO_TWO)
    out = tmp_path / "out"
    base = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim", str(scenario)]
    base += ["--out", str(out), "--quiet", "--fleet", "e2e"]
    first = subprocess.Popen([*base, *SHORT], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    db = out / "odocal.sqlite"
    deadline = time.monotonic() + 300
    before: dict[str, bytes] = {}
    while time.monotonic() < deadline and len(before) < 8:  # poll the store, not the clock
        if first.poll() is not None:
            pytest.fail(f"coordinator ended early: {first.stdout.read().decode()}")
        before = _completed(db)
        time.sleep(0.2)
    assert len(before) >= 8
    first.send_signal(signal.SIGKILL)
    first.wait(30)
    before = _completed(db)  # whatever was committed up to the kill
    with sqlite3.connect(db) as c:
        (cid,) = c.execute("SELECT id FROM campaigns").fetchone()
    second = subprocess.run([*base, "--resume", cid], capture_output=True, text=True, timeout=400)
    assert second.returncode == 0, second.stdout + second.stderr
    after = _completed(db)
    for run_id, payload in before.items():
        assert after[run_id] == payload, f"{run_id} was redone or changed"
    results = json.loads((out / "results.json").read_text())
    assert all(r["status"] == "calibrated" for r in results["robots"].values())
    with sqlite3.connect(db) as c:
        total = c.execute("SELECT COUNT(*), COUNT(DISTINCT run_id) FROM runs").fetchone()
        statuses = {s for (s,) in c.execute("SELECT DISTINCT status FROM runs")}
    assert total[0] == total[1] and statuses == {"completed"}
