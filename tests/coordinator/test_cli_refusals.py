"""Clear refusals that write nothing: a file that is not a store, an unknown campaign, a
measurement out of bounds or for a run that is not that robot's UMBmark run (issue 18)."""

from __future__ import annotations

import sqlite3

import pytest

from odocal.coordinator.cli import main
from odocal.coordinator.store import Store


@pytest.fixture
def foreign_db(tmp_path):
    path = tmp_path / "inventory.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE parts (name TEXT, count INTEGER)")
        db.execute("INSERT INTO parts VALUES ('wheel', 4)")
    return path


@pytest.mark.parametrize("command", [["status"], ["report", "c-1"], ["export", "c-1"]])
@pytest.mark.parametrize("kind", ["foreign", "empty"])
def test_a_file_that_is_not_an_odocal_store_is_refused_untouched(
    tmp_path, foreign_db, capsys, command, kind
) -> None:
    path = foreign_db if kind == "foreign" else tmp_path / "empty.sqlite"
    if kind == "empty":
        path.write_bytes(b"")
    before = path.read_bytes()
    assert main([*command, "--store", str(path)]) != 0
    assert "not an odocal store" in capsys.readouterr().err
    assert path.read_bytes() == before
    assert not path.with_name(path.name + "-wal").exists()


def test_an_unknown_campaign_is_an_error(tmp_path, capsys) -> None:
    path = tmp_path / "odocal.sqlite"
    Store(path).close()
    for command in (["export", "c-nope"], ["report", "c-nope"]):
        assert main([*command, "--store", str(path)]) == 2
        assert "no campaign 'c-nope'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("values", "says"),
    [
        (["--x", "1e9", "--y", "0", "--theta", "0"], "x_mm"),
        (["--x", "1", "--y", "nan", "--theta", "0"], "y_mm"),
        (["--x", "1", "--y", "2", "--theta", "400"], "theta_deg"),
    ],
)
def test_a_measurement_out_of_bounds_is_refused_before_anything_is_published(
    capsys, values, says
) -> None:
    run = "c-20261217-0001.A.baseline.umbmark.cw.01"
    assert main(["measure", "A", run, *values, "--connect", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert says in err and "nothing published" in err


def test_a_measurement_for_a_run_that_is_not_that_robots_umbmark_run_is_refused(capsys) -> None:
    for run in ("c-1.B.baseline.umbmark.cw.01", "c-1.A.baseline.linear.ccw.00", "whatever"):
        args = ["measure", "A", run, "--x", "1", "--y", "2", "--theta", "0.5"]
        assert main([*args, "--connect", "tcp/127.0.0.1:1"]) == 2
        assert "is not a UMBmark run of robot 'A'" in capsys.readouterr().err
