"""``odocal-coordinator status|report|tracks|export``: what the store holds, and files from it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from odocal.coordinator.commands.common import DEFAULT_OUT, open_store, out_dir_arg, store_arg
from odocal.coordinator.recording.sinks import add_rerun_arguments


def add_parsers(sub) -> None:
    """``status``, ``report``, ``tracks`` and ``export``."""
    p = sub.add_parser("status", help="campaigns and robots in the store")
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON object: every campaign with its robots, their status and runs completed",
    )
    store_arg(p)

    p = sub.add_parser(
        "report",
        help="regenerate a campaign's results.json and report.md (and, with --rerun save, its "
        "fleet.rrd from the store: every completed run)",
    )
    p.add_argument("campaign", help="campaign id, as status lists them")
    out_dir_arg(p, "output directory (default: beside the store, CAMPAIGN/)")
    store_arg(p)
    add_rerun_arguments(p, default="off")

    p = sub.add_parser("tracks", help="write the printable tracks as 1:1 SVG files")
    p.add_argument("legacy_out", nargs="?", metavar="DIR", help=argparse.SUPPRESS)
    out_dir_arg(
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
    store_arg(p)


def status_document(store) -> dict:
    """``status --json``: ``{"store", "campaigns": [{id, fleet, created_at, status, config,
    runs_total, runs_completed, robots: [{robot_id, status, reason, runs_completed}]}]}``
    (``created_at``: Unix seconds; ``config``: the campaign's stored options)."""
    out = []
    for c in store.campaigns():
        done = store.runs(c["id"], status="completed")
        total = len(store.runs(c["id"]))
        per_robot: dict[str, int] = {}
        for r in done:
            per_robot[r.robot_id] = per_robot.get(r.robot_id, 0) + 1
        robots = [
            {"robot_id": r["robot_id"], "status": r["status"], "reason": r["reason"] or "",
             "runs_completed": per_robot.get(r["robot_id"], 0)}
            for r in store.robots(c["id"])
        ]  # fmt: skip
        out.append({"id": c["id"], "fleet": c["fleet"], "created_at": c["created_at"],
                    "status": c["status"], "config": c["config"], "runs_total": total,
                    "runs_completed": len(done), "robots": robots})  # fmt: skip
    return {"store": str(store.path), "campaigns": out}


def cmd_status(args) -> int:
    with open_store(args.store) as store:
        if args.json:
            print(json.dumps(status_document(store), indent=2))
            return 0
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

    with open_store(args.store) as store:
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


def cmd_tracks(args) -> int:
    from odocal.coordinator.results.track_svg import write_track_files

    sizes = dict(straight_mm=args.straight, arc_radius_mm=args.arc_radius, side_mm=args.side,
                 strip_mm=args.strip, approach_mm=args.approach)  # fmt: skip
    print("\n".join(write_track_files(Path(args.legacy_out or args.out), **sizes)))
    return 0


def cmd_export(args) -> int:
    from odocal.coordinator.results.runs_table import run_rows, write_rows

    with open_store(args.store) as store:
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


#: The handler of each command this module adds.
HANDLERS = {"status": cmd_status, "report": cmd_report, "tracks": cmd_tracks,
            "export": cmd_export}  # fmt: skip
