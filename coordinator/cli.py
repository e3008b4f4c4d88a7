"""``odocal-coordinator``: fleet campaigns (discovery, scheduling, estimation, parameters).

Subcommands: ``run-fleet`` (a campaign, on the bus or ``--sim``: its options are here) and
``plan`` (the same options: the campaign's schedule and duration), with a campaign file under
both (``--campaign``, ``--save-campaign``); from :mod:`odocal.coordinator.commands`
``status``, ``report``, ``params show|history|rollback|export``, ``measure``, ``tracks``,
``export``.
"""

from __future__ import annotations

import argparse
import sys

import zenoh

from odocal import commandline
from odocal.agent import zsession
from odocal.coordinator.campaign import adaptive_options
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.commands import campaign_file, measure, outputs, params, plan, run_options
from odocal.coordinator.commands.common import DEFAULT_OUT, out_dir_arg
from odocal.coordinator.recording.sinks import add_rerun_arguments
from odocal.coordinator.store import StoreError

#: The most robots a campaign adopts by default: the simulated 1,000-robot campaign runs here.
MAX_ROBOTS = 1000


def _run_fleet_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "run-fleet",
        help="run a calibration campaign on the robots on the bus (or a simulated fleet)",
        description="Discover the fleet's agents, run the seed's protocol on every robot "
        "(baseline linear + UMBmark, calibration circuit, estimate, apply, post-calibration), "
        "persist everything, write results.json and report.md.",
    )
    _run_fleet_options(p)
    return p


def _plan_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "plan",
        help="the schedule and expected duration of a campaign (run-fleet's options)",
        description="The schedule of a campaign on the given tracks and its expected "
        "real-world duration: each robot's driving time from the procedures' lengths and "
        "speed, a person's placements and measurements, the bottleneck, the person's own "
        "time; attended or --hands-off. Robots: --robots N (a count) or IDS, the --sim "
        "scenario's, or those on the bus (--expect N: as soon as N joined). Nothing is run.",
    )
    _run_fleet_options(p)
    plan.add_arguments(p)
    return p


def _run_fleet_options(p) -> None:
    """``run-fleet``'s options (``plan`` takes them too)."""
    g = p.add_argument_group("robots")
    g.add_argument("--fleet", default="default", help="fleet name (default: %(default)s)")
    g.add_argument("--expect", type=int, help="wait for N robots (and calibrate at most N)")
    g.add_argument(
        "--max-robots",
        type=int,
        default=MAX_ROBOTS,
        help="never adopt more robots than this (default %(default)s: what this machine runs)",
    )
    g.add_argument(
        "--robots", help="comma-separated robot ids to calibrate (plan: or one number, a count)"
    )
    g.add_argument(
        "--discovery-timeout", type=float, default=30.0, help="seconds to wait for robots"
    )
    g.add_argument(
        "--sim",
        metavar="SCENARIO|N",
        help="start a simulated fleet on loopback: a scenario file, a packaged scenario's name "
        "(seed-fleet, default, large: odocal-sim scenarios lists them) or N default robots",
    )
    g.add_argument("--sim-shards", type=int, default=None, metavar="S",
                   help="--sim: the fleet in S processes (odocal-sim run --shard k/S; default "
                   "one per 50 robots, at most one per core)")  # fmt: skip
    g.add_argument("--resume", metavar="CAMPAIGN", help="continue a campaign from the store")
    _campaign_options(p.add_argument_group("campaign (defaults: the seed's)"))
    o = p.add_argument_group("output")
    out_dir_arg(o, "output directory (default: %(default)s)", DEFAULT_OUT)
    o.add_argument("--store", metavar="FILE", help="campaign store (default: DIR/odocal.sqlite)")
    o.add_argument("--quiet", action="store_true", help="no progress display")
    add_rerun_arguments(p)
    zsession.add_zenoh_arguments(p, default_connect=(), default_listen=(zsession.DEFAULT_ENDPOINT,))
    run_options.add_lab_arguments(p)
    campaign_file.add_arguments(p)


def _campaign_options(c) -> None:
    """``run-fleet``'s campaign options (defaults: :class:`CampaignConfig`'s)."""
    d = CampaignConfig()
    c.add_argument("--linear-runs", type=int, default=d.linear_runs, help="strip runs per phase")
    c.add_argument(
        "--umbmark-runs", type=int, default=d.umbmark_runs_per_direction, help="per direction"
    )
    c.add_argument("--umbmark-laps", type=int, default=d.umbmark_laps, help="laps per run")
    c.add_argument(
        "--circuit-runs", type=int, default=d.circuit_runs_per_direction, help="per direction"
    )
    c.add_argument("--speed", type=int, default=d.speed_mm_s, help="mm/s")
    c.add_argument("--telemetry-ms", type=int, default=d.telemetry_period_ms, help="0 = off")
    c.add_argument("--max-attempts", type=int, default=d.max_attempts, help="tries per run")
    c.add_argument("--run-timeout", type=float, default=d.run_timeout_s, help="seconds")
    c.add_argument(
        "--estimator",
        choices=["joint", "seed", "umbmark"],
        default=d.estimator,
        help="the estimate applied (default %(default)s)",
    )
    c.add_argument(
        "--tracks", help="physical tracks, e.g. circuit=2,square=1,strip=1 (default: unlimited)"
    )
    c.add_argument("--no-post", action="store_true", help="skip the post-calibration tests")
    c.add_argument(
        "--hands-off",
        action="store_true",
        help="one placement per robot on a printed station (--tracks station=N): the robot "
        "chains every run itself and measures its UMBmarks on the pose target; a person is "
        "asked again only for a run the robot cannot start itself (line or target lost)",
    )
    adaptive_options.add_arguments(c)
    c.add_argument(
        "--station-approach",
        type=int,
        default=d.station_approach_mm,
        help="hands-off: the printed station's T0 to S, mm (as `tracks --approach`; "
        "default %(default)s)",
    )
    c.add_argument(
        "--track-scale",
        type=float,
        default=d.track_scale,
        help="printed/nominal length of the tracks as measured, e.g. 0.9992 (default 1.0)",
    )
    c.add_argument(
        "--track-scale-sd",
        type=float,
        default=d.track_scale_sd,
        help="relative uncertainty of the print's scale, added to every estimate "
        "(default %(default)s)",
    )
    c.add_argument(
        "--fleet-spread",
        metavar="radius=MM,half_wheelbase=MM",
        help="between-robot manufacturing spread (1 sd) the fleet outlier rule assumes "
        "(default radius=0.06,half_wheelbase=0.15; measured from the data from 15 robots)",
    )
    c.add_argument(
        "--no-button", action="store_true", help="real robots start on Enter, not on button A"
    )
    c.add_argument(
        "--unattended",
        action="store_true",
        help="ask nobody: robots are placed by a rig or simulator and measurements arrive on "
        "the bus (implied by --sim)",
    )


def build_parser(campaign_defaults: dict | None = None) -> argparse.ArgumentParser:
    """The program's parser; ``campaign_defaults`` (dest → value) on ``run-fleet``'s and
    ``plan``'s (how :func:`~odocal.coordinator.commands.campaign_file.resolve` tells the
    options given)."""
    parser = commandline.command_parser(
        "odocal-coordinator",
        "Calibrate a fleet of 3pi+ robots over Zenoh: schedule the seed paper's protocol, "
        "estimate dimensions, persist every run, publish corrected parameters.",
        default_level="warning",
    )
    sub = parser.add_subparsers(dest="cmd", metavar="COMMAND")
    for p in (_run_fleet_parser(sub), _plan_parser(sub)):
        p.set_defaults(**(campaign_defaults or {}))

    outputs.add_parsers(sub)
    params.add_parser(sub)
    measure.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    commandline.configure_logging(args.log_level)
    if args.cmd is None:
        parser.print_help()
        return 2
    try:
        if args.cmd in ("run-fleet", "plan"):
            args = _with_campaign_file(args, argv)
        if args.cmd == "plan":
            return plan.run(args)
        if args.cmd == "run-fleet":
            from odocal.coordinator.app import run_fleet

            return run_fleet(args)
        handlers = {**outputs.HANDLERS, "params": params.run, "measure": measure.run}
        return handlers[args.cmd](args)
    except (StoreError, ValueError) as exc:
        print(f"odocal-coordinator {args.cmd}: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:  # e.g. a TLS listener whose certificate cannot be read
        print(
            f"odocal-coordinator {args.cmd}: cannot open the Zenoh session: {exc}", file=sys.stderr
        )
        return 2


def _with_campaign_file(args, argv: list[str] | None):
    """``--campaign FILE`` under the command line's options, checked; ``--save-campaign``."""
    args = campaign_file.resolve(
        args, lambda d: build_parser(d).parse_args(argv), counts=args.cmd == "plan"
    )
    if args.save_campaign:
        path = campaign_file.save(args, args.save_campaign, f"odocal-coordinator {args.cmd}")
        print(f"campaign file: {path}", file=sys.stderr)
    return args


if __name__ == "__main__":
    raise SystemExit(main())
