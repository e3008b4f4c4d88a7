"""What one try of a run came to, and what it costs: the campaign's retry policy.

A run that *started* and failed — aborted on the robot, no result within the run timeout, no
UMBmark end-pose measurement — costs one of the run's ``max_attempts``. A run that was
*refused before it started* costs nothing, up to :data:`FREE_REFUSALS` times per run: the
robot's agent or cable away (``no_agent``, ``disconnected``: the runner waits for it to come
back) or the robot ``busy`` or not answering in time (``timeout``: on a loaded bus a late
acceptance can leave the robot running an attempt the coordinator gave up on, so the runner
stops the robot and waits until it is idle). A run whose agent *left the bus* while it ran
(``lost``: the link, not the robot, failed — a Wi-Fi drop, a link Zenoh closed under load) is
free on the same terms: the runner waits for the agent to come back, stops the robot and waits
until it is idle, then drives the run again. Past that limit such tries cost attempts too, so
a robot that keeps flapping still ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: Refusals and lost links per run that cost no attempt (see the module docstring).
FREE_REFUSALS = 10
#: Refusal codes meaning the robot's cable or agent is away: the runner waits for it.
AWAY = ("disconnected", "no_agent")
#: Refusal codes meaning the run never started: free, up to :data:`FREE_REFUSALS`.
NOT_STARTED = (*AWAY, "busy", "timeout")

OutcomeKind = Literal["completed", "failed", "refused", "lost"]


@dataclass(frozen=True)
class Outcome:
    """What one try of a run came to.

    ``kind`` is ``completed`` (the run is stored), ``failed`` (it started and did not give a
    usable result), ``refused`` (the robot or its agent said no before it started, with the
    reply's ``code``) or ``lost`` (it started and its agent left the bus before the result).
    ``reason`` is what the store and the log record.
    """

    kind: OutcomeKind
    reason: str = ""
    code: str = ""

    @property
    def never_started(self) -> bool:
        """A refusal with a code that says the run did not start (:data:`NOT_STARTED`)."""
        return self.kind == "refused" and self.code in NOT_STARTED

    @property
    def free(self) -> bool:
        """A try that costs no attempt while free tries are left: never started, or lost."""
        return self.never_started or self.kind == "lost"

    @property
    def robot_away(self) -> bool:
        """A refusal because the robot's cable or agent is away (:data:`AWAY`)."""
        return self.kind == "refused" and self.code in AWAY


COMPLETED = Outcome("completed")


def failed(reason: str) -> Outcome:
    """The run started and gave no usable result."""
    return Outcome("failed", reason)


def lost(reason: str) -> Outcome:
    """The run started and its agent left the bus before its result (its fate unknown)."""
    return Outcome("lost", reason)


def refused(code: str, reason: str) -> Outcome:
    """The run was refused before it started (``code`` from the command reply)."""
    return Outcome("refused", f"run refused ({code}): {reason}", code)


class RetryBudget:
    """The attempts and free refusals one run has left.

    Parameters
    ----------
    max_attempts
        Tries that started (or refusals past the free ones) before the run, and its robot,
        fail.
    free_refusals
        Refusals that never started the run, and lost links, that cost no attempt.
    """

    def __init__(self, max_attempts: int, free_refusals: int = FREE_REFUSALS) -> None:
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be at least 1, got {max_attempts}")
        self.max_attempts = max_attempts
        self.free_refusals = free_refusals
        self.attempts = 0
        self.refusals = 0
        self.last: Outcome | None = None

    @property
    def exhausted(self) -> bool:
        """Every attempt is spent."""
        return self.attempts >= self.max_attempts

    def charge(self, outcome: Outcome) -> bool:
        """Account for ``outcome``; ``True`` when it cost an attempt, ``False`` when free."""
        if outcome.kind == "completed":
            raise ValueError("a completed run costs nothing and needs no retry")
        self.last = outcome
        if outcome.free and self.refusals < self.free_refusals:
            self.refusals += 1
            return False
        self.attempts += 1
        return True
