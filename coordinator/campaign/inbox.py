"""What the bus brings for a campaign's runs, stored as it arrives: results, events and
end-pose measurements, each only for an open run of this campaign of the robot that sent it.

The hooks run on Zenoh's threads (:class:`~odocal.coordinator.fleet_bus.FleetBus` calls them
in the bus's order, before the waiting worker is woken), so a run's result is in the store
before its worker acts on it. What does not belong (another campaign, a run not open, a robot
other than the run's, events over :data:`EVENTS_PER_RUN`) is dropped and counted by kind in
:attr:`RunInbox.refused`; the first of each kind and run is logged.

Events are kept as they arrive, then judged and written in batches (one look at the store per
run, one transaction per batch): before any result or measurement is stored (so every event
that came before a run's result is in the store when the result is), before the campaign's
worker changes a run's state (it calls :meth:`RunInbox.flush`), once the oldest pending one
is :data:`EVENT_FLUSH_S` old or :data:`EVENT_FLUSH_COUNT` are pending (checked as events
arrive), and at :meth:`RunInbox.close`. A store transaction per event would hold the fleet's
one ordered subscriber on the store for each of them, and every sample behind it (the results
the workers wait for) would wait with it.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter

from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.results.hands_off import TRUTH_NOTES
from odocal.coordinator.store import RunRow, Store
from odocal.schemas import bus

log = logging.getLogger("odocal.coordinator.campaign.runner")

#: Run states in which a run's events, result and measurement are stored.
OPEN_RUN_STATES = ("planned", "running")
#: Events stored per run; a normal run has a few dozen (lifecycle, ticks, sections).
EVENTS_PER_RUN = 1000
#: Pending events are written once the oldest is this old (s) or this many are pending.
EVENT_FLUSH_S = 0.5
EVENT_FLUSH_COUNT = 256


class RunInbox:
    """Stores what belongs to campaign ``campaign_id``'s open runs (module docstring)."""

    def __init__(self, store: Store, fleet_bus: FleetBus, campaign_id: str) -> None:
        self.store = store
        self.cid = campaign_id
        #: messages not stored because they did not belong, by kind
        self.refused: Counter[str] = Counter()
        self._refused_runs: set[tuple[str, str]] = set()  # logged once each, then counted
        self._events_per_run: dict[str, int] = {}
        self._lock = threading.Lock()
        self._pending: list[tuple[str, str, bytes, float]] = []  # run, robot, payload, time
        self._write_lock = threading.Lock()  # one batch at a time, in arrival order
        self._closed = False
        fleet_bus.on_result.append(self._persist_result)
        fleet_bus.on_event.append(self._persist_event)
        fleet_bus.on_measurement.append(self._persist_measurement)

    def flush(self) -> None:
        """Judge and write the pending events now (one transaction); a store error is logged
        and the batch dropped, as a single event's write error was."""
        with self._write_lock:
            with self._lock:
                batch, self._pending = self._pending, []
            if not batch:
                return
            try:
                self.store.add_events(self._judged(batch))
            except Exception:  # noqa: BLE001 - a full store must not stop the bus's thread
                log.exception("storing %d events failed", len(batch))

    def close(self) -> None:
        """Write what is pending; from now on every event is written as it comes."""
        self._closed = True
        self.flush()

    def _judged(self, batch: list[tuple[str, str, bytes, float]]) -> list[tuple[str, bytes, float]]:
        """The events of ``batch`` that belong to an open run of their robot, within the
        per-run cap (one look at the store per run of the batch)."""
        rows: dict[str, RunRow | None] = {}
        kept = []
        for run_id, robot, raw, received_at in batch:
            if run_id not in rows:
                rows[run_id] = self.store.run(run_id)
            if not self._admits(rows[run_id], run_id, robot, "event"):
                continue
            with self._lock:
                n = self._events_per_run[run_id] = self._events_per_run.get(run_id, 0) + 1
                if n > EVENTS_PER_RUN:
                    self.refused["event over the per-run cap"] += 1
                    continue
            kept.append((run_id, raw, received_at))
        return kept

    def _belongs(self, run_id: str, robot: str, what: str, states=OPEN_RUN_STATES) -> bool:
        """A message is stored only for a run of this campaign in ``states`` (open: planned or
        running) of the robot that sent it (the bus client checked the sender against the key)."""
        if not run_id.startswith(self.cid + "."):
            return False
        return self._admits(self.store.run(run_id), run_id, robot, what, states)

    def _admits(
        self, row: RunRow | None, run_id: str, robot: str, what: str, states=OPEN_RUN_STATES
    ) -> bool:
        """:meth:`_belongs` given the run's stored row; a refusal is counted and logged."""
        if row is not None and row.robot_id == robot and row.status in states:
            return True
        with self._lock:
            self.refused[what] += 1
            first = (what, run_id) not in self._refused_runs
            self._refused_runs.add((what, run_id))
        (log.warning if first else log.debug)(
            "dropped a %s for %s from robot %s (not its open run)%s",
            what, run_id, robot, "; more are counted, not logged" if first else "",
        )  # fmt: skip
        return False

    def _persist_result(self, msg: bus.RunResult, raw: bytes) -> None:
        self.flush()  # the run's events before its result
        if self._belongs(msg.run_id, msg.robot_id, "result"):
            self.store.save_result_payload(msg.run_id, raw)

    def _persist_event(self, msg: bus.RunEvent, raw: bytes) -> None:
        if not msg.run_id or not msg.run_id.startswith(self.cid + "."):
            return
        now = self.store.now()
        with self._lock:
            self._pending.append((msg.run_id, msg.robot_id, raw, now))
            full = (
                self._closed
                or len(self._pending) >= EVENT_FLUSH_COUNT
                or now - self._pending[0][3] >= EVENT_FLUSH_S
            )
        if full:
            self.flush()

    def _persist_measurement(self, msg: bus.Measurement) -> None:
        self.flush()
        truth = msg.note in TRUTH_NOTES  # the simulator's: it only scores, and may trail the run
        states = OPEN_RUN_STATES + ("completed",) if truth else OPEN_RUN_STATES
        if not self._belongs(msg.run_id, msg.robot_id, "measurement", states):
            return
        if truth:
            body = {"x_mm": msg.x_mm, "y_mm": msg.y_mm, "theta_deg": msg.theta_deg}
            self.store.put_note(self.cid, msg.robot_id, TRUTH_NOTES[msg.note] + msg.run_id, body)
        else:
            self.store.add_measurement(
                msg.run_id, msg.robot_id, msg.x_mm, msg.y_mm, msg.theta_deg, msg.source
            )
