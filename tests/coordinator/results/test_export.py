"""Parameter exports parse in their own formats and carry the calibration."""

from __future__ import annotations

import json
import re
import subprocess

import pytest

from odocal.coordinator.results.export import FORMATS, export
from odocal.schemas.params import Provenance, datasheet

P = datasheet().with_dimensions(
    16.21,
    16.27,
    42.95,
    version=2,
    provenance=Provenance(source="calibration", estimator="joint", campaign="c-1"),
)


def _yaml_scalars(text: str) -> dict[str, float]:
    return {k: float(v) for k, v in re.findall(r"^\s*(\w+):\s*([-0-9.e]+)\s*$", text, re.M)}


def test_json_round_trip():
    body = json.loads(export("A", P, "json"))
    assert body["robot"] == "A" and body["params"]["half_wheelbase_mm"] == 42.95
    assert body["params"]["provenance"]["estimator"] == "joint"


def test_ros2_multipliers():
    v = _yaml_scalars(export("A", P, "ros2"))
    assert v["wheel_radius"] == pytest.approx(0.016)
    assert v["wheel_separation"] == pytest.approx(0.0854)
    assert v["left_wheel_radius_multiplier"] * 16.0 == pytest.approx(16.21, abs=1e-5)
    assert v["right_wheel_radius_multiplier"] * 16.0 == pytest.approx(16.27, abs=1e-5)
    assert v["wheel_separation_multiplier"] * 42.7 == pytest.approx(42.95, abs=1e-5)


def test_duckietown_trim_equalises_ground_speeds():
    v = _yaml_scalars(export("A", P, "duckietown"))
    gain, trim = v["gain"], v["trim"]
    assert (gain + trim) * 16.27 == pytest.approx((gain - trim) * 16.21, rel=1e-6)
    assert v["baseline"] == pytest.approx(0.0859)
    assert v["radius"] == pytest.approx(0.01624)


def test_arduino_header_compiles(tmp_path):
    header = tmp_path / "params.h"
    header.write_text(export("r-07", P, "arduino"))
    src = tmp_path / "main.c"
    src.write_text(
        '#include "params.h"\n#include "params.h"\n'
        "int main(void){\n"
        "  return (HALF_WHEELBASE_MM > 42.9f && ODOCAL_PARAMS_VERSION == 2) ? 0 : 1;\n}\n"
    )
    try:
        subprocess.run(["gcc", "-Wall", "-Werror", "-o", tmp_path / "m", src], check=True)
    except FileNotFoundError:
        pytest.skip("gcc is not installed")
    assert subprocess.run([tmp_path / "m"]).returncode == 0


def test_unknown_format():
    with pytest.raises(ValueError, match="choose one of"):
        export("A", P, "yaml")
    assert set(FORMATS) == {"json", "ros2", "duckietown", "arduino"}
