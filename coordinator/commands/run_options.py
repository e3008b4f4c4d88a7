"""What ``run-fleet`` and ``plan`` both make of their options: the campaign's
:class:`~odocal.coordinator.campaign.plan.CampaignConfig` and the lab's times."""

from __future__ import annotations

import argparse

from odocal.coordinator.campaign.plan import CampaignConfig, parse_fleet_spread, parse_tracks
from odocal.coordinator.campaign.schedule import DEFAULT_LAB, LabTimes


def config_from_args(args) -> CampaignConfig:
    """The campaign's knobs from ``run-fleet``'s (or ``plan``'s) options."""
    from odocal.coordinator.campaign.adaptive_options import config_fields

    spread = parse_fleet_spread(args.fleet_spread or "")
    return CampaignConfig(
        linear_runs=args.linear_runs,
        umbmark_runs_per_direction=args.umbmark_runs,
        umbmark_laps=args.umbmark_laps,
        circuit_runs_per_direction=args.circuit_runs,
        speed_mm_s=args.speed,
        telemetry_period_ms=args.telemetry_ms,
        max_attempts=args.max_attempts,
        run_timeout_s=args.run_timeout,
        estimator=args.estimator,
        tracks=parse_tracks(args.tracks or ""),
        post_calibration=not args.no_post,
        track_scale=args.track_scale,
        track_scale_sd=args.track_scale_sd,
        fleet_spread_radius_mm=spread[0],
        fleet_spread_half_wheelbase_mm=spread[1],
        hands_off=args.hands_off,
        station_approach_mm=args.station_approach,
        **config_fields(args),
    )


def add_lab_arguments(p: argparse.ArgumentParser) -> None:
    """``--people``, ``--place-s``, ``--measure-s`` (``plan``'s model, ``run-fleet``'s ETA)."""
    d = DEFAULT_LAB
    g = p.add_argument_group(
        "the lab's times (plan; run-fleet's ETA)",
        "what a person takes; put them right once a few runs have been timed",
    )
    g.add_argument(
        "--people", type=int, default=d.people,
        help="people placing robots and measuring, in parallel (default %(default)s)",
    )  # fmt: skip
    g.add_argument(
        "--place-s", type=float, default=d.place_s, metavar="S",
        help="one placement: pick the robot up, put it on the start mark, press its button "
        "(default %(default)s s)",
    )  # fmt: skip
    g.add_argument(
        "--measure-s", type=float, default=d.measure_s, metavar="S",
        help="one UMBmark end pose measured with ruler and gauge and typed in, attended only "
        "(default %(default)s s)",
    )  # fmt: skip


def lab_from_args(args) -> LabTimes:
    """The lab's times from the options (the model's own constants for the rest)."""
    return LabTimes(people=args.people, place_s=args.place_s, measure_s=args.measure_s)
