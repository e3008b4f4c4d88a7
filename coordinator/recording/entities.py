"""Floor and Signals content of a campaign's recording: robots, their styles, the tracks.

Pure functions from plain numpy arrays to ``(entity path, [archetypes])`` lists;
:class:`~odocal.coordinator.recording.recorder.FleetRecorder` sends them. A run's own entities
and series: :mod:`.run_entities`. Paths and timelines: :mod:`.blueprint`.

Floor geometry: poses arrive in their track's frame; with the track's floor placement
:math:`(x_0, y_0, \\psi)` they are drawn at :math:`p_w = t + R(\\psi)\\,p_t`, heading
:math:`\theta + \\psi`. Sizes are in UI points (negative radii) so lines stay visible at any
zoom.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from odocal.coordinator.recording.blueprint import (
    TICK_FALL,
    TICK_RISE,
    Entities,
    Extent,
    robot_colour,
    robot_path,
    signals_path,
    track_path,
)
from odocal.coordinator.recording.run_entities import GROUPS, TICK_CLASS, TICK_COLOUR
from odocal.schemas.params import STANDARD_COUNTS_PER_REV

SENSOR_COLOURS = ((230, 75, 60), (240, 160, 40), (120, 200, 80), (60, 170, 230), (170, 100, 230))
SIDE_COLOURS = ((90, 160, 255), (255, 120, 90))  # left, right
_KIND_ORDER = {"circuit": 0, "linear": 1, "umbmark": 2}


def annotation_context(robots: Mapping[str, int]) -> Entities:
    """The root's annotation context: class id = robot index, label = robot id, colour =
    :func:`robot_colour` (poses and UMBmark points use the class ids); the tick crossings are
    class :data:`~.run_entities.TICK_CLASS`."""
    classes = [(i, r, robot_colour(i)) for r, i in robots.items()]
    return [("/", [rr.AnnotationContext([*classes, (TICK_CLASS, "tick", TICK_COLOUR)])])]


def robot_entities(robot: str, index: int) -> Entities:
    """Static styles for a newly seen robot (pose marker, series names and colours)."""
    sens = signals_path(robot, "sensors")
    out: Entities = [
        (
            f"{robot_path(robot)}/pose",
            [
                rr.Points2D.from_fields(
                    class_ids=[index], radii=[-5.0], draw_order=[30.0], show_labels=False
                ),
                rr.Arrows2D.from_fields(
                    class_ids=[index], radii=[-1.5], draw_order=30.0, show_labels=False
                ),
            ],
        ),
        (
            f"{sens}/threshold",
            [
                rr.SeriesLines(
                    colors=[(90, 90, 90), (170, 170, 170)],
                    names=[f"tick at ≥ {TICK_RISE:.0f}", f"re-armed at ≤ {TICK_FALL:.0f}"],
                )
            ],
        ),
        (
            f"{sens}/edges",
            [
                rr.SeriesPoints(
                    colors=[TICK_COLOUR],
                    names=["tick (rising edge used)"],
                    markers=["diamond"],
                    marker_sizes=[8.0],
                )
            ],
        ),
        (sens, [rr.SeriesLines(colors=list(SENSOR_COLOURS), names=list(GROUPS["sensors"]))]),
    ]
    for group in ("wheel_speed", "counts"):
        lines = rr.SeriesLines(colors=list(SIDE_COLOURS), names=list(GROUPS[group]))
        out.append((signals_path(robot, group), [lines]))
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
    label = rr.Points2D(
        [[x0, y1 + 25.0]], colors=[(150, 150, 150)], radii=[0.0], labels=[name], show_labels=True
    )
    out.append((f"{path}/label", [label]))
    return out


def floor_extent(named: Mapping[str, Any], layout: Mapping[str, ArrayLike]) -> Extent:
    """``(x_min, y_min, x_max, y_max)`` (floor mm, y up) of the tracks at their placements,
    with their labels (25 mm above each track's box)."""
    corners = []
    for name, track in named.items():
        x, y, psi = np.asarray(layout[name], float)
        b0, b1, b2, b3 = track.bbox()
        box = np.array([[b0, b1], [b2, b1], [b2, b3 + 60.0], [b0, b3 + 60.0]])
        c, s = math.cos(psi), math.sin(psi)
        corners.append(box @ np.array([[c, s], [-s, c]]) + [x, y])
    if not corners:
        return (-500.0, -500.0, 500.0, 500.0)
    pts = np.vstack(corners)
    return (*pts.min(axis=0).tolist(), *pts.max(axis=0).tolist())


LEGEND_STEP_MM = 170.0  # between two robots of the legend (a label of 8 characters fits)


def legend_entities(robots: Mapping[str, int], extent: Extent) -> tuple[Entities, Extent]:
    """The Floor view's legend, in rows above ``extent``: each robot's colour (a dot labelled
    with its id, the annotation context's class), then what the lines and dots mean. Returns
    the entities (static, under ``legend``) and the extent grown to hold them."""
    x0, y0, x1, y1 = extent
    per_row = max(1, int((x1 - x0) // LEGEND_STEP_MM))
    ids = sorted(robots, key=robots.get)
    rows = max(1, math.ceil(len(ids) / per_row))
    top = y1 + 90.0 + 70.0 * rows
    pos = [
        [x0 + (i % per_row) * LEGEND_STEP_MM, top - 70.0 * (i // per_row)] for i in range(len(ids))
    ]
    out: Entities = [("legend", [rr.Transform3D(scale=[1.0, -1.0, 1.0])])]
    if ids:
        dots = rr.Points2D(pos, class_ids=[robots[r] for r in ids], radii=[-6.0], show_labels=True)
        out.append(("legend/robots", [dots]))
    ky = top - 70.0 * rows
    keys = [("odometry", (60, 60, 60)), ("truth (paler)", (190, 190, 190))]
    for k, (text, colour) in enumerate(keys):
        kx = x0 + 2.0 * LEGEND_STEP_MM * k
        line = rr.LineStrips2D([[[kx, ky], [kx + 100.0, ky]]], colors=[colour], radii=[-1.5])
        mark = rr.Points2D([[kx + 50.0, ky]], radii=[0.0], labels=[text], show_labels=True)
        out.append((f"legend/key{k}", [line, mark]))
    tick = rr.Points2D(
        [[x0 + 4.0 * LEGEND_STEP_MM + 50.0, ky]], class_ids=[TICK_CLASS], radii=[-4.0],
        labels=["tick crossing"], show_labels=True,
    )  # fmt: skip
    out.append(("legend/tick", [tick]))
    return out, (x0, y0, max(x1, x0 + 6.0 * LEGEND_STEP_MM), top + 40.0)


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
