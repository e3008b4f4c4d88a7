"""Is a ``completed`` run result usable? Checked before the run is stored as completed.

A result the estimators cannot use — a circuit without its three sections, a linear test
without its parameters or distance, an ``umbmark_target`` run whose crossings give no pose
fix, a non-finite pose — is refused here and costs one attempt
(:mod:`~odocal.coordinator.campaign.retry`), instead of being stored as completed and failing
the robot's estimation later. The estimators' own converters
(:mod:`~odocal.coordinator.estimation.inputs`) decide what a usable record is, so the check and
the use cannot drift apart.
"""

from __future__ import annotations

import math

from odocal.coordinator.estimation.inputs import RunDataError, circuit_run, linear_run
from odocal.coordinator.estimation.line_target import LineTargetError, line_target_measurement
from odocal.schemas import bus


def result_problem(result: bus.RunResult) -> str:
    """Why ``result`` cannot be used, or ``""`` if it can."""
    if result.params is None:
        return "no parameters recorded for the run"
    pose = (result.x_mm, result.y_mm, result.theta_rad)
    if any(v is not None and not math.isfinite(v) for v in pose):
        return f"non-finite final pose {pose}"
    try:
        if result.procedure == "circuit":
            circuit_run(result)
        elif result.procedure == "linear":
            if not math.isfinite(result.distance_mm) or result.distance_mm <= 0:
                return f"linear test without a distance ({result.distance_mm} mm)"
            linear_run(result)
        elif result.procedure == "umbmark_target":
            return _pose_fix_problem(result)
    except RunDataError as exc:
        return str(exc)
    return ""


def _pose_fix_problem(result: bus.RunResult) -> str:
    """Why the line target gives no measurement of an ``umbmark_target`` result, or ``""``."""
    try:
        line_target_measurement(result)
    except LineTargetError as exc:
        return f"pose fix failed ({exc.kind}): {exc}"
    return ""
