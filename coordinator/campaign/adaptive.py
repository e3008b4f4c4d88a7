"""The adaptive walk (``run-fleet --adaptive``): each robot drives only what it needs.

Replaces a :class:`~odocal.coordinator.campaign.runner.CampaignRunner`'s walk (as
:mod:`~odocal.coordinator.campaign.hands_off` does) and drives one
:class:`~odocal.coordinator.campaign.adaptive_policy.RobotPolicy` per robot over the bus,
through the runner's public API: the opening, the design's runs until the targets are met or
the budget is spent, the estimate (:meth:`CampaignRunner.estimate`) and its application
(:meth:`CampaignRunner.apply`), then the sequential test's post runs. Each run is planned in
the store when it is chosen (run ids as the fixed protocol's: circuits in phase
``calibration``, linear and UMBmark runs before the change in ``baseline``, everything after in
``post``; ordinals per phase, procedure and direction), driven with :meth:`do_run` on a track of
its kind, and the robot's record (:data:`~odocal.coordinator.results.adaptive.ADAPTIVE_NOTE`)
rewritten after it.

The fleet's noise (:mod:`~odocal.coordinator.estimation.fleet_noise`) is pooled here: each
robot's latest fit replaces its share of the pool after each of its runs, the final one when
its estimate is stored (note :data:`~odocal.coordinator.results.adaptive.FLEET_NOISE_NOTE`, so
a resume has it), and every design decision and estimate of every robot uses the pool as it is
then: the robots calibrated together learn the fleet's noise from each other from their
openings on, and later robots start from all of it. With limited
tracks a robot takes the best candidate whose track is free (``fallback`` in its record says
when that was not the best).

A resumed campaign replays each robot's completed runs into a new policy (in the order they
ended; each trace entry keeps why it was chosen, from the record before the stop, and says
``resumed``), skips runs planned but not completed (the design chooses again), and goes on; a
robot whose parameters were applied before the stop keeps its calibration's stop reason and
goes on with its post phase.
"""

from __future__ import annotations

import logging
import threading

import msgspec

from odocal.coordinator.campaign import adaptive_topup as AT
from odocal.coordinator.campaign.adaptive_policy import RobotPolicy
from odocal.coordinator.campaign.adaptive_settings import AdaptiveSettings, attended_noise
from odocal.coordinator.campaign.plan import TRACK_OF, RunSpec
from odocal.coordinator.campaign.runner import CampaignRunner, RobotFailed
from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import fleet_noise as FN
from odocal.coordinator.estimation.inputs import circuit_run, linear_run, umbmark_run
from odocal.coordinator.estimation.records import CampaignDesign, RobotRuns
from odocal.coordinator.results.adaptive import ADAPTIVE_NOTE, FLEET_NOISE_NOTE
from odocal.schemas import bus
from odocal.schemas.params import RobotParams

log = logging.getLogger(__name__)


def settings_of(runner: CampaignRunner) -> AdaptiveSettings:
    """The policy's settings from the campaign's configuration."""
    cfg = runner.cfg
    return AdaptiveSettings(
        target_se_radius_mm=cfg.target_se_radius_mm,
        target_se_half_wheelbase_mm=cfg.target_se_half_wheelbase_mm,
        study=CampaignDesign(
            circuit_ccw=cfg.circuit_runs_per_direction,
            circuit_cw=cfg.circuit_runs_per_direction,
            linear_runs=cfg.linear_runs,
            strip_mm=float(cfg.strip_length_mm) * cfg.track_scale,
            umbmark_ccw=cfg.umbmark_runs_per_direction,
            umbmark_cw=cfg.umbmark_runs_per_direction,
            umbmark_laps=cfg.umbmark_laps,
            umbmark_side_mm=float(cfg.square_side_mm),
        ),
        alpha=cfg.adaptive_alpha,
        budget_s=cfg.adaptive_budget_s,
        post_budget_s=cfg.adaptive_post_budget_s,
        circuit_mm=float(cfg.circuit_straight_mm) * cfg.track_scale,
        strip_mm=float(cfg.strip_length_mm) * cfg.track_scale,
        sides_mm=tuple(float(s) for s in cfg.adaptive_sides_mm),
        arc_radius_mm=runner.arc_radius_mm,
        track_scale_sd=cfg.track_scale_sd,
        durations=D.DurationModel(speed_mm_s=float(cfg.speed_mm_s)),
    )


def kind_of(result: bus.RunResult) -> D.RunKind:
    """The kind a completed result was (as chosen: the bus's size, not the print's scale)."""
    proc = result.procedure
    if proc not in ("circuit", "linear", "umbmark"):
        raise ValueError(f"{result.run_id}: not an adaptive run ({proc})")
    return D.RunKind(
        procedure=proc,  # type: ignore[arg-type]
        direction="ccw" if proc == "linear" else result.direction,
        laps=result.laps if proc == "umbmark" else 1,
        size_mm=float(result.size_mm),
    )


class AdaptiveWalk:
    """The adaptive walk of every robot of one runner, and the fleet's noise pool."""

    def __init__(self, runner: CampaignRunner, settings: AdaptiveSettings | None = None) -> None:
        self.r = runner
        self.settings = settings or settings_of(runner)
        self.stated = attended_noise(self.settings)
        self.lock = threading.Lock()
        self.pool = FN.NoisePool(self.stated)
        for rid in runner.robots:  # a resumed campaign's robots that taught the fleet already
            note = runner.store.notes(runner.cid, rid).get(FLEET_NOISE_NOTE)
            if note:
                self.pool.teach(msgspec.convert(note, FN.Contribution), final=True)

    def install(self) -> AdaptiveWalk:
        self.r.walk = self.walk
        return self

    def fleet(self) -> FN.FleetNoise:
        """The fleet's noise as pooled so far."""
        with self.lock:
            return self.pool.noise()

    def teach(self, rid: str, policy: RobotPolicy, final: bool = False) -> None:
        """Replace the robot's contribution to the pool by its latest fit (``final``: its
        estimate is stored; then the store keeps it too, for a resume)."""
        got = policy.contribution(rid)
        if final:
            self.r.store.put_note(self.r.cid, rid, FLEET_NOISE_NOTE, msgspec.to_builtins(got))
        with self.lock:
            self.pool.teach(got, final)

    # --- one robot ---------------------------------------------------------------------------
    def walk(self, rid: str) -> None:
        r = self.r
        nominal = r.in_force(rid)
        if nominal is None:
            raise RobotFailed("parameters in force unknown (no info reply)")
        policy = RobotPolicy(self.settings, nominal, stated=self.stated, fleet=self.fleet)
        applied = self._replay(rid, policy)
        r.set_status(rid, "calibration")
        if applied is None:
            while choices := policy.next_runs():
                self._drive(rid, policy, choices, post=False)
            self._note(rid, policy)  # the stop reason on record before the estimate
            if policy.estimate is None:
                raise RobotFailed(f"no estimate: {policy.stop_reason}")
            r.set_status(rid, "estimate")
            estimates = r.estimate(rid, lambda _camp: policy.estimates())
            self.teach(rid, policy, final=True)
            r.set_status(rid, "apply")
            applied = r.apply(rid, estimates)
        if policy.test is None:
            policy.start_post(applied)
        r.set_status(rid, "post")
        while choices := policy.next_posts():
            self._drive(rid, policy, choices, post=True)
        self._note(rid, policy)
        decision = policy.test.decision if policy.test is not None else "undecided"
        reason = "" if decision in ("improved", "not_off") else f"improvement {decision}"
        r.set_status(rid, "calibrated", reason)

    def _drive(self, rid: str, policy: RobotPolicy, choices: list[D.Choice], post: bool) -> None:
        """The best of ``choices`` whose track is free: plan it, drive it, tell the policy."""
        r = self.r
        wanted = list(dict.fromkeys(TRACK_OF[c.kind.procedure] for c in choices))
        slot = None
        while slot is None:
            r.check_stop()
            slot = r.pool.acquire(wanted, timeout=1.0)
        choice = next(c for c in choices if TRACK_OF[c.kind.procedure] == slot.kind)
        spec = self._plan(rid, choice.kind, post)
        try:
            r.do_run(spec, slot)
        finally:
            r.pool.release(slot)
        result, record = self._stored(spec.run_id)
        secs = max(0, result.t_end_ms - result.t_start_ms) / 1000.0
        add = policy.add_post if post else policy.add
        entry = add(choice.kind, record, result.params, secs, spec.run_id, choice)
        if choice is not choices[0]:
            entry["fallback"] = f"best was {choices[0].kind.key}, its track was busy"
        if not post:
            self.teach(rid, policy)
        self._note(rid, policy)

    def _plan(self, rid: str, kind: D.RunKind, post: bool) -> RunSpec:
        r = self.r
        phase = "post" if post else ("calibration" if kind.procedure == "circuit" else "baseline")
        same = [
            row
            for row in r.store.runs(r.cid, rid, phase)
            if row.procedure == kind.procedure and row.direction == kind.direction
        ]
        spec = RunSpec(
            r.cid,
            rid,
            phase,
            kind.procedure,
            kind.direction,
            len(same),  # type: ignore[arg-type]
            kind.laps,
            round(kind.size_mm),
        )
        r.store.plan_run(spec.run_id, r.cid, rid, phase, kind.procedure, kind.direction, len(same))
        with r.progress.lock:
            r.progress.runs_total += 1
        return spec

    def _stored(self, run_id: str) -> tuple[bus.RunResult, RobotRuns]:
        """A completed run's result and its estimator record."""
        r = self.r
        row = r.store.run(run_id)
        assert row is not None and row.result, run_id
        res = bus.decode(row.result, bus.RunResult)
        scale = r.cfg.track_scale
        if res.procedure == "circuit":
            return res, RobotRuns(circuits=(circuit_run(res, r.arc_radius_mm, scale),))
        if res.procedure == "linear":
            return res, RobotRuns(linears=(linear_run(res, scale),))
        m = r.store.measurement(run_id)
        if m is None:
            raise RobotFailed(f"{run_id}: completed without its end-pose measurement")
        return res, RobotRuns(umbmarks=(umbmark_run(res, m),))

    def _note(self, rid: str, policy: RobotPolicy) -> None:
        self.r.store.put_note(self.r.cid, rid, ADAPTIVE_NOTE, policy.summary())

    # --- resume ------------------------------------------------------------------------------
    def _replay(self, rid: str, policy: RobotPolicy) -> RobotParams | None:
        """Feed the robot's completed runs to ``policy`` (oldest first); skip the planned ones
        left over; the parameters applied by this campaign if it got that far."""
        r = self.r
        rows = r.store.runs(r.cid, rid)
        for row in rows:
            if row.status in ("planned", "running", "aborted"):
                spec = RunSpec(r.cid, rid, row.phase, row.procedure, row.direction, row.ordinal)  # type: ignore[arg-type]
                r.skip(spec, "resumed: the adaptive design chooses again")
        done = sorted((x for x in rows if x.status == "completed"), key=lambda x: x.ended_at or 0)
        pre = [x for x in done if x.phase != "post"]
        post = [x for x in done if x.phase == "post"]
        before = r.store.notes(r.cid, rid).get(ADAPTIVE_NOTE) or {}
        chosen = {e.get("run_id"): e for e in before.get("runs", [])}
        policy.top_up = AT.from_note(before.get("top_up"))  # the block runs stay its runs
        for row in pre:
            self._replay_one(policy, row.run_id, False, chosen.get(row.run_id))
        applied = self._applied(rid)
        if applied is None:
            return None
        # calibration ended before the stop: its reason is the record's, or (a record written
        # before it was known) the policy's answer on the same runs
        policy.stop_reason = before.get("stop", "")
        if not policy.stop_reason:
            policy.next_runs()  # sets it, unless the pool has moved since
            policy.stop_reason = policy.stop_reason or "applied before the resume"
        if r.store.estimates(r.cid, rid) and policy.estimate is not None:
            policy.start_post(applied)
            for row in post:
                self._replay_one(policy, row.run_id, True, chosen.get(row.run_id))
        return applied

    def _replay_one(self, policy: RobotPolicy, run_id: str, post: bool, was: dict | None) -> None:
        """One completed run into ``policy``; its trace entry keeps why it was chosen (``was``,
        the record before the stop) and says it was replayed (``resumed``)."""
        result, record = self._stored(run_id)
        secs = max(0, result.t_end_ms - result.t_start_ms) / 1000.0
        add = policy.add_post if post else policy.add
        entry = add(kind_of(result), record, result.params, secs, run_id)
        if was is not None:  # why it was chosen, and what was predicted then
            keep = ("why", "expected_gain", "gain_per_s", "predicted_se_mm", "fallback",
                    "expected_log_e", "log_e_per_s")  # fmt: skip
            entry |= {k: was[k] for k in keep if k in was}
        entry["resumed"] = True

    def _applied(self, rid: str) -> RobotParams | None:
        r = self.r
        hist = [p for p in r.store.params_history(r.fleet, rid) if p.campaign_id == r.cid]
        return hist[-1].params if hist and hist[-1].state == "in_force" else None
