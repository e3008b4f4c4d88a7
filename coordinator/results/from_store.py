"""``results.json``'s content from what the store holds (the end of a run, ``report CAMPAIGN``)."""

from __future__ import annotations

from odocal.coordinator.estimation.inputs import StoredRun, robot_runs
from odocal.coordinator.estimation.records import PARAM_NAMES
from odocal.coordinator.estimation.seed import seed_estimate
from odocal.coordinator.results.document import (
    fleet_section,
    params_dims,
    phase_summary,
    results_document,
    robot_tests,
)
from odocal.coordinator.store import Store
from odocal.schemas import bus


def stored_runs(store: Store, cid: str, rid: str) -> list[StoredRun]:
    """A robot's completed runs with their measurements, decoded."""
    out = []
    for r in store.runs(cid, rid, status="completed"):
        res = bus.decode(r.result, bus.RunResult)
        out.append(StoredRun(r.phase, res, store.measurement(r.run_id)))
    return out


def campaign_results(store: Store, cid: str, fleet: str, arc_radius_mm: float = 150.0) -> dict:
    """``results.json``'s content from what the store holds (also for ``report CAMPAIGN``)."""
    robots: dict[str, dict] = {}
    applied_dims: dict[str, tuple[float, float, float]] = {}
    per_run: dict[str, dict[str, list[float]]] = {}
    for row in store.robots(cid):
        rid = row["robot_id"]
        runs = stored_runs(store, cid, rid)
        base_phase, base = phase_summary(runs, "baseline")
        post_phase, post = phase_summary(runs, "post")
        hist = [p for p in store.params_history(fleet, rid) if p.campaign_id == cid]
        nominal = next((r.result.params for r in runs if r.phase == "baseline"), None)
        applied = None
        if hist and hist[-1].state == "in_force":
            p = hist[-1].params
            applied = {
                **params_dims(p),
                "version": p.version,
                "estimator": p.provenance.estimator,
            }
            applied_dims[rid] = p.dimensions()
        cal = robot_runs(runs, ["calibration"], arc_radius_mm)
        if len(cal.circuits) >= 2:
            seed = seed_estimate(cal.circuits)
            per_run[rid] = {
                n: [pr.dimensions()[k] for pr in seed.per_run] for k, n in enumerate(PARAM_NAMES)
            }
        robots[rid] = {
            "status": row["status"],
            "reason": row["reason"],
            "nominal": params_dims(nominal),
            "estimates": store.estimates(cid, rid),
            "applied": applied,
            "truth": row["truth"],
            "phases": {"baseline": base_phase, "calibrated": post_phase},
            "tests": robot_tests(base, post, base_phase, post_phase),
            "runs": {
                "completed": len(runs),
                "failed": len(store.runs(cid, rid, status="failed")),
            },
        }
    return results_document(cid, fleet, robots, fleet_section(applied_dims, per_run))
