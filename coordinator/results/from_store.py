"""``results.json``'s content from what the store holds (the end of a run, ``report CAMPAIGN``).

One robot's data that cannot be analysed (a malformed stored result, an estimator error) makes
that robot's entry say so (``status: failed``, ``reason: analysis error: …``); every other robot
and the fleet section are still computed, so results.json and the report are always written.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping

from odocal.coordinator.estimation.fleet import FleetPrior, RobotDimensions
from odocal.coordinator.estimation.inputs import StoredRun, robot_runs
from odocal.coordinator.estimation.records import PARAM_NAMES
from odocal.coordinator.estimation.seed import seed_estimate
from odocal.coordinator.results import hands_off as H
from odocal.coordinator.results.adaptive import ADAPTIVE_NOTE
from odocal.coordinator.results.document import (
    applied_dimensions,
    fleet_section,
    params_dims,
    phase_summary,
    results_document,
    robot_tests,
)
from odocal.coordinator.store import Store
from odocal.schemas import bus

log = logging.getLogger(__name__)


def stored_runs(store: Store, cid: str, rid: str) -> list[StoredRun]:
    """A robot's completed runs with their measurements, decoded."""
    out = []
    for r in store.runs(cid, rid, status="completed"):
        res = bus.decode(r.result, bus.RunResult)
        out.append(StoredRun(r.phase, res, store.measurement(r.run_id)))
    return out


def fleet_prior(config: Mapping) -> FleetPrior:
    """The outlier rule's prior from a stored campaign configuration (defaults if absent)."""
    default = FleetPrior()
    return FleetPrior(
        tau_radius_mm=float(config.get("fleet_spread_radius_mm", default.tau_radius_mm)),
        tau_half_wheelbase_mm=float(
            config.get("fleet_spread_half_wheelbase_mm", default.tau_half_wheelbase_mm)
        ),
    )


class RobotEntry:
    """One robot's part of results.json, and what the fleet section needs of it."""

    def __init__(
        self,
        store: Store,
        cid: str,
        fleet: str,
        row: Mapping,
        arc_radius_mm: float,
        hands_off: bool = False,
    ):
        self.rid = row["robot_id"]
        self.hands_off = hands_off
        self.applied: RobotDimensions | None = None
        self.per_run: dict[str, list[float]] | None = None
        try:
            self.entry = self._build(store, cid, fleet, row, arc_radius_mm)
        except Exception as exc:  # noqa: BLE001 - one robot's bad data must not stop the others
            log.exception("robot %s: results cannot be computed", self.rid)
            self.applied = self.per_run = None
            self.entry = {
                "status": "failed",
                "reason": f"analysis error: {exc}",
                "truth": row["truth"],
                "runs": {"completed": len(store.runs(cid, self.rid, status="completed")),
                         "failed": len(store.runs(cid, self.rid, status="failed"))},
            }  # fmt: skip

    def _build(self, store: Store, cid: str, fleet: str, row: Mapping, arc_radius_mm: float):
        rid = self.rid
        runs = stored_runs(store, cid, rid)
        notes = store.notes(cid, rid)
        truth = {
            name: {k[len(pre) :]: v for k, v in notes.items() if k.startswith(pre)}
            for name, pre in (("truths", H.TRUTH_NOTE), ("rest_truths", H.REST_TRUTH_NOTE))
        }
        base_phase, base = phase_summary(runs, "baseline", hands_off=self.hands_off, **truth)
        post_phase, post = phase_summary(runs, "post", hands_off=self.hands_off, **truth)
        for label, phase in (("baseline", base_phase), ("post", post_phase)):
            why = H.not_measured(notes, label)
            if why is not None:
                phase["umbmark"]["not_measured"] = why
        estimates = store.estimates(cid, rid)
        hist = [p for p in store.params_history(fleet, rid) if p.campaign_id == cid]
        nominal = next((r.result.params for r in runs if r.phase == "baseline"), None)
        applied = None
        if hist and hist[-1].state == "in_force":
            p = hist[-1].params
            name = p.provenance.estimator
            applied = {**params_dims(p), "version": p.version, "estimator": name}
            if name in estimates:
                self.applied = applied_dimensions(p, estimates[name])
        cal = robot_runs(runs, ["calibration"], arc_radius_mm)
        if len(cal.circuits) >= 2:
            per_run = seed_estimate(cal.circuits).per_run
            self.per_run = {
                n: [pr.dimensions()[k] for pr in per_run] for k, n in enumerate(PARAM_NAMES)
            }
        return {
            "status": row["status"],
            "reason": row["reason"],
            "nominal": params_dims(nominal),
            "estimates": estimates,
            "applied": applied,
            "truth": row["truth"],
            "phases": {"baseline": base_phase, "calibrated": post_phase},
            "tests": robot_tests(base, post, base_phase, post_phase),
            **self._effort(store, cid, runs, notes),
            **({"adaptive": notes[ADAPTIVE_NOTE]} if ADAPTIVE_NOTE in notes else {}),
        }

    def _effort(self, store: Store, cid: str, runs: list[StoredRun], notes: dict) -> dict:
        """``operator_actions``, ``robot_time_s`` and the run counts (:mod:`.hands_off`)."""
        rows = store.runs(cid, self.rid)
        unfinished = [
            bus.decode(r.result, bus.RunResult)
            for r in rows
            if r.status != "completed" and r.result
        ]
        by_person = sum(
            1 for s in runs if s.measurement and s.measurement["source"] in H.PERSON_SOURCES
        )
        actions = H.action_counts(notes, self.hands_off, sum(r.attempt for r in rows), by_person)
        status = Counter(r.status for r in rows)
        return {
            "operator_actions": actions,
            "robot_time_s": H.robot_time_s([s.result for s in runs] + unfinished),
            "runs": {
                "completed": status["completed"],
                "failed": status["failed"],
                "skipped": status["skipped"],
            },
        }


def campaign_results(store: Store, cid: str, fleet: str, arc_radius_mm: float = 150.0) -> dict:
    """``results.json``'s content from what the store holds (also for ``report CAMPAIGN``)."""
    config = (store.campaign(cid) or {}).get("config") or {}
    hands_off = bool(config.get("hands_off", False))
    entries = [
        RobotEntry(store, cid, fleet, row, arc_radius_mm, hands_off) for row in store.robots(cid)
    ]
    fleet_part = fleet_section(
        {e.rid: e.applied for e in entries if e.applied is not None},
        {e.rid: e.per_run for e in entries if e.per_run is not None},
        fleet_prior(config),
    )
    return results_document(
        cid,
        fleet,
        {e.rid: e.entry for e in entries},
        fleet_part,
        strip_mm=float(config.get("strip_length_mm", 500)),
        track_scale=float(config.get("track_scale", 1.0)),
    )
