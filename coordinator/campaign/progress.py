"""How far a campaign is, per robot: what the terminal display and ``campaign/<cid>/progress``
show.

The runner's workers write it (under :attr:`Progress.lock`) as each robot changes phase, starts
a try of a run on a track, meets a problem, or gets a run over (completed or skipped); readers
take a :meth:`Progress.snapshot`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace


@dataclass
class RobotState:
    """One robot: ``phase`` (its status: baseline, calibration, estimate, apply, post,
    calibrated, failed), runs ``done`` of ``total``, the run in progress (``run``: procedure and
    direction, ``track``, its try ``attempt``), ``attempts`` (every try so far) and the last
    ``problem`` (a try that failed, or why the robot failed)."""

    phase: str = "waiting"
    done: int = 0
    total: int = 0
    run: str = ""
    track: str = ""
    attempt: int = 0
    attempts: int = 0
    problem: str = ""


@dataclass
class Progress:
    """Counters of the whole campaign and each robot's :class:`RobotState`.

    ``robots`` is each robot's phase (the bus's ``CampaignProgress``); ``done_ids`` the run ids
    over, in the order they got over (what the live ETA counts).
    """

    runs_total: int = 0
    runs_done: int = 0
    robots: dict[str, str] = field(default_factory=dict)
    states: dict[str, RobotState] = field(default_factory=dict)
    done_ids: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def state(self, robot: str) -> RobotState:
        """``robot``'s state (created on first use; call with :attr:`lock` held)."""
        return self.states.setdefault(robot, RobotState())

    def set_phase(self, robot: str, phase: str, problem: str = "") -> None:
        with self.lock:
            self.robots[robot] = phase
            st = self.state(robot)
            st.phase = phase
            if problem:
                st.problem = problem

    def planned(self, robot: str, total: int, done: list[str]) -> None:
        """At the start: ``robot`` has ``total`` runs, ``done`` of them over already."""
        with self.lock:
            st = self.state(robot)
            st.total, st.done = total, len(done)
            self.done_ids.extend(done)

    def trying(self, robot: str, run: str, track: str, attempt: int) -> None:
        """A try of a run starts (``attempt`` 1, 2, … of that run)."""
        with self.lock:
            st = self.state(robot)
            st.run, st.track, st.attempt = run, track, attempt
            st.attempts += 1

    def problem(self, robot: str, text: str) -> None:
        with self.lock:
            self.state(robot).problem = text

    def run_done(self, robot: str = "", run_id: str = "") -> None:
        """A run is over (completed or skipped)."""
        with self.lock:
            self.runs_done += 1
            if run_id:
                self.done_ids.append(run_id)
            if robot:
                st = self.state(robot)
                st.done += 1
                st.run = st.track = ""
                st.attempt = 0

    def snapshot(self) -> dict[str, RobotState]:
        """A copy of every robot's state."""
        with self.lock:
            return {r: replace(s) for r, s in self.states.items()}
