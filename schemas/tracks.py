r"""Printed track geometry: the calibration circuit, the linear strip and the UMBmark square.

Every track is a frozen :class:`msgspec.Struct` (tagged by ``kind``, so a scenario's ``[tracks]``
table converts with :func:`msgspec.convert`; ``Meta`` bounds apply there). Lengths are in
millimetres in the **track frame**: x right, y up, as printed (the drawing's y axis points up the
page). ``scale`` is the print-scale error: the *printed* geometry is the nominal design multiplied
by ``scale`` about the track origin (1.0 = exact). Everything geometric (printed pieces, ticks,
start poses, polylines) is the printed geometry; :meth:`sections` gives the *nominal* values
the estimators use (they cannot know the print error).

Calibration circuit (``kind = "circuit"``), a "U" opening to the left::

    T3 ──────────────── T2 ╮     y = 2R     (straight 2, run ccw from T2 to T3)
                           │ arc: centre (S, R), radius R (centreline), 180°
    T0 ──────────────── T1 ╯     y = 0      (straight 1, run ccw from T0 to T1)
    x=0                 x=S

Ticks T0..T3 (stripes across the line, centred on the section boundaries, ``tick_length_mm``
across the line, ``tick_width_mm`` along it). The line continues ``lead_mm`` beyond T0 and T3
(run-in/run-out). **Direction** (the Run message's 0 = ccw, 1 = cw): both start on a lead-in,
axle on the centreline ``start_offset_mm`` before the first tick, heading +x:

* ``ccw``: start at ``(-start_offset, 0, 0)``; ticks met T0, T1, T2, T3; the turn is to the
  **left** (heading +π over the arc).
* ``cw``: start at ``(-start_offset, 2R, 0)``; ticks met T3, T2, T1, T0; the turn is to the
  **right** (heading −π). It is the mirror image of ``ccw`` about the line y = R.

Either way the sections are straight ``d = S``, turn ``α = π`` of centreline radius R, straight
``d = S``; the centreline from the first to the last tick is ``2S + πR``.

Linear strip (``kind = "linear"``): a line from ``-lead`` to ``length + lead`` on y = 0, ticks
at x = 0 and x = length. ``ccw`` starts at ``(-start_offset, 0, 0)``; ``cw`` drives it
backwards from ``(length + start_offset, 0, π)``.

UMBmark square (``kind = "umbmark"``): driven by odometry only. Thin reference lines along the
sides of the square (0,0)–(S,0)–(S,S)–(0,S), extended ``corner_mark_mm`` past every corner so
the corners are crossings a ruler can be laid on. The start pose (axle centre) is the origin;
``ccw`` starts heading +x (corners turned left), ``cw`` heading +y (corners turned right), so
both directions run the same printed square.

Printed pieces
--------------
:meth:`pieces` gives a track's ink as geometric primitives (:class:`Pieces`): straight stripes
and annulus sectors, each on layer 0 (the line, or a square's horizontal sides) or layer 1 (the
ticks, or its vertical sides). What a line sensor sees of them is the simulator's model
(:mod:`odocal.simswarm.ink`); the printable drawing is :mod:`odocal.coordinator.results.track_svg`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated, Literal, NamedTuple

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Direction = Literal["ccw", "cw"]
DIRECTIONS: tuple[Direction, Direction] = ("ccw", "cw")  # index = the Run message's code

Width = Annotated[float, msgspec.Meta(ge=1.0, le=60.0)]
Scale = Annotated[float, msgspec.Meta(ge=0.9, le=1.1)]

ROBOT_RADIUS_MM = 48.5  # 97 mm bumper skirt, drawn around start poses


def direction_of(code: int | str) -> Direction:
    """The direction for a Run message code (0 ccw, 1 cw) or a name."""
    if isinstance(code, str):
        if code not in DIRECTIONS:
            raise ValueError(f"direction: expected 'ccw' or 'cw', got {code!r}")
        return code  # type: ignore[return-value]
    return DIRECTIONS[int(code)]


class Section(msgspec.Struct, frozen=True):
    """One nominal section as the estimators see it.

    ``kind`` is ``straight`` (``length_mm`` = d) or ``turn`` (``angle_rad`` = signed turn, CCW
    positive; ``radius_mm`` = centreline radius, 0 for an on-the-spot turn).
    """

    kind: Literal["straight", "turn"]
    length_mm: float = 0.0
    angle_rad: float = 0.0
    radius_mm: float = 0.0


class Ticks(NamedTuple):
    """Ticks in the order a run in one direction meets them (printed geometry, track frame).

    ``centre`` (k, 2) tick centres; ``heading`` (k,) travel heading when crossing; ``s`` (k,)
    centreline arc length from the first tick.
    """

    centre: FloatArray
    heading: FloatArray
    s: FloatArray


# ------------------------------------------------------------------------------ printed pieces


@dataclass(frozen=True, eq=False)
class Pieces:
    """A track's ink as geometric primitives (printed geometry, track frame, mm).

    Straight pieces (K): ``centre`` (K, 2), unit ``along`` (K, 2), ``half_length`` and
    ``half_width`` (K,), ``layer`` (K,) with 0 = line, 1 = tick. Arcs (M): ``arc_centre``
    (M, 2), centreline ``arc_radius``, ``arc_mid`` (angle of the arc's middle),
    ``arc_half_sweep`` (rad), ``arc_half_width``, ``arc_layer`` (M,).
    """

    centre: FloatArray
    along: FloatArray
    half_length: FloatArray
    half_width: FloatArray
    layer: NDArray[np.int8]
    arc_centre: FloatArray
    arc_radius: FloatArray
    arc_mid: FloatArray
    arc_half_sweep: FloatArray
    arc_half_width: FloatArray
    arc_layer: NDArray[np.int8]

    def arcs(self) -> Iterator[tuple[FloatArray, float, float, float, float]]:
        """Per arc ``(centre, radius, mid, half_sweep, half_width)``."""
        return zip(
            self.arc_centre,
            self.arc_radius,
            self.arc_mid,
            self.arc_half_sweep,
            self.arc_half_width,
            strict=True,
        )

    def outlines(self, arc_points: int = 97) -> list[FloatArray]:
        """Closed outline polylines, one (k, 2) array per piece."""
        out = []
        for c, u, hl, hw in zip(
            self.centre, self.along, self.half_length, self.half_width, strict=True
        ):
            n = np.array([-u[1], u[0]])
            corners = [c - u * hl - n * hw, c + u * hl - n * hw, c + u * hl + n * hw]
            out.append(np.array([*corners, c - u * hl + n * hw, c - u * hl - n * hw]))
        for c, r, m, hs, hw in self.arcs():
            ang = np.linspace(m - hs, m + hs, arc_points)
            outer = c + (r + hw) * np.stack([np.cos(ang), np.sin(ang)], -1)
            inner = c + (r - hw) * np.stack([np.cos(ang[::-1]), np.sin(ang[::-1])], -1)
            out.append(np.vstack([outer, inner, outer[:1]]))
        return out


def make_pieces(straights: list[tuple], arcs: list[tuple]) -> Pieces:
    """Build :class:`Pieces` from ``(x0, y0, x1, y1, width, layer)`` and
    ``(cx, cy, radius, start, sweep, width, layer)`` tuples (angles in rad, sweep > 0).

    Every printed track builds its ink with it (also :mod:`odocal.schemas.station`).
    """
    s = np.array(straights, float).reshape(-1, 6)
    a = np.array(arcs, float).reshape(-1, 7)
    vec = s[:, 2:4] - s[:, 0:2]
    length = np.hypot(vec[:, 0], vec[:, 1])
    return Pieces(
        centre=0.5 * (s[:, 0:2] + s[:, 2:4]),
        along=vec / length[:, None],
        half_length=0.5 * length,
        half_width=0.5 * s[:, 4],
        layer=s[:, 5].astype(np.int8),
        arc_centre=a[:, 0:2].copy(),
        arc_radius=a[:, 2].copy(),
        arc_mid=a[:, 3] + 0.5 * a[:, 4],
        arc_half_sweep=0.5 * a[:, 4],
        arc_half_width=0.5 * a[:, 5],
        arc_layer=a[:, 6].astype(np.int8),
    )


# ------------------------------------------------------------------------------------- tracks

_PIECES: dict[object, Pieces] = {}  # every track's pieces, built once


class _Track(
    msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag_field="kind"
):
    scale: Scale = 1.0

    # subclasses implement: _build_pieces, sections, start_pose, ticks, centreline

    def pieces(self) -> Pieces:
        """The printed pieces (built once per track)."""
        got = _PIECES.get(self)
        if got is None:
            if len(_PIECES) >= 64:
                _PIECES.clear()
            got = _PIECES[self] = self._build_pieces()  # type: ignore[attr-defined]
        return got

    def polylines(self) -> dict[str, list[FloatArray]]:
        """Polylines (each (k, 2), mm, track frame) for Rerun ``LineStrips2D``.

        Keys: ``centreline`` (the path followed/driven), ``ticks`` (each tick's centre segment
        across the line; empty for UMBmark), ``outline`` (closed outline of every ink piece),
        ``marks`` (non-ink guides: start poses, robot outline, graduations).
        """
        ticks = []
        if isinstance(self, Circuit | LinearStrip):
            ink = self.pieces()
            for c, u, hl, lay in zip(
                ink.centre, ink.along, ink.half_length, ink.layer, strict=True
            ):
                if lay == 1:
                    ticks.append(np.array([c - u * hl, c + u * hl]))
        return {
            "centreline": self.centreline(),
            "ticks": ticks,
            "outline": self.pieces().outlines(),
            "marks": self.marks(),
        }

    def marks(self) -> list[FloatArray]:
        """Non-ink guides (track frame, mm): robot outline and heading arrow at each start."""
        out = []
        for d in DIRECTIONS:
            x, y, th = self.start_pose(d)  # type: ignore[attr-defined]
            ang = np.linspace(0, 2 * np.pi, 73)
            out.append(np.c_[x + ROBOT_RADIUS_MM * np.cos(ang), y + ROBOT_RADIUS_MM * np.sin(ang)])
            u, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
            p, tip = np.array([x, y]), np.array([x, y]) + 40 * u
            out.append(np.array([p, tip, tip - 8 * u + 5 * n, tip, tip - 8 * u - 5 * n]))
        return out

    def bbox(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of everything drawn (ink and marks), mm."""
        pl = self.polylines()
        xy = np.vstack(pl["outline"] + pl["marks"])
        lo, hi = xy.min(0), xy.max(0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


class _LineTrack(_Track, frozen=True, kw_only=True):
    line_width_mm: Width = 19.0
    tick_width_mm: Width = 19.0
    tick_length_mm: Annotated[float, msgspec.Meta(ge=40.0, le=400.0)] = 120.0
    lead_mm: Annotated[float, msgspec.Meta(ge=60.0, le=1000.0)] = 200.0
    start_offset_mm: Annotated[float, msgspec.Meta(ge=0.0, le=1000.0)] = 150.0

    def __post_init__(self) -> None:
        if self.start_offset_mm > self.lead_mm:
            raise ValueError("start_offset_mm: must not exceed lead_mm (start on the lead-in)")

    def _tick(self, x: float, y: float) -> tuple:
        k, hl = self.scale, 0.5 * self.tick_length_mm * self.scale
        return (x, y - hl, x, y + hl, self.tick_width_mm * k, 1)


class Circuit(_LineTrack, frozen=True, kw_only=True, tag="circuit"):
    """The calibration circuit (see the module docstring for frame and directions).

    Attributes (nominal, mm): ``straight_mm`` S = 500, ``arc_radius_mm`` R = 150 (centreline),
    ``line_width_mm`` 19, ``tick_width_mm`` 19, ``tick_length_mm`` 120 (across the line; DN1/DN5
    sit about ±33 mm from the centre, so up to ~±23 mm of lateral error still sees the tick),
    ``lead_mm`` 200 (line before the first and after the last tick), ``start_offset_mm`` 150
    (axle to first tick at the start), ``scale`` 1.0.
    """

    straight_mm: Annotated[float, msgspec.Meta(ge=100.0, le=3000.0)] = 500.0
    arc_radius_mm: Annotated[float, msgspec.Meta(ge=80.0, le=1000.0)] = 150.0

    def _build_pieces(self) -> Pieces:
        k = self.scale
        s, r, w, lead = (
            self.straight_mm * k,
            self.arc_radius_mm * k,
            self.line_width_mm * k,
            self.lead_mm * k,
        )
        lines = [(-lead, 0.0, s, 0.0, w, 0), (-lead, 2 * r, s, 2 * r, w, 0)]
        ticks = [
            self._tick(0.0, 0.0),
            self._tick(s, 0.0),
            self._tick(s, 2 * r),
            self._tick(0.0, 2 * r),
        ]
        return make_pieces(lines + ticks, [(s, r, r, -np.pi / 2, np.pi, w, 0)])

    def sections(self, direction: Direction | int = "ccw") -> tuple[Section, ...]:
        """Nominal sections: straight d, turn ±π (left for ccw), straight d."""
        sign = 1.0 if direction_of(direction) == "ccw" else -1.0
        d = Section("straight", length_mm=self.straight_mm)
        turn = Section(
            "turn",
            length_mm=np.pi * self.arc_radius_mm,
            angle_rad=sign * np.pi,
            radius_mm=self.arc_radius_mm,
        )
        return (d, turn, d)

    def path_length_mm(self) -> float:
        """Printed centreline length from the first to the last tick, ``(2S + πR)·scale``."""
        return (2 * self.straight_mm + np.pi * self.arc_radius_mm) * self.scale

    def start_pose(self, direction: Direction | int = "ccw") -> FloatArray:
        """Axle pose ``(x, y, θ)`` to place the robot at, track frame."""
        y = 0.0 if direction_of(direction) == "ccw" else 2 * self.arc_radius_mm * self.scale
        return np.array([-self.start_offset_mm * self.scale, y, 0.0])

    def ticks(self, direction: Direction | int = "ccw") -> Ticks:
        """Ticks in the order met; geometric ids T0..T3 are the ccw order."""
        k = self.scale
        s, r = self.straight_mm * k, self.arc_radius_mm * k
        pos = np.array([0.0, s, s + np.pi * r, 2 * s + np.pi * r])
        if direction_of(direction) == "ccw":
            return Ticks(
                np.array([[0, 0], [s, 0], [s, 2 * r], [0, 2 * r]]),
                np.array([0, 0, np.pi, np.pi]),
                pos,
            )
        return Ticks(
            np.array([[0, 2 * r], [s, 2 * r], [s, 0], [0, 0]]), np.array([0, 0, np.pi, np.pi]), pos
        )

    def centreline(self) -> list[FloatArray]:
        """The line's centreline including leads: one polyline (ccw order), 1° arc steps."""
        k = self.scale
        s, r, lead = self.straight_mm * k, self.arc_radius_mm * k, self.lead_mm * k
        a = np.linspace(-np.pi / 2, np.pi / 2, 181)
        arc = np.c_[s + r * np.cos(a), r + r * np.sin(a)]
        return [np.vstack([[-lead, 0.0], arc, [-lead, 2 * r]])]


class LinearStrip(_LineTrack, frozen=True, kw_only=True, tag="linear"):
    """The linear test strip: ticks ``length_mm`` (500) apart on a straight line with leads.

    Other attributes as :class:`Circuit`.
    """

    length_mm: Annotated[float, msgspec.Meta(ge=100.0, le=3000.0)] = 500.0

    def _build_pieces(self) -> Pieces:
        k = self.scale
        n, lead = self.length_mm * k, self.lead_mm * k
        return make_pieces(
            [
                (-lead, 0.0, n + lead, 0.0, self.line_width_mm * k, 0),
                self._tick(0.0, 0.0),
                self._tick(n, 0.0),
            ],
            [],
        )

    def sections(self, direction: Direction | int = "ccw") -> tuple[Section, ...]:
        """One nominal straight of ``length_mm``."""
        return (Section("straight", length_mm=self.length_mm),)

    def path_length_mm(self) -> float:
        return self.length_mm * self.scale

    def start_pose(self, direction: Direction | int = "ccw") -> FloatArray:
        off, n = self.start_offset_mm * self.scale, self.length_mm * self.scale
        if direction_of(direction) == "ccw":
            return np.array([-off, 0.0, 0.0])
        return np.array([n + off, 0.0, np.pi])

    def ticks(self, direction: Direction | int = "ccw") -> Ticks:
        n = self.length_mm * self.scale
        if direction_of(direction) == "ccw":
            return Ticks(np.array([[0.0, 0.0], [n, 0.0]]), np.zeros(2), np.array([0.0, n]))
        return Ticks(np.array([[n, 0.0], [0.0, 0.0]]), np.full(2, np.pi), np.array([0.0, n]))

    def centreline(self) -> list[FloatArray]:
        lead, n = self.lead_mm * self.scale, self.length_mm * self.scale
        return [np.array([[-lead, 0.0], [n + lead, 0.0]])]


class UMBmarkSquare(_Track, frozen=True, kw_only=True, tag="umbmark"):
    """The UMBmark reference square (not line-followed).

    Attributes: ``side_mm`` 500, ``mark_width_mm`` 2 (reference lines), ``corner_mark_mm`` 60
    (how far each side line extends past the corners), ``scale`` 1.0. A 1 mm graduation (5 mm
    and 10 mm longer marks) runs ±50 mm along both axes at the origin for reading end errors.
    """

    side_mm: Annotated[float, msgspec.Meta(ge=100.0, le=5000.0)] = 500.0
    mark_width_mm: Annotated[float, msgspec.Meta(ge=0.3, le=20.0)] = 2.0
    corner_mark_mm: Annotated[float, msgspec.Meta(ge=0.0, le=300.0)] = 60.0

    def _build_pieces(self) -> Pieces:
        k = self.scale
        s, e, w = self.side_mm * k, self.corner_mark_mm * k, self.mark_width_mm * k
        # horizontal sides on layer 0, vertical on layer 1: crossings combine as a union
        return make_pieces(
            [
                (-e, 0.0, s + e, 0.0, w, 0),
                (-e, s, s + e, s, w, 0),
                (0.0, -e, 0.0, s + e, w, 1),
                (s, -e, s, s + e, w, 1),
            ],
            [],
        )

    def sections(self, direction: Direction | int = "ccw") -> tuple[Section, ...]:
        """One lap: 4 × (straight ``side_mm``, on-the-spot turn ±π/2); the test runs two laps."""
        sign = 1.0 if direction_of(direction) == "ccw" else -1.0
        leg = (
            Section("straight", length_mm=self.side_mm),
            Section("turn", angle_rad=sign * np.pi / 2),
        )
        return leg * 4

    def path_length_mm(self) -> float:
        return 4 * self.side_mm * self.scale

    def start_pose(self, direction: Direction | int = "ccw") -> FloatArray:
        """Origin, heading +x (ccw) or +y (cw)."""
        return np.array([0.0, 0.0, 0.0 if direction_of(direction) == "ccw" else np.pi / 2])

    def ticks(self, direction: Direction | int = "ccw") -> Ticks:
        """No ticks: UMBmark is odometry-only."""
        return Ticks(np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    def centreline(self) -> list[FloatArray]:
        """The ccw driving path (closed square)."""
        s = self.side_mm * self.scale
        return [np.array([[0, 0], [s, 0], [s, s], [0, s], [0, 0]], float)]

    def marks(self) -> list[FloatArray]:
        """The start marks and a 1 mm graduation (5 and 10 mm longer) ±50 mm along both axes."""
        out = super().marks()
        for i in range(-50, 51):
            if i == 0:
                continue
            ln = (6.0 if i % 10 == 0 else 4.0 if i % 5 == 0 else 2.5) * self.scale
            v = i * self.scale
            out.append(np.array([[v, -ln], [v, ln]]))
            out.append(np.array([[-ln, v], [ln, v]]))
        return out


Track = Circuit | LinearStrip | UMBmarkSquare


# --------------------------------------------------------------------------------- transforms


def _rot(points: FloatArray, heading: FloatArray) -> FloatArray:
    c, s = np.cos(heading), np.sin(heading)
    return np.stack(
        [c * points[..., 0] - s * points[..., 1], s * points[..., 0] + c * points[..., 1]], -1
    )


def track_to_world(points: ArrayLike, placement: ArrayLike) -> FloatArray:
    r"""Track-frame points (..., 2) to world points; ``placement`` (..., 3) is the track
    origin's world pose ``(x, y, ψ)``: :math:`p_w = t + R(ψ)\,p_t` (leading dims broadcast)."""
    p, pl = np.asarray(points, float), np.asarray(placement, float)
    return _rot(p, pl[..., 2]) + pl[..., :2]


def world_to_track(points: ArrayLike, placement: ArrayLike) -> FloatArray:
    r"""World points (..., 2) to the track frame: :math:`p_t = R(-ψ)(p_w - t)`."""
    p, pl = np.asarray(points, float), np.asarray(placement, float)
    return _rot(p - pl[..., :2], -pl[..., 2])


def pose_track_to_world(poses: ArrayLike, placement: ArrayLike) -> FloatArray:
    """Poses (..., 3) from the track frame to the world (heading + ψ, not wrapped)."""
    q, pl = np.asarray(poses, float), np.asarray(placement, float)
    xy = _rot(q[..., :2], pl[..., 2]) + pl[..., :2]
    return np.concatenate([xy, (q[..., 2] + pl[..., 2])[..., None]], -1)


def pose_world_to_track(poses: ArrayLike, placement: ArrayLike) -> FloatArray:
    """Poses (..., 3) from the world to the track frame (heading − ψ, not wrapped)."""
    q, pl = np.asarray(poses, float), np.asarray(placement, float)
    xy = _rot(q[..., :2] - pl[..., :2], -pl[..., 2])
    return np.concatenate([xy, (q[..., 2] - pl[..., 2])[..., None]], -1)
