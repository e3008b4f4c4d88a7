"""Run one calibration campaign over the fleet on the bus.

Each robot gets a worker thread that walks the seed's protocol (:mod:`odocal.coordinator.plan`):
baseline → calibration → estimate → apply → post-calibration. Tracks are shared through a
:class:`~odocal.coordinator.track_pool.TrackPool`. A run that fails or aborts is retried up to
``max_attempts`` times; then the robot is marked failed with the reason and the others carry
on. Everything is written to the :class:`~odocal.coordinator.store.Store` before it is acted on:
results and events by the bus hooks as they arrive, run states by the workers.

Resuming (``run-fleet --resume``) re-creates the workers; each skips the runs the store holds
as ``completed`` (each exactly once), reuses stored estimates and parameter approvals, and
redoes the rest.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import msgspec

from odocal.coordinator import analysis as A
from odocal.coordinator.fleet_bus import FleetBus, RobotLost
from odocal.coordinator.operator import AutoOperator, Operator
from odocal.coordinator.plan import PHASES, CampaignConfig, RunSpec, phase_runs
from odocal.coordinator.seed_estimator import seed_estimate
from odocal.coordinator.store import Store, StoreError
from odocal.coordinator.track_pool import TrackPool, TrackSlot
from odocal.schemas import bus
from odocal.schemas.params import ParamsError, Provenance, RobotParams
from odocal.schemas.serial_protocol import quantize_params

log = logging.getLogger(__name__)

#: How often a run may be refused because its robot's cable or agent is away (``no_agent``,
#: ``disconnected``) or because the robot or the bus was slow (``timeout``, ``busy``) without
#: that counting as an attempt (each wait is bounded by the runner's reconnect timeout, or by
#: stopping the robot and waiting 30 s for it to be idle).
AWAY_LIMIT = 10
AWAY = ("disconnected", "no_agent")  # refusals while the robot's cable or agent is away
NOT_STARTED = (*AWAY, "busy", "timeout")  # refusals that cost no attempt (see AWAY_LIMIT)


class RobotFailed(RuntimeError):
    """A robot cannot finish the campaign; the message is the reason recorded."""


@dataclass
class Progress:
    """Counters the terminal display and ``campaign/<cid>/progress`` show."""

    runs_total: int = 0
    runs_done: int = 0
    robots: dict[str, str] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def set_phase(self, robot: str, phase: str) -> None:
        with self.lock:
            self.robots[robot] = phase

    def run_done(self) -> None:
        with self.lock:
            self.runs_done += 1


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
        self.progress = Progress()
        self._on_change = on_change or (lambda _p: None)
        #: called once every robot's runs are over, before the results are computed
        self.on_runs_done: Callable[[], None] | None = None
        self._stop = threading.Event()
        self.store_error: StoreError | None = None
        fleet_bus.on_result.append(self._persist_result)
        fleet_bus.on_event.append(self._persist_event)
        fleet_bus.on_measurement.append(self._persist_measurement)

    # --- persistence hooks (Zenoh threads) ---------------------------------------------------
    def _ours(self, run_id: str) -> bool:
        return run_id.startswith(self.cid + ".")

    def _persist_result(self, msg: bus.RunResult, raw: bytes) -> None:
        if self._ours(msg.run_id):
            self.store.save_result_payload(msg.run_id, raw)

    def _persist_event(self, msg: bus.RunEvent, raw: bytes) -> None:
        if msg.run_id and self._ours(msg.run_id):
            self.store.add_event(msg.run_id, raw)

    def _persist_measurement(self, msg: bus.Measurement) -> None:
        if self._ours(msg.run_id):
            self.store.add_measurement(
                msg.run_id, msg.robot_id, msg.x_mm, msg.y_mm, msg.theta_deg, msg.source
            )

    # --- the campaign ------------------------------------------------------------------------
    def start(self) -> None:
        """Create the campaign in the store if new (idempotent for a resume)."""
        if self.store.campaign(self.cid) is None:
            self.store.create_campaign(self.cid, self.fleet, msgspec.to_builtins(self.cfg))
        for rid in self.robots:
            self.store.add_robot(self.cid, rid, truth=self.truths.get(rid))
            for phase in PHASES:
                if phase == "post" and not self.cfg.post_calibration:
                    continue
                for spec in phase_runs(self.cfg, self.cid, rid, phase):
                    self.store.plan_run(
                        spec.run_id,
                        self.cid,
                        rid,
                        phase,
                        spec.procedure,
                        spec.direction,
                        spec.ordinal,
                    )
        rows = self.store.runs(self.cid)
        self.progress.runs_total = len(rows)
        self.progress.runs_done = sum(r.status == "completed" for r in rows)

    def run(self) -> dict:
        """Run every robot to the end; return ``results.json``'s content."""
        self.start()
        threads = [
            threading.Thread(target=self._robot, args=(rid,), name=f"robot-{rid}", daemon=True)
            for rid in self.robots
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if self.store_error is not None:
            raise StoreError(
                f"campaign {self.cid} stopped: {self.store_error}. Nothing is half-written; "
                f"continue with run-fleet --resume {self.cid} once the store is writable"
            )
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
        self._stop.set()

    def _robot(self, rid: str) -> None:
        try:
            row = next(r for r in self.store.robots(self.cid) if r["robot_id"] == rid)
            if row["status"] == "calibrated":
                return
            self._phase(rid, "baseline")
            self._phase(rid, "calibration")
            self._set(rid, "estimate")
            estimates = self._estimate(rid)
            self._set(rid, "apply")
            self._apply(rid, estimates)
            if self.cfg.post_calibration:
                self._phase(rid, "post")
            self._set(rid, "calibrated")
        except StoreError as exc:
            # the store cannot be written (disk full, read-only): stop everything cleanly;
            # SQLite's atomic commits left nothing half-written, and --resume continues
            log.error("robot %s: store error, stopping the campaign: %s", rid, exc)
            with self.progress.lock:
                self.store_error = self.store_error or exc
            self.abort()
        except RobotFailed as exc:
            log.error("robot %s failed: %s", rid, exc)
            self._set(rid, "failed", str(exc))
        except Exception as exc:  # noqa: BLE001 - one robot's bug must not stop the fleet
            log.exception("robot %s: unexpected error", rid)
            self._set(rid, "failed", f"internal error: {exc!r}")

    def _set(self, rid: str, status: str, reason: str = "") -> None:
        self.store.set_robot_status(self.cid, rid, status, reason)
        self.progress.set_phase(rid, status)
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
        self._set(rid, phase)
        done = {r.run_id for r in self.store.runs(self.cid, rid, phase, status="completed")}
        pending = [s for s in phase_runs(self.cfg, self.cid, rid, phase) if s.run_id not in done]
        while pending:
            if self._stop.is_set():
                raise RobotFailed("campaign aborted")
            kinds = list(dict.fromkeys(s.track for s in pending))
            slot = self.pool.acquire(kinds, timeout=1.0)
            if slot is None:
                continue
            spec = next(s for s in pending if s.track == slot.kind)
            try:
                self._do_run(spec, slot)
            finally:
                self.pool.release(slot)
            pending.remove(spec)

    def _in_force(self, rid: str) -> RobotParams | None:
        p = self.bus.params_in_force(rid)
        if p is None:
            info = self.bus.info(rid)
            p = info.params if info is not None else None
        return p

    def _do_run(self, spec: RunSpec, slot: TrackSlot) -> None:
        rid, run_id = spec.robot_id, spec.run_id
        reason = ""
        attempt = away = 0
        while attempt < self.cfg.max_attempts:
            attempt += 1
            if not self.bus.wait_alive(rid, self.reconnect_timeout_s):
                raise RobotFailed(f"agent not on the bus for {self.reconnect_timeout_s:.0f} s")
            self.operator.place(spec, slot)
            params = self._in_force(rid)
            self.store.start_run(run_id, params.version if params else None)
            cmd = bus.RunCmd(
                run_id=run_id,
                procedure=spec.procedure,
                direction=spec.direction,
                laps=spec.laps,
                speed_mm_s=self.cfg.speed_mm_s,
                size_mm=spec.size_mm,
                telemetry_period_ms=self.cfg.telemetry_period_ms,
                start_on_button=self.operator.wants_button,
            )
            reply = self.bus.run(rid, cmd)
            if reply.status != "accepted":
                reason = f"run refused ({reply.code}): {reply.reason}"
                self.store.abort_run(run_id, reason)
                if reply.code in ("busy", "timeout"):
                    # slow, not broken: the robot may be running an earlier attempt whose
                    # acceptance came too late (a loaded bus); stop it, wait until it is idle
                    self.bus.stop(rid, "coordinator: robot busy before a new run")
                    self.bus.wait_idle(rid, 30.0)
                if reply.code in NOT_STARTED and away < AWAY_LIMIT:
                    # the run never started (or was stopped): no attempt, at most AWAY_LIMIT
                    # times for a robot that keeps flapping or stays slow
                    away += 1
                    attempt -= 1
                    log.warning("%s: %s; not an attempt, retrying", run_id, reason)
                    if reply.code in AWAY and not self._wait_reachable(
                        rid, self.reconnect_timeout_s
                    ):  # the cable or the agent is away: wait for it
                        if self._stop.is_set():
                            raise RobotFailed("campaign aborted")
                        raise RobotFailed(f"{run_id}: {reason}, and not back within "
                                          f"{self.reconnect_timeout_s:.0f} s")  # fmt: skip
                else:
                    log.warning("%s attempt %d: %s", run_id, attempt, reason)
                continue
            try:
                result = self.bus.wait_result(
                    run_id, rid, self.cfg.run_timeout_s, serial_run_id=reply.serial_run_id or None
                )
            except RobotLost as exc:
                reason = str(exc)
                self.store.abort_run(run_id, reason)
                log.warning("%s attempt %d: %s", run_id, attempt, reason)
                continue
            if result is None:
                reason = f"no result within {self.cfg.run_timeout_s:.0f} s"
                self.bus.stop(rid, "coordinator: run timed out")
                self.bus.wait_idle(rid, 30.0)
                self.store.abort_run(run_id, reason)
                continue
            if result.status != "completed":
                reason = f"aborted: {result.abort_reason or 'unknown'}"
                self.store.abort_run(run_id, reason)
                log.warning("%s attempt %d: %s", run_id, attempt, reason)
                continue
            if spec.procedure == "umbmark" and not self._measured(spec):
                reason = "no end-pose measurement"
                self.store.abort_run(run_id, reason)
                continue
            if self.store.complete_run(run_id, self.bus_raw(result)):
                self.progress.run_done()
                self._changed()
            return
        raise RobotFailed(f"{run_id}: {self.cfg.max_attempts} attempts failed, last: {reason}")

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
    def stored_runs(self, rid: str) -> list[A.StoredRun]:
        return stored_runs(self.store, self.cid, rid)

    def _estimate(self, rid: str) -> dict:
        stored = self.store.estimates(self.cid, rid)
        if stored:
            return stored
        camp = A.build_campaign(
            self.stored_runs(rid),
            ["baseline", "calibration"],
            self.arc_radius_mm,
            self.cfg.track_scale,
        )
        ests = A.estimate_all(camp, scale_sd=self.cfg.track_scale_sd)
        if not ests:
            raise RobotFailed("not enough completed runs to estimate anything")
        for name, e in ests.items():
            self.store.put_estimate(self.cid, rid, name, A.estimate_to_dict(e))
        return self.store.estimates(self.cid, rid)

    def _apply(self, rid: str, estimates: dict) -> RobotParams:
        name = self.cfg.estimator if self.cfg.estimator in estimates else "joint"
        if name not in estimates:
            name = next(iter(estimates))
        est = A.estimate_from_dict(name, estimates[name])
        current = self._in_force(rid)
        if current is None:
            raise RobotFailed("parameters in force unknown (no info reply)")
        existing = [
            p for p in self.store.params_history(self.fleet, rid) if p.campaign_id == self.cid
        ]
        if existing and existing[-1].state in ("approved", "in_force"):
            approved = existing[-1].params
        else:
            run_ids = tuple(r.run_id for r in self.store.runs(self.cid, rid, status="completed"))
            try:
                new = current.with_dimensions(
                    *est.values,
                    version=current.version + 1,
                    provenance=Provenance(
                        source="calibration", estimator=name, campaign=self.cid, run_ids=run_ids
                    ),
                )
            except ParamsError as exc:
                raise RobotFailed(f"estimate refused: {exc}") from None
            approved = self.store.approve_params(self.fleet, rid, quantize_params(new), self.cid)
        for _ in range(3):
            self.bus.publish_params(rid, approved)
            got = self.bus.wait_params_in_force(rid, approved.version, 20.0)
            if got is not None:
                if got.dimensions() != approved.dimensions() or got.version != approved.version:
                    raise RobotFailed(f"robot reports other parameters in force: {got}")
                self.store.mark_in_force(self.fleet, rid, approved.version)
                return approved
        raise RobotFailed(f"parameters v{approved.version} not confirmed in force by the agent")

    def results(self) -> dict:
        return campaign_results(self.store, self.cid, self.fleet, self.arc_radius_mm)


def stored_runs(store: Store, cid: str, rid: str) -> list[A.StoredRun]:
    """A robot's completed runs with their measurements, decoded."""
    out = []
    for r in store.runs(cid, rid, status="completed"):
        res = bus.decode(r.result, bus.RunResult)
        out.append(A.StoredRun(r.phase, res, store.measurement(r.run_id)))
    return out


def campaign_results(store: Store, cid: str, fleet: str, arc_radius_mm: float = 150.0) -> dict:
    """``results.json``'s content from what the store holds (also for ``report CAMPAIGN``)."""
    robots: dict[str, dict] = {}
    applied_dims: dict[str, tuple[float, float, float]] = {}
    per_run: dict[str, dict[str, list[float]]] = {}
    for row in store.robots(cid):
        rid = row["robot_id"]
        runs = stored_runs(store, cid, rid)
        base_phase, base = A.phase_summary(runs, "baseline")
        post_phase, post = A.phase_summary(runs, "post")
        hist = [p for p in store.params_history(fleet, rid) if p.campaign_id == cid]
        nominal = next((r.result.params for r in runs if r.phase == "baseline"), None)
        applied = None
        if hist and hist[-1].state == "in_force":
            p = hist[-1].params
            applied = {
                **A.params_dims(p),
                "version": p.version,
                "estimator": p.provenance.estimator,
            }
            applied_dims[rid] = p.dimensions()
        cal = A.build_campaign(runs, ["calibration"], arc_radius_mm)
        if len(cal.circuits) >= 2:
            seed = seed_estimate(cal.circuits)
            per_run[rid] = {
                n: [pr.dimensions()[k] for pr in seed.per_run] for k, n in enumerate(A.PARAM_NAMES)
            }
        robots[rid] = {
            "status": row["status"],
            "reason": row["reason"],
            "nominal": A.params_dims(nominal),
            "estimates": store.estimates(cid, rid),
            "applied": applied,
            "truth": row["truth"],
            "phases": {"baseline": base_phase, "calibrated": post_phase},
            "tests": A.robot_tests(base, post, base_phase, post_phase),
            "runs": {
                "completed": len(runs),
                "failed": len(store.runs(cid, rid, status="failed")),
            },
        }
    return A.results_document(cid, fleet, robots, A.fleet_section(applied_dims, per_run))
