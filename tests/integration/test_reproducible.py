"""One scenario and seed, one result: two ``run-fleet --sim`` campaigns give the same numbers.

Each campaign is a fresh coordinator process with its simulated fleet (three robots, each with
its real agent on the bus) running the short protocol. The two run at the same time, so their
threads interleave differently and the robots' runs start at other simulated times in each;
every estimate, applied parameter, UMBmark measurement, linear error and statistical test in
results.json must still be identical, because every draw of a robot's run comes from that
robot's and that run's own streams (:mod:`odocal.simswarm.streams`). Only the fleet's name
(and wall-clock fields, which results.json does not carry) differ.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from tests_support import ROBOTS_AB, SHORT

SCENARIO = (
    "seed = 23\n"
    + ROBOTS_AB
    + """[[robot]]
id = "C"
wheel_radius_left_mm = 16.25
wheel_radius_right_mm = 16.25
half_wheelbase_mm = 42.87
"""
)

#: Per robot, everything results.json derives from the runs (its ``truth`` is the scenario's).
COMPARED = ("status", "estimates", "applied", "phases", "tests", "runs")


def _start(tmp_path, name: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim"]
    cmd += [str(tmp_path / "fleet.toml"), "--out", str(tmp_path / name), "--quiet"]
    cmd += ["--fleet", name, "--rerun", "off", *SHORT]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.timeout(400)
def test_two_campaigns_of_one_scenario_give_identical_results(tmp_path):
    (tmp_path / "fleet.toml").write_text(SCENARIO)
    procs = {name: _start(tmp_path, name) for name in ("first", "second")}
    results = {}
    for name, proc in procs.items():
        out, _ = proc.communicate(timeout=360)
        assert proc.returncode == 0, out
        results[name] = json.loads((tmp_path / name / "results.json").read_text())
    first, second = results["first"], results["second"]
    assert set(first["robots"]) == set(second["robots"]) == {"A", "B", "C"}
    for rid, r in first["robots"].items():
        assert r["status"] == "calibrated", (rid, r["reason"])
        squares = r["phases"]["baseline"]["umbmark"]
        assert len(squares["cw"]) == len(squares["ccw"]) == 2, rid  # measured: compared below
        for key in COMPARED:
            assert second["robots"][rid][key] == r[key], (rid, key)
    assert {k: v for k, v in first["fleet"].items() if k != "name"} == {
        k: v for k, v in second["fleet"].items() if k != "name"
    }
