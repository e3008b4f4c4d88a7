"""``results.json``: one robot's phases and tests, the fleet section, the whole document.

Pure functions on stored runs and estimates; :func:`campaign_results` reads them from the
store. UMBmark end errors are reported ``[x_mm, y_mm, theta_deg]`` *as measured* (the robot's
start frame).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import msgspec
import numpy as np

from odocal.coordinator.estimation import statistics, umbmark
from odocal.coordinator.estimation.fleet import FleetPrior, RobotDimensions, assess_fleet
from odocal.coordinator.estimation.inputs import StoredRun, robot_runs
from odocal.coordinator.estimation.records import PARAM_NAMES, DimensionEstimate, RobotRuns
from odocal.schemas.params import RobotParams

RESULTS_SCHEMA = "odocal.CampaignResults/1"


def _test_dict(t: statistics.TestResult) -> dict:
    d = {
        "test": t.name,
        "statistic": t.statistic,
        "p": t.p_value,
        "n": t.n,
        "assumption": t.assumption,
        "alternative": t.alternative,
    }
    if t.effect_size is not None:
        d["effect_size"] = {t.effect_size_name: t.effect_size}
    return d


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def phase_summary(runs: Sequence[StoredRun], phase: str) -> tuple[dict, RobotRuns]:
    """``({"linear_error_mm": [...], "umbmark": {"cw": [[x, y, θ°]...], ...}}, the runs)``."""
    camp = robot_runs(runs, [phase])
    out: dict = {"linear_error_mm": [lr.error_mm for lr in camp.linears]}
    umb: dict = {"cw": [], "ccw": []}
    for s in runs:
        if s.phase == phase and s.result.procedure == "umbmark" and s.measurement is not None:
            m = s.measurement
            umb[s.result.direction].append([m["x_mm"], m["y_mm"], m["theta_deg"]])
    if camp.umbmarks:
        summ = umbmark.summarize(list(camp.umbmarks))
        umb["e_max_syst_mm"] = _finite(summ.e_max_syst_mm)
        umb["r_cw_mm"] = _finite(summ.r_cw)
        umb["r_ccw_mm"] = _finite(summ.r_ccw)
    out["umbmark"] = umb
    return out, camp


def robot_tests(base: RobotRuns, post: RobotRuns, base_phase: dict, post_phase: dict) -> dict:
    """The seed's tests for one robot (and Welch's), keyed by a short name."""
    tests: dict[str, dict] = {}
    b, a = base_phase["linear_error_mm"], post_phase["linear_error_mm"]
    if len(b) > 1 and len(a) > 1:
        for t in statistics.linear_error_tests(b, a):
            tests["linear_abs_error" + ("" if "paired" in t.name else "_welch")] = _test_dict(t)
    if len(base.umbmarks) > 1 and len(post.umbmarks) > 1:
        for t in statistics.umbmark_tests(base.umbmarks, post.umbmarks):
            key = ("orientation" if "orientation" in t.name else "return") + "_error"
            tests[key + ("" if "paired" in t.name else "_welch")] = _test_dict(t)
    for label, phase in (("baseline", base_phase), ("calibrated", post_phase)):
        cw, ccw = phase["umbmark"]["cw"], phase["umbmark"]["ccw"]
        if len(cw) >= 2 and len(ccw) >= 2:
            ht = statistics.cw_ccw_clustering(np.asarray(cw)[:, :2], np.asarray(ccw)[:, :2])[0]
            tests[f"cw_ccw_clustering_{label}"] = _test_dict(ht)
    return tests


def fleet_section(
    applied: Mapping[str, RobotDimensions],
    per_run: Mapping[str, Mapping[str, Sequence[float]]],
    prior: FleetPrior | None = None,
) -> dict:
    """Fleet defaults, spread and outliers (:mod:`~odocal.coordinator.estimation.fleet`) of the
    applied estimates, and the between-robot tests on the per-run seed values."""
    out: dict = {"defaults": [], "spread": [], "outliers": [], "outlier_rule": {}, "tests": {}}
    if applied:
        a = assess_fleet(applied, prior)
        out["defaults"] = [msgspec.to_builtins(d) for d in a.defaults]
        out["spread"] = [msgspec.to_builtins(s) for s in a.spread]
        out["outliers"] = [
            {k: v for k, v in msgspec.to_builtins(o).items() if k != "flagged"} for o in a.outliers
        ]
        out["outlier_rule"] = {
            "judged": a.judged,
            "n_robots": a.n_robots,
            "z_critical": a.z_critical,
            "family_alpha": a.family_alpha,
            "note": a.note,
        }
    out["tests"] = _between_robot_tests(per_run)
    return out


def _between_robot_tests(per_run: Mapping[str, Mapping[str, Sequence[float]]]) -> dict:
    tests: dict = {}
    groups = {rid: v for rid, v in per_run.items() if all(len(v[p]) >= 2 for p in PARAM_NAMES)}
    if len(groups) < 2:
        return tests
    for p in PARAM_NAMES:
        comp = statistics.compare_robots(
            {rid: v[p] for rid, v in groups.items()}, parameter=p, pairwise=len(groups) <= 10
        )
        tests[f"{p}_anova"] = _test_dict(comp.anova)
        tests[f"{p}_welch_anova"] = _test_dict(comp.welch_anova)
        if comp.pairwise:
            tests[f"{p}_pairs_min_p"] = _test_dict(min(comp.pairwise, key=lambda t: t.p_value))
    return tests


def applied_dimensions(params: RobotParams, estimate: Mapping) -> RobotDimensions:
    """The applied set's dimensions with their *statistical* standard errors: the applied
    estimate's ``info.se_statistical_*`` (the se without the print-scale term), else its ``se``.
    """
    se = []
    for name in PARAM_NAMES:
        info = estimate.get("info") or {}
        stat = info.get(f"se_statistical_{name}")
        se.append(float(stat) if stat is not None else float(estimate[name]["se"]))
    return RobotDimensions(values=params.dimensions(), se=tuple(se))


def params_dims(p: RobotParams | None) -> dict | None:
    if p is None:
        return None
    return {
        "wheel_radius_left_mm": p.wheel_radius_left_mm,
        "wheel_radius_right_mm": p.wheel_radius_right_mm,
        "half_wheelbase_mm": p.half_wheelbase_mm,
    }


def estimate_to_dict(e: DimensionEstimate) -> dict:
    d = e.as_results()
    d["n_runs"] = e.n_runs
    d["cov_mm2"] = [list(r) for r in e.cov]
    d["info"] = {k: _finite(v) for k, v in e.info.items()}
    return d


def estimate_from_dict(name: str, d: Mapping) -> DimensionEstimate:
    """Inverse of :func:`estimate_to_dict` (for estimates read back from the store)."""
    vals = [d[p]["value"] for p in PARAM_NAMES]
    se = [d[p]["se"] for p in PARAM_NAMES]
    ci = [tuple(d[p]["ci95"]) for p in PARAM_NAMES]
    return DimensionEstimate(
        estimator=name,
        values=tuple(vals),
        se=tuple(se),
        ci95=tuple(ci),
        cov=tuple(tuple(r) for r in d.get("cov_mm2", np.diag(np.square(se)).tolist())),
        n_runs=int(d.get("n_runs", 0)),
    )


def results_document(
    campaign_id: str, fleet: str, robots: Mapping[str, dict], fleet_part: dict
) -> dict:
    """The whole ``results.json`` (schema :data:`RESULTS_SCHEMA`).

    The issue's illustration has a top-level ``"fleet"`` key twice (the fleet's name, then the
    fleet statistics); a JSON reader keeps the last, so ``"fleet"`` is the statistics object
    here, with the name inside it (``fleet.name``) and beside it as ``fleet_name``.
    """
    return msgspec.to_builtins(
        {
            "schema": RESULTS_SCHEMA,
            "campaign": campaign_id,
            "fleet_name": fleet,
            "robots": dict(robots),
            "fleet": {"name": fleet, **fleet_part},
        }
    )


def json_clean(obj: object) -> object:
    """NaN and infinities become ``null`` (strict JSON), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_clean(v) for v in obj]
    return obj


def write_results(results: dict, path: Path) -> None:
    """``results`` as strict JSON at ``path``."""
    path.write_text(json.dumps(json_clean(results), indent=1, allow_nan=False) + "\n")
