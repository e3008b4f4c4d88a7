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
