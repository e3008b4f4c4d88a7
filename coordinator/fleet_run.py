"""``run-fleet``: open the bus, find the robots (or start a simulated fleet), run, write outputs.

With ``--sim SCENARIO.toml`` (or ``--sim N``) the coordinator listens on a free loopback port,
starts ``odocal-sim run`` as a child process connected to it (one real agent per simulated
robot, behind the simulator's serial URL), and stops it at the end: one command on a fresh
machine runs a whole campaign with no robot and no server to set up.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path

from odocal.agent import zsession
from odocal.coordinator.campaign import CampaignRunner, Progress
from odocal.coordinator.campaign_rerun import CampaignRerun
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.operator import AutoOperator, TerminalOperator
from odocal.coordinator.plan import CampaignConfig
from odocal.coordinator.report import write_report
from odocal.coordinator.rerun_log import recorder_from_args
from odocal.coordinator.store import Store
from odocal.schemas import scenario as SC

log = logging.getLogger(__name__)

NO_ROBOTS_HELP = """\
No robot joined fleet '{fleet}' within {timeout:.0f} s.
Start an agent per robot, pointed at this coordinator, e.g.
    odocal-agent --port /dev/ttyACM0 --fleet {fleet} --connect {endpoint}
or try a simulated fleet:
    odocal-coordinator run-fleet --sim 3
"""


def sim_scenario(spec: str, workdir: Path) -> Path:
    """``--sim`` value → a scenario file: a path as given, or N robots from the defaults."""
    if spec.isdigit():
        n = int(spec)
        if n < 1:
            raise ValueError("--sim N needs N >= 1")
        path = workdir / f"sim-{n}.toml"
        path.write_text(f'seed = 7\nfleet = "default"\ngenerate = {n}\n')
        return path
    path = Path(spec)
    SC.load_scenario(path)  # fail early, with the field named
    return path


def _truths(scenario_path: Path) -> dict[str, dict]:
    sc = SC.load_scenario(scenario_path)
    return {
        t.id: {
            "wheel_radius_left_mm": t.wheel_radius_left_mm,
            "wheel_radius_right_mm": t.wheel_radius_right_mm,
            "half_wheelbase_mm": t.half_wheelbase_mm,
        }
        for t in SC.robot_truths(sc)
    }


def _die_with_parent() -> None:
    """In the child: ask Linux to SIGTERM it when the coordinator dies (even by SIGKILL), so a
    killed coordinator leaves no orphaned fleet behind. A no-op where prctl is unavailable."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class SimFleetProcess:
    """``odocal-sim run SCENARIO`` as a child process, connected to the coordinator."""

    def __init__(
        self, scenario: Path, fleet: str, endpoint: str, log_path: Path, log_level: str = "warning"
    ) -> None:
        self.log_file = open(log_path, "w")  # noqa: SIM115 - closed in stop()
        cmd = [
            sys.executable,
            "-m",
            "odocal.simswarm.cli",
            "run",
            str(scenario),
            "--fleet",
            fleet,
            "--connect",
            endpoint,
            "--log-level",
            log_level,
        ]
        self.proc = subprocess.Popen(
            cmd, stdout=self.log_file, stderr=subprocess.STDOUT, preexec_fn=_die_with_parent
        )

    def terminate(self) -> None:
        """Ask the simulator to exit (SIGTERM) without waiting; :meth:`stop` waits."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)

    def stop(self, timeout: float = 20.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log_file.close()


def config_from_args(args) -> CampaignConfig:
    from odocal.coordinator.plan import parse_tracks

    return CampaignConfig(
        linear_runs=args.linear_runs,
        umbmark_runs_per_direction=args.umbmark_runs,
        umbmark_laps=args.umbmark_laps,
        circuit_runs_per_direction=args.circuit_runs,
        speed_mm_s=args.speed,
        telemetry_period_ms=args.telemetry_ms,
        max_attempts=args.max_attempts,
        run_timeout_s=args.run_timeout,
        estimator=args.estimator,
        tracks=parse_tracks(args.tracks or ""),
        post_calibration=not args.no_post,
        track_scale=args.track_scale,
        track_scale_sd=args.track_scale_sd,
    )


def _progress_display(runner: CampaignRunner, enabled: bool):
    """A rich progress bar fed from the runner's counters (a no-op when disabled)."""
    if not enabled:
        return None, lambda _p: None
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.progress import Progress as RP

    rp = RP(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[phases]}"),
    )
    task = rp.add_task("runs", total=1, phases="")

    def update(p: Progress) -> None:
        with p.lock:
            counts: dict[str, int] = {}
            for ph in p.robots.values():
                counts[ph] = counts.get(ph, 0) + 1
            phases = " ".join(f"{k}:{v}" for k, v in sorted(counts.items()))
            rp.update(task, total=max(1, p.runs_total), completed=p.runs_done, phases=phases)

    return rp, update


def run_fleet(args) -> int:
    """The ``run-fleet`` command. Returns the process exit code."""
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    store_path = Path(args.store) if args.store else out_dir / "odocal.sqlite"
    with ExitStack() as stack:
        store = stack.enter_context(Store(store_path))
        workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="odocal-")))
        if args.resume:
            camp = store.campaign(args.resume)
            if camp is None:
                print(f"run-fleet: no campaign {args.resume!r} in {store_path}", file=sys.stderr)
                return 2
            cid, fleet = camp["id"], camp["fleet"]
            config = CampaignConfig(**camp["config"])
        else:
            cid = store.next_campaign_id(dt.datetime.now().strftime("%Y%m%d"))
            fleet = args.fleet
            config = config_from_args(args)

        scenario = None
        if args.sim:
            scenario = sim_scenario(args.sim, workdir)
            listen = args.listen or ["tcp/127.0.0.1:0"]
            conf = zsession.make_config(
                mode=args.mode,
                listen=listen,
                connect=args.connect or [],
                config_file=args.config,
                cfg=args.cfg,
            )
        else:
            conf = zsession.config_from_args(args)
        session = zsession.open_session(conf)
        stack.callback(zsession.close_session, session)  # joins zenoh's callback threads
        endpoints = zsession.listen_locators(session)
        fb = FleetBus(
            session,
            fleet,
            params_source=lambda rid: store.latest_params(fleet, rid),
            campaign_id=cid,
        )
        stack.callback(fb.close)

        truths: dict[str, dict] = {}
        sim: SimFleetProcess | None = None
        wanted: list[str] | None = args.robots.split(",") if args.robots else None
        expect = args.expect
        if scenario is not None:
            truths = _truths(scenario)
            wanted = wanted or sorted(truths)
            endpoint = next((e for e in endpoints if e.startswith("tcp/")), None)
            if endpoint is None:
                print(
                    "run-fleet --sim: the coordinator listens on no TCP endpoint", file=sys.stderr
                )
                return 2
            level = logging.getLevelName(logging.getLogger().getEffectiveLevel()).lower()
            level = level if level in ("debug", "info", "warning", "error") else "warning"
            sim = SimFleetProcess(scenario, fleet, endpoint, out_dir / "sim.log", level)
            stack.callback(sim.stop)
        if args.resume and not wanted:
            wanted = [r["robot_id"] for r in store.robots(cid)]

        print(
            f"campaign {cid} (fleet {fleet}); store {store_path}; "
            f"listening on {', '.join(endpoints) or '-'}"
        )
        alive = fb.wait_for_robots(expect=expect, robots=wanted, timeout=args.discovery_timeout)
        robots = sorted(alive & set(wanted)) if wanted else sorted(alive)
        if not robots:
            print(
                NO_ROBOTS_HELP.format(
                    fleet=fleet,
                    timeout=args.discovery_timeout,
                    endpoint=(endpoints or ["tcp/HOST:7447"])[0],
                ),
                file=sys.stderr,
            )
            return 3
        missing = sorted(set(wanted or []) - set(robots))
        if missing:
            print(f"warning: not on the bus, left out: {', '.join(missing)}", file=sys.stderr)
        if expect and len(robots) < expect:
            print(f"warning: expected {expect} robots, found {len(robots)}", file=sys.stderr)

        unattended = scenario is not None or args.unattended
        operator = AutoOperator() if unattended else TerminalOperator(button=not args.no_button)
        runner = CampaignRunner(
            store, fb, cid, fleet, robots, config, operator=operator, truths=truths
        )
        recorder = recorder_from_args(args, cid, out_dir, robots=robots)
        viz = CampaignRerun(recorder)
        viz.attach(fb)
        show = sys.stderr.isatty() and not args.quiet
        rp, update = _progress_display(runner, show)
        runner._on_change = update
        stop_signal = threading.Event()

        def on_signal(signum, _frame) -> None:
            stop_signal.set()
            runner.abort()

        old = signal.signal(signal.SIGTERM, on_signal)
        stack.callback(signal.signal, signal.SIGTERM, old)
        if rp is not None:
            stack.enter_context(rp)
        if sim is not None:
            # once every run is done and stored the simulated fleet is not needed for the
            # outputs (its idle clock would only compete with them for the CPU)
            runner.on_runs_done = sim.terminate
        results = runner.run()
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
        n_ok = sum(r["status"] == "calibrated" for r in results["robots"].values())
        print(
            f"campaign {cid}: {n_ok}/{len(robots)} robots calibrated; "
            f"results in {out_dir / 'results.json'}; report {report}"
        )
        return 0 if n_ok == len(robots) and not stop_signal.is_set() else 1


def json_clean(obj):
    """NaN and infinities become ``null`` (strict JSON), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_clean(v) for v in obj]
    return obj


def write_results(results: dict, path: Path) -> None:
    path.write_text(json.dumps(json_clean(results), indent=1, allow_nan=False) + "\n")


def env_flag(name: str) -> bool:
    return os.environ.get(name, "") not in ("", "0", "false")
