r"""Campaign wall time end to end through the bus (figure 2) and its scaling (figure 6).

Each measurement runs ``python -m odocal.coordinator.cli run-fleet --sim N --quiet --out TMP``
in a subprocess, exactly as a user would: the coordinator listens on loopback, starts
``odocal-sim run`` (one real agent per simulated robot, virtual clock) as its child, runs the
whole campaign through Zenoh, writes the store, ``results.json``, ``report.md`` and (``--rerun
save``, the default) ``fleet.rrd``. Instrumented from outside only:

* **wall time** of the command, and the campaign's own span (first run started → last run
  ended, from the store's timestamps);
* **CPU per process and per kind of thread**, sampled from ``/proc`` every 0.25 s: Python
  (every Python thread shares one GIL), Zenoh's runtime threads (``rx-*``, ``tx-*``, ``acc-*``,
  ``net-*``, ``app-*``), Rerun's (``file_writer``, ``ChunkBatcher``, ``RecordingStream``,
  ``tokio-rt-worker``); **peak RSS** (``VmHWM``) of the coordinator and of the simulator;
* the **Rerun share**: the same campaign with ``--rerun off``, wall-time difference over the
  ``save`` wall time;
* the **estimation** cost: the stored runs of every robot re-read and re-estimated exactly as
  the coordinator's ``_estimate`` does (``build_campaign`` + ``estimate_all``), then
  ``results.json`` rebuilt (``campaign_results``), timed in this process;
* the **store** cost: every write the campaign made (plan, start, events, result, completion,
  measurements) replayed into a fresh store through the same :class:`Store` methods, timed;
* the **simulation** cost: the same runs (same procedures, counts, telemetry) simulated
  directly with :meth:`Fleet.run_procedure`, no bus, timed.

Every measurement also records ``runs_wall_time``: from the command's start until the store
says every robot is ``calibrated`` (or ``failed``); the rest of the wall time is the tail
(``results.json``, ``report.md`` with its figures, closing the recording). At 1,000 robots that
tail is skipped (the coordinator is killed once every robot is done): ``results.json``'s fleet
section runs all pairwise Welch tests between robots, O(N²), which at 1,000 robots would take
hours here (``benchmarks/README.md``).

Full size: the default campaign (per robot 10 linear + 5 + 5 UMBmark of 2 laps + 10 circuit,
estimate, apply, the baseline again) for 10 and 100 robots with ``save`` and with ``off``, once
each (a 100-robot campaign takes minutes); the scaling series 10, 100, 300, 1,000 robots with a
**shortened** campaign (``--linear-runs 2 --umbmark-runs 1 --circuit-runs 1 --no-post``: the
full one at 1,000 robots would take hours here). ``--quick``: 3 robots, shortened.

``python -m benchmarks.bench_campaign N [--short] [--rerun off]`` prints one measurement as
JSON. Each measurement is appended to :data:`RAW_LOG` as it completes; with
``ODOCAL_BENCH_REUSE=1`` a matching one from there is reused instead of run again (to resume an
interrupted full run). A py-spy profile of both processes (``--profile``, needs ``py-spy``) is
described in ``benchmarks/README.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import Figure, benchmark
from benchmarks.campaign_profile import (
    RAW_LOG,
    SHORT_ARGS,
    profile_cached,
    profile_campaign,
    profile_figures,
)
from benchmarks.procwatch import Tree

#: Big fleets: the agents take a while to come up, and the run timeout is wall-clock while the
#: virtual clock runs slower than real time for hundreds of robots.
BIG_ARGS = ["--discovery-timeout", "900", "--run-timeout", "3600"]  # the bound run-fleet takes


def _robots_finished(db: Path, n: int) -> bool:
    """Every one of the ``n`` robots is ``calibrated`` or ``failed`` in the store (read-only)."""
    import sqlite3

    if not db.exists():
        return False
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)
        try:
            (done,) = con.execute(
                "SELECT count(*) FROM robots WHERE status IN ('calibrated', 'failed')"
            ).fetchone()
        finally:
            con.close()
    except sqlite3.Error:
        return False
    return done >= n


def run_campaign(
    n: int,
    *,
    short: bool = False,
    stop_after_runs: bool = False,
    rerun: str = "save",
    keep: str | None = None,
    extra: list[str] | None = None,
    timeout_s: float = 7200.0,
) -> dict:
    """One ``run-fleet --sim N`` in a subprocess, watched from outside; returns the figures."""
    tmp = tempfile.mkdtemp(prefix="bench-campaign-") if keep is None else keep
    out = Path(tmp)
    cmd = [
        sys.executable,
        "-m",
        "odocal.coordinator.cli",
        "run-fleet",
        "--sim",
        str(n),
        "--quiet",
        "--out",
        str(out),
        "--rerun",
        rerun,
        *(SHORT_ARGS if short else []),
        *(extra or []),
    ]
    log = open(out / "coordinator.log", "w")  # noqa: SIM115 - closed below
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    tree = Tree(proc.pid)
    rusage = None
    runs_done = None
    killed = ""
    next_poll = next_threads = 0.0
    while True:
        pid, status, rusage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            break
        now = time.perf_counter() - t0
        if runs_done is None and now >= next_poll:
            next_poll = now + 2.0
            if _robots_finished(out / "odocal.sqlite", n):
                runs_done = now
                if stop_after_runs:  # skip the results/report tail (see the module doc)
                    proc.kill()
                    killed = "after_runs"
        if now > timeout_s and not killed:
            proc.kill()
            killed = "timeout"
        full = now >= next_threads  # the per-thread split every 5 s, totals every 0.25 s
        if full:
            next_threads = now + 5.0
        tree.sample(full)
        time.sleep(0.25)
    wall = time.perf_counter() - t0
    log.close()
    res: dict = {
        "robots": n,
        "short": short,
        "rerun": rerun,
        "exit_code": proc.returncode,
        "wall_s": wall,
        "runs_done_s": runs_done,
        "killed_after_runs": killed == "after_runs",
        "timed_out": killed == "timeout",
        "coordinator": tree.root,
        "sim": tree.summary("sim"),
        "recording": tree.summary("recording"),
        "tree_cpu_s": rusage.ru_utime + rusage.ru_stime if rusage else None,
        "tree_max_rss_mb": rusage.ru_maxrss / 1024 if rusage else None,
        "out": str(out),
        "load_average_1min": [load0, os.getloadavg()[0]],
    }
    res.update(_from_outputs(out))
    return res


def _from_outputs(out: Path) -> dict:
    """Calibrated robots, runs, the campaign's span and sizes, from the files it wrote."""
    import sqlite3

    d: dict = {}
    results = out / "results.json"
    if results.exists():
        doc = json.loads(results.read_text())
        robots = doc["robots"].values()
        d["calibrated"] = sum(r["status"] == "calibrated" for r in robots)
        d["runs_completed"] = sum(r["runs"]["completed"] for r in robots)
        d["runs_failed"] = sum(r["runs"]["failed"] for r in robots)
        d["campaign"] = doc["campaign"]
    db = out / "odocal.sqlite"
    if db.exists():
        con = sqlite3.connect(db)
        lo, hi = con.execute("SELECT min(started_at), max(ended_at) FROM runs").fetchone()
        d["campaign_span_s"] = (hi - lo) if lo and hi else None
        d["attempts"] = con.execute("SELECT sum(attempt) FROM runs").fetchone()[0]
        d["events"] = con.execute("SELECT count(*) FROM events").fetchone()[0]
        d["runs_completed_store"] = con.execute(
            "SELECT count(*) FROM runs WHERE status = 'completed'"
        ).fetchone()[0]
        d["runs_planned_store"] = con.execute("SELECT count(*) FROM runs").fetchone()[0]
        d["robots_failed_store"] = con.execute(
            "SELECT count(*) FROM robots WHERE status = 'failed'"
        ).fetchone()[0]
        con.close()
        d["store_mb"] = sum(p.stat().st_size for p in out.glob("odocal.sqlite*")) / 1e6
    rrd = out / "fleet.rrd"
    d["rrd_mb"] = rrd.stat().st_size / 1e6 if rrd.exists() else 0.0
    return d


# --- offline re-measurement of the coordinator's parts ----------------------------------------
def time_estimation(store_path: str | Path, campaign_id: str) -> dict:
    """Re-run what the coordinator computes from the store: per robot ``build_campaign`` +
    ``estimate_all`` (its ``_estimate``), then the whole ``results.json`` (``campaign_results``)."""
    from odocal.coordinator.campaign.plan import CampaignConfig
    from odocal.coordinator.estimation.estimate import estimate_all
    from odocal.coordinator.estimation.inputs import robot_runs
    from odocal.coordinator.results.from_store import campaign_results, stored_runs
    from odocal.coordinator.store import Store

    with Store(store_path) as store:
        camp = store.campaign(campaign_id)
        cfg = CampaignConfig(**camp["config"])
        robots = [r["robot_id"] for r in store.robots(campaign_id)]
        t0 = time.perf_counter()
        sim_ms = 0
        for rid in robots:
            runs = stored_runs(store, campaign_id, rid)
            sim_ms += sum(max(0, r.result.t_end_ms - r.result.t_start_ms) for r in runs)
            c = robot_runs(runs, ["baseline", "calibration"], 150.0, cfg.track_scale)
            estimate_all(c, scale_sd=cfg.track_scale_sd)
        t1 = time.perf_counter()
        campaign_results(store, campaign_id, camp["fleet"])
        t2 = time.perf_counter()
    return {"estimate_s": t1 - t0, "results_s": t2 - t1, "robot_run_seconds": sim_ms / 1000}


def replay_store(store_path: str | Path, campaign_id: str) -> dict:
    """Every write of the campaign replayed into a fresh store with the same methods, timed."""
    from odocal.coordinator.store import Store

    with Store(store_path) as src:
        camp = src.campaign(campaign_id)
        robots = src.robots(campaign_id)
        runs = src.runs(campaign_id)
        events = {r.run_id: src.events(r.run_id) for r in runs}
        meas = {r.run_id: src.measurement(r.run_id) for r in runs}
    with tempfile.TemporaryDirectory(prefix="bench-store-") as tmp:
        t0 = time.perf_counter()
        with Store(Path(tmp) / "replay.sqlite") as st:
            st.create_campaign(campaign_id, camp["fleet"], camp["config"])
            for r in robots:
                st.add_robot(campaign_id, r["robot_id"], truth=r["truth"])
            for r in runs:
                st.plan_run(
                    r.run_id, campaign_id, r.robot_id, r.phase, r.procedure, r.direction, r.ordinal
                )
            writes = 0
            for r in runs:
                st.start_run(r.run_id, r.params_version)
                for ev in events[r.run_id]:
                    st.add_event(r.run_id, ev)
                m = meas[r.run_id]
                if m is not None:
                    st.add_measurement(
                        r.run_id, r.robot_id, m["x_mm"], m["y_mm"], m["theta_deg"], m["source"]
                    )
                if r.result is not None:
                    st.save_result_payload(r.run_id, r.result)
                    st.complete_run(r.run_id, r.result)
                writes += 3 + len(events[r.run_id]) + (m is not None)
        return {"store_replay_s": time.perf_counter() - t0, "store_writes": writes}


def time_simulation(n: int, short: bool, telemetry_ms: int = 100) -> dict:
    """The campaign's runs simulated directly (no bus, no agents), all robots at once."""
    from benchmarks.bench_accuracy import drive_runs_only

    t0, c0 = time.perf_counter(), time.process_time()
    robot_s = drive_runs_only(n, short=short, telemetry_ms=telemetry_ms)
    return {
        "direct_sim_s": time.perf_counter() - t0,
        "direct_sim_cpu_s": time.process_time() - c0,
        "direct_sim_robot_seconds": robot_s,
    }


def _reused(n: int, short: bool, rerun: str, parts: bool) -> dict | None:
    """With ``ODOCAL_BENCH_REUSE=1``: the last matching measurement of :data:`RAW_LOG` (an
    interrupted full run resumes without redoing its long campaigns)."""
    if os.environ.get("ODOCAL_BENCH_REUSE", "") in ("", "0") or not RAW_LOG.exists():
        return None
    found = None
    for line in RAW_LOG.read_text().splitlines():
        d = json.loads(line)
        if d.get("profile"):
            continue
        if (d["robots"], d["short"], d["rerun"], "estimate_s" in d) == (n, short, rerun, parts):
            found = d
    return {**found, "reused": True} if found else None


def measure(
    n: int,
    short: bool,
    rerun: str = "save",
    parts: bool = True,
    stop_after_runs: bool = False,
    shards: int | None = None,
) -> dict:
    """One campaign (the simulated fleet in ``shards`` processes; default run-fleet's own
    choice, :func:`~odocal.coordinator.sim_process.default_shards`) and (``parts``) the offline
    re-measurement of its parts."""
    from odocal.coordinator.sim_process import default_shards

    cached = _reused(n, short, rerun, parts) if shards is None else None
    if cached is not None:
        return cached
    extra = [*(BIG_ARGS if n > 100 else []), *(["--sim-shards", str(shards)] if shards else [])]
    shards = shards or default_shards(n)
    res = run_campaign(
        n,
        short=short,
        rerun=rerun,
        extra=extra,
        stop_after_runs=stop_after_runs,
        timeout_s=float(os.environ.get("ODOCAL_BENCH_BIG_TIMEOUT_S", 3600))
        if n >= 1000
        else 7200.0,
    )
    res["shards"] = shards
    if parts and res.get("campaign"):
        store = Path(res["out"]) / "odocal.sqlite"
        res.update(time_estimation(store, res["campaign"]))
        res.update(replay_store(store, res["campaign"]))
        res.update(time_simulation(n, short))
    with RAW_LOG.open("a") as f:
        f.write(json.dumps(res) + "\n")
    return res


# --- the registry entry ----------------------------------------------------------------------
def _figures(r: dict, label: str) -> list[Figure]:
    prm = {"robots": r["robots"], "campaign": label, "rerun": r["rerun"]}
    co, si = r.get("coordinator", {}), r.get("sim", {})
    note = "reused from an earlier measurement of this session (raw log)" if r.get("reused") else ""
    figs = []
    if r.get("timed_out"):
        done, planned = r.get("runs_completed_store", 0), r.get("runs_planned_store", 0)
        figs.append(
            Figure(
                "runs_completed_at_timeout",
                "runs",
                [done],
                prm,
                note=f"killed after {r['wall_s']:.0f} s with {done} of {planned} runs done",
            )
        )
        figs.append(
            Figure("robots_failed_at_timeout", "robots", [r.get("robots_failed_store", 0)], prm,
                   False, note="robots the coordinator had marked failed (retries exhausted)")
        )  # fmt: skip
    elif not r.get("killed_after_runs"):
        figs += [
            Figure("wall_time", "s", [r["wall_s"]], prm, False, note=note),
            Figure("robots_calibrated", "robots", [r.get("calibrated", 0)], prm),
        ]
    if r.get("runs_done_s"):
        figs.append(
            Figure(
                "runs_wall_time",
                "s",
                [r["runs_done_s"]],
                prm,
                False,
                note="command start -> every robot calibrated (store); the rest is the "
                "results/report tail"
                + ("; the tail was skipped (killed)" if r.get("killed_after_runs") else ""),
            )
        )
    figs += [
        Figure("coordinator_peak_rss", "MB", [co.get("peak_rss_mb", 0.0)], prm, False),
        Figure("sim_peak_rss", "MB", [si.get("peak_rss_mb", 0.0)], prm, False),
    ]
    for who, s in (("coordinator", co), ("sim", si)):
        for k in ("python", "zenoh", "rerun"):
            if s.get(f"cpu_{k}_s"):
                figs.append(Figure(f"{who}_cpu_{k}", "s", [s[f"cpu_{k}_s"]], prm, False))
    for key, name in (
        ("estimate_s", "estimation_offline"),
        ("results_s", "results_offline"),
        ("store_replay_s", "store_replay"),
        ("direct_sim_s", "simulation_direct"),
    ):
        if key in r:
            figs.append(
                Figure(
                    name,
                    "s",
                    [r[key]],
                    prm,
                    False,
                    note="re-measured offline; share = this / wall_time",
                )
            )
            figs.append(Figure(name + "_share", "fraction", [r[key] / r["wall_s"]], prm, False))
    if r.get("robot_run_seconds"):
        figs.append(
            Figure(
                "robot_seconds_per_wall_second",
                "robot-s/s",
                [r["robot_run_seconds"] / r["wall_s"]],
                prm,
            )
        )
    return figs


@benchmark("campaign", "run-fleet --sim N end to end through the bus: wall time, shares, scaling")
def run(quick: bool) -> list[Figure]:
    if quick:
        r = measure(3, short=True)
        return _figures(r, "short")
    figs: list[Figure] = []
    for n in (10, 100):
        save = measure(n, short=False)
        off = measure(n, short=False, rerun="off", parts=False)
        figs += _figures(save, "default") + _figures(off, "default")
        share = (save["wall_s"] - off["wall_s"]) / save["wall_s"]
        prm = {"robots": n, "campaign": "default"}
        cpu = save["coordinator"]["cpu_s"] - off["coordinator"]["cpu_s"]
        rss = save["coordinator"]["peak_rss_mb"] - off["coordinator"]["peak_rss_mb"]
        figs += [
            Figure(
                "rerun_share",
                "fraction",
                [share],
                prm,
                False,
                note="(wall save - wall off) / wall save",
            ),
            Figure(
                "rerun_cpu_share",
                "fraction",
                [cpu / save["wall_s"]],
                prm,
                False,
                note="(coordinator CPU save - off) / wall save",
            ),
            Figure(
                "rerun_coordinator_rss",
                "MB",
                [rss],
                prm,
                False,
                note="coordinator peak RSS save - off",
            ),
        ]
    for n in (10, 100, 300, 1000):
        r = measure(n, short=True, parts=n <= 100, stop_after_runs=n >= 1000)
        figs += _figures(r, "short")
    figs += profile_figures(profile_cached(100, short=True))
    return figs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("robots", type=int)
    p.add_argument("--short", action="store_true", help="the shortened campaign")
    p.add_argument("--rerun", default="save", choices=["save", "off"])
    p.add_argument("--no-parts", action="store_true", help="skip the offline re-measurements")
    p.add_argument("--profile", action="store_true", help="py-spy both processes instead")
    p.add_argument("--keep", help="profile: keep the raw samples and outputs in this folder")
    p.add_argument("--shards", type=int, default=None, help="run-fleet --sim-shards S")
    a = p.parse_args(argv)
    if a.profile:
        print(json.dumps(profile_campaign(a.robots, a.short, keep=a.keep), indent=1))
        return 0
    res = measure(a.robots, a.short, a.rerun, not a.no_parts, shards=a.shards)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
