"""Scenario files: parsing, validation errors that name the field, reproducible robot truths."""

from __future__ import annotations

import re
import sys

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from odocal.schemas import params as P
from odocal.schemas import scenario as S
from odocal.simswarm.scenario_files import example_scenarios

EXAMPLE = """\
seed = 7
fleet = "default"
generate = 3                    # robots r00, r01, ... drawn from [tolerance]
[nominal]                       # what every robot's firmware starts with (datasheet)
wheel_radius_mm = 16.0
half_wheelbase_mm = 42.7
counts_per_rev = 358.3
[tolerance]                     # true dimensions of robots not listed below
wheel_radius_mm = { mean = 16.25, sd = 0.06 }
half_wheelbase_mm = { mean = 42.87, sd = 0.15 }
[[robot]]                       # robots with given true dimensions
id = "A"
wheel_radius_left_mm = 16.21
wheel_radius_right_mm = 16.27
half_wheelbase_mm = 42.95
"""


def _robot(rid: str, left: float = 16.2, right: float = 16.2, half: float = 42.8) -> str:
    return (
        f'[[robot]]\nid = "{rid}"\nwheel_radius_left_mm = {left}\n'
        f"wheel_radius_right_mm = {right}\nhalf_wheelbase_mm = {half}\n"
    )


def _fails(text: str, *needles: str) -> str:
    with pytest.raises(S.ScenarioError) as info:
        S.parse_scenario(text, source="fleet.toml")
    msg = str(info.value)
    assert msg.startswith("fleet.toml: ")
    for needle in needles:
        assert needle in msg, msg
    return msg


def test_issue_example_parses() -> None:
    sc = S.parse_scenario(EXAMPLE)
    assert (sc.seed, sc.fleet, sc.generate, sc.edition) == (7, "default", 3, "standard")
    assert sc.tolerance.wheel_radius_mm == S.RadiusSpread(mean=16.25, sd=0.06)
    truths = sc.robots()
    assert [t.id for t in truths] == ["A", "r00", "r01", "r02"]
    a = truths[0]
    assert a.dimensions() == (16.21, 16.27, 42.95) and not a.generated
    assert a.counts_per_rev == pytest.approx(P.STANDARD_COUNTS_PER_REV)
    assert all(t.generated for t in truths[1:])
    assert sc.noise == S.Noise() and sc.motion == S.Motion() and sc.sensors == S.Sensors()


def test_nominal_params_is_the_datasheet_set() -> None:
    p = S.parse_scenario(EXAMPLE).nominal_params()
    assert p.dimensions() == (16.0, 16.0, 42.7) and p.counts_per_rev == 358.3
    assert p.version == 0 and p.provenance.source == "datasheet"
    assert P.validate(p) == p


def test_minimal_file_takes_every_default() -> None:
    sc = S.parse_scenario("seed = 1\n")
    assert sc.n_robots == 0 and sc.robots() == []
    assert sc.nominal == S.Nominal() and sc.tracks == S.Tracks()
    assert sc.tracks.circuit_arc_radius_mm == 150.0 and sc.motion.speed_mm_s == 70.0


def test_seed_is_required() -> None:
    _fails("generate = 2\n", "seed")


@pytest.mark.parametrize("name", ["default", "seed-fleet", "large", "reference"])
def test_example_files_parse(name: str) -> None:
    files = example_scenarios()
    assert {"default", "seed-fleet", "large", "reference"} <= set(files)
    sc = S.load_scenario(files[name])
    ids = sc.robot_ids()
    assert len(ids) == len(set(ids)) == sc.n_robots == len(sc.robots())


def test_example_file_contents() -> None:
    files = example_scenarios()
    assert S.load_scenario(files["default"]).generate == 3
    assert S.load_scenario(files["large"]).robot_ids()[-1] == "r99"
    seed = {t.id: t for t in S.load_scenario(files["seed-fleet"]).robots()}
    assert {"A", "B", "C"} <= set(seed)
    assert [t.wheel_radius_left_mm for t in seed.values()].count(14.03) == 1
    assert [t.half_wheelbase_mm for t in seed.values()].count(43.56) == 1


def test_unknown_top_level_key_named() -> None:
    _fails("seed = 1\nsede = 2\n", "unknown field `sede`")


@pytest.mark.parametrize("table", ["nominal", "tolerance", "noise", "tracks", "motion", "sensors"])
def test_unknown_nested_key_named(table: str) -> None:
    _fails(f"seed = 1\n[{table}]\nbogus_key = 1\n", "`bogus_key`", f"$.{table}")


def test_unknown_key_in_robot_names_robot() -> None:
    _fails("seed = 1\n" + _robot("A") + "colour = 'red'\n", "`colour`", "$.robot[0]", "'A'")


def test_unknown_key_in_inline_table() -> None:
    _fails(EXAMPLE.replace("sd = 0.15", "sd = 0.15, median = 1"), "`median`", "half_wheelbase")


def test_wrong_type_named_with_path() -> None:
    _fails(
        EXAMPLE.replace("sd = 0.06", 'sd = "0.06"'),
        "Expected `float`, got `str` - at `$.tolerance.wheel_radius_mm.sd`",
    )
    _fails("seed = 1\n[motion]\nrealtime = 1\n", "`bool`", "$.motion.realtime")


def test_invalid_toml_names_file() -> None:
    _fails("seed = = 1\n", "invalid TOML")


def test_missing_file_names_file(tmp_path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(S.ScenarioError, match="nope.toml"):
        S.load_scenario(path)


def test_load_names_file_in_errors(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("seed = 1\n[noise]\nslip_sd = -0.1\n")
    with pytest.raises(S.ScenarioError, match=r"bad\.toml: .*\$\.noise\.slip_sd"):
        S.load_scenario(path)


@pytest.mark.parametrize(
    ("snippet", "path"),
    [
        ("[noise]\nsensor_noise = -1", "$.noise.sensor_noise"),
        ("[motion]\nspeed_mm_s = 0", "$.motion.speed_mm_s"),
        ("[motion]\ncontrol_period_ms = 0", "$.motion.control_period_ms"),
        ("[motion]\nline_pid = { kp = 1.0, ki = 0.1 }", "$.motion.line_pid"),
        ("[tracks]\nline_width_mm = 0", "$.tracks.line_width_mm"),
        ("[sensors]\nspacing_mm = [1.0, 2.0]", "$.sensors.spacing_mm"),
        ("[sensors]\nthreshold = 1200", "$.sensors.threshold"),
        ("[nominal]\nhalf_wheelbase_mm = 85.3", "$.nominal.half_wheelbase_mm"),
        ("[tolerance]\nwheel_radius_mm = { mean = 16.0, sd = -0.1 }", "wheel_radius_mm.sd"),
        ("[tolerance]\nhalf_wheelbase_mm = { mean = 42.0, sd = 9 }", "half_wheelbase_mm.sd"),
        ('edition = "turbo"', "$.edition"),
        ('fleet = "a/b"', "$.fleet"),
        ("generate = -1", "$.generate"),
    ],
)
def test_out_of_range_values_named(snippet: str, path: str) -> None:
    _fails(f"seed = 1\n{snippet}\n", path)


def test_semantic_checks_named() -> None:
    _fails("seed = 1\n[motion]\nphysics_dt_ms = 3\n", "physics_dt_ms", "$.motion")
    _fails("seed = 1\n[sensors]\nspacing_mm = [-24, -9, 0, 9, 24]\n", "spacing_mm", "decreasing")
    _fails(
        "seed = 1\n[tolerance]\nwheel_radius_mm = { mean = 30.0, sd = 0.1 }\n",
        "$.tolerance.wheel_radius_mm.mean",
    )


@pytest.mark.parametrize(
    ("left", "right", "half", "field"),
    [
        (26.0, 16.0, 42.0, "wheel_radius_left_mm"),
        (16.0, 9.0, 42.0, "wheel_radius_right_mm"),
        (16.0, 16.0, 29.0, "half_wheelbase_mm"),
        (13.0, 16.5, 42.0, "wheel_radius_right_mm"),  # |left - right| > 3 mm
    ],
)
def test_out_of_bounds_robot_named(left: float, right: float, half: float, field: str) -> None:
    text = "seed = 1\n" + _robot("ok") + _robot("bent", left, right, half)
    _fails(text, field, "$.robot[1]", "'bent'")


@pytest.mark.parametrize("rid", ["", "toolongid", "a b", "a/b", "é"])
def test_bad_robot_id_named(rid: str) -> None:
    _fails("seed = 1\n" + _robot(rid), "$.robot[0].id")


def test_duplicate_ids_rejected() -> None:
    _fails("seed = 1\n" + _robot("A") + _robot("A"), "duplicate", "'A'", "$.robot[1].id")
    _fails("seed = 1\ngenerate = 5\n" + _robot("r03"), "'r03'", "generated", "$.robot[0].id")


def test_drawn_out_of_bounds_named() -> None:
    text = "seed = 1\ngenerate = 50\n[tolerance]\nwheel_radius_mm = { mean = 24.9, sd = 1.0 }\n"
    _fails(text, "generated robot 'r", "wheel_radius_")


def test_generated_id_widths() -> None:
    assert S.generated_ids(0) == []
    assert S.generated_ids(3) == ["r00", "r01", "r02"]
    assert S.generated_ids(100)[-1] == "r99"
    assert S.generated_ids(101)[0] == "r000" and S.generated_ids(101)[-1] == "r100"
    assert S.generated_ids(S.MAX_GENERATE)[-1] == "r99999"


@given(st.integers(min_value=0, max_value=S.MAX_GENERATE))
def test_generated_ids_fit_the_wire(n: int) -> None:
    last = S.generated_ids(n)[-1:] or ["r00"]
    assert re.fullmatch(S.ID_PATTERN[1:-1], last[0]) and len(last[0]) <= 8


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**63 - 1), n=st.integers(min_value=1, max_value=40))
def test_same_seed_same_truths(seed: int, n: int) -> None:
    text = f"seed = {seed}\ngenerate = {n}\n" + _robot("A")
    a, b = S.parse_scenario(text).robots(), S.parse_scenario(text).robots()
    assert a == b
    other = S.parse_scenario(f"seed = {seed ^ 1}\ngenerate = {n}\n" + _robot("A")).robots()
    assert [t.dimensions() for t in a[1:]] != [t.dimensions() for t in other[1:]]


def test_truths_stable_when_fleet_grows() -> None:
    small = S.parse_scenario("seed = 3\ngenerate = 4\n").robots()
    big = S.parse_scenario("seed = 3\ngenerate = 40\n").robots()
    assert [t.dimensions() for t in small] == [t.dimensions() for t in big[:4]]


def test_explicit_rng_is_used() -> None:
    sc = S.parse_scenario("seed = 3\ngenerate = 4\n")
    assert sc.robots(np.random.default_rng(99)) == sc.robots(np.random.default_rng(99))
    assert sc.robots(np.random.default_rng(99)) != sc.robots()


def test_rng_streams_independent() -> None:
    sc = S.parse_scenario("seed = 3\n")
    assert sc.rng(1).random() == sc.rng(1).random() != sc.rng(2).random()


def test_drawn_fleet_matches_tolerance() -> None:
    n = 2000
    sc = S.parse_scenario(f"seed = 11\ngenerate = {n}\n")
    d = np.array([t.dimensions() for t in sc.robots()])
    g = np.array([(t.motor_gain_left, t.motor_gain_right) for t in sc.robots()])
    tol = sc.tolerance
    for col, dist in (
        (0, tol.wheel_radius_mm),
        (1, tol.wheel_radius_mm),
        (2, tol.half_wheelbase_mm),
    ):
        # 4-sigma sampling bounds: sd of the mean is sd/sqrt(n), of the sd about sd/sqrt(2n)
        assert abs(d[:, col].mean() - dist.mean) < 4 * dist.sd / np.sqrt(n)
        assert abs(d[:, col].std(ddof=1) - dist.sd) < 4 * dist.sd / np.sqrt(2 * n)
    # left and right radii independent
    assert abs(np.corrcoef(d[:, 0], d[:, 1])[0, 1]) < 4 / np.sqrt(n)
    assert abs(g.std(ddof=1) - sc.noise.motor_gain_sd) < 4 * sc.noise.motor_gain_sd / np.sqrt(4 * n)


def test_truth_params_and_counts() -> None:
    sc = S.parse_scenario(
        'seed = 1\nedition = "turtle"\n' + _robot("A") + "counts_per_rev = 900.0\n"
    )
    sc2 = S.parse_scenario('seed = 1\nedition = "turtle"\ngenerate = 1\n')
    assert sc.robots()[0].counts_per_rev == 900.0
    assert sc2.robots()[0].counts_per_rev == pytest.approx(909.72)
    assert sc.robots()[0].params().dimensions() == (16.2, 16.2, 42.8)


def test_given_motor_gains_kept() -> None:
    sc = S.parse_scenario("seed = 1\n" + _robot("A") + "motor_gain_left = 0.9\n")
    t = sc.robots()[0]
    assert t.motor_gain_left == 0.9 and t.motor_gain_right != 1.0


def test_structs_round_trip() -> None:
    sc = S.load_scenario(example_scenarios()["seed-fleet"])
    assert msgspec.convert(msgspec.to_builtins(sc), S.Scenario) == sc


def test_every_field_documented() -> None:
    """Every key is documented in the docstring of the module that defines its table."""
    for struct in (
        S.Scenario,
        S.Nominal,
        S.Tolerance,
        S.RobotSpec,
        S.Noise,
        S.Tracks,
        S.Motion,
        S.Sensors,
    ):
        doc = sys.modules[struct.__module__].__doc__ or ""
        for field in msgspec.structs.fields(struct):
            name = field.encode_name
            assert f"``{name}``" in doc or f"``[{name}]``" in doc or f"``[[{name}]]``" in doc, name


def test_replace_validates() -> None:
    sc = S.parse_scenario(EXAMPLE)
    quiet = sc.replace(noise={"slip_sd": 0.0}, generate=5)
    assert quiet.noise.slip_sd == 0.0 and quiet.noise.sensor_noise == S.Noise().sensor_noise
    assert quiet.robot_ids() == ["A", "r00", "r01", "r02", "r03", "r04"] and quiet.seed == 7
    assert sc.replace(motion=S.Motion(speed_mm_s=50.0)).motion.speed_mm_s == 50.0
    with pytest.raises(S.ScenarioError, match=r"\$\.noise\.slip_sd"):
        sc.replace(noise={"slip_sd": -1.0})
    with pytest.raises(S.ScenarioError, match="`bogus`"):
        sc.replace(bogus=1)


def test_reference_file_lists_every_default() -> None:
    ref_path = example_scenarios()["reference"]
    ref = S.load_scenario(ref_path)
    assert ref == S.parse_scenario("seed = 7\n")
    text = ref_path.read_text()
    for struct in (S.Scenario, S.Nominal, S.Tolerance, S.Noise, S.Tracks, S.Motion, S.Sensors):
        for field in msgspec.structs.fields(struct):
            if field.encode_name != "robot":
                assert re.search(rf"^{field.encode_name} = |\[{field.encode_name}\]", text, re.M)


@settings(max_examples=50, deadline=None)
@given(
    left=st.floats(P.RADIUS_MIN_MM, P.RADIUS_MAX_MM),
    delta=st.floats(-P.RADIUS_MAX_DIFF_MM, P.RADIUS_MAX_DIFF_MM),
    half=st.floats(P.HALF_WHEELBASE_MIN_MM, P.HALF_WHEELBASE_MAX_MM),
)
def test_any_in_bounds_robot_is_kept_exactly(left: float, delta: float, half: float) -> None:
    right = min(max(left + delta, P.RADIUS_MIN_MM), P.RADIUS_MAX_MM)
    truth = S.parse_scenario("seed = 1\n" + _robot("x", left, right, half)).robots()[0]
    assert truth.dimensions() == (left, right, half)
    assert truth.params().dimensions() == (left, right, half)


def test_a_scenario_without_robots_parses_but_is_not_runnable_naming_the_field() -> None:
    """``generate = 0`` and no ``[[robot]]``: a file of defaults (``reference.toml``), not a
    fleet; what a simulator is given is checked, and the error names ``$.generate``."""
    empty = S.parse_scenario("seed = 1\ngenerate = 0\n", source="lab.toml")
    with pytest.raises(S.ScenarioError, match=r"^lab.toml: no robot to simulate.*`\$\.generate`"):
        S.check_runnable(empty, "lab.toml")
    one = S.parse_scenario("seed = 1\n" + _robot("A"))
    assert S.check_runnable(one) is one
    assert S.check_runnable(S.parse_scenario("seed = 1\ngenerate = 1\n")).n_robots == 1
