"""``odocal-coordinator plan``: the lab's question answered, from options, a campaign file, a
simulated scenario or the robots on the bus."""

from __future__ import annotations

import json
import re
from pathlib import Path

from tests_support import free_port

from odocal.coordinator.cli import main
from odocal.coordinator.sim_process import SimFleetProcess, sim_scenario


def test_twelve_robots_two_circuits_one_square_one_strip(capsys) -> None:
    argv = ["plan", "--robots", "12", "--tracks", "circuit=2,square=1,strip=1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "plan: 12 robots at 70 mm/s, attended" in out
    assert "bottleneck: the square track, busy 100 %" in out
    assert "expected duration: 9 h" in out and "the person's own time: 5 h 30 min" in out
    assert len(re.findall(r"^r\d\d ", out, re.M)) == 12  # one line per robot
    assert main([*argv, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["bottleneck"] == "square" and len(doc["robots"]) == 12
    assert doc["person_s"] == 12 * (50 * 15.0 + 20 * 45.0)
    assert all(len(r["runs"]) == 50 for r in doc["robots"])


def test_hands_off_and_a_campaign_file(tmp_path: Path, capsys) -> None:
    lab = tmp_path / "lab.toml"
    assert main(["plan", "--robots", "6", "--hands-off", "--tracks", "station=2",
                 "--save-campaign", str(lab)]) == 0  # fmt: skip
    first = capsys.readouterr().out
    assert "hands-off" in first and "bottleneck: the station tracks" in first
    assert main(["plan", "--campaign", str(lab)]) == 0
    assert capsys.readouterr().out == first
    assert main(["plan", "--campaign", str(lab), "--tracks", "station=6"]) == 0
    assert "6 × " not in first and "station × 6" in capsys.readouterr().out


def test_the_robots_of_a_simulated_scenario(capsys) -> None:
    assert main(["plan", "--sim", "seed-fleet", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["robot"] for r in doc["robots"]] == ["A", "B", "C", "notyre", "wide"]


def test_the_robots_on_the_bus(tmp_path: Path, capsys) -> None:
    """A simulated fleet of three real agents on the bus; ``--expect 3`` ends the search."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    sim = SimFleetProcess(sim_scenario("3", tmp_path), "planfleet", endpoint, tmp_path / "sim.log")
    try:
        argv = ["plan", "--fleet", "planfleet", "--listen", endpoint, "--expect", "3",
                "--discovery-timeout", "60", "--json"]  # fmt: skip
        assert main(argv) == 0
    finally:
        sim.stop()
    doc = json.loads(capsys.readouterr().out)
    assert [r["robot"] for r in doc["robots"]] == ["r00", "r01", "r02"]


def test_nobody_on_the_bus_is_a_one_line_refusal(capsys) -> None:
    argv = ["plan", "--listen", f"tcp/127.0.0.1:{free_port()}", "--discovery-timeout", "0.5"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no robot of fleet 'default' on the bus within 0.5 s" in err
