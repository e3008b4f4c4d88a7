"""``run-fleet --sim``'s scenario: N robots, a file, or a packaged name as the simulator takes
it, checked to be runnable before anything starts."""

from __future__ import annotations

import pytest

from odocal.coordinator.cli import main
from odocal.coordinator.sim_process import packaged_scenario, sim_scenario


def test_run_fleet_takes_a_packaged_name_as_the_simulator_does(tmp_path) -> None:
    """``run-fleet --sim seed-fleet``: the coordinator asks the simulator for the file."""
    path = sim_scenario("seed-fleet", tmp_path)
    assert path.name == "seed-fleet.toml" and path.is_file()
    assert sim_scenario("3", tmp_path).read_text().endswith("generate = 3\n")
    with pytest.raises(ValueError, match="--sim nope: unknown scenario 'nope'"):
        packaged_scenario("nope")


def test_a_scenario_without_robots_is_refused_before_anything_starts(tmp_path, capsys) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text("seed = 1\ngenerate = 0\n")
    with pytest.raises(ValueError, match=r"no robot to simulate.*`\$\.generate`"):
        sim_scenario(str(lab), tmp_path)
    out = tmp_path / "out"
    assert main(["run-fleet", "--sim", "reference", "--out-dir", str(out)]) == 2
    err = capsys.readouterr().err
    assert "reference.toml: no robot to simulate" in err and err.count("\n") == 1
