"""The adaptive campaign against the simulator directly (no bus), for ``bench_adaptive``.

:class:`SimLab` drives runs of any kind on any subset of a simulated fleet at once (one
``Fleet.run_procedure`` per group of robots that drive the same procedure, laps and size; each
robot's frames assembled into a bus ``RunResult`` by the agent's own ``RunAssembly``, the
UMBmark end poses the simulated operator's measurements), turns them into estimator records as
``coordinator/estimation/inputs.py`` does, and writes parameters with ``ParamsSet``.
:func:`run_adaptive` walks one :class:`RobotPolicy` per robot over it in waves (a lab that
calibrates ``wave`` robots at a time), pooling the fleet's noise after each robot as
``coordinator/campaign/adaptive.py`` does; before a robot's parameters change it also runs a
*placebo* post phase (the datasheet parameters "applied" again), whose decisions are the
sequential test's false claims on the simulator's noise.
"""

from __future__ import annotations

import copy
from collections import defaultdict
from dataclasses import dataclass

from benchmarks.bench_accuracy import write_params
from odocal.agent.assembly import DIRECTION_CODE, PROCEDURE_CODE, RunAssembly
from odocal.coordinator.campaign.adaptive_policy import RobotPolicy
from odocal.coordinator.campaign.adaptive_settings import AdaptiveSettings, attended_noise
from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import fleet_noise as FN
from odocal.coordinator.estimation.inputs import circuit_run, linear_run, umbmark_run
from odocal.coordinator.estimation.records import RobotRuns
from odocal.schemas import bus as B
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.schemas.params import Provenance, RobotParams
from odocal.simswarm.fleet import Fleet


def scenario(n: int, seed: int, print_scale_sd: float) -> S.Scenario:
    return S.parse_scenario(
        f"seed = {seed}\ngenerate = {n}\n[noise]\nprint_scale_sd = {print_scale_sd}\n"
    )


@dataclass
class Driven:
    """One run a robot drove: its result, its record and its robot-clock seconds."""

    result: B.RunResult
    record: RobotRuns
    seconds: float


class SimLab:
    """Runs of any kind on any robots of one simulated fleet (module docstring)."""

    def __init__(self, n: int, seed: int, print_scale_sd: float = 0.0, speed: int = 70) -> None:
        self.fleet = Fleet(scenario(n, seed, print_scale_sd))
        self.nominal = self.fleet.scenario.nominal_params()
        self.speed = speed
        self.base = 1
        self.stride = 10 ** len(str(n))

    def drive(self, jobs: dict[str, tuple[D.RunKind, RobotParams]]) -> dict[str, Driven]:
        """Every robot of ``jobs`` drives its kind on its parameters in force."""
        groups: dict[tuple, list[str]] = defaultdict(list)
        for rid, (kind, _) in jobs.items():
            groups[(kind.procedure, kind.laps, round(kind.size_mm))].append(rid)
        out = {}
        for (proc, laps, size), rids in sorted(groups.items()):
            out |= self._group(proc, laps, size, rids, jobs)
        return out

    def _group(self, proc, laps, size, rids, jobs) -> dict[str, Driven]:
        fleet, run_id = self.fleet, self.base
        self.base += self.stride
        dirs = [jobs[r][0].direction for r in rids]
        n_meas = len(fleet.measurements)
        msgs = fleet.run_procedure(
            rids, procedure=int(PROCEDURE_CODE[proc]),
            direction=[int(DIRECTION_CODE[d]) for d in dirs], run_id=run_id, laps=laps,
            speed_mm_s=self.speed, size_mm=size, telemetry_period_ms=0,
        )  # fmt: skip
        meas = {(m.robot_id, m.run_id): m for m in fleet.measurements[n_meas:]}
        out = {}
        for rid, d in zip(rids, dirs, strict=True):
            i = fleet.robot(rid)
            cmd = B.RunCmd(run_id=f"b.{rid}.{run_id}", procedure=proc, direction=d, laps=laps,
                           speed_mm_s=self.speed, size_mm=size, telemetry_period_ms=0)  # fmt: skip
            asm = RunAssembly(rid, "bench", cmd, run_id + i, jobs[rid][1], 0.0)
            for msg in msgs[i]:
                if isinstance(msg, sp.Event):
                    asm.on_event(msg, 1.0)
                elif isinstance(msg, sp.Segment):
                    asm.on_segment(msg, 1.0)
                elif isinstance(msg, sp.Result):
                    asm.on_result(msg, 1.0)
            res = asm.finish(1.0)
            if proc == "circuit":
                rec = RobotRuns(circuits=(circuit_run(res),))
            elif proc == "linear":
                rec = RobotRuns(linears=(linear_run(res),))
            else:
                m = meas[(rid, run_id + i)]
                md = {"x_mm": m.x_mm, "y_mm": m.y_mm, "theta_deg": m.theta_deg}
                md["source"] = "simulator"  # as run-fleet stores the simulated operator's
                rec = RobotRuns(umbmarks=(umbmark_run(res, md),))
            out[rid] = Driven(res, rec, (res.t_end_ms - res.t_start_ms) / 1000.0)
        return out

    def write_params(self, params: dict[str, RobotParams]) -> None:
        """``ParamsSet`` to each robot; the ``Params`` read back must be what was sent."""
        write_params(self.fleet, params)


def applied_params(nominal: RobotParams, values) -> RobotParams:
    new = nominal.with_dimensions(
        *values, version=nominal.version + 1,
        provenance=Provenance(source="calibration", estimator="joint", campaign="bench"),
    )  # fmt: skip
    return sp.quantize_params(new)


@dataclass
class Robot:
    """One robot's walk: its policy, its placebo twin, and where it is."""

    policy: RobotPolicy
    placebo: RobotPolicy | None = None
    applied: RobotParams | None = None
    stage: str = "calibration"  # calibration → placebo → post → done


def _next(robot: Robot) -> D.Choice | None:
    """The robot's next run, moving it through its stages as each one ends."""
    while robot.stage != "done":
        pol = robot.policy if robot.stage != "placebo" else robot.placebo
        choices = pol.next_runs() if robot.stage == "calibration" else pol.next_posts()
        if choices:
            return choices[0]
        robot.stage = {"calibration": "placebo", "placebo": "post", "post": "done"}[robot.stage]
        if robot.stage == "placebo":
            return None  # the walk applies the estimate first (see run_adaptive)
    return None


def run_adaptive(
    lab: SimLab, settings: AdaptiveSettings, wave: int, *, policy_class=RobotPolicy
) -> tuple[dict[str, Robot], FN.NoisePool]:
    """Every robot of ``lab`` through its adaptive campaign, ``wave`` robots at a time."""
    pool, robots = FN.NoisePool(attended_noise(settings)), {}
    ids = list(lab.fleet.ids)
    for w in range(0, len(ids), wave):
        batch = {rid: Robot(policy_class(settings, lab.nominal, fleet=pool.noise))
                 for rid in ids[w : w + wave]}  # fmt: skip
        robots |= batch
        written: set[str] = set()
        while True:
            jobs, why = {}, {}
            for rid, rb in batch.items():
                choice = _next(rb)
                if choice is None and rb.stage == "placebo" and rb.applied is None:
                    _start_post(lab, pool, rid, rb)
                    choice = _next(rb)
                if rb.stage == "post" and rid not in written:
                    lab.write_params({rid: rb.applied})
                    written.add(rid)
                if choice is not None:
                    params = lab.nominal if rb.stage != "post" else rb.applied
                    jobs[rid], why[rid] = (choice.kind, params), choice
            if not jobs:
                break
            for rid, got in lab.drive(jobs).items():
                rb, kind, params = batch[rid], jobs[rid][0], jobs[rid][1]
                pol = rb.placebo if rb.stage == "placebo" else rb.policy
                add = pol.add if rb.stage == "calibration" else pol.add_post
                add(kind, got.record, params, got.seconds, got.result.run_id, why[rid])
                if rb.stage == "calibration":
                    pool.teach(pol.contribution(rid))
                if rb.stage == "post" and rb.policy.test.decision != "undecided":
                    rb.stage = "done"
    return robots, pool


def _start_post(lab: SimLab, pool: FN.NoisePool, rid: str, rb: Robot) -> None:
    """Calibration over: teach the pool, set up the placebo (the datasheet parameters
    "applied" again, driven while they are still in force), then the real post phase."""
    pol = rb.policy
    pool.teach(pol.contribution(rid), final=True)
    rb.placebo = copy.deepcopy(pol)
    rb.placebo.start_post(placebo_params(lab.nominal))
    rb.applied = applied_params(lab.nominal, pol.estimate.values)
    pol.start_post(rb.applied)


def placebo_params(p: RobotParams) -> RobotParams:
    """The same dimensions as a new version: what a placebo "applies"."""
    return p.with_dimensions(*p.dimensions(), version=p.version + 1, provenance=p.provenance)
