"""``odocal-sim``'s scenario handling: packaged names everywhere a scenario is taken, a listing,
and one-line refusals of what the simulator cannot run (before any port or session opens)."""

from __future__ import annotations

import pytest

from odocal.simswarm.cli import main
from odocal.simswarm.scenario_files import example_scenarios


def test_scenarios_lists_the_packaged_ones_and_names_their_files(capsys) -> None:
    assert main(["scenarios"]) == 0
    listed = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert set(listed) == set(example_scenarios()) >= {"default", "seed-fleet", "reference"}
    assert "5 robots" in listed["seed-fleet"] and "no robots" in listed["reference"]
    assert main(["scenarios", "seed-fleet"]) == 0
    assert capsys.readouterr().out.strip() == str(example_scenarios()["seed-fleet"])


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["run", "--scenario", "reference"], "no robot to simulate"),
        (["pty", "--scenario", "no-such-name"], "unknown scenario 'no-such-name'"),
        (["demo", "--scenario", "missing.toml"], "scenario file 'missing.toml' not found"),
        (["pty"], "give --scenario NAME|FILE"),
        (["demo", "--scenario", "default"], "no robot 'A'"),
    ],
)
def test_what_the_simulator_cannot_run_is_a_one_line_refusal(tmp_path, capsys, argv, says):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_an_empty_fleet_file_is_refused_naming_the_field(tmp_path, capsys) -> None:
    path = tmp_path / "lab.toml"
    path.write_text("seed = 1\ngenerate = 0\n")
    assert main(["run", "--scenario", str(path)]) == 2
    assert "`$.generate`" in capsys.readouterr().err
