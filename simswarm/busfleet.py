"""A whole simulated fleet on the bus (``odocal-sim run SCENARIO``).

One :class:`~odocal.agent.bridge.Agent` per simulated robot — the same agent code as for a
real robot — each reaching its robot through the simulator's serial URL
(``sim://<id>?scenario=...``), all sharing one Zenoh session and one simulated fleet
(:class:`~odocal.simswarm.transport.FleetHost`). Besides what the agents publish, the fleet
publishes what only a simulator knows:

* ``robot/<id>/truth``: :class:`~odocal.schemas.bus.TruthBatch` es of true poses every
  :data:`TRUTH_PERIOD_MS` (DROP);
* ``robot/<id>/measure``: after every successful UMBmark run, the simulated operator's
  :class:`~odocal.schemas.bus.Measurement` of the real end pose (truth plus ruler and
  angle-gauge noise; BLOCK), with the run's bus run id; in hands-off mode, after every
  completed ``umbmark_target``, the noise-free truth of its classic UMBmark error
  (``sd_xy_mm`` = ``sd_theta_deg`` = 0, ``note`` ``truth``: for scoring the line-target
  measurement, never as a measurement).

Used by the ``run`` subcommand of ``odocal-sim`` (:func:`add_run_arguments`,
:func:`main_run`) and by anything embedding a simulated fleet (:class:`BusFleet`)::

    with zsession.open_session(conf) as session:
        fleet = BusFleet(session, "default", speed=0).start()
        fleet.wait_ready(30)
        ...
        fleet.close()
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import threading
import time
import urllib.parse
from collections.abc import Sequence
from pathlib import Path

from odocal import commandline
from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.agent.bridge import Agent
from odocal.schemas import bus as B
from odocal.schemas import keys as K
from odocal.schemas import scenario as S
from odocal.simswarm import transport
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.operator import SerialRunMeasurement
from odocal.simswarm.scenario_files import add_scenario_argument
from odocal.simswarm.sim_url import parse_shard, resolve_scenario, shard_ids
from odocal.simswarm.truth import SerialRunTruth

log = logging.getLogger(__name__)

#: Read timeout of every agent's serial link on the virtual clock, simulated seconds. A link
#: thread wakes when bytes arrive or its read times out; at the hardware default (20 ms) every
#: idle agent would wake at every quantum. The agent's own timeouts are wall-clock and
#: unaffected; a running robot's telemetry wakes its agent every quantum anyway.
VIRTUAL_READ_TIMEOUT_S = 5.0

#: Reply timeout of the agents' serial requests on the virtual clock, wall seconds (the
#: agent's default is 0.5 s). The robot answers within a control period of simulated time, but
#: a fleet that saturates the machine takes longer in wall time to get there: at 1,000 robots
#: on 2 cores, 2 s was exceeded for every try of 17 robots' parameter writes while the whole
#: fleet estimated and applied at once. A real loss costs a retry this much later.
VIRTUAL_SERIAL_TIMEOUT_S = 5.0

#: Samples per published ground-truth batch (5 s at the fleet's 50 ms truth period; a run's
#: last samples are flushed before its result). Small batches of a fast fleet would flood the
#: coordinator's subscriber (100 robots at 20 samples: 1,500 batches per wall second).
TRUTH_BATCH = 100
#: Ground-truth period on the bus, ms: the telemetry's (what the recording draws it beside, as a
#: strip thinned to 0.25 mm anyway); the simulator's own 50 ms doubled what the simulator
#: publishes and the recording decodes for nothing a viewer sees.
TRUTH_PERIOD_MS = 100

#: Virtual-clock quantum of a fleet on the bus, ms: a running robot's agent wakes once per
#: simulated second (for ten telemetry frames) instead of at every 10 ms control period;
#: replies to the agents' requests still come at once (:mod:`odocal.simswarm.transport`).
DEFAULT_QUANTUM_MS = 1000


def sim_url(
    robot_id: str,
    scenario: str | Path,
    *,
    clock: str = "realtime",
    speed: float = 0.0,
    loss: float = 0.0,
    flip: float = 0.0,
    fault_seed: int | None = None,
    seed: int | None = None,
    quantum_ms: int | None = None,
    hands_off: bool = False,
    shard: str = "",
) -> str:
    """The ``sim://`` URL of one robot of ``scenario`` (all robots of one call share a fleet)."""
    query = {"scenario": str(scenario), "clock": clock, "speed": repr(float(speed))}
    if loss:
        query["loss"] = repr(float(loss))
    if flip:
        query["flip"] = repr(float(flip))
    if fault_seed is not None:
        query["fault_seed"] = str(fault_seed)
    if seed is not None:
        query["seed"] = str(seed)
    if quantum_ms is not None and clock == "virtual":
        query["quantum_ms"] = str(quantum_ms)
    if hands_off:
        query["hands_off"] = "1"
    if shard:
        query["shard"] = shard
    return f"sim://{robot_id}?{urllib.parse.urlencode(query)}"


class BusFleet:
    """Every robot of a scenario on the bus, each behind its own agent.

    Parameters
    ----------
    session
        An open Zenoh session (shared by all agents; the caller closes it).
    scenario
        A scenario file or the name of a shipped example.
    fleet
        Fleet key chunk (default: the scenario's ``fleet``).
    clock, speed
        Simulated clock (:mod:`odocal.simswarm.transport`): ``virtual`` (default: simulated
        time advances whenever every agent waits on its port, so the fleet runs as fast as the
        agents keep up, never ahead of them) or ``realtime`` paced at ``speed`` times the wall
        clock (0 = as fast as possible; at 0 the clock thread can starve the agents' port I/O
        for seconds, so prefer a finite factor).
    quantum_ms
        Time quantum of the virtual clock (:data:`DEFAULT_QUANTUM_MS`): robot output reaches
        the agents, and their read timeouts expire, at multiples of it. Bigger is faster (fewer
        thread hand-offs per simulated second) and delays what the agents see by up to one
        quantum of simulated time; robots never wait on their host mid-run, so the runs
        themselves are unchanged.
    loss, flip
        Per-byte loss / bit-flip probability on every robot's serial line.
    robots
        Serve only these robot ids (default: all).
    publish_truth
        Publish ground truth on ``robot/<id>/truth``.
    hands_off
        The hands-off station mode (:class:`~odocal.simswarm.fleet.Fleet`; ``sim://…&hands_off=1``).
    shard
        ``K/N``: simulate and serve only that shard of the scenario's robots (``sim://…&shard=``;
        :func:`~odocal.simswarm.sim_url.shard_ids`); other shards run in other processes on
        the same bus.
    agent_options
        Extra keyword arguments of every :class:`~odocal.agent.bridge.Agent` (on the virtual
        clock its link's ``read_timeout_s`` defaults to :data:`VIRTUAL_READ_TIMEOUT_S`).
    """

    def __init__(
        self,
        session,
        scenario: str | Path,
        *,
        fleet: str | None = None,
        clock: str = "virtual",
        speed: float = 0.0,
        loss: float = 0.0,
        flip: float = 0.0,
        fault_seed: int | None = None,
        seed: int | None = None,
        quantum_ms: int = DEFAULT_QUANTUM_MS,
        robots: Sequence[str] | None = None,
        publish_truth: bool = True,
        agent_options: dict | None = None,
        hands_off: bool = False,
        shard: str = "",
    ) -> None:
        self.session = session
        self.scenario_path = resolve_scenario(str(scenario))
        self.scenario = S.check_runnable(
            S.load_scenario(self.scenario_path), str(self.scenario_path)
        )
        self.fleet = K.check_chunk(fleet or self.scenario.fleet, "fleet")
        self.keys = K.Keys(self.fleet)
        url_opts = dict(clock=clock, speed=speed, loss=loss, flip=flip, fault_seed=fault_seed,
                        seed=seed, quantum_ms=quantum_ms, hands_off=hands_off,
                        shard=shard)  # fmt: skip
        ids = shard_ids([t.id for t in self.scenario.robots()], shard)
        chosen = list(robots) if robots else ids
        unknown = sorted(set(chosen) - set(ids))
        if unknown:
            where = f"shard {shard}" if shard else "the scenario"
            raise ValueError(f"robots not in {where}: {', '.join(unknown)}")
        self.urls = {rid: sim_url(rid, self.scenario_path, **url_opts) for rid in chosen}
        self.host = transport.host_for(next(iter(self.urls.values())))
        options = dict(agent_options or {})
        if clock == "virtual":  # served links: one pump thread reads for every agent
            link = {"read_timeout_s": VIRTUAL_READ_TIMEOUT_S, "served": True,
                    **options.get("link_options", {})}  # fmt: skip
            options["link_options"] = link
            options.setdefault("serial_timeout_s", VIRTUAL_SERIAL_TIMEOUT_S)
        self.agents = {
            rid: Agent(
                session, url, fleet=self.fleet, on_run_finished=self._flush_truth_of_run, **options
            )
            for rid, url in self.urls.items()
        }
        self.publish_truth = publish_truth
        self._out: queue.Queue[B.BusMessage | None] = queue.Queue()
        self._pubs = BC.BusClient(session, self.fleet, name="simulator")
        self._truth_seq = dict.fromkeys(self.urls, 0)
        self._thread = threading.Thread(target=self._publish_loop, name="sim-bus", daemon=True)
        self.measurements_published = 0
        self.truth_batches_published = 0

    def start(self) -> BusFleet:
        """Hook the fleet's ground truth and measurements, start every agent."""
        fleet: Fleet = self.host.fleet
        fleet.operator.on_measurement = self._on_measurement
        if self.publish_truth:
            fleet.truth.batch = TRUTH_BATCH
            fleet.truth.every = max(1, TRUTH_PERIOD_MS // fleet.control_ms)
            fleet.truth.on_batch = self._on_truth
        self._thread.start()
        for agent in self.agents.values():
            agent.start()
        return self

    def wait_ready(self, timeout: float = 30.0) -> list[str]:
        """Wait until every agent has handshaken; the robot ids."""
        end = time.monotonic() + timeout
        for agent in self.agents.values():
            agent.wait_ready(max(0.0, end - time.monotonic()))
        return list(self.agents)

    def close(self) -> None:
        """Stop the agents and the simulated fleet's clock; undeclare the publishers."""
        for agent in self.agents.values():
            agent.close()
        fleet = self.host.fleet
        log.info(
            "simulated %.0f s in %d steps; virtual clock %s", fleet.t, fleet.step_index,
            self.host.stats,
        )  # fmt: skip
        fleet.truth.on_batch = None
        fleet.operator.on_measurement = None
        self.host.stop()
        self._out.put(None)
        if self._thread.is_alive():
            self._thread.join(5)
        self._pubs.close()

    # --- simulator hooks (the simulator's thread: only enqueue) --------------------------------
    def _on_measurement(self, m: SerialRunMeasurement) -> None:
        agent = self.agents.get(m.robot_id)
        run_id = agent.run_id_for_serial(m.run_id) if agent is not None else None
        if run_id is None:
            log.warning("measurement of unknown serial run %d of %s dropped", m.run_id, m.robot_id)
            return
        noise = self.scenario.noise
        self._out.put(
            B.Measurement(
                robot_id=m.robot_id,
                run_id=run_id,
                x_mm=m.x_mm,
                y_mm=m.y_mm,
                theta_deg=m.theta_deg,
                source="simulator",
                sd_xy_mm=0.0 if m.truth else noise.ruler_sd_mm,
                sd_theta_deg=0.0 if m.truth else noise.angle_gauge_sd_deg,
                note=("truth_rest" if m.rest else "truth") if m.truth else "",
                t_unix_s=time.time(),
            )
        )

    def _on_truth(self, tb: SerialRunTruth) -> None:
        agent = self.agents.get(tb.robot_id)
        run_id = agent.run_id_for_serial(tb.run_id) if agent is not None else None
        if run_id is None:
            log.debug("truth of unknown serial run %d of %s dropped", tb.run_id, tb.robot_id)
            return
        seq = self._truth_seq[tb.robot_id]
        self._truth_seq[tb.robot_id] = seq + 1
        batch = B.TruthBatch(
            robot_id=tb.robot_id, run_id=run_id, batch_seq=seq, track=tb.track, t_ms=tb.t_ms,
            x_mm=tb.x_mm, y_mm=tb.y_mm, theta_rad=tb.theta_rad, t_unix_s=time.time(),
        )  # fmt: skip
        self._pubs.publisher(self.keys.truth(tb.robot_id), B.TruthBatch).put(batch)
        self.truth_batches_published += 1

    def _flush_truth_of_run(self, result: B.RunResult) -> None:
        """Agent hook, before it publishes ``result``: the run's truth goes out first."""
        if self.publish_truth and result.robot_id in self._truth_seq:
            with self.host.cond:
                fleet = self.host.fleet
                fleet.truth.flush(fleet.robot(result.robot_id))

    def _publish_loop(self) -> None:
        while True:
            msg = self._out.get()
            if msg is None:
                return
            try:
                self._pubs.publish_measurement(msg)
                self.measurements_published += 1
            except Exception:
                log.exception("simulator publication failed")


# --- the `odocal-sim run` subcommand --------------------------------------------------------------
def _speed(text: str) -> float:
    return 0.0 if text in ("max", "inf") else float(text)


def _shard(text: str) -> str:
    try:
        parse_shard(text)
    except Exception as exc:  # noqa: BLE001 - argparse reports it
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_run_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``odocal-sim run`` (scenario, fleet, clock, faults, Zenoh); ``--log-level``
    is every odocal parser's (:class:`odocal.commandline.CommandParser`)."""
    add_scenario_argument(parser)
    parser.add_argument("--fleet", help="fleet name (default: the scenario's)")
    parser.add_argument("--robots", help="comma-separated robot ids to serve (default: all)")
    parser.add_argument(
        "--shard",
        default="",
        type=_shard,
        metavar="K/N",
        help="simulate only the K-th of N shards of the robots (every N-th from the K-th); run "
        "N processes, K = 1..N, on one bus for a fleet bigger than one core simulates",
    )
    parser.add_argument(
        "--clock",
        choices=["realtime", "virtual"],
        default="virtual",
        help="virtual (default): as fast as the agents keep up; realtime: paced by --speed",
    )
    parser.add_argument(
        "--speed", type=_speed, default=1.0, help="real-time factor of --clock realtime, or 'max'"
    )
    parser.add_argument(
        "--quantum-ms",
        type=int,
        default=DEFAULT_QUANTUM_MS,
        help="virtual clock: robot output reaches the agents at multiples of this (default "
        f"{DEFAULT_QUANTUM_MS}; a multiple of the control period)",
    )
    parser.add_argument("--loss", type=float, default=0.0, help="per-byte loss probability")
    parser.add_argument("--flip", type=float, default=0.0, help="per-byte bit-flip probability")
    parser.add_argument("--fault-seed", type=int, help="seed of the fault streams")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--no-truth", action="store_true", help="do not publish ground truth")
    parser.add_argument(
        "--hands-off",
        action="store_true",
        help="the hands-off station: every run on the station, robots placed only for a run "
        "with start_on_button (or never placed yet); truth of every umbmark_target's error",
    )
    parser.add_argument(
        "--parent-fd",
        type=int,
        help="a pipe's read end held by the parent: its end-of-file (the parent gone) stops "
        f"the simulator (exiting at most {ORPHAN_GRACE_S:.0f} s later)",
    )
    Z.add_zenoh_arguments(parser, default_connect=[Z.DEFAULT_ENDPOINT])
    return parser


#: Seconds an orderly shutdown may take after SIGINT/SIGTERM before the process exits anyway
#: (a loaded machine can take several seconds to close a fleet's Zenoh entities).
SHUTDOWN_GRACE_S = 20.0
#: The same once the parent is gone: its bus is gone too, nothing is left to close cleanly.
ORPHAN_GRACE_S = 3.0


def _exit_now(signum: int, grace_s: float) -> None:
    print(f"odocal-sim: shutdown took over {grace_s:.0f} s; exiting", file=sys.stderr)
    sys.stderr.flush()
    os._exit(128 + signum)


def _watch_parent(fd: int, stop: threading.Event) -> None:
    """Stop (and exit at most :data:`ORPHAN_GRACE_S` later) once ``fd`` reads end-of-file."""

    def watch() -> None:
        while os.read(fd, 64):
            pass
        log.warning("the parent is gone: stopping")
        stop.set()
        _exit_now_later(signal.SIGTERM, ORPHAN_GRACE_S)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _exit_now_later(signum: int, grace_s: float = SHUTDOWN_GRACE_S) -> None:
    watchdog = threading.Timer(grace_s, _exit_now, (signum, grace_s))
    watchdog.daemon = True
    watchdog.start()


def main_run(args: argparse.Namespace) -> int:
    """Run ``odocal-sim run`` with parsed :func:`add_run_arguments` options until SIGINT/SIGTERM.

    Prints ``odocal-sim: <n> robots on odocal/<fleet>/robot/*: <ids>`` once every agent is
    ready (and ``listening on <endpoint>`` lines when ``--listen`` was given).
    """
    commandline.configure_logging(args.log_level)
    stop = threading.Event()

    def on_signal(signum: int, _frame) -> None:
        stop.set()
        # the orderly shutdown closes every agent's Zenoh entities; with the coordinator gone
        # that can stall, and a simulator must never outlive it: exit regardless after a grace
        _exit_now_later(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    if args.parent_fd is not None:
        _watch_parent(args.parent_fd, stop)
    try:
        session = Z.open_session(Z.config_from_args(args))
    except Exception as exc:
        print(f"odocal-sim run: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 2
    fleet = None
    try:
        fleet = BusFleet(
            session,
            args.scenario,
            fleet=args.fleet,
            clock=args.clock,
            speed=args.speed,
            loss=args.loss,
            flip=args.flip,
            fault_seed=args.fault_seed,
            seed=args.seed,
            quantum_ms=args.quantum_ms,
            robots=args.robots.split(",") if args.robots else None,
            publish_truth=not args.no_truth,
            hands_off=args.hands_off,
            shard=args.shard,
        ).start()
        if args.listen:
            for loc in Z.listen_locators(session):
                print(f"odocal-sim: listening on {loc}", flush=True)
        end = time.monotonic() + 60
        while not all(a.ready.is_set() for a in fleet.agents.values()):
            if stop.wait(0.05):
                return 0
            if time.monotonic() > end:
                raise TimeoutError("not every simulated robot answered within 60 s")
        ids = list(fleet.agents)
        print(
            f"odocal-sim: {len(ids)} robots on {fleet.keys.all_robots('cmd')[:-4]}: "
            f"{' '.join(ids)}",
            flush=True,
        )
        commandline.settle_gc()
        stop.wait()
        return 0
    except (ValueError, S.ScenarioError, TimeoutError) as exc:
        print(f"odocal-sim run: {exc}", file=sys.stderr)
        return 2
    finally:
        if fleet is not None:
            fleet.close()
        Z.close_session(session)
        transport.forget_hosts()


def main(argv: list[str] | None = None) -> int:
    """``python -m odocal.simswarm.busfleet --scenario NAME|FILE [options]`` (``odocal-sim
    run``)."""
    parser = commandline.command_parser(
        "odocal-sim run", "Put a simulated fleet on the Zenoh bus.", default_level="info"
    )
    args = add_run_arguments(parser).parse_args(argv)
    if args.scenario is None:
        parser.error("give --scenario NAME|FILE")
    return main_run(args)


if __name__ == "__main__":
    raise SystemExit(main())
