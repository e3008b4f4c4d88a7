"""``odocal-agent``: bridges one robot's serial link onto the Zenoh bus.

Examples::

    odocal-agent --list-ports                              # what is plugged in
    odocal-agent --port auto                               # the one 3pi+ plugged in
    odocal-agent --port /dev/ttyACM0                       # dials the coordinator on loopback
    odocal-agent --port /dev/ttyACM0 --fleet lab -e tcp/10.0.0.5:7447 --mode client
    odocal-agent --port 'sim://r00?scenario=default&speed=4'
    odocal-agent --port /dev/pts/7 --robot-id A --log-level debug

Until the robot answers, and until something else is on the bus, the agent says what it waits
for and why at once and then every few seconds (``waiting for a robot on /dev/ttyACM0: no such
device ...``; ``waiting for a coordinator: ...``).

Exit status: 0 after SIGINT/SIGTERM (session closed) and after ``--list-ports``, 2 on bad
options, an unopenable Zenoh configuration or ``--port auto`` finding no single 3pi+, 3 when the
robot speaks another serial protocol version.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

import zenoh

from odocal import commandline
from odocal.agent import ports
from odocal.agent import zsession as Z
from odocal.agent.bridge import Agent
from odocal.agent.ports import DEFAULT_BAUD, FORBIDDEN_BAUD
from odocal.agent.waiting import WaitNotice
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
    try:
        baud = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {value!r}") from None
    if baud == FORBIDDEN_BAUD:
        raise argparse.ArgumentTypeError("1200 baud resets a 3pi+ into its bootloader")
    if baud <= 0:
        raise argparse.ArgumentTypeError("baud rate must be positive")
    return baud


def build_parser() -> argparse.ArgumentParser:
    parser = commandline.command_parser(
        "odocal-agent",
        "Bridge one 3pi+ (USB serial, a pty, socket:// or a simulated robot's sim:// URL) "
        "onto the Zenoh bus under odocal/<fleet>/robot/<id>/.",
        default_level="info",
    )
    parser.add_argument(
        "--port",
        "-p",
        metavar="PORT",
        help="the robot's serial port: 'auto' (the one 3pi+ plugged in, by its USB vendor id "
        "1ffb), a device (/dev/ttyACM0), or anything pyserial opens (sim://r00?..., "
        "socket://HOST:PORT)",
    )
    parser.add_argument(
        "--list-ports",
        action="store_true",
        help="list this machine's serial ports (3pi+ robots marked) and exit",
    )
    parser.add_argument(
        "--baud", type=_baud, default=DEFAULT_BAUD, help=f"baud rate (default {DEFAULT_BAUD})"
    )
    parser.add_argument(
        "--fleet",
        type=_chunk("fleet"),
        default=K.DEFAULT_FLEET,
        help="fleet name: the robot's keys are odocal/FLEET/robot/ID/... (default %(default)s)",
    )
    parser.add_argument(
        "--robot-id", type=_chunk("robot id"), help="serve under this id (default: the robot's)"
    )
    parser.add_argument("--telemetry-batch", type=int, default=50, help="samples per batch")
    parser.add_argument(
        "--telemetry-max-age", type=float, default=0.2, help="s before a partial batch is sent"
    )
    Z.add_zenoh_arguments(parser, default_connect=[Z.DEFAULT_ENDPOINT])
    return parser


def _port(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """The port to open: ``--port`` as given, or the one 3pi+ for ``auto``."""
    if not args.port:
        parser.error("give --port PORT (or --port auto, or --list-ports to see the ports)")
    if args.port != ports.AUTO:
        return args.port
    try:
        port = ports.robot_port()
    except ports.PortNotFound as exc:
        print(f"odocal-agent: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE) from None
    log.info("--port auto: the 3pi+ on %s", port)
    return port


def _bus_notice(conf: zenoh.Config) -> WaitNotice:
    """The notice for an agent alone on the bus: what it dials or where it listens."""
    connect = json.loads(conf.get_json("connect/endpoints") or "[]")
    listen = json.loads(conf.get_json("listen/endpoints") or "[]")
    where = []
    if connect:
        where.append(f"dialling {', '.join(connect)}")
    if listen:
        where.append(f"listening on {', '.join(listen)}")
    return WaitNotice(log, f"a coordinator ({'; '.join(where) or 'no endpoint'})")


def _serve(agent: Agent, session: zenoh.Session, notice: WaitNotice, stop: threading.Event) -> int:
    """Watch the agent until ``stop``: announce it once ready, say while it is alone."""
    announced = False
    while not stop.wait(0.1):
        if agent.link.state == "incompatible":
            print(f"odocal-agent: {agent.link.last_error}", file=sys.stderr)
            return EXIT_INCOMPATIBLE
        if not agent.ready.is_set():
            continue
        if not announced:
            announced = True
            where = agent.keys.robot(agent.robot_id, "cmd").rsplit("/", 1)[0]
            print(f"odocal-agent: robot {agent.robot_id} on {where} via {agent.port}", flush=True)
        if any(session.info.peers_zid()) or any(session.info.routers_zid()):
            if notice.clear() is not None:
                log.info("on the bus: a coordinator or router is connected")
        else:
            notice.say("nothing else is on the bus yet (is odocal-coordinator running there?)")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    commandline.configure_logging(args.log_level)
    if args.list_ports:
        print(ports.listing(ports.serial_ports()), end="")
        return EXIT_OK
    port = _port(parser, args)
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
            port,
            fleet=args.fleet,
            robot_id=args.robot_id,
            baudrate=args.baud,
            telemetry_max_samples=args.telemetry_batch,
            telemetry_max_age_s=args.telemetry_max_age,
        ).start()
        return _serve(agent, session, _bus_notice(conf), stop)
    finally:
        if agent is not None:
            agent.close()
        Z.close_session(session)
        log.info("session closed")


if __name__ == "__main__":
    raise SystemExit(main())
