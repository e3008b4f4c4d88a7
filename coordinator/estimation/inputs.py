r"""From what crossed the bus to estimator inputs: stored runs → :class:`RobotRuns`.

Frames. A bus :class:`~odocal.schemas.bus.Measurement` is expressed in the robot's start
frame (x along the start heading, y to its left). The estimators' UMBmark runs
(:class:`~odocal.coordinator.estimation.records.UmbmarkRun`) use the square's track frame, in
which a CCW run starts heading +x and a CW run heading +y. So for CCW ``(X, Y) = (x, y)`` and
for CW ``(X, Y) = (−y, x)`` (a rotation by +90°); headings are unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from odocal.coordinator.estimation.records import (
    CircuitRun,
    LinearRun,
    RobotRuns,
    SegmentCounts,
    UmbmarkRun,
)
from odocal.schemas import bus


class RunDataError(ValueError):
    """A run cannot be turned into an estimator input (its data is incomplete)."""


@dataclass(frozen=True)
class StoredRun:
    """What the estimators need of one completed run: its result and (UMBmark) measurement."""

    phase: str
    result: bus.RunResult
    measurement: dict | None = None


def measurement_to_track_frame(direction: str, x_mm: float, y_mm: float) -> tuple[float, float]:
    """Start-frame (x, y) of a UMBmark end error → the square's track frame (see module doc)."""
    return (x_mm, y_mm) if direction == "ccw" else (-y_mm, x_mm)


def circuit_run(
    r: bus.RunResult, arc_radius_mm: float = 150.0, track_scale: float = 1.0
) -> CircuitRun:
    segs = sorted(r.segments, key=lambda s: s.index)
    if len(segs) != 3 or [s.kind for s in segs] != ["straight", "turn", "straight"]:
        raise RunDataError(f"{r.run_id}: a circuit run needs straight, turn, straight segments")
    if r.params is None:
        raise RunDataError(f"{r.run_id}: no parameters recorded for the run")

    def counts(s: bus.SegmentRecord) -> SegmentCounts:
        return SegmentCounts(left=float(s.delta_left), right=float(s.delta_right))

    return CircuitRun(
        direction=r.direction,
        straight0=counts(segs[0]),
        turn=counts(segs[1]),
        straight1=counts(segs[2]),
        counts_per_rev=r.params.counts_per_rev,
        straight_mm=float(r.size_mm) * track_scale,
        arc_radius_mm=arc_radius_mm,
        run_id=r.run_id,
    )


def linear_run(r: bus.RunResult, track_scale: float = 1.0) -> LinearRun:
    if r.params is None:
        raise RunDataError(f"{r.run_id}: no parameters recorded for the run")
    seg = r.segments[0] if r.segments else None
    return LinearRun(
        nominal=r.params,
        counts=SegmentCounts(left=seg.delta_left, right=seg.delta_right) if seg else None,
        reported_distance_mm=r.distance_mm,
        strip_mm=float(r.size_mm) * track_scale,
        run_id=r.run_id,
    )


def umbmark_run(r: bus.RunResult, m: Mapping) -> UmbmarkRun:
    if r.params is None:
        raise RunDataError(f"{r.run_id}: no parameters recorded for the run")
    x, y = measurement_to_track_frame(r.direction, m["x_mm"], m["y_mm"])
    odo: dict[str, float] = {}
    if r.x_mm is not None and r.y_mm is not None and r.theta_rad is not None:
        ox, oy = measurement_to_track_frame(r.direction, r.x_mm, r.y_mm)
        odo = {
            "odometry_x_mm": ox,
            "odometry_y_mm": oy,
            "odometry_theta_deg": math.degrees(r.theta_rad),
        }
    return UmbmarkRun(
        **odo,
        direction=r.direction,
        nominal=r.params,
        x_mm=x,
        y_mm=y,
        theta_deg=m["theta_deg"],
        laps=r.laps,
        side_mm=float(r.size_mm),
        run_id=r.run_id,
    )


def robot_runs(
    runs: Sequence[StoredRun],
    phases: Sequence[str],
    arc_radius_mm: float = 150.0,
    track_scale: float = 1.0,
) -> RobotRuns:
    """The estimator input from the completed runs of the given phases.

    ``track_scale`` is the printed tracks' measured scale (printed length / nominal length,
    e.g. 499.6/500 if a ruler says the straight is 499.6 mm); 1.0 trusts the print.
    """
    circuits, linears, umbmarks = [], [], []
    for s in runs:
        if s.phase not in phases or s.result.status != "completed":
            continue
        proc = s.result.procedure
        if proc == "circuit":
            circuits.append(circuit_run(s.result, arc_radius_mm, track_scale))
        elif proc == "linear":
            linears.append(linear_run(s.result, track_scale))
        elif proc == "umbmark" and s.measurement is not None:
            umbmarks.append(umbmark_run(s.result, s.measurement))
    return RobotRuns(circuits=tuple(circuits), linears=tuple(linears), umbmarks=tuple(umbmarks))
