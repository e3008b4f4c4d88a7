"""``odocal-coordinator``: fleet campaigns (discovery, scheduling, estimation, parameters).

Subcommands: ``run-fleet`` (a campaign, on the bus or ``--sim``), ``status``, ``report``,
``params show|history|rollback|export``, ``measure``, ``export``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import zenoh

from odocal import commandline
from odocal.agent import zsession
from odocal.coordinator.campaign import adaptive_options
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.recording.sinks import add_rerun_arguments
from odocal.coordinator.results.export import (
    DEFAULT_CONTROLLER,
    FORMATS,
    check_controller,
    export,
    export_all,
    stored_params,
    write_files,
)
from odocal.coordinator.store import Store, StoreError

DEFAULT_OUT = "odocal-out"
#: The most robots a campaign adopts by default: the simulated 1,000-robot campaign runs here.
MAX_ROBOTS = 1000


def _store_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--store",
        metavar="FILE",
        default=str(Path(DEFAULT_OUT) / "odocal.sqlite"),
        help="the campaign store (default: %(default)s)",
    )


def _out_dir_arg(p, help: str, default: str | None = None) -> None:
    """``--out-dir DIR`` (dest ``out``); ``--out``, its old spelling, still works, unlisted."""
    p.add_argument("--out-dir", dest="out", metavar="DIR", default=default, help=help)
    p.add_argument("--out", dest="out", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def _fleet_arg(p) -> None:
    p.add_argument("--fleet", default="default", help="fleet name (default: %(default)s)")


def _run_fleet_parser(sub) -> None:
    p = sub.add_parser(
        "run-fleet",
        help="run a calibration campaign on the robots on the bus (or a simulated fleet)",
        description="Discover the fleet's agents, run the seed's protocol on every robot "
        "(baseline linear + UMBmark, calibration circuit, estimate, apply, post-calibration), "
        "persist everything, write results.json and report.md.",
    )
    g = p.add_argument_group("robots")
    g.add_argument("--fleet", default="default", help="fleet name (default: %(default)s)")
    g.add_argument("--expect", type=int, help="wait for N robots (and calibrate at most N)")
    g.add_argument(
        "--max-robots",
        type=int,
        default=MAX_ROBOTS,
        help="never adopt more robots than this (default %(default)s: what this machine runs)",
    )
    g.add_argument("--robots", help="comma-separated robot ids to calibrate")
    g.add_argument(
        "--discovery-timeout", type=float, default=30.0, help="seconds to wait for robots"
    )
    g.add_argument(
        "--sim",
        metavar="SCENARIO|N",
        help="start a simulated fleet on loopback: a scenario file, a packaged scenario's name "
        "(seed-fleet, default, large: odocal-sim scenarios lists them) or N default robots",
    )
    g.add_argument("--resume", metavar="CAMPAIGN", help="continue a campaign from the store")
    _campaign_options(p.add_argument_group("campaign (defaults: the seed's)"))
    o = p.add_argument_group("output")
    _out_dir_arg(o, "output directory (default: %(default)s)", DEFAULT_OUT)
    o.add_argument("--store", metavar="FILE", help="campaign store (default: DIR/odocal.sqlite)")
    o.add_argument("--quiet", action="store_true", help="no progress display")
    add_rerun_arguments(p)
    zsession.add_zenoh_arguments(p, default_connect=(), default_listen=(zsession.DEFAULT_ENDPOINT,))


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


def _measure_parser(sub) -> None:
    p = sub.add_parser(
        "measure",
        help="publish a UMBmark end-pose measurement on the bus and wait for the coordinator",
        description="Exit status: 0 stored, 2 refused here (bounds, run id), 3 refused by the "
        "coordinator (the reason is printed), 4 no answer within --timeout.",
    )
    p.add_argument("robot", nargs="?", help="robot id")
    p.add_argument("run_id", nargs="?", help="the UMBmark run's id, as the coordinator prints it")
    p.add_argument("--x", type=float, help="mm along the start heading")
    p.add_argument("--y", type=float, help="mm to the left of the start heading")
    p.add_argument("--theta", type=float, help="degrees, CCW positive")
    p.add_argument("--file", help="a measurements file (CSV or JSON) instead")
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        help="seconds to wait for each acknowledgement (default %(default)s; 0: do not wait)",
    )
    _fleet_arg(p)
    zsession.add_zenoh_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    parser = commandline.command_parser(
        "odocal-coordinator",
        "Calibrate a fleet of 3pi+ robots over Zenoh: schedule the seed paper's protocol, "
        "estimate dimensions, persist every run, publish corrected parameters.",
        default_level="warning",
    )
    sub = parser.add_subparsers(dest="cmd", metavar="COMMAND")
    _run_fleet_parser(sub)

    p = sub.add_parser("status", help="campaigns and robots in the store")
    _store_arg(p)

    p = sub.add_parser(
        "report",
        help="regenerate a campaign's results.json and report.md (and, with --rerun save, its "
        "fleet.rrd from the store: every completed run)",
    )
    p.add_argument("campaign", help="campaign id, as status lists them")
    _out_dir_arg(p, "output directory (default: beside the store, CAMPAIGN/)")
    _store_arg(p)
    add_rerun_arguments(p, default="off")

    p = sub.add_parser("params", help="show, history, rollback or export robot parameters")
    psub = p.add_subparsers(dest="params_cmd", metavar="ACTION", required=True)
    for name, text in (
        ("show", "the latest approved parameters"),
        ("history", "every version with provenance"),
        ("rollback", "re-approve the previous version and publish it"),
    ):
        q = psub.add_parser(name, help=text)
        q.add_argument("robot", help="robot id")
        _fleet_arg(q)
        _store_arg(q)
        if name == "rollback":
            zsession.add_zenoh_arguments(q)
    _params_export_parser(psub)

    _measure_parser(sub)

    p = sub.add_parser("tracks", help="write the printable tracks as 1:1 SVG files")
    p.add_argument("legacy_out", nargs="?", metavar="DIR", help=argparse.SUPPRESS)
    _out_dir_arg(
        p,
        "directory for circuit.svg, strip.svg, square.svg, station.svg, target.svg "
        "(default: %(default)s)",
        str(Path(DEFAULT_OUT) / "tracks"),
    )
    p.add_argument("--arc-radius", type=float, default=150.0, help="circuit arc radius, mm")
    p.add_argument("--straight", type=float, default=500.0, help="circuit straight, mm")
    p.add_argument("--side", type=float, default=500.0, help="UMBmark square side, mm")
    p.add_argument("--strip", type=float, default=500.0, help="linear strip tick spacing, mm")
    p.add_argument(
        "--approach", type=float, default=300.0, help="station: T0 to the UMBmark start S, mm"
    )

    p = sub.add_parser("export", help="export a campaign's runs as CSV or JSON")
    p.add_argument("campaign", help="campaign id, as status lists them")
    p.add_argument("--format", choices=["csv", "json"], default="csv", help="(default csv)")
    p.add_argument("--output", "-o", metavar="FILE", help="file (default: stdout)")
    _store_arg(p)
    return parser


def _params_export_parser(psub) -> None:
    q = psub.add_parser(
        "export",
        help="export parameters: " + ", ".join(FORMATS),
        description="One robot's parameters, or every robot's (--all) as one text: a YAML "
        "stream of ---separated documents (ros2, duckietown), one JSON array (or JSON Lines), "
        "one C header with per-robot macros; or one file per robot (--out-dir).",
    )
    q.add_argument("robot", nargs="?", help="robot id (or --all)")
    q.add_argument("--all", action="store_true", help="every robot of the fleet")
    q.add_argument("--format", choices=FORMATS, default="json", help="file format (default json)")
    q.add_argument("--jsonl", action="store_true", help="json: one robot per line (JSON Lines)")
    q.add_argument(
        "--controller",
        metavar="NAME",
        help=f"ros2: the controller's node name, e.g. /robot1/{DEFAULT_CONTROLLER} or "
        f"/**/{DEFAULT_CONTROLLER} (default: {DEFAULT_CONTROLLER})",
    )
    _fleet_arg(q)
    where = q.add_mutually_exclusive_group()
    where.add_argument("--output", "-o", metavar="FILE", help="one file (default: stdout)")
    _out_dir_arg(where, "one file per robot in this directory (ROBOT.yaml, .json, .h)")
    _store_arg(q)


def _open_store(path: str) -> Store:
    return Store.existing(path)


def cmd_status(args) -> int:
    with _open_store(args.store) as store:
        camps = store.campaigns()
        if not camps:
            print("no campaigns")
        for c in camps:
            robots = store.robots(c["id"])
            done = len(store.runs(c["id"], status="completed"))
            print(
                f"{c['id']}  fleet {c['fleet']}  {c['status']}  {len(robots)} robots  "
                f"{done} runs completed"
            )
            for r in robots:
                reason = f" ({r['reason']})" if r["reason"] else ""
                print(f"    {r['robot_id']:<8} {r['status']}{reason}")
    return 0


def cmd_report(args) -> int:
    from odocal.coordinator.results.document import write_results
    from odocal.coordinator.results.from_store import campaign_results
    from odocal.coordinator.results.report import write_report

    with _open_store(args.store) as store:
        camp = store.campaign(args.campaign)
        if camp is None:
            print(f"no campaign {args.campaign!r} in {args.store}", file=sys.stderr)
            return 2
        out = Path(args.out) if args.out else Path(args.store).parent / args.campaign
        out.mkdir(parents=True, exist_ok=True)
        results = campaign_results(store, camp["id"], camp["fleet"])
        write_results(results, out / "results.json")
        print(write_report(results, out))
        if args.rerun != "off":
            from odocal.coordinator.recording.replay import rebuild_from_args

            print(rebuild_from_args(args, store, camp["id"], out, results))
    return 0


def cmd_params(args) -> int:
    with _open_store(args.store) as store:
        if args.params_cmd == "show":
            p = store.latest_params(args.fleet, args.robot)
            if p is None:
                print(f"no parameters stored for {args.robot}", file=sys.stderr)
                return 2
            print(export(args.robot, p, "json"), end="")
        elif args.params_cmd == "history":
            for row in store.params_history(args.fleet, args.robot):
                p, prov = row.params, row.params.provenance
                print(
                    f"v{row.version:<3} {row.state:<11} R_l {p.wheel_radius_left_mm:.4f} "
                    f"R_r {p.wheel_radius_right_mm:.4f} L {p.half_wheelbase_mm:.4f}  "
                    f"{prov.source}{'/' + prov.estimator if prov.estimator else ''} "
                    f"{row.campaign_id}"
                )
        elif args.params_cmd == "rollback":
            p = store.rollback_params(args.fleet, args.robot)
            print(f"{args.robot}: v{p.version} approved (values of {p.provenance.estimator})")
            _publish_params(args, args.robot, p)
        else:
            return _params_export(args, store)
    return 0


def _params_export(args, store: Store) -> int:
    """``params export``: one robot's file, every robot's as one text, or a file per robot."""
    fmt = args.format
    if args.jsonl and fmt != "json":
        raise ValueError("--jsonl is for --format json")
    if args.controller is not None and fmt != "ros2":
        raise ValueError("--controller is for --format ros2")
    controller = check_controller(args.controller or DEFAULT_CONTROLLER)
    if args.all == (args.robot is not None):
        raise ValueError("name a ROBOT or pass --all (not both)")
    items = stored_params(store, args.fleet, None if args.all else args.robot)
    if args.out:
        print("\n".join(map(str, write_files(items, fmt, Path(args.out), controller=controller))))
        return 0
    if args.all or args.jsonl:
        text = export_all(items, fmt, controller=controller, json_lines=args.jsonl)
    else:
        text = export(*items[0], fmt, controller=controller)
    if args.output:
        Path(args.output).write_text(text)
    else:
        print(text, end="")
    return 0


def _publish_params(args, robot: str, params) -> None:
    from odocal.coordinator.fleet_bus import FleetBus

    session = zsession.open_session(zsession.config_from_args(args))
    try:
        fb = FleetBus(session, args.fleet)
        fb.publish_params(robot, params)
        fb.close()
    finally:
        zsession.close_session(session)
    print(
        f"published on {fb.keys.params(robot)} (agents online apply it; others fetch it on start)"
    )


def cmd_measure(args) -> int:
    from odocal.coordinator.campaign.measure_ack import deliver
    from odocal.coordinator.campaign.operator import MeasurementRecord, load_measurements
    from odocal.schemas import bus

    if args.file:
        records = load_measurements(args.file)
    elif None in (args.robot, args.run_id, args.x, args.y, args.theta):
        print("measure: give ROBOT RUN --x --y --theta, or --file", file=sys.stderr)
        return 2
    else:
        records = [MeasurementRecord(args.robot, args.run_id, args.x, args.y, args.theta)]
    messages = []
    for r in records:
        msg = bus.Measurement(
            robot_id=r.robot,
            run_id=r.run_id,
            x_mm=r.x_mm,
            y_mm=r.y_mm,
            theta_deg=r.theta_deg,
            source="operator",
        )
        problem = _measurement_problem(msg, bus)
        if problem:
            print(f"measure: {r.robot} {r.run_id}: {problem}; nothing published", file=sys.stderr)
            return 2
        messages.append(msg)
    session = zsession.open_session(zsession.config_from_args(args))
    try:
        deliveries = deliver(session, args.fleet, messages, max(0.0, args.timeout))
    finally:
        zsession.close_session(session)
    for d in deliveries:
        if args.timeout <= 0:
            print(f"{d.summary}: published (not waiting for an answer)")
        else:
            print(d.describe(), file=sys.stdout if d.exit_code == 0 else sys.stderr)
    return 0 if args.timeout <= 0 else max(d.exit_code for d in deliveries)


def _measurement_problem(msg, bus) -> str:
    """Why a measurement would be refused by its receivers, or ``""``: the contract's bounds
    (checked by decoding it as they will) and a run id of that robot's UMBmark run
    (``<campaign>.<robot>.<phase>.umbmark.<direction>.<nn>``)."""
    try:
        bus.decode(bus.encode(msg), bus.Measurement)
    except bus.BusDecodeError as exc:
        return str(exc)
    parts = msg.run_id.split(".")
    if len(parts) != 6 or parts[1] != msg.robot_id or parts[3] != "umbmark":
        return (
            f"run id {msg.run_id!r} is not a UMBmark run of robot {msg.robot_id!r} "
            "(expected CAMPAIGN.ROBOT.PHASE.umbmark.DIRECTION.NN, as the coordinator prints it)"
        )
    return ""


def cmd_tracks(args) -> int:
    from odocal.coordinator.results.track_svg import write_track_files

    sizes = dict(straight_mm=args.straight, arc_radius_mm=args.arc_radius, side_mm=args.side,
                 strip_mm=args.strip, approach_mm=args.approach)  # fmt: skip
    print("\n".join(write_track_files(Path(args.legacy_out or args.out), **sizes)))
    return 0


def cmd_export(args) -> int:
    from odocal.coordinator.results.runs_table import run_rows, write_rows

    with _open_store(args.store) as store:
        if store.campaign(args.campaign) is None:
            print(f"no campaign {args.campaign!r} in {args.store}", file=sys.stderr)
            return 2
        rows = run_rows(store, args.campaign)
    if not args.output:
        write_rows(rows, sys.stdout, args.format)
        return 0
    with open(args.output, "w", newline="") as out:
        write_rows(rows, out, args.format)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    commandline.configure_logging(args.log_level)
    if args.cmd is None:
        parser.print_help()
        return 2
    try:
        if args.cmd == "run-fleet":
            from odocal.coordinator.app import run_fleet

            return run_fleet(args)
        return {
            "status": cmd_status,
            "report": cmd_report,
            "params": cmd_params,
            "measure": cmd_measure,
            "export": cmd_export,
            "tracks": cmd_tracks,
        }[args.cmd](args)
    except (StoreError, ValueError) as exc:
        print(f"odocal-coordinator {args.cmd}: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:  # e.g. a TLS listener whose certificate cannot be read
        print(
            f"odocal-coordinator {args.cmd}: cannot open the Zenoh session: {exc}", file=sys.stderr
        )
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
