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
from odocal.schemas import serial_protocol as sp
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


def _runs_of(fleet: Fleet, robot: str, procedures: tuple[int, ...]) -> list[list]:
    """``robot``'s messages in its first runs, driven alone from a fresh fleet (run ids equal
    whatever the robot's index in ``fleet``)."""
    i = fleet.robot(robot)
    return [
        fleet.run_procedure([robot], procedure=p, run_id=10 * (k + 1) - i)[i]
        for k, p in enumerate(procedures)
    ]


def test_a_robot_runs_the_same_in_its_shard_as_in_the_whole_fleet():
    """Every draw is keyed by the robot's place in the scenario (not in its shard): sharding
    is a performance choice only, the results do not change with it."""
    sc = S.parse_scenario(SCENARIO)
    procedures = (sp.Procedure.LINEAR, sp.Procedure.UMBMARK)
    for robot, shard in (("r04", "2/3"), ("r06", "1/2")):
        whole = _runs_of(Fleet(sc), robot, procedures)
        part_fleet = Fleet(sc, robots=shard_ids(Fleet(sc).ids, shard))
        assert part_fleet.robot(robot) != Fleet(sc).robot(robot)  # another index in its shard
        part = _runs_of(part_fleet, robot, procedures)
        assert [len(m) for m in part] == [len(m) for m in whole] and len(whole[0]) > 10
        assert part == whole
        results = [m for m in whole[1] if isinstance(m, sp.Result)]
        assert results and results[0].status == sp.RunStatus.OK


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


def test_run_fleet_shards_by_fleet_size_and_cores():
    from odocal.coordinator.sim_process import ROBOTS_PER_SHARD, default_shards

    assert default_shards(1, cores=8) == 1 and default_shards(ROBOTS_PER_SHARD - 1, cores=8) == 1
    assert default_shards(2 * ROBOTS_PER_SHARD, cores=8) == 2
    assert default_shards(1000, cores=2) == 2 and default_shards(1000, cores=1) == 1
    assert default_shards(100) >= 1
