"""``run-fleet``: open the bus, find the robots (or start a simulated fleet), run, write outputs.

With ``--sim SCENARIO.toml`` (or ``--sim N``) the coordinator listens on a free loopback port,
starts ``odocal-sim run`` as a child process connected to it (one real agent per simulated
robot, behind the simulator's serial URL), and stops it at the end: one command on a fresh
machine runs a whole campaign with no robot and no server to set up.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import signal
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

from odocal.agent import zsession
from odocal.coordinator.campaign.adaptive import AdaptiveWalk
from odocal.coordinator.campaign.hands_off import HandsOffWalk
from odocal.coordinator.campaign.measure_ack import MeasurementDesk
from odocal.coordinator.campaign.operator import AutoOperator, TerminalOperator
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.runner import CampaignRunner, CampaignStopped
from odocal.coordinator.commands.run_options import config_from_args
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.recording.remote import RemoteRerun, recording_from_args
from odocal.coordinator.results.document import write_results
from odocal.coordinator.results.report import write_report
from odocal.coordinator.sim_process import (
    ShardedSimFleet,
    default_shards,
    scenario_truths,
    sim_scenario,
)
from odocal.coordinator.store import Store

log = logging.getLogger(__name__)

NO_ROBOTS_HELP = """\
No robot joined fleet '{fleet}' within {timeout:.0f} s.
Start an agent per robot, pointed at this coordinator, e.g.
    odocal-agent --port /dev/ttyACM0 --fleet {fleet} --connect {endpoint}
or try a simulated fleet:
    odocal-coordinator run-fleet --sim 3
"""


class CampaignSetupError(RuntimeError):
    """``run-fleet`` cannot start: the message says why; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def _campaign(store: Store, args) -> tuple[str, str, CampaignConfig]:
    """(campaign id, fleet, config): the resumed campaign's, or a new one from the options."""
    if args.resume:
        camp = store.campaign(args.resume)
        if camp is None:
            raise CampaignSetupError(f"run-fleet: no campaign {args.resume!r} in {store.path}")
        return camp["id"], camp["fleet"], CampaignConfig(**camp["config"])
    cid = store.next_campaign_id(dt.datetime.now().strftime("%Y%m%d"))
    return cid, args.fleet, config_from_args(args)


def _bus_config(args):
    """The Zenoh configuration: the options', or a free loopback port for ``--sim``."""
    if not args.sim:
        return zsession.config_from_args(args)
    return zsession.make_config(
        mode=args.mode,
        listen=args.listen or ["tcp/127.0.0.1:0"],
        connect=args.connect or [],
        config_file=args.config,
        cfg=args.cfg,
    )


def _start_simulator(
    scenario: Path, fleet: str, endpoints: list[str], out_dir: Path, hands_off: bool, shards: int
) -> ShardedSimFleet:
    """The simulated fleet's child process(es), connected to the coordinator's TCP endpoint."""
    endpoint = next((e for e in endpoints if e.startswith("tcp/")), None)
    if endpoint is None:
        raise CampaignSetupError("run-fleet --sim: the coordinator listens on no TCP endpoint")
    level = logging.getLevelName(logging.getLogger().getEffectiveLevel()).lower()
    level = level if level in ("debug", "info", "warning", "error") else "warning"
    return ShardedSimFleet(scenario, fleet, endpoint, out_dir, level, hands_off, shards)


def _discover(fb: FleetBus, args, wanted: list[str] | None, endpoints: list[str]) -> list[str]:
    """The robots the campaign runs on: those wanted (or all) that joined in time and answer
    as robots, at most ``--expect`` and ``--max-robots`` of them."""
    limit = min(args.expect or args.max_robots, args.max_robots)
    found = fb.discover(
        timeout=args.discovery_timeout, robots=wanted, expect=args.expect, limit=limit
    )
    robots = sorted(found.adopted)
    if not robots:
        endpoint = (endpoints or ["tcp/HOST:7447"])[0]
        raise CampaignSetupError(
            NO_ROBOTS_HELP.format(
                fleet=fb.fleet, timeout=args.discovery_timeout, endpoint=endpoint
            ),
            code=3,
        )
    _warn(
        "not on the bus, left out", sorted(set(wanted or []) - set(robots) - set(found.not_robots))
    )
    _warn("a liveliness token but no robot behind it (no valid info), ignored", found.not_robots)
    _warn(f"beyond the {limit} robots to calibrate (--expect/--max-robots), ignored",
          found.left_out)  # fmt: skip
    if args.expect and len(robots) < args.expect:
        print(f"warning: expected {args.expect} robots, found {len(robots)}", file=sys.stderr)
    return robots


def _warn(what: str, robots: list[str], show: int = 10) -> None:
    if robots:
        more = f" and {len(robots) - show} more" if len(robots) > show else ""
        print(f"warning: {what}: {', '.join(robots[:show])}{more}", file=sys.stderr)


def _write_outputs(results: dict, viz: RemoteRerun, out_dir: Path) -> Path:
    """``results.json``, the recording's results view and the report; the report's path."""
    t0 = time.perf_counter()
    write_results(results, out_dir / "results.json")
    t1 = time.perf_counter()
    viz.finish(results)
    t2 = time.perf_counter()
    report = write_report(results, out_dir)
    log.info(
        "outputs: results.json %.1f s, recording %.1f s, report %.1f s",
        t1 - t0, t2 - t1, time.perf_counter() - t2,
    )  # fmt: skip
    return report


class StopSignals:
    """SIGINT and SIGTERM stop the campaign in order; a second one forces (the default action).

    ``stop`` is what the first signal calls (the discovery's, then the runner's abort).
    """

    def __init__(self, stop) -> None:
        self.stop = stop
        self.signum: int | None = None

    def install(self, stack: ExitStack) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old = signal.signal(sig, self._handle)
            stack.callback(signal.signal, sig, old)

    def _handle(self, signum: int, _frame) -> None:
        if self.signum is not None:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signum = signum
        name = signal.Signals(signum).name
        print(f"{name}: stopping the campaign in order (again to force)", file=sys.stderr)
        self.stop()

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or 0)


def run_fleet(args) -> int:
    """The ``run-fleet`` command. Returns the process exit code."""
    try:
        return _run_fleet(args)
    except CampaignSetupError as exc:
        print(str(exc).rstrip("\n"), file=sys.stderr)
        return exc.code


def _run_fleet(args) -> int:
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    store_path = Path(args.store) if args.store else out_dir / "odocal.sqlite"
    with ExitStack() as stack:
        store = stack.enter_context(Store(store_path))
        workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="odocal-")))
        cid, fleet, config = _campaign(store, args)
        scenario = sim_scenario(args.sim, workdir) if args.sim else None
        session = zsession.open_session(_bus_config(args))
        stack.callback(zsession.close_session, session)  # joins zenoh's callback threads
        endpoints = zsession.listen_locators(session)
        fb = FleetBus(session, fleet, params_source=lambda rid: store.latest_params(fleet, rid))
        stack.callback(fb.close)
        signals = StopSignals(fb.cancel_waits)
        signals.install(stack)

        truths: dict[str, dict] = {}
        wanted: list[str] | None = args.robots.split(",") if args.robots else None
        sim: ShardedSimFleet | None = None
        if scenario is not None:
            truths = scenario_truths(scenario)
            wanted = wanted or sorted(truths)
            shards = args.sim_shards or default_shards(len(truths))
            sim = _start_simulator(scenario, fleet, endpoints, out_dir, config.hands_off, shards)
            stack.callback(sim.stop)
        if args.resume and not wanted:
            wanted = [r["robot_id"] for r in store.robots(cid)]
        print(
            f"campaign {cid} (fleet {fleet}); store {store_path}; "
            f"listening on {', '.join(endpoints) or '-'}"
        )
        robots = _discover(fb, args, wanted, endpoints)
        if signals.signum is not None:
            print("run-fleet: stopped during discovery; nothing was run", file=sys.stderr)
            return signals.exit_code
        operator = _operator(args, config, simulated=scenario is not None)
        view = _live_view(args, store, cid, config, robots, operator, stack)
        runner = CampaignRunner(
            store, fb, cid, fleet, robots, config, operator=operator, truths=truths,
            on_change=view.update if view is not None else None,
        )  # fmt: skip
        if config.hands_off:
            HandsOffWalk(runner).install()
        elif config.adaptive:
            AdaptiveWalk(runner).install()
        signals.stop = runner.abort
        stack.callback(MeasurementDesk(store, fb, cid).close)  # after the runner: it reads back
        # the recording in its own process; the samples it packs are kept for a resume
        viz = recording_from_args(args, cid, out_dir, robots=robots, keep=store.put_telemetry)
        stack.callback(viz.close)  # before the store closes: a stop keeps what has finished
        if args.resume:
            viz.replay(store, cid)  # the runs done before: the new fleet.rrd holds every run
        viz.attach(fb)
        if sim is not None:
            # once every run is done and stored the simulated fleet is not needed for the
            # outputs (its idle clock would only compete with them for the CPU)
            runner.on_runs_done = sim.terminate
        try:
            results = runner.run()
            if view is not None:
                view.close()  # the outputs' lines after it, not through it
        except CampaignStopped:
            print(
                f"campaign {cid} stopped; nothing was lost. Continue it with:\n"
                f"    odocal-coordinator run-fleet --resume {cid} --store {store_path}",
                file=sys.stderr,
            )
            return signals.exit_code if signals.signum else 1
        return _finish(results, viz, out_dir, cid, robots)


def _operator(args, config: CampaignConfig, *, simulated: bool):
    """Who starts the runs and measures: nobody (simulation, ``--unattended``) or the person at
    this terminal, which must then be one."""
    if simulated or args.unattended:
        return AutoOperator()
    if not sys.stdin.isatty():
        raise CampaignSetupError(
            "run-fleet: this campaign needs a person at this terminal (placing robots, "
            "reading UMBmark end poses) and stdin is not a terminal; run it in a terminal, "
            "or pass --unattended (nobody is asked: runs start at once, measurements come "
            "from `odocal-coordinator measure` on the bus)"
        )
    # hands-off, a placed robot waits for its button: the runs before it start by themselves
    return TerminalOperator(button=config.hands_off or not args.no_button)


def _live_view(args, store: Store, cid: str, config: CampaignConfig, robots, operator, stack):
    """The terminal display (``commands.live_view``), on until ``stack`` closes, or None:
    ``--quiet``, no terminal. Its ETA counts a person's times unless nobody is asked; a prompt
    pauses it."""
    if args.quiet or not sys.stderr.isatty():
        return None
    from odocal.coordinator.campaign.schedule import NO_PEOPLE
    from odocal.coordinator.commands.live_view import campaign_view
    from odocal.coordinator.commands.run_options import lab_from_args

    done = [r.run_id for r in store.runs(cid) if r.status in ("completed", "skipped")]
    lab = NO_PEOPLE if isinstance(operator, AutoOperator) else lab_from_args(args)
    view = campaign_view(config, robots, cid, lab, done)
    if isinstance(operator, TerminalOperator):
        operator.around_prompt = view.paused
    return stack.enter_context(view)


def _finish(results: dict, viz: RemoteRerun, out_dir: Path, cid: str, robots: list[str]) -> int:
    """Write the outputs, say how it went; the exit code (0 when every robot calibrated)."""
    report = _write_outputs(results, viz, out_dir)
    n_ok = sum(r["status"] == "calibrated" for r in results["robots"].values())
    print(
        f"campaign {cid}: {n_ok}/{len(robots)} robots calibrated; "
        f"results in {out_dir / 'results.json'}; report {report}"
    )
    return 0 if n_ok == len(robots) else 1
