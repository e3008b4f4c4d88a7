"""End to end: ``odocal-coordinator run-fleet --sim`` in a fresh process, through the real bus.

The coordinator starts the simulated fleet (one real agent per simulated robot behind the
simulator's serial URL) on loopback, runs a shortened campaign, and writes ``results.json``.
"""

from __future__ import annotations

import json
import os
import queue
import sqlite3
import subprocess
import sys

import numpy as np
import pytest
import rerun as rr
from tests_support import SCENARIO_TWO as SCENARIO
from tests_support import SHORT, free_port

from odocal.agent import zsession
from odocal.coordinator.recording.run_data import unpack
from odocal.schemas import bus
from odocal.schemas.keys import Keys

PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")


def run_fleet(tmp_path, *extra: str, timeout: float = 400) -> subprocess.CompletedProcess:
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO)
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim", str(scenario)]
    cmd += ["--out", str(tmp_path / "out"), "--quiet", "--fleet", "e2e", *SHORT, *extra]
    env = {**os.environ, "RERUN_STRICT": "1"}  # bad archetype input fails the run
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.timeout(450)
def test_run_fleet_sim_calibrates_every_robot(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    progress: queue.Queue = queue.Queue()
    acks: queue.Queue = queue.Queue()
    # a bystander watching campaign/<cid>/progress and the coordinator's answers to the
    # simulator's measurements (it dials the coordinator until it is up)
    watcher = zsession.open_session(zsession.make_config(connect=[endpoint], listen=[]))
    subs = [
        watcher.declare_subscriber(
            Keys("e2e").all_progress(),
            lambda s: progress.put(bus.decode(s.payload.to_bytes(), bus.CampaignProgress)),
        ),
        watcher.declare_subscriber(
            Keys("e2e").all_robots("measure_ack"),
            lambda s: acks.put(bus.decode(s.payload.to_bytes(), bus.MeasurementAck)),
        ),
    ]
    try:
        proc = run_fleet(tmp_path, "--listen", endpoint)
    finally:
        for sub in subs:
            sub.undeclare()
        zsession.close_session(watcher)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    seen = [progress.get_nowait() for _ in range(progress.qsize())]
    assert seen and seen[-1].state == "done", [m.state for m in seen[-3:]]
    assert seen[-1].runs_done == seen[-1].runs_total == 2 * (4 + 4 + 6 + 4 + 4)
    assert set(seen[-1].robots.values()) == {"calibrated"}
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["schema"] == "odocal.CampaignResults/1"
    assert set(results["robots"]) == {"A", "B"}
    for rid, r in results["robots"].items():
        assert r["status"] == "calibrated", (rid, r["reason"])
        joint = r["estimates"]["joint"]
        for p in PARAMS:
            err = r["applied"][p] - r["truth"][p]
            # applied = the joint estimate (to the µm the robot stores): within 3 standard errors
            assert abs(err) <= 3 * joint[p]["se"] + 1e-3, (rid, p, err, joint[p]["se"])
        base, post = r["phases"]["baseline"], r["phases"]["calibrated"]
        assert base["umbmark"]["e_max_syst_mm"] > 2 * post["umbmark"]["e_max_syst_mm"], rid
        lin_b = np.mean(np.abs(base["linear_error_mm"]))
        lin_a = np.mean(np.abs(post["linear_error_mm"]))
        assert lin_b > 2 * lin_a, (rid, lin_b, lin_a)
        assert r["applied"]["version"] >= 1
    report = (tmp_path / "out" / "report.md").read_text()
    assert "| A | calibrated" in report and (tmp_path / "out" / "fig5_umbmark.png").exists()

    _check_recording(tmp_path / "out")
    with sqlite3.connect(tmp_path / "out" / "odocal.sqlite") as c:
        measured = {r for (r,) in c.execute("SELECT run_id FROM measurements")}
    answers = [acks.get_nowait() for _ in range(acks.qsize())]
    assert len(measured) == 2 * (4 + 4)  # every UMBmark run, baseline and post
    assert measured <= {a.run_id for a in answers if a.status == "stored"}


def _check_recording(out):
    """The campaign's .rrd: every completed run drawn, its truth and its odometry (thinned, from
    its first to its last sample), its samples kept for a resume with about as many samples as
    its duration and telemetry period imply; the results entities."""
    store = rr.chunk.RrdReader(out / "fleet.rrd").store()
    paths = set(store.schema().entity_paths())
    with sqlite3.connect(out / "odocal.sqlite") as c:
        rows = c.execute("SELECT run_id, robot_id, result FROM runs WHERE status='completed'")
        runs = [(rid, robot, bus.decode(blob, bus.RunResult)) for rid, robot, blob in rows]
        kept = dict(c.execute("SELECT run_id, body FROM telemetry"))
    assert len(runs) == 2 * (4 + 4 + 6 + 4 + 4)
    for run_id, robot, res in runs:
        base = f"/fleet/{robot}/runs/{run_id}"
        assert base in paths, base
        chunks = [c for c in store.stream().filter(content=base).to_chunks() if not c.is_static]
        truth, odom = (np.array(s) for s in chunks[0].to_record_batch().column(
            "LineStrips2D:strips")[0].as_py())  # fmt: skip
        data = unpack(kept[run_id])
        expected = (res.t_end_ms - res.t_start_ms) / 100 + 1  # --telemetry-ms default 100
        assert 0.8 * expected <= data.n <= expected + 3, (run_id, data.n, expected)
        assert 2 <= len(odom) <= data.n and len(truth) >= 2
        # the drawn path runs from the first sample to the last (placed on the floor: rotated)
        drawn, moved = odom[-1] - odom[0], data.odom[-1, :2] - data.odom[0, :2]
        assert abs(np.hypot(*drawn) - np.hypot(*moved)) < 0.01, run_id
    for robot in ("A", "B"):
        assert f"/fleet/{robot}/pose" in paths
    for name in ("dimensions", "statistics", "linear/baseline", "umbmark/baseline/A/cw"):
        assert f"/results/{name}" in paths, name
