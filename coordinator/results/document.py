"""``results.json``: one robot's phases and tests, the fleet section, the whole document.

Pure functions on stored runs and estimates; ``results.from_store`` reads them from the
store. UMBmark end errors are reported ``[x_mm, y_mm, theta_deg]`` *as measured* (the robot's
start frame).

Multiplicity, stated in the document. Every test of a robot carries its raw ``p`` and
``p_adjusted`` by Holm's step-down method within that robot's family (all its tests:
``adjustment`` says how many); the headline before/after tests (:data:`HEADLINE_TESTS`, the
seed's paired tests) also carry ``q_fleet``, Benjamini–Hochberg q-values across the fleet's
robots (``fleet_adjustment``), and ``fleet.multiplicity`` states both rules.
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
from odocal.coordinator.estimation.inputs import StoredRun, linears_from_circuits, robot_runs
from odocal.coordinator.estimation.line_target import LineTargetError, line_target_measurement
from odocal.coordinator.estimation.print_check import PrintCheckInput, strip_over_circuit
from odocal.coordinator.estimation.records import PARAM_NAMES, DimensionEstimate, RobotRuns
from odocal.coordinator.estimation.separation import centroid_separation
from odocal.coordinator.results.hands_off import pose_fix_errors, source_fields
from odocal.schemas.params import RobotParams

RESULTS_SCHEMA = "odocal.CampaignResults/1"
#: the before/after tests adjusted across the fleet's robots (Benjamini–Hochberg)
HEADLINE_TESTS = ("linear_abs_error", "return_error", "orientation_error")
PHASE_LABELS = ("baseline", "calibrated")


def _test_dict(t: statistics.TestResult) -> dict:
    d = {
        "test": t.name,
        "statistic": t.statistic,
        "p": t.p_value,
        "n": t.n,
        "assumption": t.assumption,
        "alternative": t.alternative,
        "df": list(t.df),
    }
    if t.effect_size is not None:
        d["effect_size"] = {t.effect_size_name: t.effect_size}
    if "note" in t.detail:
        d["note"] = t.detail["note"]
    return d


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _umbmark_point(s: StoredRun) -> tuple[list[float], str, list[float] | None] | None:
    """A UMBmark run's end error ``[x, y, θ°]`` (start frame) and its source, if measured;
    for a line-target run also the measured rest pose ``[x, y, θ°]`` (target frame)."""
    if s.result.procedure == "umbmark" and s.measurement is not None:
        m = s.measurement
        return [m["x_mm"], m["y_mm"], m["theta_deg"]], m["source"], None
    if s.result.procedure == "umbmark_target":
        try:
            m = line_target_measurement(s.result)
        except LineTargetError:
            return None
        x, y, th = (float(v) for v in m.rest_pose)
        return [m.x_mm, m.y_mm, m.theta_deg], "line_target", [x, y, math.degrees(th)]
    return None


def phase_summary(
    runs: Sequence[StoredRun],
    phase: str,
    *,
    hands_off: bool = False,
    truths: Mapping[str, Mapping] | None = None,
    rest_truths: Mapping[str, Mapping] | None = None,
) -> tuple[dict, RobotRuns]:
    """``({"linear_error_mm": [...], "umbmark": {"cw": [[x, y, θ°]...], ...}}, the runs)``.

    ``umbmark`` also has the measurements' ``source`` and, for line-target runs with a truth
    (``truths``: run id → the simulator's ε), the pose fix's error
    (:mod:`~odocal.coordinator.results.hands_off`). Hands-off the linear samples are the
    circuits' straights: the calibration circuits' for ``baseline`` (driven on the parameters
    in force before calibration), the post circuits' for ``post``.
    """
    camp = robot_runs(runs, [phase])
    out: dict = {"linear_error_mm": [lr.error_mm for lr in _linears(runs, phase, hands_off)]}
    umb: dict = {"cw": [], "ccw": []}
    sources, eps_pairs, rest_pairs = [], [], []
    for s in runs:
        got = _umbmark_point(s) if s.phase == phase else None
        if got is None:
            continue
        umb[s.result.direction].append(got[0])
        sources.append(got[1])
        if got[1] != "line_target":
            continue
        truth = (truths or {}).get(s.result.run_id)
        if truth is not None:
            eps_pairs.append((got[0], truth))
        rest = (rest_truths or {}).get(s.result.run_id)
        if rest is not None:
            rest_pairs.append((got[2], rest))
    umb.update(source_fields(sources))
    umb.update(pose_fix_errors(rest_pairs, "pose_fix"))
    umb.update(pose_fix_errors(eps_pairs, "epsilon"))
    if camp.umbmarks:
        summ = umbmark.summarize(list(camp.umbmarks))
        umb["e_max_syst_mm"] = _finite(summ.e_max_syst_mm)
        umb["r_cw_mm"] = _finite(summ.r_cw)
        umb["r_ccw_mm"] = _finite(summ.r_ccw)
    out["umbmark"] = umb
    return out, camp


def _linears(runs: Sequence[StoredRun], phase: str, hands_off: bool) -> list:
    """The phase's linear samples (see :func:`phase_summary`)."""
    if not hands_off:
        return list(robot_runs(runs, [phase]).linears)
    source = "calibration" if phase == "baseline" else phase
    return list(linears_from_circuits(s.result for s in runs if s.phase == source))


def robot_tests(base: RobotRuns, post: RobotRuns, base_phase: dict, post_phase: dict) -> dict:
    """The seed's tests for one robot (and Welch's), keyed by a short name; each with its raw
    ``p`` and its Holm-adjusted ``p_adjusted`` within the robot's family of tests."""
    tests: dict[str, dict] = {}
    b, a = base_phase["linear_error_mm"], post_phase["linear_error_mm"]
    if len(b) > 1 and len(a) > 1:
        for t in statistics.linear_error_tests(b, a):
            tests["linear_abs_error" + ("" if "paired" in t.name else "_welch")] = _test_dict(t)
    if len(base.umbmarks) > 1 and len(post.umbmarks) > 1:
        for t in statistics.umbmark_tests(base.umbmarks, post.umbmarks):
            key = ("orientation" if "orientation" in t.name else "return") + "_error"
            tests[key + ("" if "paired" in t.name else "_welch")] = _test_dict(t)
    for label, phase in zip(PHASE_LABELS, (base_phase, post_phase), strict=True):
        cw, ccw = phase["umbmark"]["cw"], phase["umbmark"]["ccw"]
        if len(cw) >= 2 and len(ccw) >= 2:
            ht = statistics.cw_ccw_clustering(np.asarray(cw)[:, :2], np.asarray(ccw)[:, :2])[0]
            tests[f"cw_ccw_clustering_{label}"] = _test_dict(ht)
    return holm_within_robot(tests)


def holm_within_robot(tests: Mapping[str, dict]) -> dict[str, dict]:
    """``p_adjusted`` (Holm over the robot's tests with a finite p) and ``adjustment``."""
    names = list(tests)
    adj = statistics.holm([_p(tests[n]) for n in names]) if names else np.array([])
    m = int(np.isfinite(adj).sum())
    return {
        n: {
            **tests[n],
            "p_adjusted": _finite(float(q)),
            "adjustment": f"holm within robot ({m} tests)",
        }
        for n, q in zip(names, adj, strict=True)
    }


def _p(test: Mapping) -> float:
    p = test.get("p")
    return float(p) if p is not None else math.nan


def cw_ccw_separation(phase: Mapping) -> dict | None:
    """The CW − CCW centroid separation of one phase's UMBmark end points (mm), with its 95 %
    interval (:mod:`~odocal.coordinator.estimation.separation`); None without enough points."""
    umb = phase.get("umbmark") or {}
    cw, ccw = (np.asarray(umb.get(d) or [], float).reshape(-1, 3)[:, :2] for d in ("cw", "ccw"))
    try:
        s = centroid_separation(cw, ccw)
    except ValueError:
        return None
    return {
        "value_mm": s.value_mm,
        "se_mm": s.se_mm,
        "ci95_mm": list(s.ci95_mm),
        "dof": s.dof,
        "p": s.p_value,
        "difference_mm": list(s.difference_mm),
        "n": list(s.groups),
        "method": s.method,
    }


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
    campaign_id: str,
    fleet: str,
    robots: Mapping[str, dict],
    fleet_part: dict,
    *,
    strip_mm: float = 500.0,
    track_scale: float = 1.0,
) -> dict:
    """The whole ``results.json`` (schema :data:`RESULTS_SCHEMA`).

    The issue's illustration has a top-level ``"fleet"`` key twice (the fleet's name, then the
    fleet statistics); a JSON reader keeps the last, so ``"fleet"`` is the statistics object
    here, with the name inside it (``fleet.name``) and beside it as ``fleet_name``.

    Added across robots: each robot's ``cw_ccw_separation`` per phase, the headline tests'
    ``q_fleet`` (:func:`fleet_q_values`), ``fleet.print_check`` (:func:`print_check_section`;
    ``strip_mm`` the strip's nominal length, ``track_scale`` the campaign's ``--track-scale``)
    and ``fleet.multiplicity``.
    """
    entries = {rid: _with_separation(r) for rid, r in robots.items()}
    entries = fleet_q_values(entries)
    extra = {
        "print_check": print_check_section(entries, strip_mm=strip_mm, track_scale=track_scale),
        "multiplicity": multiplicity_statement(len(entries)),
    }
    return msgspec.to_builtins(
        {
            "schema": RESULTS_SCHEMA,
            "campaign": campaign_id,
            "fleet_name": fleet,
            "robots": entries,
            "fleet": {"name": fleet, **fleet_part, **extra},
        }
    )


def _with_separation(robot: Mapping) -> dict:
    phases = robot.get("phases")
    if not isinstance(phases, Mapping):
        return dict(robot)
    sep = {label: cw_ccw_separation(phases.get(label) or {}) for label in PHASE_LABELS}
    return {**robot, "cw_ccw_separation": sep}


def fleet_q_values(robots: Mapping[str, dict]) -> dict[str, dict]:
    """Benjamini–Hochberg q-values across the robots for each of :data:`HEADLINE_TESTS`
    (``q_fleet``, ``fleet_adjustment``), on the robots' raw p-values."""
    out = {rid: {**r, "tests": dict(r.get("tests") or {})} for rid, r in robots.items()}
    for key in HEADLINE_TESTS:
        have = [rid for rid, r in out.items() if key in r["tests"]]
        if not have:
            continue
        q = statistics.benjamini_hochberg([_p(out[rid]["tests"][key]) for rid in have])
        m = int(np.isfinite(q).sum())
        for rid, qv in zip(have, q, strict=True):
            out[rid]["tests"][key] = {
                **out[rid]["tests"][key],
                "q_fleet": _finite(float(qv)),
                "fleet_adjustment": f"benjamini-hochberg across robots ({m} robots)",
            }
    return out


def multiplicity_statement(n_robots: int) -> dict:
    """How the document's p-values are adjusted (results.json ``fleet.multiplicity``)."""
    return {
        "within_robot": "holm",
        "within_robot_note": "p_adjusted: Holm's step-down over all of a robot's tests "
        "(family-wise error 5 % per robot); p is the raw value",
        "across_robots": "benjamini-hochberg",
        "across_robots_tests": list(HEADLINE_TESTS),
        "across_robots_note": f"q_fleet: Benjamini–Hochberg q-values over the {n_robots} "
        "robots' raw p of each headline test (expected share of false 'it improved' findings "
        "among those with q <= 0.05 at most 5 %)",
    }


def print_check_section(
    robots: Mapping[str, Mapping], *, strip_mm: float = 500.0, track_scale: float = 1.0
) -> dict:
    """``{"strip_over_circuit": {value, se, ci95, n_robots, advice, ...}}`` from every robot
    with post-calibration linear tests, a seed estimate and applied radii
    (:mod:`~odocal.coordinator.estimation.print_check`)."""
    check = strip_over_circuit(
        print_check_inputs(robots), strip_mm=strip_mm, track_scale=track_scale
    )
    return {"strip_over_circuit": msgspec.to_builtins(check)}


def print_check_inputs(robots: Mapping[str, Mapping]) -> dict[str, PrintCheckInput]:
    """Each calibrated robot's print-check input from its results.json entry: the
    ``calibrated`` phase's ``linear_error_mm``, the ``seed`` estimate's radii, the ``applied``
    radii. Robots missing any of them are left out."""
    keys = ("wheel_radius_left_mm", "wheel_radius_right_mm")
    out = {}
    for rid, r in robots.items():
        errs = ((r.get("phases") or {}).get("calibrated") or {}).get("linear_error_mm") or []
        seed = (r.get("estimates") or {}).get("seed") or {}
        applied = r.get("applied") or {}
        if not errs or not all(k in seed and applied.get(k) is not None for k in keys):
            continue
        out[rid] = PrintCheckInput(
            linear_errors_mm=tuple(float(e) for e in errs),
            seed_mean_radius_mm=0.5 * sum(float(seed[k]["value"]) for k in keys),
            applied_mean_radius_mm=0.5 * sum(float(applied[k]) for k in keys),
        )
    return out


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
