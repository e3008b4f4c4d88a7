r"""One run as the recording draws it: its floor entity and its time series, thinned.

Pure functions from a run's arrays to what :class:`~odocal.coordinator.recording.recorder.
FleetRecorder` sends: :func:`run_entities` turns one run into its floor entity (logged at the
run's end) and its :class:`RunSamples`; :func:`series_columns` turns the samples of any number
of one robot's runs into one ``send_columns`` call per entity. What is kept of each series is
:mod:`.decimate`'s (``Decimation``; every sample with ``FULL_RATE``).

Floor: one entity per run, ``fleet/<robot>/runs/<run_id>``, holding (in simulation) the true
trajectory and the odometry as the two strips of one ``LineStrips2D`` (the odometry drawn
last, over the truth; radius and draw order are the Floor view's defaults,
:data:`~odocal.coordinator.recording.blueprint.FLOOR_DEFAULTS`) and the tick crossings as
``Points2D`` of the annotation class :data:`TICK_CLASS`: one chunk per run instead of three.
Each chunk costs about 2 kB of the file whatever it holds, and each component of it another
650 bytes (at 5,000 runs the three entities of six components each were 74 MB of the 500).
Poses arrive in their track's frame and are drawn at :math:`p_w = t + R(\psi)\,p_t` with the
track's floor placement :math:`(x_0, y_0, \psi)`.

Signals: one entity per group (``signals/sensors`` DN1..DN5, ``signals/wheel_speed`` and
``signals/counts`` left/right), several scalars per row, so a row's time and row id are stored
once for all its series; every run of a series ends with a NaN row, drawn as a gap.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from odocal.coordinator.recording.blueprint import (
    RUN_TIMELINE,
    TICK_RISE,
    TIMELINE,
    Entities,
    robot_colour,
    robot_path,
    run_path,
    signals_path,
)
from odocal.coordinator.recording.decimate import (
    DEFAULT,
    Decimation,
    series_rows,
    simplify_paths,
)
from odocal.schemas.tracks import pose_track_to_world, track_to_world

HEADING_MM = 45.0
#: Annotation class of the tick crossings (robots are 0..N-1): yellow, labelled "tick".
TICK_CLASS = 65535
TICK_COLOUR = (255, 230, 0)
GAP_S = 1e-6  # a NaN this long after a run's last sample: the plot does not join runs
#: Series groups: entity under ``signals/``, and the names of its scalars.
GROUPS = {
    "sensors": ("DN1", "DN2", "DN3", "DN4", "DN5"),
    "wheel_speed": ("left", "right"),
    "counts": ("left", "right"),
}
Columns = list[tuple[str, list, Any]]


@dataclass
class RunSamples:
    """One run's time series as kept, ready to be batched with the robot's other runs.

    ``pose_t``/``pose`` the current-pose marker (floor frame); ``series`` group → (times,
    values (m, k)); ``span`` the run's first and last sample time; ``n`` its samples before
    thinning.
    """

    run_seq: int
    n: int
    span: tuple[float, float]
    pose_t: np.ndarray
    pose: np.ndarray
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    threshold: float | None = None
    edges: np.ndarray | None = None
    rearm: float | None = None


@dataclass
class RunPayload:
    """What one run logs: ``at_end`` entities (logged at the run's last time, timelines
    ``sim_time`` and ``run``) and its ``samples`` (see :func:`series_columns`)."""

    t_end: float
    at_end: Entities = field(default_factory=list)
    samples: RunSamples | None = None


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


def _samples(
    t: np.ndarray,
    run_seq: int,
    pose: np.ndarray,
    arrays: Mapping[str, np.ndarray | None],
    threshold: float | None,
    edges: np.ndarray | None,
    dec: Decimation,
    rearm: float | None = None,
) -> RunSamples:
    """What the run's series keep (:mod:`.decimate`)."""
    span = (float(t[0]), float(t[-1]))
    out = RunSamples(run_seq, len(t), span, t, pose, {}, threshold, edges, rearm)
    k = series_rows(t, dec.pose_every)
    out.pose_t, out.pose = t[k], pose[k]
    sens = arrays.get("sensors")
    if sens is not None:
        level = TICK_RISE if threshold is None else threshold
        hot = (sens[:, 0] >= level) | (sens[:, 4] >= level)
        k = series_rows(t, dec.sensor_stride, events_s=edges, window_s=dec.edge_window_s, hot=hot)
        out.series["sensors"] = (t[k], sens[k])
    k = series_rows(t, dec.wheel_stride)
    for group in ("wheel_speed", "counts"):
        values = arrays.get(group)
        if values is not None:
            out.series[group] = (t[k], values[k])
    return out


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
    rearm: float | None = None,
    edge_times: ArrayLike | None = None,
    ticks_xy: ArrayLike | None = None,
    wheel_speeds: ArrayLike | None = None,
    counts: ArrayLike | None = None,
    decimation: Decimation = DEFAULT,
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
    label = " ".join([f"{robot} run {run_id}", *(str(v) for v in info.values() if v), f"n={n}"])
    pose = _to_floor(odom, placement)
    arrays = {"sensors": sens, "wheel_speed": speeds, "counts": cnt}
    samples = _samples(t, run_seq, pose, arrays, threshold, edges, decimation, rearm)
    strips, colours, labels = [], [], []
    if truth is not None and len(truth):  # first: the odometry is drawn over it
        strips.append(_to_floor(truth, placement)[:, :2])
        colours.append(_packed(tuple(int(0.5 * c + 127.5) for c in robot_colour(index))))
        labels.append(f"{label} (truth)")
    strips.append(pose[:, :2])
    colours.append(_packed(robot_colour(index)))
    labels.append(label)
    kept = simplify_paths(strips, decimation.path_tol_mm)
    strips = [s[k] for s, k in zip(strips, kept, strict=True)]
    arch: list[Any] = [rr.LineStrips2D(strips, colors=colours, labels=labels)]
    if ticks is not None and len(ticks):
        tick_floor = track_to_world(ticks, placement)
    elif edges is not None and len(edges):  # where odometry was at each rising edge used
        tick_floor = np.c_[np.interp(edges, t, pose[:, 0]), np.interp(edges, t, pose[:, 1])]
    else:
        tick_floor = None
    if tick_floor is not None:
        arch.append(rr.Points2D(tick_floor, class_ids=TICK_CLASS))
    pay = RunPayload(float(t[-1]), samples=samples)
    pay.at_end.append((run_path(robot, run_id), arch))
    return pay


def _gapped(parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Times and values of several runs' parts, each followed by a NaN row."""
    ts, vs = [], []
    for tt, v in parts:
        v = np.asarray(v, float).reshape(len(tt), -1)
        ts += [tt, [tt[-1] + GAP_S]]
        vs += [v, np.full((1, v.shape[1]), np.nan)]
    return np.concatenate(ts), np.vstack(vs)


def _scalars(values: np.ndarray) -> Any:
    """``Scalars`` columns with one row per row of ``values`` (several scalars per row)."""
    rows, k = values.shape
    col = rr.Scalars.columns(scalars=values.ravel())
    return col if k == 1 else col.partition([k] * rows)


def series_columns(robot: str, runs: Sequence[RunSamples]) -> Columns:
    """``(path, indexes, columns)`` for ``send_columns``: the pose and every series of
    ``runs`` (one robot's, any number), one call per entity.

    Series are on ``sim_time`` only; the pose also on ``run``.
    """
    if not runs:
        return []
    t = np.concatenate([r.pose_t for r in runs])
    seq = np.concatenate([np.full(len(r.pose_t), r.run_seq, np.int64) for r in runs])
    pw = np.vstack([r.pose for r in runs])
    head = HEADING_MM * np.c_[np.cos(pw[:, 2]), np.sin(pw[:, 2])]
    times = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(RUN_TIMELINE, sequence=seq)]
    pose = [
        *rr.Points2D.columns(positions=pw[:, :2]),
        *rr.Arrows2D.columns(origins=pw[:, :2], vectors=head),
    ]
    out: Columns = [(f"{robot_path(robot)}/pose", times, pose)]
    for group in GROUPS:
        parts = [r.series[group] for r in runs if group in r.series and len(r.series[group][0])]
        if parts:
            tt, vv = _gapped(parts)
            out.append((signals_path(robot, group), [rr.TimeColumn(TIMELINE, duration=tt)],
                        _scalars(vv)))  # fmt: skip
    sp = signals_path(robot, "sensors")
    levels = [
        (np.array(r.span), [[r.threshold, np.nan if r.rearm is None else r.rearm]] * 2)
        for r in runs
        if r.threshold is not None
    ]
    if levels:
        tt, vv = _gapped(levels)
        out.append((f"{sp}/threshold", [rr.TimeColumn(TIMELINE, duration=tt)], _scalars(vv)))
    ev = [(r.edges, 0.0 if r.threshold is None else r.threshold) for r in runs]
    ev = [(e, lv) for e, lv in ev if e is not None and len(e)]
    if ev:
        te = np.concatenate([e for e, _ in ev])
        level = np.concatenate([np.full(len(e), lv) for e, lv in ev])
        out.append(
            (f"{sp}/edges", [rr.TimeColumn(TIMELINE, duration=te)], _scalars(level[:, None]))
        )
    return out
