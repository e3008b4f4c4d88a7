"""A simulated fleet for ``run-fleet --sim``: ``odocal-sim run`` as a child process.

With ``--sim SCENARIO.toml`` (or ``--sim NAME`` of a packaged scenario, or ``--sim N``) the
coordinator listens on a free loopback port, starts ``odocal-sim run`` connected to it (one real
agent per simulated robot, behind the simulator's serial URL), and stops it at the end: one
command on a fresh machine runs a whole campaign with no robot and no server to set up. The
child is tied to the coordinator's life (``PR_SET_PDEATHSIG``, and a pipe whose end-of-file the
child watches), so a killed coordinator leaves no simulator running.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from odocal.schemas import scenario as S


def sim_scenario(spec: str, workdir: Path) -> Path:
    """``--sim`` value → a scenario file: N robots from the defaults, a path as given, or the
    file of a scenario packaged with the simulator (:func:`packaged_scenario`); checked to be
    one the simulator can run (ScenarioError naming the field otherwise)."""
    if spec.isdigit():
        n = int(spec)
        if n < 1:
            raise ValueError("--sim N needs N >= 1")
        path = workdir / f"sim-{n}.toml"
        path.write_text(f'seed = 7\nfleet = "default"\ngenerate = {n}\n')
        return path
    path = Path(spec)
    if not path.exists() and path.suffix != ".toml" and "/" not in spec:
        path = packaged_scenario(spec)
    S.check_runnable(S.load_scenario(path), str(path))  # fail early, with the field named
    return path


def packaged_scenario(name: str) -> Path:
    """The file of the simulator's packaged scenario ``name``, as ``odocal-sim scenarios NAME``
    prints it (the simulator owns its scenarios; the coordinator does not import it).

    Raises
    ------
    ValueError
        With the simulator's reason (no such name: it lists the names there are).
    """
    cmd = [sys.executable, "-m", "odocal.simswarm.cli", "scenarios", name]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        reason = (proc.stderr.strip().splitlines() or ["odocal-sim scenarios failed"])[-1]
        raise ValueError(f"--sim {name}: {reason.removeprefix('odocal-sim scenarios: ')}")
    return Path(proc.stdout.strip())


def scenario_truths(scenario_path: Path) -> dict[str, dict]:
    """Robot id → true dimensions, for ``results.json`` (simulation only)."""
    sc = S.load_scenario(scenario_path)
    return {
        t.id: {
            "wheel_radius_left_mm": t.wheel_radius_left_mm,
            "wheel_radius_right_mm": t.wheel_radius_right_mm,
            "half_wheelbase_mm": t.half_wheelbase_mm,
        }
        for t in S.robot_truths(sc)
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
    """``odocal-sim run --scenario FILE`` as a child process, connected to the coordinator
    (``hands_off``: ``--hands-off``, every run on the station and the robots placed once;
    ``shard``: ``--shard K/N``, only those robots)."""

    def __init__(
        self,
        scenario: Path,
        fleet: str,
        endpoint: str,
        log_path: Path,
        log_level: str = "warning",
        hands_off: bool = False,
        shard: str = "",
    ) -> None:
        self.log_file = open(log_path, "w")  # noqa: SIM115 - closed in stop()
        # a pipe the child watches: the coordinator never writes to it, so the child reads EOF
        # exactly when the coordinator is gone, however it died
        child_end, self.lifeline = os.pipe()
        cmd = [
            sys.executable,
            "-m",
            "odocal.simswarm.cli",
            "run",
            "--scenario",
            str(scenario),
            "--fleet",
            fleet,
            "--connect",
            endpoint,
            "--log-level",
            log_level,
            "--parent-fd",
            str(child_end),
            *(["--hands-off"] if hands_off else []),
            *(["--shard", shard] if shard else []),
        ]
        # its own session: a Ctrl-C in the terminal reaches the coordinator only, which stops
        # the campaign in order and then the simulator
        self.proc = subprocess.Popen(
            cmd,
            stdout=self.log_file,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,
            start_new_session=True,
            pass_fds=(child_end,),
        )
        os.close(child_end)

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
        os.close(self.lifeline)


#: ``--sim-shards`` by default: a simulator process per this many robots, at most one per core.
ROBOTS_PER_SHARD = 50


def default_shards(robots: int, cores: int | None = None) -> int:
    """Simulator processes for a fleet of ``robots``: one per :data:`ROBOTS_PER_SHARD`, at most
    one per core (``os.cpu_count()``). The results do not depend on it: every robot draws from
    streams keyed by its place in the scenario (:mod:`odocal.simswarm.streams`)."""
    cores = (os.cpu_count() or 1) if cores is None else cores
    return max(1, min(cores, robots // ROBOTS_PER_SHARD))


class ShardedSimFleet:
    """One simulated fleet in ``shards`` processes, ``odocal-sim run --shard k/N`` for
    k = 1..N, each logging to ``OUT/sim-k.log`` (one process: ``OUT/sim.log``)."""

    def __init__(
        self,
        scenario: Path,
        fleet: str,
        endpoint: str,
        out_dir: Path,
        log_level: str = "warning",
        hands_off: bool = False,
        shards: int = 1,
    ) -> None:
        if shards < 1:
            raise ValueError("--sim-shards needs S >= 1")
        self.procs = [
            SimFleetProcess(
                scenario, fleet, endpoint,
                out_dir / ("sim.log" if shards == 1 else f"sim-{k}.log"), log_level, hands_off,
                "" if shards == 1 else f"{k}/{shards}",
            )
            for k in range(1, shards + 1)
        ]  # fmt: skip

    def terminate(self) -> None:
        """Ask every shard to exit (SIGTERM) without waiting."""
        for proc in self.procs:
            proc.terminate()

    def stop(self, timeout: float = 20.0) -> None:
        """Stop every shard (together: each gets SIGTERM before any is waited for)."""
        self.terminate()
        for proc in self.procs:
            proc.stop(timeout)
