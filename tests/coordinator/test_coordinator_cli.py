"""odocal-coordinator's store-side subcommands on a real SQLite file."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from odocal.coordinator.cli import main
from odocal.coordinator.store import Store
from odocal.schemas import bus
from odocal.schemas.params import Provenance, datasheet


@pytest.fixture
def store_path(tmp_path):
    path = tmp_path / "odocal.sqlite"
    with Store(path) as s:
        s.create_campaign("c-1", "default", {})
        s.add_robot("c-1", "A", nominal=datasheet())
        s.plan_run("c-1.A.baseline.linear.ccw.00", "c-1", "A", "baseline", "linear", "ccw", 0)
        s.start_run("c-1.A.baseline.linear.ccw.00", 0)
        res = bus.RunResult(
            robot_id="A",
            fleet="default",
            run_id="c-1.A.baseline.linear.ccw.00",
            serial_run_id=1,
            procedure="linear",
            direction="ccw",
            laps=1,
            speed_mm_s=70,
            size_mm=500,
            status="completed",
            distance_mm=492.3,
            params=datasheet(),
        )
        s.complete_run(res.run_id, bus.encode(res))
        s.record_baseline_params("default", "A", datasheet())
        p = datasheet().with_dimensions(
            16.21,
            16.27,
            42.95,
            version=0,
            provenance=Provenance(source="calibration", estimator="joint"),
        )
        s.approve_params("default", "A", p, "c-1")
    return str(path)


def test_status_and_export(store_path, capsys, tmp_path):
    assert main(["status", "--store", store_path]) == 0
    out = capsys.readouterr().out
    assert "c-1" in out and "A" in out and "1 runs completed" in out
    assert (
        main(
            [
                "export",
                "c-1",
                "--store",
                store_path,
                "--format",
                "json",
                "-o",
                str(tmp_path / "r.json"),
            ]
        )
        == 0
    )
    rows = json.loads((tmp_path / "r.json").read_text())
    assert rows[0]["distance_mm"] == pytest.approx(492.3) and rows[0]["status"] == "completed"


def test_params_show_history_export_rollback(store_path, capsys, tmp_path):
    assert main(["params", "show", "A", "--store", store_path]) == 0
    assert json.loads(capsys.readouterr().out)["params"]["half_wheelbase_mm"] == 42.95
    assert main(["params", "history", "A", "--store", store_path]) == 0
    hist = capsys.readouterr().out.splitlines()
    assert hist[0].startswith("v0") and "calibration/joint" in hist[1]
    assert (
        main(
            [
                "params",
                "export",
                "--all",
                "--format",
                "ros2",
                "--store",
                store_path,
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert "wheel_separation_multiplier" in (tmp_path / "A.yaml").read_text()
    code = main(
        [
            "params",
            "rollback",
            "A",
            "--store",
            store_path,
            "--connect",
            "tcp/127.0.0.1:1",
            "--listen",
            "tcp/127.0.0.1:0",
        ]
    )
    assert code == 0
    with Store(store_path) as s:
        latest = s.latest_params("default", "A")
    assert latest.version == 2 and latest.dimensions() == datasheet().dimensions()
    assert latest.provenance.source == "rollback"


def test_missing_store_and_campaign_are_clear_errors(tmp_path, store_path, capsys):
    assert main(["status", "--store", str(tmp_path / "nope.sqlite")]) == 2
    assert "no store here" in capsys.readouterr().err
    assert main(["report", "c-9", "--store", store_path]) == 2


def test_tracks_are_printable_svg(tmp_path, capsys):
    assert main(["tracks", str(tmp_path), "--arc-radius", "200"]) == 0
    for name in ("circuit", "strip", "square"):
        root = ET.parse(tmp_path / f"{name}.svg").getroot()
        assert root.get("width").endswith("mm") and root.get("height").endswith("mm")
