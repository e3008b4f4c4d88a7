"""Cost of logging a fleet campaign to Rerun (``--rerun save``).

100 robots x 50 runs (the seed protocol: baseline 10 linear + 5 + 5 UMBmark, 10 circuits, the
baseline again after calibration); each sample a pose, 5 line-sensor readings, 2 wheel speeds
and 2 encoder counts; per run a true trajectory of twice as many poses, the tick points; then
the tracks and the results. Two profiles:

``default``  samples per run as the default scenario makes them: telemetry every 100 ms at
             70 mm/s (turns 40 mm/s), i.e. path length / speed / 0.1 s per procedure.
``stress``   1,500 samples per run for every procedure.

``--quick``: 5 robots x 6 runs x 300 samples. Registered as ``rerun`` in the benchmark harness
(``python -m benchmarks --only rerun``); ``python -m benchmarks.bench_rerun [--quick]`` prints
the raw per-campaign dicts.

The arrays are made before the clock starts (one template per procedure, shifted in time); the
timed part is ``log_tracks`` + every ``log_run`` + ``log_results`` + ``close()`` (which waits for
the file, footer included). ``cpu_seconds`` is the process's CPU time over the same span (all
threads, Rerun's encoder and writer included): a steadier figure than wall time on a shared
machine. ``python -m benchmarks.bench_rerun [--quick]`` prints JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import Figure, benchmark
from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.sinks import SinkSpec
from odocal.schemas.scenario import Motion
from odocal.schemas.tracks import Circuit, LinearStrip, UMBmarkSquare

PROTOCOL = ["linear"] * 10 + ["umbmark"] * 10 + ["circuit"] * 10 + ["linear"] * 10
PROTOCOL += ["umbmark"] * 10


def default_samples(track, motion: Motion | None = None, half_wheelbase_mm: float = 42.7) -> int:
    """Telemetry samples of one run in the default scenario: (path + lead-in and run-out) /
    speed, plus on-the-spot turns (UMBmark: 4 per lap), over the telemetry period."""
    motion = motion or Motion()
    kind = type(track).__struct_config__.tag
    if kind == "umbmark":
        turns = 4 * motion.umbmark_laps * half_wheelbase_mm * np.pi / 2 / motion.turn_speed_mm_s
        secs = motion.umbmark_laps * track.path_length_mm() / motion.speed_mm_s + turns
    else:
        secs = (track.path_length_mm() + 2 * track.start_offset_mm) / motion.speed_mm_s
    return int(round(secs * 1000 / motion.telemetry_period_ms))


def _template(track, n: int, rng: np.random.Generator) -> dict:
    line = track.centreline()[0]
    seg = np.r_[0.0, np.cumsum(np.hypot(*np.diff(line, axis=0).T))]
    s = np.linspace(0.0, seg[-1], 2 * n)
    xy = np.c_[np.interp(s, seg, line[:, 0]), np.interp(s, seg, line[:, 1])]
    d = np.gradient(xy, axis=0)
    truth = np.c_[xy, np.unwrap(np.arctan2(d[:, 1], d[:, 0]))]
    speeds = rng.normal(200.0, 3.0, (n, 2))
    return {
        "odom_xyth": truth[::2] + rng.normal(0, [0.5, 0.5, 0.005], (n, 3)),
        "truth_xyth": truth,
        "sensors": rng.uniform(0, 1000, (n, 5)),
        "wheel_speeds": speeds,
        "counts": np.cumsum(np.round(speeds * 0.1 / 0.28), axis=0),
        "ticks_xy": track.ticks("ccw").centre,
        "dt": 0.1,
    }


def _results(robots: list[str], rng: np.random.Generator) -> dict:
    est = {"value": 16.2, "se": 0.01, "ci95": [16.18, 16.22]}
    params = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")

    def umb(s: float) -> dict:
        return {"cw": rng.normal(s, 2, (5, 3)).tolist(), "ccw": rng.normal(-s, 2, (5, 3)).tolist()}

    return {
        "campaign": "bench",
        "robots": {
            r: {
                "status": "calibrated",
                "estimates": {"joint": dict.fromkeys(params, est)},
                "phases": {
                    "baseline": {
                        "linear_error_mm": rng.normal(-7, 1, 10).tolist(),
                        "umbmark": umb(30),
                    },
                    "calibrated": {
                        "linear_error_mm": rng.normal(0, 1, 10).tolist(),
                        "umbmark": umb(3),
                    },
                },
            }
            for r in robots
        },
        "fleet": {"median": {}, "outliers": []},
    }


def campaign(profile: str, out_dir: str | Path | None = None) -> dict:
    """Log one synthetic campaign with ``save``; return seconds, samples/s and file size."""
    quick = profile == "quick"
    n_robots = 5 if quick else 100
    protocol = PROTOCOL[::8][:6] if quick else PROTOCOL
    rng = np.random.default_rng(0)
    tracks = {"circuit": Circuit(), "linear": LinearStrip(), "umbmark": UMBmarkSquare()}
    sizes = {k: default_samples(tr) for k, tr in tracks.items()}
    if profile != "default":
        sizes = dict.fromkeys(tracks, 300 if quick else 1500)
    tmpl = {k: _template(tr, sizes[k], rng) for k, tr in tracks.items()}
    robots = [f"R{i:03d}" for i in range(n_robots)]
    results = _results(robots, rng)
    with tempfile.TemporaryDirectory(prefix="bench-rerun-") as tmp:
        path = Path(out_dir or tmp) / "fleet.rrd"
        t0, c0 = time.perf_counter(), time.process_time()
        rec = FleetRecorder("bench", SinkSpec("save", path=path), robots=robots[:6])
        rec.log_tracks(list(tracks.values()))
        run_id, samples = 0, 0
        for k, proc in enumerate(protocol):
            for robot in robots:
                tp = tmpl[proc]
                t = np.arange(sizes[proc]) * 0.1 + k * 200.0
                rec.log_run(
                    robot, run_id, phase="baseline", procedure=proc, direction="ccw", t_s=t,
                    odom_xyth=tp["odom_xyth"], truth_xyth=tp["truth_xyth"],
                    sensors=tp["sensors"], threshold=500.0, edge_times=t[[10, -10]],
                    ticks_xy=tp["ticks_xy"], wheel_speeds=tp["wheel_speeds"], counts=tp["counts"],
                )  # fmt: skip
                run_id, samples = run_id + 1, samples + sizes[proc]
        t_runs = time.perf_counter() - t0
        rec.log_results(results)
        rec.close()
        total, cpu = time.perf_counter() - t0, time.process_time() - c0
        size = path.stat().st_size
    return {
        "profile": profile,
        "robots": n_robots,
        "runs_per_robot": len(protocol),
        "samples_per_run": sizes,
        "samples": samples,
        "seconds_total": round(total, 3),
        "seconds_log_calls": round(t_runs, 3),
        "seconds_close_flush": round(total - t_runs, 3),
        "cpu_seconds": round(cpu, 3),
        "samples_per_s": round(samples / total),
        "ms_per_run": round(1000 * total / (n_robots * len(protocol)), 3),
        "rrd_mb": round(size / 1e6, 1),
    }


@benchmark("rerun", "Rerun logging (save): a 100-robot default campaign's trajectories and series")
def run(quick: bool) -> list[Figure]:
    """Registry entry: ``quick`` one small campaign; else the default profile 3 times and the
    stress profile once. Figures: wall and CPU seconds per campaign, samples/s, MB written."""
    plan = [("quick", 1)] if quick else [("default", 3), ("stress", 1)]
    figures = []
    for profile, repeats in plan:
        res = [campaign(profile) for _ in range(repeats)]
        params = {k: res[0][k] for k in ("profile", "robots", "runs_per_robot", "samples")}
        params["samples_per_run"] = res[0]["samples_per_run"]
        figures += [
            Figure("wall_seconds", "s", [r["seconds_total"] for r in res], params, False),
            Figure("cpu_seconds", "s", [r["cpu_seconds"] for r in res], params, False),
            Figure("samples_per_second", "samples/s", [r["samples_per_s"] for r in res], params),
            Figure("ms_per_run", "ms", [r["ms_per_run"] for r in res], params, False),
            Figure("rrd_size", "MB", [r["rrd_mb"] for r in res], params, False),
        ]
    return figures


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out-dir", help="keep fleet.rrd here (default: a temporary directory)")
    a = p.parse_args(argv)
    profiles = ["quick"] if a.quick else ["default", "stress"]
    print(json.dumps([campaign(pr, a.out_dir) for pr in profiles], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
