"""report.md and its PNG figures from a results.json-shaped dict."""

from __future__ import annotations

import numpy as np

from odocal.coordinator.estimation.fleet import RobotDimensions
from odocal.coordinator.results.document import fleet_section
from odocal.coordinator.results.report import write_report


def _results(rng: np.random.Generator) -> dict:
    robots = {}
    for rid, r_l in (("A", 16.21), ("B", 16.3), ("X", 14.03)):
        est = {
            p: {"value": v, "se": 0.01, "ci95": [v - 0.02, v + 0.02]}
            for p, v in (
                ("wheel_radius_left_mm", r_l),
                ("wheel_radius_right_mm", 16.27),
                ("half_wheelbase_mm", 42.9),
            )
        }
        umb = lambda s: {  # noqa: E731
            "cw": (rng.normal([s, -s, 1], 2, (5, 3))).tolist(),
            "ccw": (rng.normal([-s, -s, -1], 2, (5, 3))).tolist(),
            "e_max_syst_mm": float(np.hypot(s, s)),
        }
        robots[rid] = {
            "status": "calibrated",
            "estimates": {"seed": est, "joint": est},
            "applied": {**{p: e["value"] for p, e in est.items()}, "version": 1},
            "truth": {p: e["value"] for p, e in est.items()},
            "phases": {
                "baseline": {
                    "linear_error_mm": rng.normal(-7.7, 1, 10).tolist(),
                    "umbmark": umb(30),
                },
                "calibrated": {"linear_error_mm": rng.normal(0, 1, 10).tolist(), "umbmark": umb(3)},
            },
            "tests": {
                "linear_abs_error": {
                    "test": "paired t, one-tailed",
                    "n": 10,
                    "p": 4e-4,
                    "statistic": 9.1,
                }
            },
        }
    return {
        "schema": "odocal.CampaignResults/1",
        "campaign": "c-test",
        "robots": robots,
        "fleet": fleet_section(FLEET, {}),
    }


SE = (0.004, 0.004, 0.025)
FLEET = {
    "X": RobotDimensions(values=(14.03, 16.23, 42.90), se=SE),  # a missing tyre
    "Y": RobotDimensions(values=(16.22, 16.26, 42.80), se=SE),
    "Z": RobotDimensions(values=(16.27, 16.24, 42.95), se=SE),
    "W": RobotDimensions(values=(16.25, 16.21, 42.86), se=SE),
}


def test_report_and_figures(tmp_path):
    path = write_report(_results(np.random.default_rng(1)), tmp_path)
    text = path.read_text()
    for needle in (
        "campaign c-test",
        "| X | calibrated",
        "| R_l | 16.247 |",
        "| X (z = -",
        "- X: R_l = 14.030 mm (fleet median 16.235",
        "### Between-robot spread",
        "paired t, one-tailed",
        "E_max,syst",
    ):
        assert needle in text
    for fig in (
        "fig4_dimensions",
        "fig5_umbmark",
        "fig6_linear",
        "fig7_orientation",
        "fig8_euclidean",
    ):
        png = (tmp_path / f"{fig}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
        assert f"{fig}.png" in text


def test_report_shows_effort_and_the_pose_fix(tmp_path):
    results = _results(np.random.default_rng(2))
    a, x = results["robots"]["A"], results["robots"]["X"]
    a["operator_actions"] = {"placements": 2, "measurements": 0, "confirmations": 0, "total": 2,
                             "asked": [{"action": "placements", "run_id": "r0",
                                        "why": "placement on the station"},
                                       {"action": "placements", "run_id": "r9",
                                        "why": "r9: aborted: target_not_found"}]}  # fmt: skip
    a["robot_time_s"] = 1834.4
    a["phases"]["baseline"]["umbmark"].update(
        source="line_target",
        pose_fix_error_mm=0.61,
        pose_fix_error_deg=0.083,
        epsilon_error_mm=1.52,
        epsilon_error_deg=0.41,
    )
    x["operator_actions"] = {"placements": 50, "measurements": 20, "confirmations": 0, "total": 70}
    x["phases"]["baseline"]["umbmark"]["not_measured"] = {"reason": "not measurable hands-off: …"}
    text = write_report(results, tmp_path).read_text()
    assert "| A | 2 | 0 | 0 | 2 | 1834 | line_target | 0.61 / 0.08 · 1.52 / 0.41 | – | – |" in text
    assert "| X | 50 | 20 | 0 | 70 |" in text
    assert "- X, baseline: not measurable hands-off: …" in text
    assert "- A: asked for r9 (r9: aborted: target_not_found)" in text
    assert "asked for r0" not in text
