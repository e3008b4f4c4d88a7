"""After a stop and a resume, ``fleet.rrd`` holds every run; ``report --rerun save`` rebuilds it
from the store alone (issue 18).

A real ``run-fleet --sim --rerun save`` is stopped with SIGINT once a few runs are done, then
resumed: the resumed campaign's recording (read back from the ``.rrd``; ``--rerun-full-rate``)
draws the runs completed before the stop as well as after, each with every telemetry sample the
store kept.
Then ``report CAMPAIGN --rerun save`` writes a second recording from the store, which draws
every completed run exactly as the live one did.
"""

from __future__ import annotations

import os
import queue
import signal
import sqlite3
import subprocess
import sys

import pytest
import rerun as rr
from tests_support import SCENARIO_TWO, SHORT, free_port, wait_for

from odocal.agent import zsession
from odocal.coordinator.recording.run_data import unpack
from odocal.schemas import bus
from odocal.schemas.keys import Keys

RUNS = 2 * (4 + 4 + 6 + 4 + 4)  # SHORT, two robots, post-calibration included
ENV = {**os.environ, "RERUN_STRICT": "1"}  # bad archetype input fails the run


def _coordinator(*args: str) -> list[str]:
    return [sys.executable, "-m", "odocal.coordinator.cli", *args]


def _stop_midway(tmp_path, scenario) -> str:
    """Start the campaign, SIGINT it once 6 runs are done; the campaign id."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    progress: queue.Queue = queue.Queue()
    watcher = zsession.open_session(zsession.make_config(connect=[endpoint], listen=[]))
    sub = watcher.declare_subscriber(
        Keys("e2e").all_progress(),
        lambda s: progress.put(bus.decode(s.payload.to_bytes(), bus.CampaignProgress)),
    )
    cmd = _coordinator("run-fleet", "--quiet", "--out", str(tmp_path / "out"), "--fleet", "e2e",
                       "--sim", str(scenario), "--listen", endpoint, "--rerun-full-rate",
                       *SHORT)  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        seen = wait_for(progress, lambda p: p.runs_done >= 6, timeout=120)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        sub.undeclare()
        zsession.close_session(watcher)
    assert proc.returncode == 130, out + err
    return seen.campaign_id


def _drawn(path) -> dict[str, int]:
    """Run id -> odometry samples drawn (the run's last strip), for every run in the recording
    at ``path``."""
    store = rr.chunk.RrdReader(path).store()
    drawn = {}
    for p in store.schema().entity_paths():
        parts = p.strip("/").split("/")  # fleet/<robot>/runs/<run id>
        if len(parts) == 4 and parts[0] == "fleet" and parts[2] == "runs":
            chunks = [c for c in store.stream().filter(content=p).to_chunks() if not c.is_static]
            strip = chunks[0].to_record_batch().column("LineStrips2D:strips")[0].as_py()[-1]
            drawn[parts[3]] = len(strip)
    return drawn


@pytest.mark.timeout(400)
def test_a_resumed_campaigns_recording_holds_every_run_and_report_rebuilds_it(tmp_path) -> None:
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO_TWO)
    cid = _stop_midway(tmp_path, scenario)
    db = tmp_path / "out" / "odocal.sqlite"
    with sqlite3.connect(db) as c:
        before = {r for (r,) in c.execute("SELECT run_id FROM runs WHERE status='completed'")}
        kept = dict(c.execute("SELECT run_id, body FROM telemetry"))
    assert len(before) >= 6
    assert before <= set(kept)  # a clean stop keeps the samples of every run that completed

    resume = _coordinator("run-fleet", "--quiet", "--out", str(tmp_path / "out"), "--resume",
                          cid, "--store", str(db), "--sim", str(scenario),
                          "--rerun-full-rate")  # fmt: skip
    done = subprocess.run(resume, capture_output=True, text=True, timeout=300, env=ENV)
    assert done.returncode == 0, done.stdout + done.stderr
    with sqlite3.connect(db) as c:
        completed = {r for (r,) in c.execute("SELECT run_id FROM runs WHERE status='completed'")}
        kept = dict(c.execute("SELECT run_id, body FROM telemetry"))
    assert len(completed) == RUNS and completed <= set(kept)
    samples = {rid: unpack(kept[rid]).n for rid in completed}
    live = _drawn(tmp_path / "out" / "fleet.rrd")
    assert set(live) == completed  # the runs before the stop are drawn too
    assert all(live[rid] == samples[rid] for rid in completed)
    size = sum(len(kept[r]) for r in completed) / sum(samples.values())
    print(f"stored telemetry: {size:.1f} bytes per sample over {sum(samples.values())} samples")
    assert size < 40

    report = subprocess.run(
        _coordinator("report", cid, "--store", str(db), "--out", str(tmp_path / "again"),
                     "--rerun", "save", "--rerun-full-rate"),  # fmt: skip
        capture_output=True, text=True, timeout=120, env=ENV,
    )  # fmt: skip
    assert report.returncode == 0, report.stdout + report.stderr
    assert f"rerun: {RUNS} completed runs drawn" in report.stdout
    assert _drawn(tmp_path / "again" / "fleet.rrd") == live
    store = rr.chunk.RrdReader(tmp_path / "again" / "fleet.rrd").store()
    paths = set(store.schema().entity_paths())
    assert {"/results/dimensions", "/fleet/A/pose", "/fleet/B/pose"} <= paths
