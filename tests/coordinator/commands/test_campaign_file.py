"""The campaign file: TOML a lab keeps, validated by one msgspec Struct, under the command line."""

from __future__ import annotations

import tomllib
from pathlib import Path

import msgspec
import pytest

from odocal.coordinator.cli import build_parser, main
from odocal.coordinator.commands import campaign_file as CF

LAB = """\
fleet = "lab"
robots = ["r01", "r02", "r03"]
linear-runs = 4
speed = 60
hands-off = false
tracks = {circuit = 2, square = 1, strip = 1}
fleet-spread = {radius = 0.05, half-wheelbase = 0.2}
place-s = 25.0
connect = ["tcp/10.0.0.2:7447"]
out-dir = "lab-out"
"""


def _args(argv: list[str]):
    args = build_parser().parse_args(argv)
    return CF.resolve(args, lambda d: build_parser(d).parse_args(argv), counts=args.cmd == "plan")


def test_the_file_sets_the_options_and_the_command_line_wins(tmp_path: Path) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text(LAB)
    args = _args(["run-fleet", "--campaign", str(lab), "--speed", "50", "-e", "tcp/h:1"])
    assert (args.fleet, args.robots, args.linear_runs, args.speed) == ("lab", "r01,r02,r03", 4, 50)
    assert args.tracks == "circuit=2,square=1,strip=1" and args.out == "lab-out"
    assert args.fleet_spread == "radius=0.05,half_wheelbase=0.2" and args.place_s == 25.0
    assert args.connect == ["tcp/h:1"]  # replaced, not appended to the file's
    assert args.umbmark_runs == 5  # not in the file: the default
    assert _args(["run-fleet", "--campaign", str(lab)]).connect == ["tcp/10.0.0.2:7447"]
    # a flag equal to its default still wins over the file
    assert _args(["run-fleet", "--campaign", str(lab), "--speed", "70"]).speed == 70


def test_save_writes_every_effective_option_and_reads_back_the_same(tmp_path: Path) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text(LAB)
    saved = tmp_path / "saved.toml"
    args = _args(["plan", "--campaign", str(lab), "--umbmark-runs", "3"])
    CF.save(args, saved, "test")
    data = tomllib.loads(saved.read_text())
    assert data["umbmark-runs"] == 3 and data["speed"] == 60 and data["rerun"] == "save"
    assert data["tracks"] == {"circuit": 2, "square": 1, "strip": 1}
    again = _args(["plan", "--campaign", str(saved)])
    assert CF.from_options(again) == CF.from_options(args)
    assert msgspec.convert(data, CF.CampaignFile) == CF.from_options(args)


@pytest.mark.parametrize(
    "text, message",
    [
        ("speed = 5\n", "speed: Expected `int` >= 10"),
        ('speed = "fast"\n', "speed: Expected `int`, got `str`"),
        ("speeed = 70\n", "unknown field `speeed`"),
        ("tracks = {circle = 2}\n", "tracks: Object contains unknown field `circle`"),
        ("tracks = {square = 0}\n", "tracks.square: Expected `int` >= 1"),
        ('robots = ["r01", "much-too-long"]\n', "robots[1]: Expected `str` of length <= 8"),
        ("speed = \n", "not TOML"),
    ],
)
def test_a_bad_file_is_one_line_naming_the_key(tmp_path: Path, capsys, text, message) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text(text)
    assert main(["plan", "--robots", "2", "--campaign", str(lab)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"odocal-coordinator plan: {lab}: ") and message in err, err
    assert err.count("\n") == 1


def test_the_same_bounds_check_the_command_line(capsys) -> None:
    assert main(["plan", "--robots", "2", "--umbmark-laps", "11"]) == 2
    assert "--umbmark-laps: Expected `int` <= 10" in capsys.readouterr().err


def test_a_count_of_robots_is_for_plan_only(tmp_path: Path, capsys) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text("robots = 12\n")
    assert _args(["plan", "--campaign", str(lab)]).robots == "12"
    assert main(["run-fleet", "--campaign", str(lab)]) == 2
    assert "robots: 12 is a count, for plan" in capsys.readouterr().err
