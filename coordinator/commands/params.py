"""``odocal-coordinator params show|history|rollback|export``: a robot's stored parameters."""

from __future__ import annotations

import sys
from pathlib import Path

from odocal.agent import zsession
from odocal.coordinator.commands.common import fleet_arg, open_store, out_dir_arg, store_arg
from odocal.coordinator.results.export import (
    DEFAULT_CONTROLLER,
    FORMATS,
    check_controller,
    export,
    export_all,
    stored_params,
    write_files,
)
from odocal.coordinator.store import Store


def add_parser(sub) -> None:
    """The ``params`` command and its actions."""
    p = sub.add_parser("params", help="show, history, rollback or export robot parameters")
    psub = p.add_subparsers(dest="params_cmd", metavar="ACTION", required=True)
    for name, text in (
        ("show", "the latest approved parameters"),
        ("history", "every version with provenance"),
        ("rollback", "re-approve the previous version and publish it"),
    ):
        q = psub.add_parser(name, help=text)
        q.add_argument("robot", help="robot id")
        fleet_arg(q)
        store_arg(q)
        if name == "rollback":
            zsession.add_zenoh_arguments(q)
    _export_parser(psub)


def _export_parser(psub) -> None:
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
    fleet_arg(q)
    where = q.add_mutually_exclusive_group()
    where.add_argument("--output", "-o", metavar="FILE", help="one file (default: stdout)")
    out_dir_arg(where, "one file per robot in this directory (ROBOT.yaml, .json, .h)")
    store_arg(q)


def run(args) -> int:
    """The ``params`` command."""
    with open_store(args.store) as store:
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
