"""A simulated fleet split over processes: every robot in exactly one shard, with its true
dimensions from the whole scenario; ``run-fleet --sim-shards`` calibrates a fleet simulated by
two ``odocal-sim run --shard`` processes on one bus."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import serial

from odocal.schemas import scenario as S
from odocal.simswarm import transport
from odocal.simswarm.busfleet import sim_url
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.sim_url import parse_shard, shard_ids

SCENARIO = 'seed = 5\nfleet = "shards"\ngenerate = 7\n'


def test_every_robot_is_in_exactly_one_shard_with_its_own_truth():
    sc = S.parse_scenario(SCENARIO)
    whole = Fleet(sc)
    seen = []
    for k in (1, 2, 3):
        ids = shard_ids(whole.ids, f"{k}/3")
        part = Fleet(sc, robots=ids)
        assert part.ids == ids and part.n == len(ids)
        for t in part.truths:
            np.testing.assert_array_equal(
                t.dimensions(), whole.truths[whole.index[t.id]].dimensions()
            )
        seen += ids
    assert sorted(seen) == sorted(whole.ids)
    assert shard_ids(whole.ids, "") == whole.ids
    for bad in ("0/2", "3/2", "a/b", "2"):
        with pytest.raises(serial.SerialException):
            parse_shard(bad)


def test_a_shards_port_opens_only_its_robots(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    url = sim_url("r01", path, clock="virtual", shard="2/2")
    try:
        port = serial.serial_for_url(url, timeout=0.1)
        assert transport.host_for(url).fleet.ids == ["r01", "r03", "r05"]
        port.close()
        with pytest.raises(serial.SerialException, match="no such robot"):
            serial.serial_for_url(sim_url("r02", path, clock="virtual", shard="2/2"))
    finally:
        transport.forget_hosts()


@pytest.mark.timeout(300)
def test_run_fleet_calibrates_a_fleet_simulated_in_two_processes(tmp_path):
    scenario = tmp_path / "fleet.toml"
    scenario.write_text('seed = 3\nfleet = "shards"\ngenerate = 4\n')
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim", str(scenario),
           "--sim-shards", "2", "--out", str(tmp_path / "out"), "--quiet", "--fleet", "shards",
           "--rerun", "off", "--linear-runs", "2", "--umbmark-runs", "1", "--circuit-runs", "1",
           "--no-post"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=280)
    assert done.returncode == 0, done.stdout + done.stderr
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert {r["status"] for r in results["robots"].values()} == {"calibrated"}
    assert len(results["robots"]) == 4
    logs = [(tmp_path / "out" / f"sim-{k}.log").read_text() for k in (1, 2)]
    assert "2 robots on" in logs[0] and "r00 r02" in logs[0] and "r01 r03" in logs[1]
