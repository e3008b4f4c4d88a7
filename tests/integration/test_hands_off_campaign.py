"""``run-fleet --sim … --hands-off`` end to end: one placement per robot, the rest by itself.

The coordinator starts the simulated fleet in hands-off mode (every run on the station, each
robot placed once, the simulator's truth of each ``umbmark_target``), runs a shortened chain
and writes results.json; a second case tells the coordinator a wrong station (a longer
approach than printed), so the first UMBmark starts past the target, the robot loses it, and
a person places it for that run only.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from tests_support import ROBOTS_AB

#: 2 + 2 calibration circuits, 1 + 1 UMBmarks before and after, 2 post circuits, 1 lap.
HANDS_OFF_SHORT = ["--circuit-runs", "2", "--umbmark-runs", "1", "--linear-runs", "2",
                   "--umbmark-laps", "1"]  # fmt: skip
PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")
#: robot A of the two-robot tables alone
_ROBOT_A = "[[robot]]" + ROBOTS_AB.split("[[robot]]")[1]


def run_hands_off(tmp_path, scenario: str, *extra: str) -> dict:
    (tmp_path / "fleet.toml").write_text(scenario)
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--hands-off",
           "--sim", str(tmp_path / "fleet.toml"), "--out", str(tmp_path / "out"), "--quiet",
           "--fleet", "ho", "--telemetry-ms", "0", *HANDS_OFF_SHORT, *extra]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=os.environ)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((tmp_path / "out" / "results.json").read_text())


def _intervals(db, robot: str) -> tuple[float, float]:
    rows = db.execute(
        "SELECT MIN(started_at), MAX(ended_at) FROM runs WHERE robot_id=? AND status='completed'",
        (robot,),
    ).fetchone()
    return rows


@pytest.mark.timeout(300)
def test_hands_off_one_placement_per_robot_on_one_station(tmp_path):
    results = run_hands_off(tmp_path, 'seed = 11\nfleet = "ho"\n' + ROBOTS_AB, "--tracks",
                            "station=1")  # fmt: skip
    assert set(results["robots"]) == {"A", "B"}
    for rid, r in results["robots"].items():
        assert r["status"] == "calibrated", (rid, r["reason"])
        acts = r["operator_actions"]
        assert (acts["placements"], acts["measurements"], acts["total"]) == (1, 0, 1), acts
        assert acts["asked"][0]["run_id"].endswith(".calibration.circuit.ccw.00")
        # 2·2 circuits + 3 turn_arounds, 2 moves + 2 UMBmarks, again after, a move, 2 circuits
        assert r["runs"] == {"completed": 7 + 4 + 4 + 1 + 3, "failed": 0, "skipped": 0}
        assert r["robot_time_s"] > 200  # circuits ≈ 25 s, UMBmarks ≈ 60 s of robot clock each
        joint = r["estimates"]["joint"]
        for p in PARAMS:
            err = r["applied"][p] - r["truth"][p]
            assert abs(err) <= 3 * joint[p]["se"] + 1e-3, (rid, p, err, joint[p]["se"])
        base, post = (r["phases"][ph]["umbmark"] for ph in ("baseline", "calibrated"))
        for umb in (base, post):
            assert umb["source"] == "line_target"
            assert umb["pose_fix_runs"] == umb["epsilon_runs"] == 2
            # the end pose itself (one fix) is measured better than ε (both fixes, carried
            # back over the partial legs): notes/station.md, notes/line-target.md
            assert 0 < umb["pose_fix_error_mm"] < 3 and 0 < umb["pose_fix_error_deg"] < 1.0
            assert 0 < umb["epsilon_error_mm"] < 5 and 0 < umb["epsilon_error_deg"] < 1.5
        assert base["e_max_syst_mm"] > 3 * post["e_max_syst_mm"], rid
        assert len(r["phases"]["baseline"]["linear_error_mm"]) == 4  # calibration straights
        assert len(r["phases"]["calibrated"]["linear_error_mm"]) == 2
    # one station: a robot holds it from its placement to its end
    with sqlite3.connect(tmp_path / "out" / "odocal.sqlite") as db:
        (a0, a1), (b0, b1) = _intervals(db, "A"), _intervals(db, "B")
    assert a1 <= b0 or b1 <= a0, ((a0, a1), (b0, b1))
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Operator actions, robot time, UMBmark measurements" in report
    assert "| A | 1 | 0 | 0 | 1 |" in report


@pytest.mark.timeout(300)
def test_a_robot_that_loses_the_target_is_placed_again_for_that_run_only(tmp_path):
    one = 'seed = 5\nfleet = "ho"\n' + _ROBOT_A
    # the coordinator believes the approach is 1 m: its move to S overshoots the target
    results = run_hands_off(tmp_path, one, "--station-approach", "1000")
    r = results["robots"]["A"]
    assert r["status"] == "calibrated", r["reason"]
    acts = r["operator_actions"]
    assert (acts["placements"], acts["total"]) == (2, 2), acts
    lost = acts["asked"][1]
    assert lost["run_id"].endswith(".baseline.umbmark_target.cw.00"), lost
    assert "target_not_found" in lost["why"] or "pose fix failed" in lost["why"], lost
    base = r["phases"]["baseline"]["umbmark"]
    assert base["source"] == "line_target" and math.isfinite(base["pose_fix_error_mm"])
    with sqlite3.connect(tmp_path / "out" / "odocal.sqlite") as db:
        (attempt,) = db.execute(
            "SELECT attempt FROM runs WHERE run_id=?", (lost["run_id"],)
        ).fetchone()
    assert attempt == 2


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_resumed_hands_off_campaign_asks_one_placement_more(tmp_path):
    """SIGKILL mid-chain, ``--resume``: completed runs are kept, the transitions before the
    next measured run are skipped, and a person places the robot once more, for that run."""
    (tmp_path / "fleet.toml").write_text('seed = 5\nfleet = "ho"\n' + _ROBOT_A)
    out = tmp_path / "out"
    base = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--hands-off", "--sim",
            str(tmp_path / "fleet.toml"), "--out", str(out), "--quiet", "--fleet", "ho",
            "--telemetry-ms", "0"]  # fmt: skip
    first = subprocess.Popen([*base, *HANDS_OFF_SHORT], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT)  # fmt: skip
    db = out / "odocal.sqlite"
    deadline = time.monotonic() + 300
    done: dict[str, str] = {}
    while time.monotonic() < deadline and len(done) < 9:  # into the baseline UMBmarks
        if first.poll() is not None:
            pytest.fail(f"coordinator ended early: {first.stdout.read().decode()}")
        done = _completed(db)
        time.sleep(0.2)
    first.send_signal(signal.SIGKILL)
    first.wait(30)
    before = _completed(db)
    with sqlite3.connect(db) as c:
        (cid,) = c.execute("SELECT id FROM campaigns").fetchone()
    second = subprocess.run([*base, "--resume", cid], capture_output=True, text=True, timeout=400)
    assert second.returncode == 0, second.stdout + second.stderr
    after = _completed(db)
    assert all(after.get(k) == v for k, v in before.items())
    r = json.loads((out / "results.json").read_text())["robots"]["A"]
    assert r["status"] == "calibrated", r["reason"]
    asked = r["operator_actions"]["asked"]
    assert [a["why"].split(":")[0] for a in asked] == ["placement on the station", "resumed"]
    assert asked[1]["run_id"].split(".")[3] not in ("move", "turn_around")


def _completed(db) -> dict[str, bytes]:
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as c:
            rows = c.execute("SELECT run_id, result FROM runs WHERE status='completed'").fetchall()
    except sqlite3.Error:
        return {}
    return dict(rows)
