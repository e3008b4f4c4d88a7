"""Parameter exports parse in their own formats (a real YAML reader, JSON, the C compiler), carry
the calibration, and paste: several robots make one YAML stream, one JSON value, one header."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest
import yaml

from odocal.coordinator.results.export import (
    DEFAULT_CONTROLLER,
    FORMATS,
    export,
    export_all,
    macro_prefix,
)
from odocal.schemas.params import Provenance, datasheet

PROV = Provenance(source="calibration", estimator="joint", campaign="c-1")
P = datasheet().with_dimensions(16.21, 16.27, 42.95, version=2, provenance=PROV)
Q = datasheet().with_dimensions(15.98, 16.05, 42.60, version=3, provenance=PROV)
FLEET = [("A", P), ("r-07", Q)]


def _comments(text: str) -> str:
    return "\n".join(ln for ln in text.splitlines() if ln.lstrip().startswith(("#", "/*", "*")))


def test_json_round_trip_one_robot_an_array_for_all_and_json_lines():
    body = json.loads(export("A", P, "json"))
    assert body["robot"] == "A" and body["params"]["half_wheelbase_mm"] == 42.95
    assert body["params"]["provenance"]["estimator"] == "joint"
    many = json.loads(export_all(FLEET, "json"))
    assert [b["robot"] for b in many] == ["A", "r-07"]
    assert many[1]["params"]["wheel_radius_left_mm"] == 15.98
    lines = export_all(FLEET, "json", json_lines=True).splitlines()
    assert [json.loads(ln)["robot"] for ln in lines] == ["A", "r-07"]


def test_ros2_multipliers_and_the_controller_name():
    (doc,) = yaml.safe_load_all(export("A", P, "ros2"))
    v = doc[DEFAULT_CONTROLLER]["ros__parameters"]
    assert v["wheel_radius"] == pytest.approx(0.016)
    assert v["wheel_separation"] == pytest.approx(0.0854)
    assert v["left_wheel_radius_multiplier"] * 16.0 == pytest.approx(16.21, abs=1e-5)
    assert v["right_wheel_radius_multiplier"] * 16.0 == pytest.approx(16.27, abs=1e-5)
    assert v["wheel_separation_multiplier"] * 42.7 == pytest.approx(42.95, abs=1e-5)
    for name in ("/robot_a/diff_cont", "/**/diff_drive_base"):
        (doc,) = yaml.safe_load_all(export("A", P, "ros2", controller=name))
        assert list(doc) == [name] and "ros__parameters" in doc[name]
    with pytest.raises(ValueError, match="controller name"):
        export("A", P, "ros2", controller="bad name: x")


@pytest.mark.parametrize("fmt", ["ros2", "duckietown"])
def test_all_robots_are_one_yaml_stream_a_reader_keeps_whole(fmt: str):
    docs = list(yaml.safe_load_all(export_all(FLEET, fmt)))
    assert len(docs) == 2, "one document per robot"
    if fmt == "ros2":
        mult = [
            d[DEFAULT_CONTROLLER]["ros__parameters"]["left_wheel_radius_multiplier"] for d in docs
        ]
        assert [m * 16.0 for m in mult] == pytest.approx([16.21, 15.98], abs=1e-5)
    else:
        assert [d["baseline"] for d in docs] == pytest.approx([0.0859, 0.0852])


def test_duckietown_trim_equalises_ground_speeds():
    (v,) = yaml.safe_load_all(export("A", P, "duckietown"))
    gain, trim = v["gain"], v["trim"]
    assert (gain + trim) * 16.27 == pytest.approx((gain - trim) * 16.21, rel=1e-6)
    assert v["baseline"] == pytest.approx(0.0859)
    assert v["radius"] == pytest.approx(0.01624)


@pytest.mark.parametrize("fmt", ["ros2", "duckietown", "arduino"])
def test_every_file_says_what_to_layer_it_on_and_what_is_fact_measured_or_placeholder(fmt):
    notes = _comments(export("A", P, fmt))
    assert "Layer this on your" in notes
    assert "Measured" in notes and ("3pi+ fact" in notes or "not 3pi+ facts" in notes)
    if fmt != "arduino":
        assert "Placeholder" in notes


def _compile(tmp_path, header: str, main: str, *flags: str) -> int:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc) on this machine")
    (tmp_path / "params.h").write_text(header)
    src = tmp_path / "main.c"
    src.write_text(f'#include "params.h"\n#include "params.h"\n{main}')
    build = [cc, "-std=c99", "-Wall", "-Werror", *flags, "-o", str(tmp_path / "m"), str(src)]
    subprocess.run(build, check=True, capture_output=True, text=True)
    return subprocess.run([tmp_path / "m"]).returncode


def test_one_robots_header_compiles_with_its_prefixed_and_plain_macros(tmp_path):
    main = (
        "int main(void){\n"
        "  return (ODOCAL_R_07_HALF_WHEELBASE_MM > 42.9f && ODOCAL_PARAMS_VERSION == 2\n"
        "          && ODOCAL_WHEEL_RADIUS_LEFT_MM == ODOCAL_R_07_WHEEL_RADIUS_LEFT_MM)\n"
        "         ? 0 : 1;\n}\n"
    )
    assert _compile(tmp_path, export("r-07", P, "arduino"), main) == 0


def test_the_fleets_header_compiles_with_per_robot_macros_and_a_selectable_robot(tmp_path):
    header = export_all(FLEET, "arduino")
    assert header.count("#ifndef ") == 1 and "ODOCAL_FLEET_PARAMS_H" in header
    main = (
        "int main(void){\n"
        "  return (ODOCAL_A_WHEEL_RADIUS_LEFT_MM == 16.21f && ODOCAL_R_07_PARAMS_VERSION == 3\n"
        "          && ODOCAL_WHEEL_RADIUS_LEFT_MM == 15.98f) ? 0 : 1;\n}\n"
    )
    assert _compile(tmp_path, header, main, "-DODOCAL_SELECT_R_07") == 0


def test_ids_that_would_share_a_macro_prefix_are_refused():
    assert macro_prefix("r-07") == "ODOCAL_R_07_"
    with pytest.raises(ValueError, match="would share the C macro prefix ODOCAL_R_07_"):
        export_all([("r-07", P), ("R_07", Q)], "arduino")


def test_unknown_format():
    with pytest.raises(ValueError, match="choose one of"):
        export("A", P, "yaml")
    assert set(FORMATS) == {"json", "ros2", "duckietown", "arduino"}
