"""``odocal-coordinator``: fleet campaigns (discovery, scheduling, estimation, parameters).

Subcommands: ``run-fleet`` (a campaign, on the bus or ``--sim``), ``status``, ``report``,
``params show|history|rollback|export``, ``measure``, ``export``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
from pathlib import Path

import zenoh

from odocal.agent import zsession
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.recording.sinks import add_rerun_arguments
from odocal.coordinator.results.export import FORMATS, export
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
        help="start a simulated fleet on loopback (a scenario file, or N default robots)",
    )
    g.add_argument("--sim-shards", type=int, default=1, metavar="S",
                   help="--sim: the fleet in S processes (odocal-sim run --shard k/S)")  # fmt: skip
    g.add_argument("--resume", metavar="CAMPAIGN", help="continue a campaign from the store")
    _campaign_options(p.add_argument_group("campaign (defaults: the seed's)"))
    o = p.add_argument_group("output")
    o.add_argument("--out", default=DEFAULT_OUT, help="output directory (default: %(default)s)")
    o.add_argument("--store", help="store file (default: OUT/odocal.sqlite)")
    o.add_argument("--quiet", action="store_true", help="no progress display")
    add_rerun_arguments(p)
    zsession.add_zenoh_arguments(p, default_connect=(), default_listen=(zsession.DEFAULT_ENDPOINT,))


def _campaign_options(c) -> None:
    """``run-fleet``'s campaign options (defaults: :class:`CampaignConfig`'s)."""
    d = CampaignConfig()
    c.add_argument("--linear-runs", type=int, default=d.linear_runs)
    c.add_argument(
        "--umbmark-runs", type=int, default=d.umbmark_runs_per_direction, help="per direction"
    )
    c.add_argument("--umbmark-laps", type=int, default=d.umbmark_laps)
    c.add_argument(
        "--circuit-runs", type=int, default=d.circuit_runs_per_direction, help="per direction"
    )
    c.add_argument("--speed", type=int, default=d.speed_mm_s, help="mm/s")
    c.add_argument("--telemetry-ms", type=int, default=d.telemetry_period_ms, help="0 = off")
    c.add_argument("--max-attempts", type=int, default=d.max_attempts)
    c.add_argument("--run-timeout", type=float, default=d.run_timeout_s, help="seconds")
    c.add_argument("--estimator", choices=["joint", "seed", "umbmark"], default=d.estimator)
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
    p.add_argument("robot", nargs="?")
    p.add_argument("run_id", nargs="?")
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
    p.add_argument("--fleet", default="default")
    zsession.add_zenoh_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="odocal-coordinator",
        description="Calibrate a fleet of 3pi+ robots over Zenoh: schedule the seed paper's "
        "protocol, estimate dimensions, persist every run, publish corrected parameters.",
    )
    parser.add_argument("--log-level", default="WARNING", help="DEBUG, INFO, WARNING, ERROR")
    sub = parser.add_subparsers(dest="cmd", metavar="COMMAND")
    _run_fleet_parser(sub)

    p = sub.add_parser("status", help="campaigns and robots in the store")
    _store_arg(p)

    p = sub.add_parser(
        "report",
        help="regenerate a campaign's results.json and report.md (and, with --rerun save, its "
        "fleet.rrd from the store: every completed run)",
    )
    p.add_argument("campaign")
    p.add_argument("--out", help="directory (default: beside the store, CAMPAIGN/)")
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
        q.add_argument("robot")
        q.add_argument("--fleet", default="default")
        _store_arg(q)
        if name == "rollback":
            zsession.add_zenoh_arguments(q)
    q = psub.add_parser("export", help="export parameters: " + ", ".join(FORMATS))
    q.add_argument("robot", nargs="?")
    q.add_argument("--all", action="store_true", help="every robot of the fleet")
    q.add_argument("--format", choices=FORMATS, default="json")
    q.add_argument("--fleet", default="default")
    q.add_argument("--out", help="directory for one file per robot (default: stdout)")
    _store_arg(q)

    _measure_parser(sub)

    p = sub.add_parser("tracks", help="write the printable tracks as 1:1 SVG files")
    p.add_argument(
        "out", help="directory for circuit.svg, strip.svg, square.svg, station.svg, target.svg"
    )
    p.add_argument("--arc-radius", type=float, default=150.0, help="circuit arc radius, mm")
    p.add_argument("--straight", type=float, default=500.0, help="circuit straight, mm")
    p.add_argument("--side", type=float, default=500.0, help="UMBmark square side, mm")
    p.add_argument("--strip", type=float, default=500.0, help="linear strip tick spacing, mm")
    p.add_argument(
        "--approach", type=float, default=300.0, help="station: T0 to the UMBmark start S, mm"
    )

    p = sub.add_parser("export", help="export a campaign's runs as CSV or JSON")
    p.add_argument("campaign")
    p.add_argument("--format", choices=["csv", "json"], default="csv")
    p.add_argument("--output", "-o", help="file (default: stdout)")
    _store_arg(p)
    return parser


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
            robots = store.param_robots(args.fleet) if args.all else [args.robot]
            if not robots or robots == [None]:
                print("params export: name a ROBOT or pass --all", file=sys.stderr)
                return 2
            ext = {"json": "json", "ros2": "yaml", "duckietown": "yaml", "arduino": "h"}[
                args.format
            ]
            for rid in robots:
                p = store.latest_params(args.fleet, rid)
                if p is None:
                    print(f"no parameters stored for {rid}", file=sys.stderr)
                    return 2
                text = export(rid, p, args.format)
                if args.out:
                    Path(args.out).mkdir(parents=True, exist_ok=True)
                    (Path(args.out) / f"{rid}.{ext}").write_text(text)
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
    from odocal.coordinator.results.track_svg import svg_size_mm, track_svg
    from odocal.schemas.station import Station
    from odocal.schemas.tracks import Circuit, LinearStrip, UMBmarkSquare

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    circuit = Circuit(straight_mm=args.straight, arc_radius_mm=args.arc_radius)
    try:
        station = Station(circuit=circuit, approach_mm=args.approach, square_side_mm=args.side)
    except ValueError as exc:
        print(f"error: station: {exc}", file=sys.stderr)
        return 2
    for name, track in (
        ("circuit", circuit),
        ("strip", LinearStrip(length_mm=args.strip)),
        ("square", UMBmarkSquare(side_mm=args.side)),
        ("station", station),
        ("target", station.target),
    ):
        path = out / f"{name}.svg"
        path.write_text(track_svg(track))
        w, h = svg_size_mm(track)
        print(f"{path}: {w:.0f} x {h:.0f} mm; print at 100 % (the legend bar must measure 100 mm)")
    return 0


def cmd_export(args) -> int:
    from odocal.schemas import bus

    with _open_store(args.store) as store:
        if store.campaign(args.campaign) is None:
            print(f"no campaign {args.campaign!r} in {args.store}", file=sys.stderr)
            return 2
        rows = []
        for r in store.runs(args.campaign):
            res = bus.decode(r.result, bus.RunResult) if r.result else None
            m = store.measurement(r.run_id) or {}
            rows.append(
                {
                    "run_id": r.run_id,
                    "robot": r.robot_id,
                    "phase": r.phase,
                    "procedure": r.procedure,
                    "direction": r.direction,
                    "status": r.status,
                    "attempts": r.attempt,
                    "reason": r.reason,
                    "params_version": r.params_version,
                    "distance_mm": res.distance_mm if res else None,
                    "odom_x_mm": res.x_mm if res else None,
                    "odom_y_mm": res.y_mm if res else None,
                    "odom_theta_rad": res.theta_rad if res else None,
                    "segments": ";".join(f"{s.delta_left}/{s.delta_right}" for s in res.segments)
                    if res
                    else "",
                    "measured_x_mm": m.get("x_mm"),
                    "measured_y_mm": m.get("y_mm"),
                    "measured_theta_deg": m.get("theta_deg"),
                }
            )
    out = open(args.output, "w", newline="") if args.output else sys.stdout  # noqa: SIM115
    try:
        if args.format == "json":
            json.dump(rows, out, indent=1)
            out.write("\n")
        else:
            w = csv.DictWriter(out, fieldnames=list(rows[0]) if rows else ["run_id"])
            w.writeheader()
            w.writerows(rows)
    finally:
        if out is not sys.stdout:
            out.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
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
