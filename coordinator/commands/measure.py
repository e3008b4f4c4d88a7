"""``odocal-coordinator measure``: a UMBmark end-pose measurement onto the bus, acknowledged."""

from __future__ import annotations

import sys

from odocal.agent import zsession
from odocal.coordinator.commands.common import fleet_arg


def add_parser(sub) -> None:
    """The ``measure`` command."""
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
    p.add_argument("--file", metavar="FILE", help="a measurements file (CSV or JSON) instead")
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        help="seconds to wait for each acknowledgement (default %(default)s; 0: do not wait)",
    )
    fleet_arg(p)
    zsession.add_zenoh_arguments(p)


def run(args) -> int:
    """The ``measure`` command (exit codes: the parser's description)."""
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
        problem = measurement_problem(msg)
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


def measurement_problem(msg) -> str:
    """Why a measurement would be refused by its receivers, or ``""``: the contract's bounds
    (checked by decoding it as they will) and a run id of that robot's UMBmark run
    (``<campaign>.<robot>.<phase>.umbmark.<direction>.<nn>``)."""
    from odocal.schemas import bus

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
