"""What a campaign runs: the seed's protocol per robot, as a list of run specifications.

Per robot, in order (counts are :class:`CampaignConfig` options; defaults are the seed's):

1. ``baseline`` — ``linear_runs`` linear tests on the strip and ``umbmark_runs_per_direction``
   UMBmark runs CW and as many CCW (``umbmark_laps`` laps of the square), on the parameters
   the robot has in force;
2. ``calibration`` — ``circuit_runs_per_direction`` circuit runs CCW and as many CW;
3. estimation and apply (not runs: see :mod:`odocal.coordinator.campaign.runner`);
4. ``post`` — the baseline tests again, on the new parameters.

Run ids are ``<campaign>.<robot>.<phase>.<procedure>.<direction>.<ordinal>``: stable, so a
resumed campaign finds the runs it already completed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import msgspec

Phase = Literal["baseline", "calibration", "post"]
ProcedureName = Literal["circuit", "linear", "umbmark"]
DirectionName = Literal["ccw", "cw"]
TrackKind = Literal["circuit", "strip", "square"]
EstimatorName = Literal["joint", "seed", "umbmark"]

PHASES: tuple[Phase, ...] = ("baseline", "calibration", "post")
TRACK_OF: dict[str, TrackKind] = {"circuit": "circuit", "linear": "strip", "umbmark": "square"}


class CampaignConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The campaign's knobs (stored with the campaign, so ``--resume`` reuses them)."""

    linear_runs: int = 10
    umbmark_runs_per_direction: int = 5
    umbmark_laps: int = 2
    circuit_runs_per_direction: int = 5
    speed_mm_s: int = 70
    square_side_mm: int = 500
    strip_length_mm: int = 500
    circuit_straight_mm: int = 500
    telemetry_period_ms: int = 100
    max_attempts: int = 3
    run_timeout_s: float = 120.0
    estimator: EstimatorName = "joint"
    tracks: dict[str, int] = {}  # kind -> count; a kind not listed is unlimited
    post_calibration: bool = True
    track_scale: float = 1.0  # printed length / nominal length, as measured (1.0: trust the print)
    track_scale_sd: float = 0.001  # relative uncertainty of that scale (a good office printer)
    # the between-robot manufacturing spread (1 sd, mm) the fleet outlier rule assumes
    fleet_spread_radius_mm: float = 0.06
    fleet_spread_half_wheelbase_mm: float = 0.15


@dataclass(frozen=True)
class RunSpec:
    """One run to be done by one robot."""

    campaign_id: str
    robot_id: str
    phase: Phase
    procedure: ProcedureName
    direction: DirectionName
    ordinal: int
    laps: int = 1
    size_mm: int = 500
    track: TrackKind = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "track", TRACK_OF[self.procedure])

    @property
    def run_id(self) -> str:
        return ".".join(
            [
                self.campaign_id,
                self.robot_id,
                self.phase,
                self.procedure,
                self.direction,
                f"{self.ordinal:02d}",
            ]
        )


def phase_runs(
    config: CampaignConfig, campaign_id: str, robot_id: str, phase: Phase
) -> list[RunSpec]:
    """The runs of one robot's phase, interleaving directions (CCW, CW, CCW, ...)."""

    def spec(
        proc: ProcedureName, direction: DirectionName, k: int, laps: int, size: int
    ) -> RunSpec:
        return RunSpec(campaign_id, robot_id, phase, proc, direction, k, laps, size)

    if phase == "calibration":
        n = config.circuit_runs_per_direction
        return [
            spec("circuit", d, k, 1, config.circuit_straight_mm)
            for k in range(n)
            for d in ("ccw", "cw")
        ]
    runs = [spec("linear", "ccw", k, 1, config.strip_length_mm) for k in range(config.linear_runs)]
    n = config.umbmark_runs_per_direction
    runs += [
        spec("umbmark", d, k, config.umbmark_laps, config.square_side_mm)
        for k in range(n)
        for d in ("cw", "ccw")
    ]
    return runs


def parse_tracks(text: str) -> dict[str, int]:
    """``"circuit=2,square=1,strip=1"`` → ``{"circuit": 2, ...}``.

    Raises
    ------
    ValueError
        On an unknown track kind or a count below 1, naming it.
    """
    out: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        kind, sep, count = part.partition("=")
        if not sep or kind not in ("circuit", "strip", "square"):
            raise ValueError(f"--tracks: {part!r}: expected circuit=N, strip=N or square=N")
        try:
            n = int(count)
        except ValueError:
            raise ValueError(f"--tracks: {part!r}: count must be an integer") from None
        if n < 1:
            raise ValueError(f"--tracks: {part!r}: count must be at least 1")
        out[kind] = n
    return out


def parse_fleet_spread(text: str) -> tuple[float, float]:
    """``"radius=0.06,half_wheelbase=0.15"`` → (0.06, 0.15); a key left out keeps its default."""
    default = CampaignConfig()
    values = {
        "radius": default.fleet_spread_radius_mm,
        "half_wheelbase": default.fleet_spread_half_wheelbase_mm,
    }
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = (t.strip() for t in part.partition("="))
        if not sep or key not in values:
            raise ValueError(f"--fleet-spread: expected radius=MM,half_wheelbase=MM, got {part!r}")
        try:
            mm = float(value)
        except ValueError:
            raise ValueError(
                f"--fleet-spread: {key.strip()} must be a number, got {value!r}"
            ) from None
        if not 0.0 < mm <= 5.0:
            raise ValueError(f"--fleet-spread: {key} must be in (0, 5] mm, got {mm}")
        values[key] = mm
    return values["radius"], values["half_wheelbase"]
