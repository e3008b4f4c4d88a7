"""``odocal-sim``: the simulated 3pi+ fleet from the command line.

Subcommands (each takes ``--scenario NAME|FILE``: a scenario file or a packaged scenario's name)
-----------------------------------------------------------------------------------------------
``scenarios [NAME]``
    The packaged scenarios (name, robots, description); with a NAME, the path of its file.
``demo``
    One robot through every procedure (linear test, calibration circuit both ways, UMBmark
    both ways, before and after writing the calibrated parameters), printed against the truth.
``pty``
    One pseudo-terminal per robot; prints ``<robot-id> /dev/pts/N`` lines, then serves the
    fleet until interrupted.
``run``
    The whole fleet on the Zenoh bus, one agent per robot (:mod:`odocal.simswarm.busfleet`).

A scenario the simulator cannot run (no such file or name, a malformed field, no robot) is a
one-line error naming the file and the field, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from serial import SerialException

from odocal import commandline
from odocal.schemas import scenario as S
from odocal.simswarm import busfleet
from odocal.simswarm.scenario_files import add_scenario_argument, example_scenarios
from odocal.simswarm.sim_url import resolve_scenario


def _runnable(name: str) -> tuple[Path, S.Scenario]:
    """The file ``name`` stands for and its scenario, checked to be runnable."""
    path = resolve_scenario(name)
    return path, S.check_runnable(S.load_scenario(path), str(path))


def _speed(text: str) -> float:
    return 0.0 if text in ("max", "inf") else float(text)


def build_parser() -> argparse.ArgumentParser:
    parser = commandline.command_parser(
        "odocal-sim",
        "Simulated Pololu 3pi+ fleet speaking the serial protocol.",
        default_level="info",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("scenarios", help="the packaged scenarios; with a NAME, its file's path")
    p.add_argument("name", nargs="?", metavar="NAME", help="a packaged scenario's name")
    p = sub.add_parser("demo", help="one robot through every procedure, against the truth")
    add_scenario_argument(p, default="seed-fleet")
    p.add_argument("--robot", default="A", help="robot id in the scenario (default: %(default)s)")
    p.add_argument("--runs", type=int, default=2, help="runs per test and direction")
    p = sub.add_parser("pty", help="one /dev/pts/N per robot, fleet served behind them")
    add_scenario_argument(p)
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
    busfleet.add_run_arguments(p)
    return parser


def _scenarios(name: str | None) -> int:
    if name is not None:
        print(resolve_scenario(name))
        return 0
    for stem, path in example_scenarios().items():
        sc = S.load_scenario(path)
        text = sc.description.strip().splitlines()[0] if sc.description.strip() else ""
        robots = f"{sc.n_robots} robots" if sc.n_robots else "no robots (defaults only)"
        print(f"{stem:<12} {robots:<26} {text}")
    return 0


def _pty(args: argparse.Namespace, scenario: S.Scenario) -> int:
    from odocal.simswarm.ptyserver import PtyServer

    server = PtyServer(scenario, speed=args.speed, loss=args.loss, flip=args.flip)
    for rid, path in server.paths.items():
        print(f"{rid} {path}", flush=True)
    try:
        server.serve(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    commandline.configure_logging(args.log_level)
    try:
        if args.command == "scenarios":
            return _scenarios(args.name)
        if args.scenario is None:
            raise S.ScenarioError("give --scenario NAME|FILE (odocal-sim scenarios lists names)")
        path, scenario = _runnable(args.scenario)
    except (S.ScenarioError, SerialException) as exc:
        print(f"odocal-sim {args.command}: {exc}", file=sys.stderr)
        return 2
    if args.command == "demo":
        from odocal.simswarm.demo import run_demo

        if args.robot not in scenario.robot_ids():
            ids = ", ".join(scenario.robot_ids()[:8])
            print(f"odocal-sim demo: no robot {args.robot!r} in {path} ({ids})", file=sys.stderr)
            return 2

        run_demo(args.scenario, args.robot, args.runs)
        return 0
    if args.command == "pty":
        return _pty(args, scenario)
    args.scenario = str(path)
    return busfleet.main_run(args)


if __name__ == "__main__":
    sys.exit(main())
