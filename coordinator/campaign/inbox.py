"""What the bus brings for a campaign's runs, stored as it arrives: results, events and
end-pose measurements, each only for an open run of this campaign of the robot that sent it.

The hooks run on Zenoh's threads (:class:`~odocal.coordinator.fleet_bus.FleetBus` calls them
in the bus's order, before the waiting worker is woken), so a run's result is in the store
before its worker acts on it. What does not belong (another campaign, a run not open, a robot
other than the run's, events over :data:`EVENTS_PER_RUN`) is dropped and counted by kind in
:attr:`RunInbox.refused`; the first of each kind and run is logged.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter

from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.results.hands_off import TRUTH_NOTES
from odocal.coordinator.store import Store
from odocal.schemas import bus

log = logging.getLogger("odocal.coordinator.campaign.runner")

#: Run states in which a run's events, result and measurement are stored.
OPEN_RUN_STATES = ("planned", "running")
#: Events stored per run; a normal run has a few dozen (lifecycle, ticks, sections).
EVENTS_PER_RUN = 1000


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
        fleet_bus.on_result.append(self._persist_result)
        fleet_bus.on_event.append(self._persist_event)
        fleet_bus.on_measurement.append(self._persist_measurement)

    def _belongs(self, run_id: str, robot: str, what: str, states=OPEN_RUN_STATES) -> bool:
        """A message is stored only for a run of this campaign in ``states`` (open: planned or
        running) of the robot that sent it (the bus client checked the sender against the key)."""
        if not run_id.startswith(self.cid + "."):
            return False
        row = self.store.run(run_id)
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
        if self._belongs(msg.run_id, msg.robot_id, "result"):
            self.store.save_result_payload(msg.run_id, raw)

    def _persist_event(self, msg: bus.RunEvent, raw: bytes) -> None:
        if not msg.run_id or not self._belongs(msg.run_id, msg.robot_id, "event"):
            return
        with self._lock:
            n = self._events_per_run[msg.run_id] = self._events_per_run.get(msg.run_id, 0) + 1
        if n > EVENTS_PER_RUN:
            with self._lock:
                self.refused["event over the per-run cap"] += 1
            return
        self.store.add_event(msg.run_id, raw)

    def _persist_measurement(self, msg: bus.Measurement) -> None:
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
