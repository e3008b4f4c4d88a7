"""What an adaptive robot may choose and how its runs are kept: the settings, the stated
model with the placement in it, the record of a run (:mod:`.adaptive_policy` uses them).

The defaults and their reasons are in the README (``run-fleet --adaptive``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation.records import CampaignDesign, NoiseModel, RobotRuns
from odocal.schemas.params import RobotParams


class AdaptiveSettings(msgspec.Struct, frozen=True, kw_only=True):
    """Targets, error rates, budgets and what may be chosen (README: the defaults' reasons)."""

    target_se_radius_mm: float | None = None
    target_se_half_wheelbase_mm: float | None = None
    study: CampaignDesign = CampaignDesign()
    alpha: float = 0.01
    beta: float = 0.05
    budget_s: float = 900.0
    post_budget_s: float = 1500.0
    circuit_mm: float = 500.0
    strip_mm: float | None = 500.0
    sides_mm: tuple[float, ...] = (500.0, 200.0, 100.0)
    laps: tuple[int, ...] = (1, 2, 4)
    arc_radius_mm: float = 150.0
    track_scale_sd: float = 0.001
    durations: D.DurationModel = D.DurationModel()
    #: where a person puts the robot down on the printed start mark (1 sd per axis, and in
    #: heading): part of every attended UMBmark's measured end pose, not in the stated model
    placement_sd_mm: float = 2.0
    placement_heading_sd_deg: float = 1.0

    @property
    def given(self) -> np.ndarray:
        """The targets given (NaN: the study mode's precision for that parameter)."""
        r, h = self.target_se_radius_mm, self.target_se_half_wheelbase_mm
        return D.target_vector(math.nan if r is None else r, math.nan if h is None else h)


def attended_noise(settings: AdaptiveSettings, noise: NoiseModel | None = None) -> NoiseModel:
    """The stated model with the placement in the UMBmark measurement: an end pose is measured
    from the printed start mark, so the robot's start error adds to the ruler's and the
    gauge's (what the fleet's UMBmark components start from)."""
    nz = noise or NoiseModel()
    return msgspec.structs.replace(
        nz,
        ruler_sd_mm=math.hypot(nz.ruler_sd_mm, settings.placement_sd_mm),
        angle_gauge_sd_rad=math.hypot(
            nz.angle_gauge_sd_rad, math.radians(settings.placement_heading_sd_deg)
        ),
    )


@dataclass
class DoneRun:
    """A run the policy was told of: its kind, record, parameters in force, robot seconds."""

    kind: D.RunKind
    record: RobotRuns
    in_force: RobotParams
    seconds: float
    run_id: str = ""
    post: bool = False
    #: one of the test's baseline block (:mod:`.adaptive_topup`): charged to the post budget
    test: bool = False


def merge(runs: list[DoneRun]) -> RobotRuns:
    """One robot's records as one estimator input."""
    return RobotRuns(
        circuits=tuple(c for r in runs for c in r.record.circuits),
        linears=tuple(x for r in runs for x in r.record.linears),
        umbmarks=tuple(u for r in runs for u in r.record.umbmarks),
    )
