"""odocal-coordinator's store-side subcommands on a real SQLite file; exports that paste (read
back with a real YAML reader, JSON, the C compiler's preprocessor rules in test_export)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest
import yaml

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
        q = datasheet().with_dimensions(15.98, 16.05, 42.6, version=0, provenance=p.provenance)
        s.approve_params("default", "B", q, "c-1")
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
                "--out-dir",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert "wheel_separation_multiplier" in (tmp_path / "A.yaml").read_text()
    assert (tmp_path / "B.yaml").exists()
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
    assert main(["tracks", "--out-dir", str(tmp_path), "--arc-radius", "200"]) == 0
    for name in ("circuit", "strip", "square"):
        root = ET.parse(tmp_path / f"{name}.svg").getroot()
        assert root.get("width").endswith("mm") and root.get("height").endswith("mm")


def _export(store_path: str, capsys, *args: str) -> str:
    assert main(["params", "export", *args, "--store", store_path]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("fmt", ["ros2", "duckietown"])
def test_params_export_all_to_stdout_is_one_yaml_stream(store_path, capsys, fmt):
    docs = list(yaml.safe_load_all(_export(store_path, capsys, "--all", "--format", fmt)))
    assert len(docs) == 2, "a YAML reader must see both robots"
    if fmt == "ros2":
        sep = [d["diff_drive_controller"]["ros__parameters"] for d in docs]
        assert [v["wheel_separation_multiplier"] * 42.7 for v in sep] == pytest.approx(
            [42.95, 42.6], abs=1e-5
        )


def test_params_export_all_as_json_is_one_value_or_json_lines(store_path, capsys):
    many = json.loads(_export(store_path, capsys, "--all", "--format", "json"))
    assert [b["robot"] for b in many] == ["A", "B"]
    lines = _export(store_path, capsys, "--all", "--jsonl").splitlines()
    assert [json.loads(ln)["robot"] for ln in lines] == ["A", "B"]
    one = json.loads(_export(store_path, capsys, "B"))
    assert one["robot"] == "B" and one["params"]["half_wheelbase_mm"] == 42.6


def test_params_export_all_as_one_c_header_and_a_named_controller(store_path, capsys, tmp_path):
    header = _export(store_path, capsys, "--all", "--format", "arduino")
    assert header.count("#ifndef ") == 1
    assert "#define ODOCAL_A_HALF_WHEELBASE_MM 42.9500f" in header
    assert "#define ODOCAL_B_HALF_WHEELBASE_MM 42.6000f" in header
    out = tmp_path / "a.yaml"
    args = ["A", "--format", "ros2", "--controller", "/r1/diff_cont", "-o", str(out)]
    assert _export(store_path, capsys, *args) == ""
    (doc,) = yaml.safe_load_all(out.read_text())
    assert list(doc) == ["/r1/diff_cont"]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["A", "--format", "json", "--controller", "x"], "--controller is for --format ros2"),
        (["A", "--format", "ros2", "--jsonl"], "--jsonl is for --format json"),
        (["A", "--format", "ros2", "--controller", "no good"], "controller name"),
        (["A", "--all"], "name a ROBOT or pass --all"),
        ([], "name a ROBOT or pass --all"),
        (["Z"], "no parameters stored for Z"),
    ],
)
def test_params_export_refusals_are_one_line(store_path, capsys, args, says):
    assert main(["params", "export", *args, "--store", store_path]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1, err


def test_the_old_output_spellings_still_work_unlisted(store_path, capsys, tmp_path):
    """``--out`` (now ``--out-dir``) and the positional tracks directory: scripts keep working,
    the help lists one spelling."""
    assert main(["params", "export", "A", "--out", str(tmp_path), "--store", store_path]) == 0
    assert (tmp_path / "A.json").exists()
    assert main(["tracks", str(tmp_path / "t")]) == 0
    assert (tmp_path / "t" / "circuit.svg").exists()
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["params", "export", "--help"])
    usage = capsys.readouterr().out
    assert "--out-dir DIR" in usage and "--out " not in usage and "--out," not in usage
