"""``run-fleet --sim 3 --adaptive`` end to end over the bus: the design's runs, the estimate
applied, the improvement proven by the sequential test, results.json's record of it all."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys

import pytest

from odocal.coordinator.cli import main

PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")
#: the seed's fixed protocol drives each robot ≈ 1,972 s in the simulator (benchmarks/README)
FIXED_PROTOCOL_S = 1972.0


@pytest.mark.timeout(300)
def test_an_adaptive_campaign_calibrates_every_robot_and_proves_it(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim", "3",
           "--adaptive", "--target-se", "radius=0.006,half_wheelbase=0.04", "--out", str(out),
           "--quiet", "--fleet", "ad", "--telemetry-ms", "0"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=280, env=os.environ)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    results = json.loads((out / "results.json").read_text())
    assert len(results["robots"]) == 3
    for rid, r in results["robots"].items():
        assert r["status"] == "calibrated" and r["reason"] == "", (rid, r["reason"])
        a = r["adaptive"]
        assert a["improvement"]["decision"] == "improved", (rid, a["improvement"])
        assert a["stop"] == "targets met" and a["targets_met"]
        runs = a["runs"]
        assert [e["why"] for e in runs[:5]] == ["opening"] * 5
        assert all("expected_gain" in e and e["se_mm"] for e in runs if e["why"] == "design")
        post = [e for e in runs if e["phase"] == "post"]
        assert post and all(e["why"] == "sequential test" for e in post)
        assert len(runs) == r["runs"]["completed"] and r["runs"]["failed"] == 0
        # every run driven is recorded, with the robot clock's seconds
        assert a["driving_s"]["total"] == pytest.approx(r["robot_time_s"], abs=0.5)
        assert a["driving_s"]["total"] < 0.4 * FIXED_PROTOCOL_S
        joint = r["estimates"]["joint"]
        for p in PARAMS:
            assert joint[p]["se"] >= joint["info"][f"se_statistical_{p}"]
            err = r["applied"][p] - r["truth"][p]
            assert abs(err) <= 4 * joint[p]["se"] + 1e-3, (rid, p, err)
        assert r["applied"]["estimator"] == "joint"
    report = (out / "report.md").read_text()
    assert "## Adaptive campaign" in report and (out / "fig_adaptive_se.png").exists()
    with sqlite3.connect(out / "odocal.sqlite") as db:
        states = {s for (s,) in db.execute("SELECT DISTINCT status FROM runs")}
    assert states == {"completed"}


def test_adaptive_is_refused_with_hands_off(tmp_path, capsys):
    code = main(["run-fleet", "--adaptive", "--hands-off", "--out", str(tmp_path), "--quiet"])
    assert code != 0
    assert "does not combine with --hands-off" in capsys.readouterr().err
