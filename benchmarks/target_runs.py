r"""Simulated ``umbmark_target`` and circuit runs with their truth, as bus results (for the
line-target benchmark and tests).

:func:`target_runs` drives one ``umbmark_target`` run on each robot of a
:class:`~odocal.simswarm.fleet.Fleet` (through its serial ports, as a host would) and watches the
firmware for the instant the last turn has settled (its search begins), where it takes the
robot's true pose and its odometry. The truth of a run: the classic UMBmark error
:math:`x_{abs} = P_0^{-1} \oplus P_e` (:math:`P_0` the true pose at ``run_start``, :math:`P_e`
at the search's start, x along the start heading, θ wrapped) and the robot's odometry there
:math:`O_s`, so :attr:`TargetRun.relative_error` is Borenstein's :math:`x_{abs} - x_{calc}`,
:math:`x_{abs} \oplus (O_n^{-1} O_s)^{-1}` (what the line-target measurement estimates,
:mod:`odocal.coordinator.estimation.line_target`). Each result is the
:class:`~odocal.schemas.bus.RunResult` the agent would assemble from the frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odocal.coordinator.estimation import poses
from odocal.schemas import bus
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet

DIRECTIONS = ("ccw", "cw")


@dataclass(frozen=True)
class TargetRun:
    """One simulated ``umbmark_target`` run: the bus result and the truth (module docstring)."""

    robot: int
    result: bus.RunResult
    true_error: np.ndarray
    odometry_at_search: np.ndarray
    true_dims: tuple[float, float, float]

    @property
    def relative_error(self) -> np.ndarray:
        """:math:`x_{abs} \\oplus (O_n^{-1} O_s)^{-1}` (mm, mm, rad wrapped)."""
        turns = 4 * self.result.laps * (1 if self.result.direction == "ccw" else -1)
        stop = poses.between(np.array([0.0, 0.0, turns * math.pi / 2]), self.odometry_at_search)
        e = poses.compose(self.true_error, poses.inverse(stop))
        e[2] = math.remainder(e[2], 2 * math.pi)
        return e


def fleet(n: int, seed: int) -> Fleet:
    """A default-scenario fleet of ``n`` generated robots that records the event truth."""
    return Fleet(S.parse_scenario(f"seed = {seed}\ngenerate = {n}\n"), record_event_truth=True)


def _send_runs(fl: Fleet, procedure: int, directions: list[int], run_id: int, laps: int) -> None:
    for i, d in enumerate(directions):
        fl.connect(i)
        fl.read(i)
        fl.send(i, sp.Run(seq=0, run_id=run_id + i, procedure=procedure, direction=d, laps=laps,
                          telemetry_period_ms=0))  # fmt: skip
    fl.step(1)


def _result(fl: Fleet, i: int, msgs: list, run: sp.Run, procedure: str) -> bus.RunResult:
    """The bus result of robot ``i``'s run from its frames (as the agent assembles it)."""
    res = next(m for m in msgs if isinstance(m, sp.Result))
    events = [m for m in msgs if isinstance(m, sp.Event) and m.run_id == run.run_id]
    segs = [m for m in msgs if isinstance(m, sp.Segment)]
    xs = [m for m in msgs if isinstance(m, sp.Crossing)]
    return bus.RunResult(
        robot_id=fl.ids[i], fleet="sim", run_id=f"{procedure}.{fl.ids[i]}.{run.run_id}",
        serial_run_id=run.run_id, procedure=procedure,  # type: ignore[arg-type]
        direction=DIRECTIONS[run.direction], laps=run.laps, speed_mm_s=run.speed_mm_s,
        size_mm=run.size_mm, status="completed" if res.status == 0 else "aborted",
        segments=[bus.SegmentRecord(index=s.index, kind="straight" if s.kind == 0 else "turn",
                                    delta_left=s.delta_left, delta_right=s.delta_right,
                                    duration_ms=s.duration_ms) for s in segs],
        crossings=[bus.CrossingRecord(fix=m.fix, line=m.line, sensor=m.sensor,
                                      counts_left=m.counts_left, counts_right=m.counts_right)
                   for m in xs],
        x_mm=res.x_um / 1000, y_mm=res.y_um / 1000, theta_rad=res.theta_urad / 1e6,
        counts_start_left=events[0].counts_left, counts_start_right=events[0].counts_right,
        counts_end_left=events[-1].counts_left, counts_end_right=events[-1].counts_right,
        params=fl.scenario.nominal_params(),
    )  # fmt: skip


def target_runs(fl: Fleet, directions: list[int], *, laps: int = 1, run_id: int = 1) -> list:
    """One ``umbmark_target`` run per robot (``directions``: 0 ccw, 1 cw, one per robot):
    :class:`TargetRun` s, ``None`` for a robot whose run aborted."""
    fw = fl.firmware
    n = len(directions)
    _send_runs(fl, sp.Procedure.UMBMARK_TARGET, directions, run_id, laps)
    search: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def watch() -> bool:
        for i in range(n):
            ctx = fw.ctx[i]
            if i not in search and ctx is not None and ctx.searching:
                odo = np.array([fw.ox[i], fw.oy[i], fw.oth[i]])
                search[i] = (fl.physics.pose()[i].copy(), odo)
        return fl.idle()

    fl.run_until(watch, 600.0, chunk=1)
    out: list[TargetRun | None] = []
    for i, d in enumerate(directions):
        run = sp.Run(seq=0, run_id=run_id + i, procedure=3, direction=d, laps=laps)
        msgs = sp.FrameDecoder().feed(fl.read(i))
        res = _result(fl, i, msgs, run, "umbmark_target")
        if res.status != "completed" or i not in search:
            out.append(None)
            continue
        start = next(
            e.pose for e in fl.truth.events
            if e.robot == i and isinstance(e.message, sp.Event) and e.message.run_id == run.run_id
            and e.message.kind == sp.EventKind.RUN_START
        )  # fmt: skip
        eps = poses.between(np.array(start), search[i][0])
        eps[2] = math.remainder(eps[2], 2 * math.pi)
        out.append(TargetRun(i, res, eps, search[i][1], fl.truths[i].dimensions()))
    return out


def circuit_results(fl: Fleet, directions: list[int], *, run_id: int = 1) -> list[bus.RunResult]:
    """One calibration-circuit run per robot, as bus results (aborted ones included)."""
    _send_runs(fl, sp.Procedure.CIRCUIT, directions, run_id, 1)
    fl.run_until(fl.idle, 600.0, chunk=50)
    out = []
    for i, d in enumerate(directions):
        run = sp.Run(seq=0, run_id=run_id + i, procedure=0, direction=d)
        msgs = sp.FrameDecoder().feed(fl.read(i))
        out.append(_result(fl, i, msgs, run, "circuit"))
    return out
