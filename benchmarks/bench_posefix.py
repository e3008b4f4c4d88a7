r"""The pose fix's accuracy on the simulator's line-sensor model (issue 16, item 6's first half).

Each draw places a robot at a start pose drawn uniformly over the range the pose target serves
(target frame: x, y ∈ [−200, 200] mm, θ ∈ [−15°, 15°]), with true wheel radii drawn from the
simulator's tolerance (N(16.25, 0.06²) mm each) while the robot's odometry uses the datasheet's
16 mm (a baseline robot: 1.6 % scale error), and drives it at a constant speed v along a true
path across the default :class:`~odocal.schemas.station.PoseTarget`: straight (``straight``),
or with the curvature a robot holding its *odometric* heading gets from its radius mismatch
(``heading_hold``, :math:`\kappa = (R_r - R_l)/(\bar R\,2L)`, L = 42.87 mm).

Every 10 ms control period the simulator's :class:`~odocal.simswarm.sensors.LineSensors` reads
the target's ink (default scenario: ``[sensors]`` geometry, footprint 3 mm, reading noise 15,
per-run ambient sd 40 and per-sensor 10, gain 940 ± 3 %), the firmware's rising-edge rule
(:class:`~odocal.simswarm.detection.EdgeDetector`, rise 500, re-arm 400) finds the edges, and
the encoder counts are the floor of the wheels' true positions (358.33 counts/rev, random
phase). The crossings go to :func:`~odocal.coordinator.estimation.pose_fix.fix_pose` with the
noise model :meth:`CrossingNoise.from_sensor_model` of that scenario, and the fix is compared
with the true axle pose at the reference sample.

Figures per (path, speed): ``position_rms_mm`` (target ≤ 1.0), ``heading_rms_deg`` (≤ 0.3),
``coverage95`` (fraction of draws whose truth lies in the fix's 95 % region, χ²₃ ≤ 7.81),
``position_worst_mm``, ``heading_worst_deg``, ``stated_position_sd_mm`` (median),
``failures`` (draws the fix rejected).
"""

from __future__ import annotations

import math

import numpy as np

from benchmarks import Figure, benchmark
from odocal.coordinator.estimation.pose_fix import CrossingNoise, PoseFixError, fix_pose
from odocal.schemas.params import STANDARD_COUNTS_PER_REV, datasheet
from odocal.schemas.scenario_tables import Noise, Sensors
from odocal.schemas.station import PoseTarget, sensor_crossings, sensor_offsets
from odocal.simswarm.detection import EdgeDetector
from odocal.simswarm.sensors import LineSensors, SensorGeometry, SensorResponse

PERIOD_MS = 10.0
TRUE_L_MM = 42.87
SPEEDS = (30.0, 70.0)


def sensor_model(target: PoseTarget) -> tuple[LineSensors, Sensors]:
    """The default scenario's sensors over the target's ink (target frame, track 0)."""
    table, noise = Sensors(), Noise()
    geometry = SensorGeometry(
        forward_mm=(table.forward_offset_mm,) * 5,
        lateral_mm=tuple(table.spacing_mm),
        footprint_radius_mm=(table.footprint_radius_mm,) * 5,
    )
    response = SensorResponse(ambient_sd_run=noise.ambient_offset_sd, noise_sd=noise.sensor_noise)
    return LineSensors([target], geometry, response), table


def drive(
    target: PoseTarget,
    sensors: LineSensors,
    offsets: np.ndarray,
    start: np.ndarray,
    radii: np.ndarray,
    curvature: float,
    speed: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """One crossing of the target: ``(crossings (N, 4), true pose at the reference sample)``."""
    travel, _ = sensor_crossings(target, start, offsets)
    step = speed * PERIOD_MS * 1e-3
    s = rng.uniform(0.0, step) + step * np.arange(int((travel.max() + 40.0) / step))
    th = start[2] + curvature * s
    if abs(curvature) > 1e-12:
        x = start[0] + (np.sin(th) - np.sin(start[2])) / curvature
        y = start[1] - (np.cos(th) - np.cos(start[2])) / curvature
    else:
        x, y = start[0] + s * np.cos(th), start[1] + s * np.sin(th)
    poses = np.c_[x, y, th]
    lighting = sensors.draw_lighting(rng, 1)
    readings = sensors.read(poses, 0, lighting, rng)
    wheel = s[:, None] * (1.0 + curvature * TRUE_L_MM * np.array([-1.0, 1.0]))
    counts = np.floor(rng.uniform(0, 1, 2) + wheel * STANDARD_COUNTS_PER_REV / (2 * np.pi * radii))
    det = EdgeDetector(1, 5, rise=500.0, fall=400.0)
    seen = np.zeros(5, int)
    rows, first = [], None
    for m in range(len(s)):
        for j in np.flatnonzero(det.update(readings[m][None])[0]):
            rows.append((seen[j], j, counts[m, 0], counts[m, 1]))
            seen[j] += 1
            first = m if first is None else first
    return np.array(rows, float), poses[first if first is not None else 0]


def trial(
    n: int, path: str, speed: float, rng: np.random.Generator
) -> dict[str, list[float] | int]:
    """``n`` draws of one (path, speed); errors, Mahalanobis distances and stated sds."""
    target = PoseTarget()
    sensors, table = sensor_model(target)
    offsets = sensor_offsets(table)
    noise = CrossingNoise.from_sensor_model(
        speed_mm_s=speed, period_ms=PERIOD_MS, radius_mm=table.footprint_radius_mm
    )
    params = datasheet()
    out: dict[str, list[float] | int] = {"pos": [], "head": [], "d2": [], "sd": [], "failures": 0}
    for _ in range(n):
        start = np.array(
            [rng.uniform(-200, 200), rng.uniform(-200, 200), math.radians(rng.uniform(-15, 15))]
        )
        radii = 16.25 + 0.06 * rng.standard_normal(2)
        kappa = 0.0
        if path == "heading_hold":
            kappa = (radii[1] - radii[0]) / (radii.mean() * 2 * TRUE_L_MM)
        rows, truth = drive(target, sensors, offsets, start, radii, kappa, speed, rng)
        try:
            fix = fix_pose(rows, target, params, offsets, noise)
        except PoseFixError:
            out["failures"] += 1  # type: ignore[operator]
            continue
        e = fix.pose - truth
        out["pos"].append(float(math.hypot(e[0], e[1])))  # type: ignore[union-attr]
        out["head"].append(float(abs(e[2])))  # type: ignore[union-attr]
        out["d2"].append(fix.mahalanobis2(truth))  # type: ignore[union-attr]
        out["sd"].append(fix.position_sd_mm())  # type: ignore[union-attr]
    return out


@benchmark("posefix", "pose fix from the target's crossings: error against truth, coverage")
def run(quick: bool) -> list[Figure]:
    rng = np.random.default_rng(16)
    n = 25 if quick else 400
    figures = []
    for path in ("straight", "heading_hold"):
        for speed in SPEEDS:
            r = trial(n, path, speed, rng)
            pos, head = np.array(r["pos"]), np.degrees(np.array(r["head"]))
            params = {"path": path, "speed_mm_s": speed, "draws": n, "period_ms": PERIOD_MS}
            low = {"higher_is_better": False}
            figures += [
                Figure("position_rms_mm", "mm", [float(np.sqrt(np.mean(pos**2)))], params, **low),
                Figure("heading_rms_deg", "deg", [float(np.sqrt(np.mean(head**2)))], params, **low),
                Figure(
                    "coverage95", "fraction", [float(np.mean(np.array(r["d2"]) <= 7.815))], params
                ),  # fmt: skip
                Figure("position_worst_mm", "mm", [float(pos.max())], params, **low),
                Figure("heading_worst_deg", "deg", [float(head.max())], params, **low),
                Figure("stated_position_sd_mm", "mm", [float(np.median(r["sd"]))], params, **low),
                Figure("failures", "draws", [float(r["failures"])], params, **low),  # type: ignore[arg-type]
            ]
    return figures


# ---------------------------------------------------------------- the UMBmark error from it


def line_target_trial(n: int, laps: int, seed: int) -> dict[str, list]:
    """``n`` simulated robots, one ``umbmark_target`` run each (ccw and cw alternating): the
    line-target ε against the truth (:mod:`benchmarks.target_runs`), per truth definition."""
    from benchmarks import target_runs
    from odocal.coordinator.estimation.line_target import LineTargetError, line_target_measurement

    fl = target_runs.fleet(n, seed)
    runs = target_runs.target_runs(fl, [i % 2 for i in range(n)], laps=laps, run_id=1)
    out: dict[str, list] = {"relative": [], "absolute": [], "sd": [], "stop": [], "failed": []}
    for r in runs:
        if r is None:
            out["failed"].append("aborted")
            continue
        try:
            m = line_target_measurement(r.result)
        except LineTargetError as exc:
            out["failed"].append(exc.fix_kind or exc.kind)
            continue
        got = np.array([m.x_mm, m.y_mm, m.theta_deg])
        for key, t in (("relative", r.relative_error), ("absolute", r.true_error)):
            e = got - np.array([t[0], t[1], math.degrees(t[2])])
            out[key].append((e, float(e @ np.linalg.solve(m.cov, e))))
        out["sd"].append(np.sqrt(np.diag(m.cov)))
        out["stop"].append(math.degrees(r.true_error[2] - r.relative_error[2]))
    return out


@benchmark("linetarget", "UMBmark error ε from the pose target's two fixes against the truth")
def run_line_target(quick: bool) -> list[Figure]:
    """Figures per laps and truth (``relative``: Borenstein's x_abs − x_calc, what the
    measurement estimates; ``absolute``: the simulator's x_abs): position / x / y / heading
    RMS, worst, 95 % coverage (χ²₃ ≤ 7.81), the stated sd (median), the odometry's stop error
    at the search start (RMS heading) and the runs that gave no measurement."""
    low = {"higher_is_better": False}
    figures = []
    for laps, n in ((1, 20), (2, 10)) if quick else ((1, 200), (2, 100)):
        r = line_target_trial(n, laps, seed=12)
        for key in ("relative", "absolute"):
            e = np.array([x[0] for x in r[key]])
            d2 = np.array([x[1] for x in r[key]])
            p = {"laps": laps, "robots": n, "truth": key}
            pos = np.hypot(e[:, 0], e[:, 1])
            figures += [
                Figure("position_rms_mm", "mm", [float(np.sqrt(np.mean(pos**2)))], p, **low),
                Figure("x_rms_mm", "mm", [float(np.sqrt(np.mean(e[:, 0] ** 2)))], p, **low),
                Figure("y_rms_mm", "mm", [float(np.sqrt(np.mean(e[:, 1] ** 2)))], p, **low),
                Figure("heading_rms_deg", "deg", [float(np.sqrt(np.mean(e[:, 2] ** 2)))], p, **low),
                Figure("position_worst_mm", "mm", [float(pos.max())], p, **low),
                Figure("heading_worst_deg", "deg", [float(np.abs(e[:, 2]).max())], p, **low),
                Figure("coverage95", "fraction", [float(np.mean(d2 <= 7.815))], p),
            ]
        p = {"laps": laps, "robots": n}
        sd = np.median(np.array(r["sd"]), axis=0)
        stop = float(np.sqrt(np.mean(np.square(r["stop"]))))
        figures += [
            Figure("stated_sd_x_mm", "mm", [float(sd[0])], p, **low),
            Figure("stated_sd_y_mm", "mm", [float(sd[1])], p, **low),
            Figure("stated_sd_theta_deg", "deg", [float(sd[2])], p, **low),
            Figure("stop_heading_rms_deg", "deg", [stop], p, **low),
            Figure(
                "no_measurement",
                "runs",
                [float(len(r["failed"]))],
                p,
                **low,
                note=", ".join(sorted(set(r["failed"]))),
            ),  # fmt: skip
        ]
    return figures
