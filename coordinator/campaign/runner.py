"""Run one calibration campaign over the fleet on the bus.

Each robot gets a worker thread that walks the seed's protocol
(:mod:`~odocal.coordinator.campaign.plan`): baseline → calibration → estimate → apply
(:mod:`~odocal.coordinator.campaign.apply`) → post-calibration. Tracks are shared through a
:class:`~odocal.coordinator.campaign.track_pool.TrackPool`. Each run is tried until it
completes or its :class:`~odocal.coordinator.campaign.retry.RetryBudget` is spent; then the
robot is marked failed with the reason and the others carry on. Everything is written to the
:class:`~odocal.coordinator.store.Store` before it is acted on: results and events by the bus
hooks as they arrive (:class:`~odocal.coordinator.campaign.inbox.RunInbox`), run states by the
workers.

The walk of one robot is :meth:`CampaignRunner.attended_walk` unless :attr:`~CampaignRunner.walk`
is replaced (the hands-off chain, :mod:`~odocal.coordinator.campaign.hands_off`, drives its
runs through :meth:`~CampaignRunner.do_run` with its own :class:`StartPolicy`).

Resuming (``run-fleet --resume``) re-creates the workers; each skips the runs the store holds
as ``completed`` (each exactly once), reuses stored estimates and parameter approvals, and
redoes the rest.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping

import msgspec

from odocal.coordinator.campaign.apply import ApplyError, ParamsApplier
from odocal.coordinator.campaign.inbox import RunInbox
from odocal.coordinator.campaign.operator import AttendedStart, AutoOperator, Operator, StartPolicy
from odocal.coordinator.campaign.plan import (
    CampaignConfig,
    RunSpec,
    campaign_runs,
    phase_runs,
    run_cmd,
)
from odocal.coordinator.campaign.progress import Progress
from odocal.coordinator.campaign.result_check import result_problem
from odocal.coordinator.campaign.retry import (
    COMPLETED,
    Outcome,
    RetryBudget,
    failed,
    lost,
    refused,
)
from odocal.coordinator.campaign.track_pool import TrackPool, TrackSlot
from odocal.coordinator.estimation.estimate import estimate_all
from odocal.coordinator.estimation.inputs import StoredRun, robot_runs
from odocal.coordinator.estimation.records import RobotRuns
from odocal.coordinator.fleet_bus import FleetBus, RobotLost
from odocal.coordinator.results.document import estimate_to_dict
from odocal.coordinator.results.from_store import campaign_results, stored_runs
from odocal.coordinator.store import Store, StoreError
from odocal.schemas import bus
from odocal.schemas.params import RobotParams

log = logging.getLogger(__name__)

#: Run states that count as over (the progress and the ETA).
OVER_STATES = ("completed", "skipped")
#: ``info`` asked this often (1 s apart) whether a run whose acceptance timed out runs anyway.
LATE_INFO_TRIES = 3


class RobotFailed(RuntimeError):
    """A robot cannot finish the campaign; the message is the reason recorded."""


class CampaignStopped(RuntimeError):
    """The campaign was stopped (a signal): nothing is marked failed, ``--resume`` continues."""


class CampaignRunner:
    """One campaign: robots, config, store, bus.

    Parameters
    ----------
    truths
        Simulation only: robot id → true dimensions (for ``results.json``).
    on_change
        Called (from worker threads) whenever progress changes.
    """

    def __init__(
        self,
        store: Store,
        fleet_bus: FleetBus,
        campaign_id: str,
        fleet: str,
        robots: list[str],
        config: CampaignConfig,
        *,
        operator: Operator | None = None,
        truths: Mapping[str, dict] | None = None,
        arc_radius_mm: float = 150.0,
        reconnect_timeout_s: float = 60.0,
        on_change: Callable[[Progress], None] | None = None,
    ) -> None:
        self.store = store
        self.bus = fleet_bus
        self.cid = campaign_id
        self.fleet = fleet
        self.robots = sorted(robots)
        self.cfg = config
        self.operator = operator or AutoOperator()
        self.truths = dict(truths or {})
        self.arc_radius_mm = arc_radius_mm
        self.reconnect_timeout_s = reconnect_timeout_s
        self.pool = TrackPool(config.tracks)
        self.applier = ParamsApplier(store, fleet_bus, fleet, campaign_id, config.estimator)
        self.progress = Progress()
        #: one robot's walk through the campaign (``rid -> None``; raises RobotFailed)
        self.walk: Callable[[str], None] = self.attended_walk
        self.attended = AttendedStart(self.operator)
        self._on_change = on_change or (lambda _p: None)
        #: called once every robot's runs are over, before the results are computed
        self.on_runs_done: Callable[[], None] | None = None
        self._stop = threading.Event()
        self.store_error: StoreError | None = None
        #: what the bus brings is stored by it, for this campaign's open runs only
        self.inbox = RunInbox(store, fleet_bus, campaign_id)

    @property
    def refused(self) -> Counter[str]:
        """Messages not stored because they did not belong (by kind; :class:`RunInbox`)."""
        return self.inbox.refused

    # --- the campaign ------------------------------------------------------------------------
    def start(self) -> None:
        """Create the campaign in the store if new (idempotent for a resume)."""
        if self.store.campaign(self.cid) is None:
            self.store.create_campaign(self.cid, self.fleet, msgspec.to_builtins(self.cfg))
        for rid in self.robots:
            self.store.add_robot(self.cid, rid, truth=self.truths.get(rid))
            specs = campaign_runs(self.cfg, self.cid, rid)
            over = [r.run_id for r in self.store.runs(self.cid, rid) if r.status in OVER_STATES]
            self.progress.planned(rid, len(specs), over)
            for spec in specs:
                self.store.plan_run(
                    spec.run_id,
                    self.cid,
                    rid,
                    spec.phase,
                    spec.procedure,
                    spec.direction,
                    spec.ordinal,
                )
        rows = self.store.runs(self.cid)
        self.progress.runs_total = len(rows)
        self.progress.runs_done = sum(r.status in OVER_STATES for r in rows)

    def run(self) -> dict:
        """Run every robot to the end; return ``results.json``'s content."""
        self.start()
        threads = [
            threading.Thread(target=self._robot, args=(rid,), name=f"robot-{rid}", daemon=True)
            for rid in self.robots
        ]
        for t in threads:
            t.start()
        try:
            for t in threads:
                t.join()
        finally:
            self.inbox.close()  # every event that came is in the store before the results
        if self.store_error is not None:
            raise StoreError(
                f"campaign {self.cid} stopped: {self.store_error}. Nothing is half-written; "
                f"continue with run-fleet --resume {self.cid} once the store is writable"
            )
        if self._stop.is_set():
            raise CampaignStopped(f"campaign {self.cid} stopped")
        if self.on_runs_done is not None:
            self.on_runs_done()
        t0 = time.perf_counter()
        results = self.results()
        log.info("results of %d robots in %.1f s", len(self.robots), time.perf_counter() - t0)
        failed = all(r["status"] == "failed" for r in results["robots"].values())
        self.store.set_campaign_status(self.cid, "failed" if failed else "completed")
        self.publish_progress("failed" if failed else "done")
        return results

    def abort(self) -> None:
        """Stop the campaign in order: every wait returns, runs in progress are stopped on the
        robots and recorded ``aborted`` (not failed), robots keep their phase for a resume."""
        self._stop.set()
        self.bus.cancel_waits()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def check_stop(self) -> None:
        if self._stop.is_set():
            raise CampaignStopped("campaign stopped")

    def _robot(self, rid: str) -> None:
        try:
            row = next(r for r in self.store.robots(self.cid) if r["robot_id"] == rid)
            if row["status"] == "calibrated":
                return
            self.walk(rid)
        except StoreError as exc:
            # the store cannot be written (disk full, read-only): stop everything cleanly;
            # SQLite's atomic commits left nothing half-written, and --resume continues
            log.error("robot %s: store error, stopping the campaign: %s", rid, exc)
            with self.progress.lock:
                self.store_error = self.store_error or exc
            self.abort()
        except CampaignStopped:
            log.info("robot %s: stopped with the campaign (resumable)", rid)
        except RobotFailed as exc:
            if self._stop.is_set():  # a wait cut short by the stop, not the robot's fault
                log.info("robot %s: stopped with the campaign (resumable)", rid)
                return
            log.error("robot %s failed: %s", rid, exc)
            self.set_status(rid, "failed", str(exc))
        except Exception as exc:  # noqa: BLE001 - one robot's bug must not stop the fleet
            log.exception("robot %s: unexpected error", rid)
            self.set_status(rid, "failed", f"internal error: {exc!r}")

    def attended_walk(self, rid: str) -> None:
        """The seed's protocol for one robot: each run on a track of its kind."""
        self._phase(rid, "baseline")
        self._phase(rid, "calibration")
        self.set_status(rid, "estimate")
        estimates = self.estimate(rid)
        self.set_status(rid, "apply")
        self.apply(rid, estimates)
        if self.cfg.post_calibration:
            self._phase(rid, "post")
        self.set_status(rid, "calibrated")

    def set_status(self, rid: str, status: str, reason: str = "") -> None:
        self.store.set_robot_status(self.cid, rid, status, reason)
        self.progress.set_phase(rid, status, reason)
        self._changed()

    def _changed(self) -> None:
        self._on_change(self.progress)
        self.publish_progress()

    def publish_progress(self, state: str = "running") -> None:
        """``campaign/<cid>/progress``: runs done of total and each robot's phase."""
        with self.progress.lock:
            robots = dict(self.progress.robots)
            done, total = self.progress.runs_done, self.progress.runs_total
        phases = set(robots.values())
        phase = phases.pop() if len(phases) == 1 else "mixed"
        self.bus.publish_progress(
            bus.CampaignProgress(
                campaign_id=self.cid,
                fleet=self.fleet,
                phase=phase,
                state=state,
                runs_done=done,
                runs_total=total,
                robots=robots,
                t_unix_s=time.time(),
            )
        )

    # --- runs --------------------------------------------------------------------------------
    def _phase(self, rid: str, phase: str) -> None:
        self.set_status(rid, phase)
        done = {r.run_id for r in self.store.runs(self.cid, rid, phase, status="completed")}
        pending = [s for s in phase_runs(self.cfg, self.cid, rid, phase) if s.run_id not in done]
        while pending:
            self.check_stop()
            kinds = list(dict.fromkeys(s.track for s in pending))
            slot = self.pool.acquire(kinds, timeout=1.0)
            if slot is None:
                continue
            spec = next(s for s in pending if s.track == slot.kind)
            try:
                self.do_run(spec, slot)
            finally:
                self.pool.release(slot)
            pending.remove(spec)

    def in_force(self, rid: str) -> RobotParams | None:
        p = self.bus.params_in_force(rid)
        if p is None:
            info = self.bus.info(rid)
            p = info.params if info is not None else None
        return p

    def do_run(
        self,
        spec: RunSpec,
        slot: TrackSlot,
        *,
        starts: StartPolicy | None = None,
        check: Callable[[RunSpec, bus.RunResult], str] | None = None,
        max_attempts: int | None = None,
    ) -> None:
        """Try ``spec`` until it completes or its :class:`RetryBudget` is spent (then the run
        is ``failed`` and :class:`RobotFailed` raised).

        ``starts`` readies each try (default :class:`AttendedStart`); ``check`` judges a
        completed result beyond :func:`result_problem` (``""``: usable); ``max_attempts``
        overrides the campaign's.
        """
        starts = starts or self.attended
        budget = RetryBudget(max_attempts or self.cfg.max_attempts)
        while not budget.exhausted:
            self.check_stop()
            label = f"{spec.procedure} {spec.direction}"
            self.progress.trying(spec.robot_id, label, str(slot), budget.attempts + 1)
            self._on_change(self.progress)
            outcome = self._attempt(spec, slot, starts, check)
            if outcome.kind == "completed":
                return
            self.inbox.flush()  # the try's events, judged while its run was still open
            if self._stop.is_set():
                self.bus.stop(spec.robot_id, "coordinator: campaign stopped")
                self.store.abort_run(spec.run_id, "campaign stopped")
                raise CampaignStopped("campaign stopped")
            self.store.abort_run(spec.run_id, outcome.reason)
            self.progress.problem(spec.robot_id, outcome.reason)
            costly = budget.charge(outcome)
            if costly:
                log.warning("%s attempt %d: %s", spec.run_id, budget.attempts, outcome.reason)
            else:
                log.warning("%s: %s; not an attempt, retrying", spec.run_id, outcome.reason)
            if outcome.kind == "refused":
                self._after_refusal(spec, outcome, costly)
            elif outcome.kind == "lost" and not costly:
                self._after_loss(spec, outcome)
            starts.failed(spec, outcome)
        last = budget.last.reason if budget.last else ""
        self.store.abort_run(spec.run_id, last, final=True)
        raise RobotFailed(f"{spec.run_id}: {budget.attempts} attempts failed, last: {last}")

    def skip(self, spec: RunSpec, reason: str) -> None:
        """Leave a planned run undone for good, saying why (it counts as over)."""
        self.store.abort_run(spec.run_id, reason, skipped=True)
        self.progress.run_done(spec.robot_id, spec.run_id)
        self._changed()

    def _attempt(self, spec: RunSpec, slot: TrackSlot, starts: StartPolicy, check) -> Outcome:
        """One try of ``spec``: ready the robot, start the run, wait for its result."""
        rid, run_id = spec.robot_id, spec.run_id
        if not self.bus.wait_alive(rid, self.reconnect_timeout_s):
            raise RobotFailed(f"agent not on the bus for {self.reconnect_timeout_s:.0f} s")
        button = starts.start(spec, slot)
        params = self.in_force(rid)
        self.store.start_run(run_id, params.version if params else None)
        reply = self.bus.run(rid, run_cmd(spec, self.cfg, button))
        if reply.status != "accepted" and not self._accepted_late(reply, rid, run_id):
            return refused(reply.code, reply.reason)
        try:
            result = self.bus.wait_result(
                run_id, rid, self.cfg.run_timeout_s, serial_run_id=reply.serial_run_id or None
            )
        except RobotLost as exc:
            return lost(str(exc))
        if result is None:
            self.bus.stop(rid, "coordinator: run timed out")
            self.bus.wait_idle(rid, 30.0)
            return failed(f"no result within {self.cfg.run_timeout_s:.0f} s")
        if result.status != "completed":
            return failed(f"aborted: {result.abort_reason or 'unknown'}")
        problem = result_problem(result) or (check(spec, result) if check else "")
        if problem:
            return failed(f"unusable result: {problem}")
        if spec.procedure == "umbmark" and not self._measured(spec):
            return failed("no end-pose measurement")
        self.inbox.flush()
        if self.store.complete_run(run_id, self.bus_raw(result)):
            self.progress.run_done(rid, run_id)
            self._changed()
        return COMPLETED

    def _accepted_late(self, reply: bus.CmdReply, rid: str, run_id: str) -> bool:
        """Whether a run whose acceptance did not come in time (a loaded bus) runs anyway: the
        agent's ``info`` names it as its current run (then its result is waited for, not a
        second run started)."""
        if reply.code != "timeout":
            return False
        for _ in range(LATE_INFO_TRIES):  # the agent may not have reached the command yet
            info = self.bus.info(rid)
            if info is not None and info.current_run_id == run_id:
                log.info("%s: accepted after the command's timeout; waiting for its result", run_id)
                return True
            if self._stop.wait(1.0):
                return False
        return False

    def _after_refusal(self, spec: RunSpec, outcome: Outcome, costly: bool) -> None:
        """Make the robot ready for the next try after a refusal."""
        rid = spec.robot_id
        if outcome.code in ("busy", "timeout"):
            # slow, not broken: the robot may be running an earlier attempt whose acceptance
            # came too late (a loaded bus); stop it and wait until it is idle
            self.bus.stop(rid, "coordinator: robot busy before a new run")
            self.bus.wait_idle(rid, 30.0)
        if costly or not outcome.robot_away:
            return
        self._await_return(spec, outcome)

    def _after_loss(self, spec: RunSpec, outcome: Outcome) -> None:
        """The agent left the bus mid-run: wait for it to come back, then stop the robot (it
        may still be driving the lost try) and wait until it is idle."""
        self._await_return(spec, outcome)
        self.bus.stop(spec.robot_id, "coordinator: the link was lost during the run")
        self.bus.wait_idle(spec.robot_id, 30.0)

    def _await_return(self, spec: RunSpec, outcome: Outcome) -> None:
        """Until the robot's agent is reachable again (:class:`RobotFailed` if not in time)."""
        if not self._wait_reachable(spec.robot_id, self.reconnect_timeout_s):
            self.check_stop()
            raise RobotFailed(
                f"{spec.run_id}: {outcome.reason}, and not back within "
                f"{self.reconnect_timeout_s:.0f} s"
            )

    def _wait_reachable(self, rid: str, timeout: float) -> bool:
        """Until the robot's agent answers ``info`` with its serial link connected."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self._stop.is_set():
            info = self.bus.info(rid, timeout=1.0)
            if info is not None and info.link.state == "connected":
                return True
            self._stop.wait(0.25)  # poll period; an abort ends the wait at once
        return False

    def bus_raw(self, result: bus.RunResult) -> bytes:
        """The result payload as persisted by the hook (re-encoded if the hook missed it)."""
        row = self.store.run(result.run_id)
        return row.result if row is not None and row.result else bus.encode(result)

    def _measured(self, spec: RunSpec) -> bool:
        if self.store.measurement(spec.run_id) is not None:
            return True
        rec = self.operator.measure(spec)
        if rec is not None:
            self.store.add_measurement(
                spec.run_id, spec.robot_id, rec.x_mm, rec.y_mm, rec.theta_deg, "operator"
            )
            return True
        timeout = 60.0 if isinstance(self.operator, AutoOperator) else 24 * 3600.0
        try:
            m = self.bus.wait_measurement(spec.run_id, spec.robot_id, timeout)
        except RobotLost:
            m = None
        return m is not None or self.store.measurement(spec.run_id) is not None

    # --- estimation and parameters -----------------------------------------------------------
    def stored_runs(self, rid: str) -> list[StoredRun]:
        return stored_runs(self.store, self.cid, rid)

    def estimate(self, rid: str, compute: Callable[[RobotRuns], dict] | None = None) -> dict:
        """The robot's stored estimates, computing them first (``compute``: from its baseline
        and calibration runs to estimates; default every estimator the data allows)."""
        stored = self.store.estimates(self.cid, rid)
        if stored:
            return stored
        runs = self.stored_runs(rid)
        camp = robot_runs(
            runs, ["baseline", "calibration"], self.arc_radius_mm, self.cfg.track_scale
        )
        ests = (compute or self.estimate_all)(camp)
        if not ests:
            raise RobotFailed("not enough completed runs to estimate anything")
        for name, e in ests.items():
            self.store.put_estimate(self.cid, rid, name, estimate_to_dict(e))
        return self.store.estimates(self.cid, rid)

    def estimate_all(self, camp: RobotRuns) -> dict:
        return estimate_all(camp, scale_sd=self.cfg.track_scale_sd)

    def apply(self, rid: str, estimates: dict) -> RobotParams:
        current = self.in_force(rid)
        if current is None:
            raise RobotFailed("parameters in force unknown (no info reply)")
        try:
            return self.applier.apply(rid, estimates, current)
        except ApplyError as exc:
            raise RobotFailed(str(exc)) from None

    def results(self) -> dict:
        return campaign_results(self.store, self.cid, self.fleet, self.arc_radius_mm)
