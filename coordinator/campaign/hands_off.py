"""The hands-off walk: one placement per robot, then the whole protocol run after run by itself.

A robot holds one ``station`` (:class:`~odocal.coordinator.campaign.track_pool.TrackPool`,
``--tracks station=N``) from its placement to its end and drives the chain of
:func:`~odocal.coordinator.campaign.plan.hands_off_plan`: calibration circuits with
``turn_around``\\ s, a ``move`` to the UMBmark start, the baseline ``umbmark_target`` runs (each
after a ``move`` planned from the previous end fix, :mod:`~odocal.coordinator.campaign.moves`),
estimate, apply, the post UMBmarks, a ``move`` to the approach line, the post circuits.

A person is asked (:class:`HandsOffStart`) only when the robot is not where the next run
starts: the first run; the retry of a run that started and failed (``line_lost``,
``target_not_found``, an unusable pose fix, a timeout: the robot stopped somewhere); the run
after a transition that failed (a transition is not retried); the first run after a resume.
Each ask is one placement, recorded with its reason (note
:data:`~odocal.coordinator.results.hands_off.ACTIONS_NOTE`) — the attended path that exists:
``operator.place`` and ``start_on_button``. Refusals (the run never started) retry as they are.

Before each UMBmark block the capture check predicts, from the circuits' estimate and the
parameters in force, where the search would start; a robot the target cannot catch is not sent
(its UMBmarks are ``skipped`` with the prediction, note
:data:`~odocal.coordinator.results.hands_off.CAPTURE_NOTE`).

In simulation the simulator publishes each completed ``umbmark_target`` run's noise-free ε
(``note="truth"``); the walk waits for it before the run is stored, so results.json can score
the pose fix (it is never a measurement).
"""

from __future__ import annotations

import logging
from dataclasses import replace

from odocal.coordinator.campaign import moves as M
from odocal.coordinator.campaign.plan import RunSpec, hands_off_plan
from odocal.coordinator.campaign.retry import Outcome
from odocal.coordinator.campaign.runner import CampaignRunner, RobotFailed
from odocal.coordinator.campaign.track_pool import TrackSlot
from odocal.coordinator.estimation import borenstein
from odocal.coordinator.estimation.estimate import estimate_all, with_scale_uncertainty
from odocal.coordinator.estimation.inputs import linears_from_circuits, robot_runs
from odocal.coordinator.estimation.line_target import line_target_measurement, predict_umbmark_error
from odocal.coordinator.estimation.records import RobotRuns
from odocal.coordinator.fleet_bus import RobotLost
from odocal.coordinator.results.hands_off import ACTIONS_NOTE, CAPTURE_NOTE
from odocal.schemas import bus
from odocal.schemas.params import ParamsError

log = logging.getLogger(__name__)

#: How long a completed ``umbmark_target`` run waits for the simulator's truth (s, wall clock).
TRUTH_TIMEOUT_S = 10.0
#: Run states after which a transition is over (not driven again).
OVER = ("completed", "skipped", "failed")


class HandsOffStart:
    """Starts the tries of one robot's chain; asks a person only when it must.

    ``need`` is why the robot is not where the next run starts (``""``: it is); ``waiting``
    whether a person placed it for the try in progress (it then waits for its button).
    """

    def __init__(self, walk: HandsOffWalk, rid: str, need: str) -> None:
        self.walk = walk
        self.rid = rid
        self.need = need
        self.waiting = False

    def start(self, spec: RunSpec, slot: TrackSlot) -> bool:
        if self.need:
            self.walk.ask_placement(spec, slot, self.need)
            self.need, self.waiting = "", True
        return self.waiting

    def failed(self, spec: RunSpec, outcome: Outcome) -> None:
        if outcome.kind == "refused":  # never started: the robot is where it was
            return
        self.waiting = False
        self.need = f"{spec.run_id}: {outcome.reason}"

    def done(self) -> None:
        self.waiting = False


class HandsOffWalk:
    """Replaces a :class:`~odocal.coordinator.campaign.runner.CampaignRunner`'s walk with the
    hands-off chain (:meth:`install`)."""

    def __init__(self, runner: CampaignRunner) -> None:
        self.r = runner
        cfg = runner.cfg
        self.approach_mm = float(cfg.station_approach_mm)
        self.circuit_y_mm = 2.0 * runner.arc_radius_mm
        self.sim = bool(runner.truths)

    def install(self) -> HandsOffWalk:
        self.r.walk = self.walk
        return self

    # --- a person ----------------------------------------------------------------------------
    def ask_placement(self, spec: RunSpec, slot: TrackSlot, why: str) -> None:
        """Ask the operator to place the robot for ``spec``; count it with its reason."""
        log.info("%s: asking a person to place %s (%s)", spec.run_id, spec.robot_id, why)
        self.r.operator.place(spec, slot)
        notes = self.r.store.notes(self.r.cid, spec.robot_id).get(ACTIONS_NOTE) or {}
        asked = list(notes.get("placements") or [])
        asked.append({"run_id": spec.run_id, "why": why})
        body = {**notes, "placements": asked}
        self.r.store.put_note(self.r.cid, spec.robot_id, ACTIONS_NOTE, body)

    # --- the chain ---------------------------------------------------------------------------
    def walk(self, rid: str) -> None:
        """One robot's chain on one station (raises RobotFailed as the attended walk does)."""
        plan = hands_off_plan(self.r.cfg, self.r.cid, rid)
        slot = self._station()
        try:
            chain = _Chain(self, rid, slot)
            self.r.set_status(rid, "calibration")
            chain.block(plan.calibration)
            chain.umbmarks("baseline", plan.baseline)
            self.r.set_status(rid, "estimate")
            estimates = self.r.estimate(rid, lambda camp: self.estimate_all(rid, camp))
            self.r.set_status(rid, "apply")
            self.r.apply(rid, estimates)
            chain.umbmarks("post", plan.post_umbmark)
            chain.block(plan.post_circuits)
            self.r.set_status(rid, "calibrated")
        finally:
            self.r.pool.release(slot)

    def estimate_all(self, rid: str, camp: RobotRuns) -> dict:
        """Every estimator, as attended; Borenstein's UMBmark correction gets its mean-radius
        factor from the calibration circuits' first straights (there is no strip: those are
        the baseline's linear samples; the joint estimator has the circuits themselves)."""
        ests = self.r.estimate_all(camp)
        cal = [s.result for s in self.r.stored_runs(rid) if s.phase == "calibration"]
        lin = linears_from_circuits(cal, track_scale=self.r.cfg.track_scale)
        if "umbmark" in ests and lin:
            m, se = borenstein.mean_radius_factor_from_linear(list(lin))
            e = borenstein.borenstein_correction(
                list(camp.umbmarks), mean_radius_factor=m, mean_radius_factor_se=se
            ).estimate
            ests["umbmark"] = with_scale_uncertainty(e, self.r.cfg.track_scale_sd)
        return ests

    def _station(self) -> TrackSlot:
        while True:
            self.r.check_stop()
            slot = self.r.pool.acquire(["station"], timeout=1.0)
            if slot is not None:
                return slot


class _Chain:
    """One robot's walk: where it is (target frame, ``None`` when not known) and its starts."""

    def __init__(self, walk: HandsOffWalk, rid: str, slot: TrackSlot) -> None:
        self.w, self.r, self.rid, self.slot = walk, walk.r, rid, slot
        rows = self.r.store.runs(self.r.cid, rid)
        self.status = {row.run_id: row.status for row in rows}
        resumed = any(s in ("completed", "skipped") for s in self.status.values())
        first = (
            "resumed: where the robot is is not known" if resumed else "placement on the station"
        )
        self.starts = HandsOffStart(walk, rid, first)
        self.pose: tuple[float, float, float] | None = None
        #: the robot's true motion against its odometry, for planning moves (estimated)
        self.scale = M.DriveScale()

    def block(self, specs: tuple[RunSpec, ...]) -> None:
        """Drive ``specs`` in order; the block's phase becomes the robot's status."""
        for k, spec in enumerate(specs):
            if k == 0 or spec.phase != specs[k - 1].phase:
                self.r.set_status(self.rid, spec.phase)
            state = self.status.get(spec.run_id)
            if state == "completed":
                self._remember(spec, self._stored(spec))
            elif state == "skipped":
                continue
            elif spec.transition:
                if state not in OVER:
                    self._transition(spec, _next_measured(specs, k))
            else:
                self._measured(spec)

    def umbmarks(self, phase: str, specs: tuple[RunSpec, ...]) -> None:
        """A UMBmark block, unless the capture check says the target cannot catch the robot."""
        pending = [s for s in specs if self.status.get(s.run_id) not in OVER]
        if pending:
            check = self._capture(phase, specs)
            if check is not None and not check.measurable:
                log.warning("%s %s: %s", self.rid, phase, check.reason)
                for s in pending:
                    self.r.skip(s, check.reason)
                    self.status[s.run_id] = "skipped"
        self.block(specs)

    # --- runs --------------------------------------------------------------------------------
    def _measured(self, spec: RunSpec) -> None:
        check = self._truth if spec.procedure == "umbmark_target" and self.w.sim else None
        self.r.do_run(spec, self.slot, starts=self.starts, check=check)
        self.starts.done()
        self.status[spec.run_id] = "completed"
        self._remember(spec, self._stored(spec))

    def _transition(self, spec: RunSpec, nxt: RunSpec | None) -> None:
        if nxt is None or self.starts.need:
            why = "not needed: the chain ends" if nxt is None else "a person places the robot"
            self.r.skip(spec, f"{why} for {nxt.run_id if nxt else 'nothing'}")
            return
        goal = None
        if spec.procedure == "move":
            goal = M.UMBMARK_START if nxt.procedure == "umbmark_target" else M.APPROACH_POSE
            if self.pose is None:
                self.starts.need = f"{spec.run_id}: the robot's pose is not known"
                self.r.skip(spec, "the robot's pose is not known: a person places it")
                return
            mv = M.plan_move(self.pose, goal, self.scale)
            if not mv.needed:
                self.r.skip(spec, "not needed: the robot is at the next start")
                return
            spec = replace(spec, turn_deg=mv.turn_deg, distance_mm=mv.distance_mm,
                           final_turn_deg=mv.final_turn_deg)  # fmt: skip
        try:
            self.r.do_run(spec, self.slot, starts=self.starts, max_attempts=1)
        except RobotFailed as exc:  # not retried: a person places the robot for the next run
            log.warning("%s: %s; a person places the robot for %s", self.rid, exc, nxt.run_id)
            self.pose = None
            return
        self.starts.done()
        self.status[spec.run_id] = "completed"
        self.pose = goal

    def _truth(self, spec: RunSpec, result: bus.RunResult) -> str:
        """Simulation: wait for the run's truth (stored as a note by the runner's hook)."""
        try:
            got = self.r.bus.wait_measurement(spec.run_id, spec.robot_id, TRUTH_TIMEOUT_S)
        except RobotLost:
            got = None
        if got is None:
            log.warning("%s: no truth from the simulator within %.0f s", spec.run_id,
                        TRUTH_TIMEOUT_S)  # fmt: skip
        return ""

    def _stored(self, spec: RunSpec) -> bus.RunResult:
        row = self.r.store.run(spec.run_id)
        return bus.decode(row.result, bus.RunResult)

    def _remember(self, spec: RunSpec, result: bus.RunResult) -> None:
        """Where the run left the robot (target frame), for the next ``move``."""
        if spec.procedure == "circuit":
            self.pose = M.after_circuit(
                spec.direction, M.overrun_mm(result), self.w.approach_mm, self.w.circuit_y_mm
            )
        elif spec.procedure == "umbmark_target":
            self.pose = tuple(float(v) for v in line_target_measurement(result).rest_pose)
        elif spec.procedure == "turn_around":
            self.pose = None  # at a circuit's start: the circuit needs no pose

    # --- the capture check -------------------------------------------------------------------
    def _capture(self, phase: str, specs: tuple[RunSpec, ...]) -> M.CaptureCheck | None:
        """Predict each direction's ε from the robot's estimate and the parameters in force."""
        umb = [s for s in specs if s.procedure == "umbmark_target"]
        in_force = self.r.in_force(self.rid)
        dims = self._estimated(phase)
        if not umb or in_force is None or dims is None:
            return None
        self.scale = M.DriveScale.of(dims, in_force.dimensions())
        try:
            truth = in_force.with_dimensions(
                *dims, version=in_force.version, provenance=in_force.provenance
            )
        except ParamsError as exc:
            log.warning("%s %s: no capture check, estimate out of bounds: %s", self.rid, phase, exc)
            return None
        laps, side = umb[0].laps, float(umb[0].size_mm)
        predicted = {
            d: tuple(predict_umbmark_error(truth, in_force, d, laps, side)) for d in ("cw", "ccw")
        }
        check = M.capture_check(predicted)
        body = {**check.as_dict(), "estimate": list(dims), "params_version": in_force.version}
        self.r.store.put_note(self.r.cid, self.rid, CAPTURE_NOTE + phase, body)
        return check

    def _estimated(self, phase: str) -> tuple[float, float, float] | None:
        """The robot's dimensions as known before the block: the calibration circuits'
        estimate for the baseline, the applied estimate for the post phase."""
        if phase == "post":
            stored = self.r.store.estimates(self.r.cid, self.rid)
            name = self.r.applier.choose(stored) if stored else None
            e = stored.get(name) if name else None
            return tuple(e[p]["value"] for p in _PARAMS) if e else None
        camp = robot_runs(self.r.stored_runs(self.rid), ["calibration"], self.r.arc_radius_mm)
        ests = estimate_all(camp, scale_sd=self.r.cfg.track_scale_sd) if camp.circuits else {}
        e = ests.get("joint") or ests.get("seed")
        return tuple(float(v) for v in e.values) if e else None


_PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")


def _next_measured(specs: tuple[RunSpec, ...], k: int) -> RunSpec | None:
    """The first run after ``specs[k]`` that is not a transition."""
    return next((s for s in specs[k + 1 :] if not s.transition), None)
