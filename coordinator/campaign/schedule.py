r"""A lab's plan: when each robot drives what on which track, who is busy, how long it all takes.

A deterministic simulation of the campaign as :mod:`~odocal.coordinator.campaign.runner` and
:mod:`~odocal.coordinator.campaign.hands_off` drive it, with each run's robot time from
:mod:`~odocal.coordinator.campaign.drive_time` and a person's time from :class:`LabTimes`:

* **attended** — each robot walks its phases (baseline, calibration, estimate and apply,
  post); for each run it takes a free track of a kind it still has runs for (the track pool's
  rule: first come, first served per kind, a waiter for the square may use the free strip
  meanwhile), a person places it (``place_s``), it drives, a person measures a UMBmark's end
  pose (``measure_s``), and the track is free again. People are a pool of ``people``, first come
  first served (the coordinator's terminal asks one thing at a time).
* **hands-off** — each robot takes a station, a person places it once, the robot drives its
  whole chain (estimate and apply between its baseline and post UMBmarks), the station is free.

Every run also costs ``run_overhead_s`` (the command, its acceptance, the result stored). The
plan assumes every run succeeds at its first try and no UMBmark is left out by the capture check
(retries and re-placements come on top; the live ETA, :class:`Eta`, sees them).

The **duration** is when the last robot is done. A resource's utilisation is its busy time over
its units × the duration; the **bottleneck** is the limited track kind with the highest one
(or the people, when they are busier still): the one whose extra unit would shorten the
campaign most. The person's own time is every placement and measurement added up.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field

import msgspec

from odocal.coordinator.campaign.drive_time import FIRMWARE, Motion, run_times
from odocal.coordinator.campaign.plan import PHASES, CampaignConfig, RunSpec


class LabTimes(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What people (and the coordinator) take, s; defaults are a lab's first guesses: put them
    right once a few runs have been timed."""

    #: people placing robots and measuring, working in parallel
    people: int = 1
    #: one placement: pick the robot up, put it on the track's start mark, press its button A
    place_s: float = 15.0
    #: one UMBmark end pose: ruler along and across, the heading, typed in (attended only)
    measure_s: float = 45.0
    #: per run: the command, its acceptance, the result stored (coordinator and bus)
    run_overhead_s: float = 1.0
    #: per robot: estimate, write the parameters, read them back, in force
    apply_s: float = 5.0


#: The defaults (:class:`LabTimes`).
DEFAULT_LAB = LabTimes()
#: No lab time: a simulator or a rig places and measures (``--sim``, ``--unattended``).
NO_PEOPLE = LabTimes(place_s=0.0, measure_s=0.0)


@dataclass(frozen=True)
class PlannedRun:
    """One run in the plan: where, when (s from the start), and what it costs."""

    spec: RunSpec
    track: str
    start_s: float
    end_s: float
    drive_s: float
    person_s: float


@dataclass
class RobotPlan:
    """One robot's part of the plan."""

    robot: str
    runs: list[PlannedRun] = field(default_factory=list)
    end_s: float = 0.0
    placements: int = 0
    measurements: int = 0

    @property
    def drive_s(self) -> float:
        """Predicted ``robot_time_s`` (results.json): the robot's own driving."""
        return sum(r.drive_s for r in self.runs)

    @property
    def person_s(self) -> float:
        return sum(r.person_s for r in self.runs)

    def phase_span(self, phase: str) -> tuple[float, float] | None:
        """(start, end) of the phase's runs, s, or None."""
        runs = [r for r in self.runs if r.spec.phase == phase]
        return (runs[0].start_s, runs[-1].end_s) if runs else None


@dataclass(frozen=True)
class ResourceUse:
    """A track kind (``units`` None: unlimited, ``peak`` the most in use at once) or the
    people: busy time and utilisation over the plan's duration."""

    name: str
    units: int | None
    peak: int
    busy_s: float
    uses: int
    duration_s: float

    @property
    def utilisation(self) -> float:
        n = self.units if self.units is not None else self.peak
        return self.busy_s / (n * self.duration_s) if n and self.duration_s > 0 else 0.0


@dataclass(frozen=True)
class Schedule:
    """The plan of one campaign (module docstring)."""

    config: CampaignConfig
    lab: LabTimes
    robots: list[RobotPlan]
    tracks: list[ResourceUse]
    people: ResourceUse
    duration_s: float

    @property
    def bottleneck(self) -> ResourceUse | None:
        """The busiest limited track kind, or the people when they are busier; None when
        nothing is limited and nobody is busy."""
        limited = [t for t in self.tracks if t.units is not None]
        best = max(limited, key=lambda t: t.utilisation, default=None)
        if self.people.busy_s > 0 and (best is None or self.people.utilisation > best.utilisation):
            return self.people
        return best

    @property
    def person_s(self) -> float:
        """Every placement and measurement added up (the people's own time)."""
        return self.people.busy_s

    def runs(self) -> list[PlannedRun]:
        return [r for rp in self.robots for r in rp.runs]


# --- the simulation -------------------------------------------------------------------------
@dataclass(frozen=True)
class _Acquire:
    kinds: tuple[str, ...]


@dataclass(frozen=True)
class _Release:
    slot: tuple[str, int]


@dataclass(frozen=True)
class _Person:
    seconds: float


@dataclass(frozen=True)
class _Delay:
    seconds: float


Walk = Generator[object, object, None]


class _Simulation:
    """Processes (generators yielding the requests above) on one clock, with the track pool's
    and the people's queues."""

    def __init__(self, limits: dict[str, int], people: int) -> None:
        self.now = 0.0
        self.limits = dict(limits)
        self.free = {k: list(range(1, n + 1)) for k, n in limits.items()}
        self.in_use: dict[str, int] = {}
        self.peak: dict[str, int] = {}
        self.busy: dict[str, float] = {}
        self.uses: dict[str, int] = {}
        self.held: dict[tuple[str, int], float] = {}
        self.next_unit: dict[str, itertools.count] = {}
        self.people_free = max(1, people)
        self.person_queue: list[tuple[Walk, float]] = []
        self.person_busy = 0.0
        self.person_uses = 0
        self.waiters: list[tuple[int, tuple[str, ...], Walk]] = []
        self.tickets = itertools.count()  # waiters in arrival order
        self.events: list[tuple[float, int, Callable[[], None]]] = []
        self.seq = itertools.count()

    def at(self, t: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self.events, (t, next(self.seq), fn))

    def spawn(self, walk: Walk) -> None:
        self.at(0.0, lambda: self.step(walk, None))

    def run(self) -> float:
        while self.events:
            self.now, _, fn = heapq.heappop(self.events)
            fn()
        return self.now

    def step(self, walk: Walk, value: object) -> None:
        try:
            req = walk.send(value)
        except StopIteration:
            return
        if isinstance(req, _Delay):
            self.at(self.now + req.seconds, lambda: self.step(walk, None))
        elif isinstance(req, _Person):
            self.person_queue.append((walk, req.seconds))
            self.serve_people()
        elif isinstance(req, _Acquire):
            self.waiters.append((next(self.tickets), req.kinds, walk))
            self.serve_tracks()
        elif isinstance(req, _Release):
            self.release(req.slot)
            self.at(self.now, lambda: self.step(walk, None))

    def serve_people(self) -> None:
        while self.people_free and self.person_queue:
            walk, seconds = self.person_queue.pop(0)
            self.people_free -= 1
            self.person_busy += seconds
            self.person_uses += 1

            def done(walk=walk) -> None:
                self.people_free += 1
                self.serve_people()
                self.step(walk, None)

            self.at(self.now + seconds, done)

    def serve_tracks(self) -> None:
        """Every waiter that can take a unit now, in ticket order: a kind an earlier waiter
        still waits for is not taken by a later one (the pool's fairness rule)."""
        blocked: set[str] = set()
        for entry in list(self.waiters):
            _, kinds, walk = entry
            slot = self.take(kinds, blocked)
            if slot is None:
                blocked.update(kinds)
                continue
            self.waiters.remove(entry)
            self.at(self.now, lambda walk=walk, slot=slot: self.step(walk, slot))

    def take(self, kinds: tuple[str, ...], blocked: set[str]) -> tuple[str, int] | None:
        for kind in kinds:
            if kind not in self.limits:
                unit = next(self.next_unit.setdefault(kind, itertools.count(1)))
                return self.hold((kind, unit))
            if self.free[kind] and kind not in blocked:
                return self.hold((kind, self.free[kind].pop(0)))
        return None

    def hold(self, slot: tuple[str, int]) -> tuple[str, int]:
        kind = slot[0]
        self.in_use[kind] = self.in_use.get(kind, 0) + 1
        self.peak[kind] = max(self.peak.get(kind, 0), self.in_use[kind])
        self.uses[kind] = self.uses.get(kind, 0) + 1
        self.held[slot] = self.now
        return slot

    def release(self, slot: tuple[str, int]) -> None:
        kind = slot[0]
        self.in_use[kind] -= 1
        self.busy[kind] = self.busy.get(kind, 0.0) + self.now - self.held.pop(slot)
        if kind in self.limits:
            self.free[kind].append(slot[1])
            self.free[kind].sort()
        self.serve_tracks()


# --- the walks ------------------------------------------------------------------------------
def _attended(sim: _Simulation, rp: RobotPlan, runs, cfg: CampaignConfig, lab: LabTimes) -> Walk:
    for phase in PHASES:
        pending = [(s, d) for s, d in runs if s.phase == phase]
        while pending:
            slot = yield _Acquire(tuple(dict.fromkeys(s.track for s, _ in pending)))
            spec, drive = next(p for p in pending if p[0].track == slot[0])
            start = sim.now
            yield _Person(lab.place_s)
            yield _Delay(lab.run_overhead_s + drive)
            person = lab.place_s
            rp.placements += 1
            if spec.procedure == "umbmark":
                yield _Person(lab.measure_s)
                person += lab.measure_s
                rp.measurements += 1
            yield _Release(slot)
            rp.runs.append(PlannedRun(spec, _name(slot), start, sim.now, drive, person))
            pending.remove((spec, drive))
        if phase == "calibration":
            yield _Delay(lab.apply_s)
    rp.end_s = sim.now


def _hands_off(sim: _Simulation, rp: RobotPlan, runs, cfg: CampaignConfig, lab: LabTimes) -> Walk:
    slot = yield _Acquire(("station",))
    yield _Person(lab.place_s)
    rp.placements += 1
    person = lab.place_s
    for k, (spec, drive) in enumerate(runs):
        start = sim.now
        yield _Delay(lab.run_overhead_s + drive)
        rp.runs.append(PlannedRun(spec, _name(slot), start, sim.now, drive, person))
        person = 0.0
        later = runs[k + 1][0] if k + 1 < len(runs) else None
        if spec.phase == "baseline" and later is not None and later.phase == "post":
            yield _Delay(lab.apply_s)
    yield _Release(slot)
    rp.end_s = sim.now


def _name(slot: tuple[str, int]) -> str:
    return f"{slot[0]} #{slot[1]}"


def schedule(
    cfg: CampaignConfig,
    robots: Sequence[str],
    lab: LabTimes = DEFAULT_LAB,
    *,
    campaign_id: str = "plan",
    motion: Motion = FIRMWARE,
) -> Schedule:
    """The plan of ``cfg``'s campaign on ``robots`` (module docstring)."""
    sim = _Simulation(cfg.tracks, lab.people)
    plans = []
    walk = _hands_off if cfg.hands_off else _attended
    for rid in sorted(robots):
        rp = RobotPlan(rid)
        plans.append(rp)
        sim.spawn(walk(sim, rp, run_times(cfg, campaign_id, rid, motion), cfg, lab))
    duration = sim.run()
    kinds = sorted(set(cfg.tracks) | set(sim.uses))
    tracks = [
        ResourceUse(k, cfg.tracks.get(k), sim.peak.get(k, 0), sim.busy.get(k, 0.0),
                    sim.uses.get(k, 0), duration)
        for k in kinds
    ]  # fmt: skip
    people = ResourceUse("people", max(1, lab.people), max(1, lab.people), sim.person_busy,
                         sim.person_uses, duration)  # fmt: skip
    return Schedule(cfg, lab, plans, tracks, people, duration)


class Eta:
    r"""The live estimate of the time left, from a :class:`Schedule` corrected as runs finish.

    The plan says how much work (each run's span: placement, overhead, driving, measurement)
    is done by each moment :math:`\tau` of the plan, :math:`W(\tau)`. With :math:`w` the work
    of the runs over now (completed or skipped, :meth:`done`), the campaign is where the plan
    is at :math:`\tau^* = W^{-1}(w)`; reality runs :math:`k = t / (\tau^* - \tau_0)` times the
    plan (:math:`t` the wall time since the start, :math:`\tau_0` where a resumed campaign
    began), so the time left is :math:`k\,(T - \tau^*)` with :math:`T` the plan's duration;
    before a run is over, :math:`T - \tau_0 - t`. A robot that failed (:meth:`failed`) takes
    its runs not yet over out of the remaining work, which shortens what is left in proportion.
    Each update is :math:`O(\log n)` (a failure: its robot's runs).
    """

    def __init__(self, plan: Schedule, done: Sequence[str] = ()) -> None:
        runs = sorted(plan.runs(), key=lambda r: r.end_s)
        self.duration = plan.duration_s
        self.cost = {r.spec.run_id: r.end_s - r.start_s for r in runs}
        self.runs_of: dict[str, list[str]] = {}
        for r in runs:
            self.runs_of.setdefault(r.spec.robot_id, []).append(r.spec.run_id)
        self.ends = [r.end_s for r in runs]
        self.work = list(itertools.accumulate(r.end_s - r.start_s for r in runs))
        self.total = self.work[-1] if self.work else 0.0
        self.w = 0.0
        self.lost = 0.0
        self.over: set[str] = set()
        self.gone: set[str] = set()
        for run_id in done:
            self.done(run_id)
        self.tau0 = self.plan_time(self.w)

    def done(self, run_id: str) -> None:
        """A run is over."""
        if run_id in self.over or run_id not in self.cost:
            return
        self.over.add(run_id)
        self.w += self.cost[run_id]

    def failed(self, robot: str) -> None:
        """A robot failed: its runs not over will not be driven."""
        if robot in self.gone:
            return
        self.gone.add(robot)
        self.lost += sum(self.cost[r] for r in self.runs_of.get(robot, ()) if r not in self.over)

    def plan_time(self, w: float) -> float:
        """:math:`W^{-1}(w)`: the plan's moment by which ``w`` of work is done."""
        if not self.work or w <= 0.0:
            return 0.0
        i = bisect.bisect_left(self.work, w)
        if i >= len(self.work):
            return self.duration
        w0 = self.work[i - 1] if i else 0.0
        t0 = self.ends[i - 1] if i else 0.0
        frac = (w - w0) / (self.work[i] - w0) if self.work[i] > w0 else 1.0
        return t0 + frac * (self.ends[i] - t0)

    def remaining_s(self, elapsed_s: float) -> float:
        """Seconds left, ``elapsed_s`` after the start."""
        tau = self.plan_time(self.w)
        left = max(self.duration - tau, 0.0)
        if self.total > self.w:
            left *= max(0.0, 1.0 - self.lost / (self.total - self.w))
        if tau - self.tau0 <= 1e-9:
            return max(left - elapsed_s, 0.0)
        return elapsed_s / (tau - self.tau0) * left
