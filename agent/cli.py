"""``odocal-agent``: bridges one robot's serial link onto the Zenoh bus.

Examples::

    odocal-agent --port /dev/ttyACM0                       # dials the coordinator on loopback
    odocal-agent --port /dev/ttyACM0 --fleet lab -e tcp/10.0.0.5:7447 --mode client
    odocal-agent --port 'sim://r00?scenario=default&speed=4'
    odocal-agent --port /dev/pts/7 --robot-id A --log-level debug

Exit status: 0 after SIGINT/SIGTERM (session closed), 2 on bad options or an unopenable
Zenoh configuration, 3 when the robot speaks another serial protocol version.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from odocal.agent import zsession as Z
from odocal.agent.bridge import AGENT_VERSION, Agent
from odocal.agent.link import DEFAULT_BAUD, FORBIDDEN_BAUD
from odocal.schemas import keys as K

log = logging.getLogger("odocal.agent")

EXIT_OK, EXIT_USAGE, EXIT_INCOMPATIBLE = 0, 2, 3


def _chunk(what: str):
    def check(value: str) -> str:
        try:
            return K.check_chunk(value, what)
        except K.KeyExprError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return check


def _baud(value: str) -> int:
    baud = int(value)
    if baud == FORBIDDEN_BAUD:
        raise argparse.ArgumentTypeError("1200 baud resets a 3pi+ into its bootloader")
    if baud <= 0:
        raise argparse.ArgumentTypeError("baud rate must be positive")
    return baud


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="odocal-agent",
        description="Bridge one 3pi+ (USB serial, a pty, socket:// or a simulated robot's "
        "sim:// URL) onto the Zenoh bus under odocal/<fleet>/robot/<id>/.",
    )
    parser.add_argument(
        "--port", "-p", required=True, help="anything pyserial opens: /dev/ttyACM0, sim://r00?..."
    )
    parser.add_argument(
        "--baud", type=_baud, default=DEFAULT_BAUD, help=f"baud rate (default {DEFAULT_BAUD})"
    )
    parser.add_argument("--fleet", type=_chunk("fleet"), default=K.DEFAULT_FLEET)
    parser.add_argument(
        "--robot-id", type=_chunk("robot id"), help="serve under this id (default: the robot's)"
    )
    parser.add_argument("--telemetry-batch", type=int, default=50, help="samples per batch")
    parser.add_argument(
        "--telemetry-max-age", type=float, default=0.2, help="s before a partial batch is sent"
    )
    parser.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="logging level (default info)",
    )
    parser.add_argument("--version", action="version", version=f"odocal-agent {AGENT_VERSION}")
    Z.add_zenoh_arguments(parser, default_connect=[Z.DEFAULT_ENDPOINT])
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %s: shutting down", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        conf = Z.config_from_args(args)
        session = Z.open_session(conf)
    except Exception as exc:
        print(f"odocal-agent: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return EXIT_USAGE
    agent = None
    try:
        agent = Agent(
            session,
            args.port,
            fleet=args.fleet,
            robot_id=args.robot_id,
            baudrate=args.baud,
            telemetry_max_samples=args.telemetry_batch,
            telemetry_max_age_s=args.telemetry_max_age,
        ).start()
        announced = False
        while not stop.wait(0.1):
            if agent.link.state == "incompatible":
                print(f"odocal-agent: {agent.link.last_error}", file=sys.stderr)
                return EXIT_INCOMPATIBLE
            if not announced and agent.ready.is_set():
                announced = True
                print(
                    f"odocal-agent: robot {agent.robot_id} on "
                    f"{agent.keys.robot(agent.robot_id, 'cmd').rsplit('/', 1)[0]} via {args.port}",
                    flush=True,
                )
        return EXIT_OK
    finally:
        if agent is not None:
            agent.close()
        Z.close_session(session)
        log.info("session closed")


if __name__ == "__main__":
    raise SystemExit(main())
