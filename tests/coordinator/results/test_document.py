"""results.json's statistics: Holm within a robot, BH across robots, separation, print check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.estimation import statistics, synthetic
from odocal.coordinator.estimation.records import CampaignDesign, RobotRuns, default_nominal
from odocal.coordinator.results.document import results_document, robot_tests
from odocal.coordinator.results.report import write_report

NOMINAL = default_nominal()
TESTS_ONLY = CampaignDesign(circuit_ccw=0, circuit_cw=0)
PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")


def _phase(runs: RobotRuns) -> dict:
    umb: dict = {"cw": [], "ccw": []}
    for u in runs.umbmarks:
        umb[u.direction].append([u.x_mm, u.y_mm, u.theta_deg])
    return {"linear_error_mm": [lr.error_mm for lr in runs.linears], "umbmark": umb}


def _robot(rng: np.random.Generator, truth, strip_scale: float = 1.0) -> dict:
    """A robot's results.json entry: baseline on datasheet radii, post on its true ones (as
    if the circuit printed at scale 1 calibrated it), the strip printed at ``strip_scale``."""
    truth = tuple(float(v) for v in truth)
    cal = NOMINAL.with_dimensions(*truth, version=1, provenance=NOMINAL.provenance)
    base = synthetic.campaign(rng, truth, design=TESTS_ONLY, nominal=NOMINAL)
    post = synthetic.campaign(rng, truth, design=TESTS_ONLY, nominal=cal)
    lin = tuple(
        synthetic.linear_run(rng, np.divide(truth, strip_scale), nominal=cal) for _ in range(10)
    )
    post = RobotRuns(linears=lin, umbmarks=post.umbmarks)
    bp, pp = _phase(base), _phase(post)
    est = {p: {"value": float(v), "se": 0.003, "ci95": [v - 0.006, v + 0.006]}
           for p, v in zip(PARAMS, truth, strict=True)}  # fmt: skip
    return {
        "status": "calibrated",
        "estimates": {"seed": est, "joint": est},
        "applied": {**{p: float(v) for p, v in zip(PARAMS, truth, strict=True)}, "version": 1},
        "phases": {"baseline": bp, "calibrated": pp},
        "tests": robot_tests(base, post, bp, pp),
    }


def _document(strip_scale: float, n: int = 3, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    robots = {f"r{i}": _robot(rng, (16.2 + 0.03 * i, 16.3, 42.9), strip_scale) for i in range(n)}
    return results_document("c1", "f", robots, {"tests": {}})


def test_every_robot_test_has_its_holm_adjusted_p_beside_the_raw_one():
    doc = _document(1.0)
    for r in doc["robots"].values():
        tests = r["tests"]
        names = list(tests)
        assert len(names) == 8  # linear, orientation, return (paired, Welch), 2 clusterings
        adj = statistics.holm([tests[k]["p"] for k in names])
        for k, q in zip(names, adj, strict=True):
            assert (
                tests[k]["p_adjusted"] == pytest.approx(q)
                and tests[k]["p_adjusted"] >= tests[k]["p"]
            )
            assert tests[k]["adjustment"] == "holm within robot (8 tests)"
            assert "df" in tests[k]


def test_headline_tests_carry_benjamini_hochberg_q_values_across_robots():
    doc = _document(1.0, n=4)
    for key in ("linear_abs_error", "return_error", "orientation_error"):
        p = [doc["robots"][r]["tests"][key]["p"] for r in sorted(doc["robots"])]
        q = statistics.benjamini_hochberg(p)
        for rid, qv in zip(sorted(doc["robots"]), q, strict=True):
            t = doc["robots"][rid]["tests"][key]
            assert t["q_fleet"] == pytest.approx(qv)
            assert t["fleet_adjustment"] == "benjamini-hochberg across robots (4 robots)"
    assert "q_fleet" not in doc["robots"]["r0"]["tests"]["linear_abs_error_welch"]
    mult = doc["fleet"]["multiplicity"]
    assert mult["within_robot"] == "holm" and mult["across_robots"] == "benjamini-hochberg"


def test_cw_ccw_separation_is_reported_per_phase_with_an_interval():
    doc = _document(1.0)
    for r in doc["robots"].values():
        before, after = (r["cw_ccw_separation"][ph] for ph in ("baseline", "calibrated"))
        assert before["ci95_mm"][0] > 0  # datasheet radii: the clusters are apart
        assert after["ci95_mm"][0] <= after["value_mm"] <= after["ci95_mm"][1]
        assert after["value_mm"] < before["value_mm"]


def test_print_check_in_the_document_and_the_report(tmp_path):
    off = _document(1.004, n=4, seed=3)
    pc = off["fleet"]["print_check"]["strip_over_circuit"]
    assert pc["n_robots"] == 4 and pc["ci95"][0] <= 1.004 <= pc["ci95"][1]
    assert pc["value"] == pytest.approx(1.004, abs=1e-3) and pc["se"] > 0
    assert not pc["consistent"] and "--track-scale" in pc["advice"]
    text = write_report(off, tmp_path).read_text()
    for needle in (
        "**Print check**",
        "--track-scale",
        "## Appendix: every test",
        "| p (Holm, robot) | q (BH, fleet) |",
        "CW/CCW separation after (mm)",
    ):
        assert needle in text
    same = _document(1.0, n=3, seed=4)["fleet"]["print_check"]["strip_over_circuit"]
    assert same["consistent"] and same["advice"] is None
    few = _document(1.0, n=2, seed=5)["fleet"]["print_check"]["strip_over_circuit"]
    assert not few["judged"] and few["value"] is None


def test_a_failed_robot_entry_passes_through():
    doc = _document(1.0)
    failed = {"status": "failed", "reason": "analysis error: x", "truth": None, "runs": {}}
    again = results_document("c1", "f", {**doc["robots"], "bad": failed}, {"tests": {}})
    assert again["robots"]["bad"]["status"] == "failed"
    assert again["fleet"]["print_check"]["strip_over_circuit"]["n_robots"] == 3
    assert not math.isnan(again["robots"]["r0"]["tests"]["linear_abs_error"]["q_fleet"])
