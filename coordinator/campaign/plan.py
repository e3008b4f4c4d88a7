"""What a campaign runs: the seed's protocol per robot, as a list of run specifications.

Per robot, in order (counts are :class:`CampaignConfig` options; defaults are the seed's):

1. ``baseline`` — ``linear_runs`` linear tests on the strip and ``umbmark_runs_per_direction``
   UMBmark runs CW and as many CCW (``umbmark_laps`` laps of the square), on the parameters
   the robot has in force;
2. ``calibration`` — ``circuit_runs_per_direction`` circuit runs CCW and as many CW;
3. estimation and apply (not runs: see :mod:`odocal.coordinator.campaign.runner`);
4. ``post`` — the baseline tests again, on the new parameters.

Hands-off (``CampaignConfig.hands_off``: :class:`HandsOffPlan`) every run is on the robot's
station (track kind ``station``) and the robot drives from each run to the next itself:
``turn_around`` and ``move`` runs lead from one measured run to the next (run ids in the phase
of the block they lead into); see :func:`hands_off_plan`.

Adaptive (``CampaignConfig.adaptive``) nothing is planned ahead: the design chooses each run
(:mod:`~odocal.coordinator.campaign.adaptive`).

Run ids are ``<campaign>.<robot>.<phase>.<procedure>.<direction>.<ordinal>``: stable, so a
resumed campaign finds the runs it already completed.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from odocal.schemas import bus

Phase = Literal["baseline", "calibration", "post"]
ProcedureName = Literal["circuit", "linear", "umbmark", "umbmark_target", "turn_around", "move"]
DirectionName = Literal["ccw", "cw"]
TrackKind = Literal["circuit", "strip", "square", "station"]
EstimatorName = Literal["joint", "seed", "umbmark"]

PHASES: tuple[Phase, ...] = ("baseline", "calibration", "post")
TRACK_KINDS: tuple[TrackKind, ...] = ("circuit", "strip", "square", "station")
TRACK_OF: dict[str, TrackKind] = {
    "circuit": "circuit",
    "linear": "strip",
    "umbmark": "square",
    "umbmark_target": "station",
    "turn_around": "station",
    "move": "station",
}
#: Runs that only take a robot from one measured run to the next (hands-off).
TRANSITIONS = ("turn_around", "move")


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
    # hands-off: every run on a station, one placement per robot (see HandsOffPlan)
    hands_off: bool = False
    station_approach_mm: int = 300  # T0 to the UMBmark start S, as printed
    # adaptive (campaign/adaptive.py): targets on the statistical se, the test's error rate,
    # robot-seconds budgets, the UMBmark squares' sides the design may choose
    adaptive: bool = False
    target_se_radius_mm: float | None = None  # None: what the fixed protocol would give
    target_se_half_wheelbase_mm: float | None = None
    adaptive_alpha: float = 0.01
    adaptive_budget_s: float = 900.0
    adaptive_post_budget_s: float = 1500.0
    adaptive_sides_mm: tuple[int, ...] = (500, 200, 100)


@dataclass(frozen=True)
class RunSpec:
    """One run to be done by one robot.

    ``track`` defaults to the procedure's own kind (:data:`TRACK_OF`); hands-off runs are all
    on a ``station``. A ``move`` carries its legs (``turn_deg``, ``distance_mm``,
    ``final_turn_deg``), planned by the host just before it is sent.
    """

    campaign_id: str
    robot_id: str
    phase: Phase
    procedure: ProcedureName
    direction: DirectionName
    ordinal: int
    laps: int = 1
    size_mm: int = 500
    station: bool = False
    turn_deg: float = 0.0
    distance_mm: int = 0
    final_turn_deg: float = 0.0
    track: TrackKind = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "track", "station" if self.station else TRACK_OF[self.procedure])

    @property
    def transition(self) -> bool:
        """A ``turn_around`` or ``move``: counted in robot time, never in the statistics."""
        return self.procedure in TRANSITIONS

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


#: Line a ``turn_around`` follows at most before it gives up, beyond the station's approach (mm):
#: the longest stretch it needs is from past T0 to S (the approach).
TURN_AROUND_SLACK_MM = 200


@dataclass(frozen=True)
class HandsOffPlan:
    """One robot's hands-off chain, in the blocks the walker drives one after the other.

    ``calibration``: ``circuit_runs_per_direction`` circuits CCW, CW, CCW, … with a
    ``turn_around`` after each but the last (in the direction of the circuit it follows, so
    the robot turns towards the circuit's inside); ``baseline``: a ``move`` to the UMBmark
    start before each ``umbmark_target`` (CW, CCW, …; the first from past T0, the others from
    the end fix); then estimate and apply; ``post_umbmark``: the same as the baseline, in phase
    ``post``; ``post_circuits``: a ``move`` to the approach line, then ``linear_runs`` circuits
    CCW, CW, … with turn-arounds. The linear samples are the circuits' first straights (T0 to
    T1: the second starts in the arc's end and reads long by the sensors' lead): the
    calibration circuits' for the baseline (driven on the parameters in force before), the
    post circuits' after (one per circuit, as many as the attended protocol's linear tests).
    """

    calibration: tuple[RunSpec, ...]
    baseline: tuple[RunSpec, ...]
    post_umbmark: tuple[RunSpec, ...]
    post_circuits: tuple[RunSpec, ...]

    def runs(self) -> list[RunSpec]:
        """The whole chain in the order it is driven."""
        return [*self.calibration, *self.baseline, *self.post_umbmark, *self.post_circuits]


def _circuits(cfg: CampaignConfig, cid: str, rid: str, phase: Phase, n: int) -> list[RunSpec]:
    """``n`` circuits CCW, CW, … on the station with a ``turn_around`` between two of them."""
    out: list[RunSpec] = []
    done: Counter[str] = Counter()
    turns: Counter[str] = Counter()
    line = cfg.station_approach_mm + TURN_AROUND_SLACK_MM
    for k in range(n):
        d: DirectionName = "ccw" if k % 2 == 0 else "cw"
        if k:
            prev: DirectionName = "cw" if d == "ccw" else "ccw"
            out.append(RunSpec(cid, rid, phase, "turn_around", prev, turns[prev], 1, line, True))
            turns[prev] += 1
        out.append(
            RunSpec(cid, rid, phase, "circuit", d, done[d], 1, cfg.circuit_straight_mm, True)
        )
        done[d] += 1
    return out


def _umbmarks(cfg: CampaignConfig, cid: str, rid: str, phase: Phase) -> list[RunSpec]:
    """``umbmark_target`` CW, CCW, … each after a ``move`` to the UMBmark start."""
    out: list[RunSpec] = []
    for k in range(cfg.umbmark_runs_per_direction):
        for d in ("cw", "ccw"):
            out.append(RunSpec(cid, rid, phase, "move", "ccw", len(out) // 2, station=True))
            out.append(
                RunSpec(cid, rid, phase, "umbmark_target", d, k, cfg.umbmark_laps,
                        cfg.square_side_mm, True)
            )  # fmt: skip
    return out


def hands_off_plan(cfg: CampaignConfig, campaign_id: str, robot_id: str) -> HandsOffPlan:
    """The hands-off chain of one robot (see :class:`HandsOffPlan`)."""
    cid, rid = campaign_id, robot_id
    calibration = _circuits(cfg, cid, rid, "calibration", 2 * cfg.circuit_runs_per_direction)
    baseline = _umbmarks(cfg, cid, rid, "baseline")
    post_umb: list[RunSpec] = []
    post_circ: list[RunSpec] = []
    if cfg.post_calibration:
        post_umb = _umbmarks(cfg, cid, rid, "post")
        circuits = _circuits(cfg, cid, rid, "post", cfg.linear_runs)
        if circuits:
            n_moves = sum(s.procedure == "move" for s in post_umb)
            post_circ = [RunSpec(cid, rid, "post", "move", "ccw", n_moves, station=True), *circuits]
    return HandsOffPlan(tuple(calibration), tuple(baseline), tuple(post_umb), tuple(post_circ))


def campaign_runs(cfg: CampaignConfig, campaign_id: str, robot_id: str) -> list[RunSpec]:
    """Every run of one robot's campaign: the hands-off chain or the attended phases; none
    adaptive (each run is planned when the design chooses it)."""
    if cfg.adaptive:
        return []
    if cfg.hands_off:
        return hands_off_plan(cfg, campaign_id, robot_id).runs()
    phases = [p for p in PHASES if p != "post" or cfg.post_calibration]
    return [s for p in phases for s in phase_runs(cfg, campaign_id, robot_id, p)]


def run_cmd(spec: RunSpec, cfg: CampaignConfig, start_on_button: bool) -> bus.RunCmd:
    """The bus command for one try of ``spec`` (a ``move`` with its legs)."""
    legs = {}
    if spec.procedure == "move":
        legs = {"turn_deg": spec.turn_deg, "distance_mm": spec.distance_mm,
                "final_turn_deg": spec.final_turn_deg}  # fmt: skip
    return bus.RunCmd(
        run_id=spec.run_id,
        procedure=spec.procedure,
        direction=spec.direction,
        laps=spec.laps,
        speed_mm_s=cfg.speed_mm_s,
        size_mm=spec.size_mm,
        telemetry_period_ms=cfg.telemetry_period_ms,
        start_on_button=start_on_button,
        **legs,
    )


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
        if not sep or kind not in TRACK_KINDS:
            raise ValueError(
                f"--tracks: {part!r}: expected circuit=N, strip=N, square=N or station=N"
            )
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
