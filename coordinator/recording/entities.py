"""Floor and Signals content of a campaign's recording: robots, tracks, runs, time series.

Pure functions from plain numpy arrays to ``(entity path, [archetypes])`` lists and
``send_columns`` batches; :class:`~odocal.coordinator.recording.recorder.FleetRecorder` sends them.
Paths and timelines: :mod:`odocal.coordinator.recording.blueprint`.

Floor geometry: poses arrive in their track's frame; with the track's floor placement
:math:`(x_0, y_0, \\psi)` they are drawn at :math:`p_w = t + R(\\psi)\\,p_t`, heading
:math:`\theta + \\psi`. Sizes are in UI points (negative radii) so lines stay visible at any
zoom.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from odocal.coordinator.recording.blueprint import (
    RUN_TIMELINE,
    TIMELINE,
    Entities,
    robot_colour,
    robot_path,
    run_path,
    signals_path,
    track_path,
)
from odocal.schemas.params import STANDARD_COUNTS_PER_REV
from odocal.schemas.tracks import pose_track_to_world, track_to_world

SENSOR_COLOURS = ((230, 75, 60), (240, 160, 40), (120, 200, 80), (60, 170, 230), (170, 100, 230))
HEADING_MM = 45.0
_KIND_ORDER = {"circuit": 0, "linear": 1, "umbmark": 2}


def annotation_context(robots: Mapping[str, int]) -> Entities:
    """The root's annotation context: class id = robot index, label = robot id, colour =
    :func:`robot_colour` (trajectories, poses and UMBmark points use the class ids)."""
    return [("/", [rr.AnnotationContext([(i, r, robot_colour(i)) for r, i in robots.items()])])]


def robot_entities(robot: str, index: int) -> Entities:
    """Static styles for a newly seen robot (pose marker, series names and colours)."""
    sens = signals_path(robot, "sensors")
    out: Entities = [
        (
            f"{robot_path(robot)}/pose",
            [
                rr.Points2D.from_fields(class_ids=[index], radii=[-5.0], draw_order=[30.0]),
                rr.Arrows2D.from_fields(class_ids=[index], radii=[-1.5], draw_order=30.0),
            ],
        ),
        (f"{sens}/threshold", [rr.SeriesLines(colors=[(200, 200, 200)], names=["threshold"])]),
        (
            f"{sens}/edges",
            [
                rr.SeriesPoints(
                    colors=[(255, 230, 0)],
                    names=["rising edge"],
                    markers=["diamond"],
                    marker_sizes=[8.0],
                )
            ],
        ),
    ]
    for k, c in enumerate(SENSOR_COLOURS):
        out.append((f"{sens}/dn{k + 1}", [rr.SeriesLines(colors=[c], names=[f"DN{k + 1}"])]))
    for group in ("wheel_speed", "counts"):
        for side, c in (("left", (90, 160, 255)), ("right", (255, 120, 90))):
            out.append(
                (f"{signals_path(robot, group)}/{side}", [rr.SeriesLines(colors=[c], names=[side])])
            )
    return out


# ------------------------------------------------------------------------------------ tracks


def _kind_of(track: Any) -> str:
    tag = getattr(getattr(type(track), "__struct_config__", None), "tag", None)
    return str(tag or getattr(track, "kind", type(track).__name__.lower()))


def name_tracks(tracks: Mapping[str, Any] | Sequence[Any]) -> dict[str, Any]:
    """``{name: track}``; a sequence is named ``<kind>/<n>`` in order (kind = msgspec tag)."""
    if isinstance(tracks, Mapping):
        return dict(tracks)
    count: dict[str, int] = {}
    out = {}
    for tr in tracks:
        kind = _kind_of(tr)
        out[f"{kind}/{count.get(kind, 0)}"] = tr
        count[kind] = count.get(kind, 0) + 1
    return out


def layout_tracks(named: Mapping[str, Any], gap_mm: float = 250.0) -> dict[str, np.ndarray]:
    """Floor placements ``(x, y, ψ)``: kinds left to right (circuit, linear, umbmark, others),
    several tracks of one kind in a square-ish grid, bounding boxes ``gap_mm`` apart."""
    kinds: dict[str, list[str]] = {}
    for name in named:
        kinds.setdefault(name.split("/")[0], []).append(name)
    out, x = {}, 0.0
    for kind in sorted(kinds, key=lambda k: (_KIND_ORDER.get(k, 9), k)):
        names = kinds[kind]
        boxes = [named[nm].bbox() for nm in names]
        w = max(b[2] - b[0] for b in boxes) + gap_mm
        h = max(b[3] - b[1] for b in boxes) + gap_mm
        cols = math.ceil(math.sqrt(len(names)))
        for i, (nm, b) in enumerate(zip(names, boxes, strict=True)):
            r, c = divmod(i, cols)
            out[nm] = np.array([x + c * w - b[0], -r * h - b[1], 0.0])
        x += cols * w
    return out


_TRACK_STYLE = {  # key: (colour, radius (negative = UI points), draw order)
    "outline": ((170, 170, 170), -1.0, 1.0),
    "centreline": ((90, 90, 90), -0.5, 2.0),
    "ticks": ((250, 200, 60), -2.0, 3.0),
    "marks": ((110, 110, 110), -0.5, 1.5),
}


def track_entities(name: str, track: Any, placement: ArrayLike) -> Entities:
    """A track's static entities: its placement transform and its polylines."""
    x, y, psi = np.asarray(placement, float)
    path = track_path(name)
    rot = rr.RotationAxisAngle(axis=[0, 0, 1], radians=float(psi))
    out: Entities = [(path, [rr.Transform3D(translation=[x, y, 0.0], rotation_axis_angle=rot)])]
    pl = track.polylines()
    for key, (colour, radius, order) in _TRACK_STYLE.items():
        strips = [np.asarray(p, float) for p in pl.get(key, [])]
        if strips:
            arch = rr.LineStrips2D(strips, colors=[colour], radii=[radius], draw_order=order)
            out.append((f"{path}/{key}", [arch]))
    x0, _, _, y1 = track.bbox()
    label = rr.Points2D([[x0, y1 + 25.0]], radii=[0.0], labels=[name], show_labels=True)
    out.append((f"{path}/label", [label]))
    return out


# -------------------------------------------------------------------------------------- runs


@dataclass
class RunSamples:
    """One run's time series, ready to be batched with other runs of the same robot.

    ``t`` (n,) seconds; ``pose`` (n, 3) on the floor; the others as in ``log_run`` (or None).
    """

    t: np.ndarray
    run_seq: int
    pose: np.ndarray
    sensors: np.ndarray | None = None
    threshold: float | None = None
    edges: np.ndarray | None = None
    speeds: np.ndarray | None = None
    counts: np.ndarray | None = None


@dataclass
class RunPayload:
    """What one run logs: ``at_end`` entities (logged at the run's last time, timelines
    ``sim_time`` and ``run``) and its ``samples`` (see :func:`series_columns`)."""

    t_end: float
    at_end: Entities = field(default_factory=list)
    samples: RunSamples | None = None


_TICK_COLOUR = 0xFFE600FF


def _packed(rgb: tuple[int, int, int]) -> int:
    """``0xRRGGBBFF``: Rerun's packed colour (its cheapest input form)."""
    return (rgb[0] << 24) | (rgb[1] << 16) | (rgb[2] << 8) | 0xFF


def _to_floor(poses: np.ndarray, placement: ArrayLike) -> np.ndarray:
    """Track-frame poses on the floor; a translation only when ψ = 0 (the usual layout)."""
    pl = np.asarray(placement, float)
    if pl[2] == 0.0:
        return poses + np.array([pl[0], pl[1], 0.0])
    return pose_track_to_world(poses, pl)


def _as(name: str, a: ArrayLike | None, cols: int | None, n: int | None = None) -> Any:
    if a is None:
        return None
    arr = np.asarray(a, dtype=float)
    ok = arr.ndim == (1 if cols is None else 2) and (cols is None or arr.shape[1] == cols)
    if not ok or (n is not None and arr.shape[0] != n):
        want = f"({'k' if n is None else n}{'' if cols is None else f', {cols}'})"
        raise ValueError(f"log_run: {name} must have shape {want}, got {arr.shape}")
    return arr


def run_entities(
    robot: str,
    index: int,
    run_id: int | str,
    run_seq: int,
    *,
    info: Mapping[str, Any],
    t_s: ArrayLike,
    odom_xyth: ArrayLike,
    placement: ArrayLike,
    truth_xyth: ArrayLike | None = None,
    sensors: ArrayLike | None = None,
    threshold: float | None = None,
    edge_times: ArrayLike | None = None,
    ticks_xy: ArrayLike | None = None,
    wheel_speeds: ArrayLike | None = None,
    counts: ArrayLike | None = None,
) -> RunPayload | None:
    """Validate one run's arrays (see ``FleetRecorder.log_run``) and turn them into entities.

    Poses go from the track frame to the floor with ``placement``. ``None`` for an empty run.
    """
    t = _as("t_s", t_s, None)
    n = len(t)
    odom = _as("odom_xyth", odom_xyth, 3, n)
    truth, ticks = _as("truth_xyth", truth_xyth, 3), _as("ticks_xy", ticks_xy, 2)
    sens, edges = _as("sensors", sensors, 5, n), _as("edge_times", edge_times, None)
    speeds, cnt = _as("wheel_speeds", wheel_speeds, 2, n), _as("counts", counts, 2, n)
    if n == 0:
        return None
    base = run_path(robot, run_id)
    label = " ".join([f"{robot} run {run_id}", *(str(v) for v in info.values() if v), f"n={n}"])
    pose = _to_floor(odom, placement)
    samples = RunSamples(t, run_seq, pose, sens, threshold, edges, speeds, cnt)
    pay = RunPayload(float(t[-1]), samples=samples)
    odo = rr.LineStrips2D(
        [pose[:, :2]],
        class_ids=[index],
        radii=[-1.0],
        draw_order=20.0,
        labels=[label],
        show_labels=False,
    )
    pay.at_end.append((f"{base}/odometry", [odo]))
    if truth is not None and len(truth):
        pale = _packed(tuple(int(0.5 * c + 127.5) for c in robot_colour(index)))
        tw = _to_floor(truth, placement)[:, :2]
        pay.at_end.append(
            (f"{base}/truth", [rr.LineStrips2D([tw], colors=pale, radii=-0.6, draw_order=19.0)])
        )
    if ticks is not None and len(ticks):
        tick_floor = track_to_world(ticks, placement)
    elif edges is not None and len(edges):  # where odometry was at each rising edge used
        tick_floor = np.c_[np.interp(edges, t, pose[:, 0]), np.interp(edges, t, pose[:, 1])]
    else:
        tick_floor = None
    if tick_floor is not None:
        tk = rr.Points2D(tick_floor, colors=_TICK_COLOUR, radii=-4.0, draw_order=25.0)
        pay.at_end.append((f"{base}/ticks", [tk]))
    return pay


def from_telemetry(
    rows: ArrayLike,
    *,
    t0_s: float = 0.0,
    wheel_radius_mm: tuple[float, float] = (16.0, 16.0),
    counts_per_rev: float = STANDARD_COUNTS_PER_REV,
) -> dict[str, np.ndarray]:
    r"""``log_run`` arrays from Telemetry fields, one row per message:
    ``[t_ms, counts_left, counts_right, x_um, y_um, theta_urad, s1, s2, s3, s4, s5]``.

    Returns ``t_s`` (:math:`t_0 + t_{ms}/1000`), ``odom_xyth`` (mm, mm, rad), ``sensors``,
    ``counts`` and ``wheel_speeds``
    :math:`v_i = 2\pi R_i\,\dot e_i / C` (mm/s, central differences of the counts).
    """
    a = np.asarray(rows, dtype=float).reshape(-1, 11)
    t = t0_s + a[:, 0] / 1000.0
    counts = a[:, 1:3]
    rate = np.gradient(counts, t, axis=0) if len(a) > 1 else np.zeros_like(counts)
    scale = 2.0 * np.pi * np.asarray(wheel_radius_mm, float) / counts_per_rev
    odom = np.c_[a[:, 3:5] / 1000.0, a[:, 5] / 1e6]
    return {
        "t_s": t,
        "odom_xyth": odom,
        "sensors": a[:, 6:11].copy(),
        "counts": counts.copy(),
        "wheel_speeds": rate * scale,
    }


GAP_S = 1e-6  # a NaN this long after a run's last sample: the plot does not join runs
Columns = list[tuple[str, list, Any]]


def _gapped(runs: Sequence[RunSamples], get) -> tuple[np.ndarray, np.ndarray] | None:
    """Times and values of the runs that have ``get(run)``, each run followed by a NaN row."""
    ts, vs = [], []
    for r in runs:
        v = get(r)
        if v is None:
            continue
        v = np.asarray(v, float).reshape(len(v), -1)
        tt = r.t if len(v) == len(r.t) else np.array([r.t[0], r.t[-1]])
        ts += [tt, [tt[-1] + GAP_S]]
        vs += [v, np.full((1, v.shape[1]), np.nan)]
    return (np.concatenate(ts), np.vstack(vs)) if ts else None


def series_columns(robot: str, runs: Sequence[RunSamples], pose_every: int = 1) -> Columns:
    """``(path, indexes, columns)`` for ``send_columns``: the pose and every series of
    ``runs`` (one robot's, any number), one call per entity.

    Series are on ``sim_time`` only; the pose also on ``run``. Every run of a series ends
    with a NaN row, drawn as a gap.
    """
    if not runs:
        return []
    k = max(1, int(pose_every))
    t = np.concatenate([r.t[::k] for r in runs])
    seq = np.concatenate([np.full(len(r.t[::k]), r.run_seq, np.int64) for r in runs])
    pw = np.vstack([r.pose[::k] for r in runs])
    head = HEADING_MM * np.c_[np.cos(pw[:, 2]), np.sin(pw[:, 2])]
    times = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(RUN_TIMELINE, sequence=seq)]
    pose = [
        *rr.Points2D.columns(positions=pw[:, :2]),
        *rr.Arrows2D.columns(origins=pw[:, :2], vectors=head),
    ]
    out: Columns = [(f"{robot_path(robot)}/pose", times, pose)]
    sp = signals_path(robot, "sensors")
    groups = [
        ([f"{sp}/dn{j + 1}" for j in range(5)], lambda r: r.sensors),
        ([f"{sp}/threshold"], lambda r: None if r.threshold is None else [r.threshold] * 2),
        (
            [f"{signals_path(robot, 'wheel_speed')}/{s}" for s in ("left", "right")],
            lambda r: r.speeds,
        ),
        ([f"{signals_path(robot, 'counts')}/{s}" for s in ("left", "right")], lambda r: r.counts),
    ]
    for paths, get in groups:
        got = _gapped(runs, get)
        if got is not None:
            tc = [rr.TimeColumn(TIMELINE, duration=got[0])]
            for j, path in enumerate(paths):
                out.append((path, tc, rr.Scalars.columns(scalars=got[1][:, j])))
    ev = [(r.edges, 0.0 if r.threshold is None else r.threshold) for r in runs]
    ev = [(e, lv) for e, lv in ev if e is not None and len(e)]
    if ev:
        te = np.concatenate([e for e, _ in ev])
        level = np.concatenate([np.full(len(e), lv) for e, lv in ev])
        out.append(
            (
                f"{sp}/edges",
                [rr.TimeColumn(TIMELINE, duration=te)],
                rr.Scalars.columns(scalars=level),
            )
        )
    return out
