"""``odocal-sim``: the simulated 3pi+ fleet from the command line.

Subcommands
-----------
``demo``
    One robot through every procedure (linear test, calibration circuit both ways, UMBmark
    both ways, before and after writing the calibrated parameters), printed against the truth.
``pty SCENARIO``
    One pseudo-terminal per robot; prints ``<robot-id> /dev/pts/N`` lines, then serves the
    fleet until interrupted.
``run SCENARIO``
    The whole fleet on the Zenoh bus, one agent per robot (:mod:`odocal.simswarm.busfleet`,
    from the agent issue #5); without that module it says so plainly and fails.
"""

from __future__ import annotations

import argparse
import sys

from odocal.schemas import scenario as S


def _scenario(name: str) -> S.Scenario:
    from odocal.simswarm.sim_url import resolve_scenario

    return S.load_scenario(resolve_scenario(name))


def _speed(text: str) -> float:
    return 0.0 if text in ("max", "inf") else float(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="odocal-sim", description="Simulated Pololu 3pi+ fleet speaking the serial protocol."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="one robot through every procedure, against the truth")
    p.add_argument("--scenario", default="seed-fleet", help="file or example name")
    p.add_argument("--robot", default="A", help="robot id in the scenario")
    p.add_argument("--runs", type=int, default=2, help="runs per test and direction")
    p = sub.add_parser("pty", help="one /dev/pts/N per robot, fleet served behind them")
    p.add_argument("scenario", help="scenario file or example name")
    p.add_argument(
        "--speed",
        type=_speed,
        default=None,
        help="real-time factor or 'max' (default: 1 if motion.realtime is set, else max)",
    )
    p.add_argument("--loss", type=float, default=0.0, help="per-byte loss probability")
    p.add_argument("--flip", type=float, default=0.0, help="per-byte bit-flip probability")
    p.add_argument("--duration", type=float, default=None, help="stop after S simulated s")
    p = sub.add_parser("run", help="the fleet on the Zenoh bus, one agent per robot")
    try:
        from odocal.simswarm import busfleet
    except ImportError:  # the bus side (issue #5) is not installed
        busfleet = None
        p.add_argument("scenario", help="scenario file or example name")
    else:
        busfleet.add_run_arguments(p)
    args = parser.parse_args(argv)

    if args.command == "demo":
        from odocal.simswarm.demo import run_demo

        run_demo(args.scenario, args.robot, args.runs)
        return 0
    if args.command == "pty":
        from odocal.simswarm.ptyserver import PtyServer

        server = PtyServer(
            _scenario(args.scenario), speed=args.speed, loss=args.loss, flip=args.flip
        )
        for rid, path in server.paths.items():
            print(f"{rid} {path}", flush=True)
        try:
            server.serve(args.duration)
        except KeyboardInterrupt:
            pass
        finally:
            server.close()
        return 0
    if busfleet is not None:
        return busfleet.main_run(args)
    print(
        "odocal-sim run: putting the simulated fleet on the Zenoh bus comes with the agent "
        "issue (#5), which is not available here. Use 'odocal-sim pty SCENARIO' or sim:// URLs.",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    sys.exit(main())
