r"""The hands-off station: the circuit, an approach line, the UMBmark start S and the pose target.

Station frame = the circuit's frame (:class:`~odocal.schemas.tracks.Circuit`: straight 1 on
y = 0 from T0 at x = 0 along +x, the 180° arc, straight 2 back on y = 2R)::

        ┌ cw square (y > 0) ┐
        │                   │      T3 ──────────── T2 ╮
        │                   │                         │
    ════╪═══╪══╪═══ ─ ─ ─ ─ S ═════ T0 ──────────── T1 ╯       y = 0
     L2  D  L1              x = −approach_mm
        │                   │
        └ ccw square (y < 0)┘

The circuit's straight-1 line continues past T0 towards −x as the **approach line**, which ends
at the UMBmark start **S** = (−``approach_mm``, 0), heading −x. A robot that finishes a cw
circuit at T0 heading −x follows it to S, then drives the UMBmark square blind from S (ccw: the
square lies at y < 0; cw: at y > 0). The **pose target** lies on the far side of S, inside the
square's first leg.

Target frame
------------
Origin S, x along the approach heading (−x of the station), y to the robot's left: a robot
leaving S on leg 1 is at pose (0, 0, 0). :meth:`Station.target_placement` is the target frame's
pose in the station frame, ``(−approach_mm, 0, π)``. Every pose fix is a pose in this frame.

The target (:class:`PoseTarget`) is a set of straight lines of width w (19 mm, as the circuit's
ticks), each spanning :math:`|y| \le H` (``half_span_mm``). Line k crosses y = 0 at
:math:`x = c_k` at an angle :math:`\beta_k` to the y axis: its centreline is
:math:`x = c_k + y\tan\beta_k`, its unit normal (pointing in the crossing direction, +x)
:math:`n_k = (\cos\beta_k, -\sin\beta_k)` and its **leading edge** (the one a robot driving +x
meets first, where the firmware's rising edge fires) the set :math:`n_k\cdot p = e_k` with
:math:`e_k = c_k\cos\beta_k - w/2`. Defaults:

====  ===========  ==========  =============================================================
line  c_k (mm)     β_k         purpose
====  ===========  ==========  =============================================================
0     280          0°          across the approach: heading (five sensors' lateral baseline),
                               along-track position
1     380          8.5°        diagonal: lateral position, :math:`\delta x = y\tan\beta`
2     480          0°          across: heading again, and the odometry's scale over 200 mm
====  ===========  ==========  =============================================================

Every line spans |y| ≤ H = 440 mm, so the target occupies x ∈ [270.5, 489.5] mm (inside leg 1,
500 mm; the first leading edge 270.5 mm past S leaves a robot returning 200 mm long with
its sensors, up to ≈ 46 mm ahead of its axle, short of the target) by 880 mm across. The
diagonal's ink spans x ∈ [304.6, 455.4]: 15 mm of paper separate it from lines 0 and 2 at
every y, so every sensor falls below the firmware's re-arm level between lines.

Crossing order (why the line index is unambiguous): a robot driving at |θ| < 90° moves every
sensor monotonically in +x, and the lines are disjoint and ordered in x over |y| ≤ H, so each
sensor meets them in the order 0, 1, 2 — its k-th rising edge is line k. This holds for every
start pose with :math:`|y| \le 200` mm, :math:`|\theta| \le 15°` and x ∈ [−200, 200] mm
(a robot back from the square, searching straight ahead): the farthest sensor from the
centre line is then at :math:`|y| \le 200 + 690\tan 15° + |l|/\cos 15° + r \approx 422`
mm < H − 10 mm at line 2 (:func:`sensor_crossings` computes it; ``tests/schemas``
checks the grid).

The crossing record
-------------------
The robot reports every rising edge of every sensor while it crosses the target as one
:class:`Crossing`: ``line`` (k: the k-th rising edge this sensor saw since the search began),
``sensor`` (j: 0 = DN1 … 4 = DN5) and the cumulative encoder counts at the control period whose
sample fired the edge (the rule of :mod:`odocal.simswarm.detection`, as for ticks). Sent in a
serial frame ``[type, seq, run_id, line, sensor, counts_left, counts_right]`` it is at most
1 + 1 + 3 + 5 + 1 + 1 + 5 + 5 = 22 bytes of MessagePack, 27 bytes framed (CRC 2, COBS ≤ 2,
delimiter 1): well inside the 64-byte limit.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas.scenario_tables import Sensors
from odocal.schemas.tracks import (
    ROBOT_RADIUS_MM,
    Circuit,
    Pieces,
    Scale,
    Width,
    make_pieces,
    pose_track_to_world,
    track_to_world,
)

FloatArray = NDArray[np.float64]

N_SENSORS = 5
Int32 = Annotated[int, msgspec.Meta(ge=-(2**31), le=2**31 - 1)]


class Crossing(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True):
    """One rising edge of one line sensor over the pose target (what the robot reports).

    ``line`` is the robot's count (the k-th rising edge of this sensor since the search began,
    from 0), ``sensor`` 0..4 = DN1..DN5, ``counts_left`` / ``counts_right`` the cumulative
    encoder counts of the control period whose sample fired the edge.
    """

    line: Annotated[int, msgspec.Meta(ge=0, le=15)]
    sensor: Annotated[int, msgspec.Meta(ge=0, le=N_SENSORS - 1)]
    counts_left: Int32
    counts_right: Int32


class TargetLine(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One printed line of the target (target frame): it crosses y = 0 at ``centre_mm`` at
    ``angle_deg`` to the y axis (0 = square across the approach; positive: x grows with y)."""

    centre_mm: Annotated[float, msgspec.Meta(ge=0.0, le=2000.0)]
    angle_deg: Annotated[float, msgspec.Meta(ge=-45.0, le=45.0)] = 0.0


DEFAULT_LINES = (TargetLine(280.0), TargetLine(380.0, 8.5), TargetLine(480.0))


class PoseTarget(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The pose target (see the module docstring for the frame, defaults and reasons).

    Attributes: ``lines`` (ordered by ``centre_mm``), ``line_width_mm`` w = 19,
    ``half_span_mm`` H = 440 (every line spans |y| ≤ H), ``scale`` (print-scale error: the
    printed target is the design times ``scale`` about S; the pose fix uses the design).
    """

    lines: tuple[TargetLine, ...] = DEFAULT_LINES
    line_width_mm: Width = 19.0
    half_span_mm: Annotated[float, msgspec.Meta(ge=50.0, le=1500.0)] = 440.0
    scale: Scale = 1.0

    def __post_init__(self) -> None:
        if len(self.lines) < 2:
            raise ValueError("lines: a pose target needs at least two lines")
        lo, hi = self.ink_extent()
        if np.any(lo[1:] - hi[:-1] < self.line_width_mm / 2):
            raise ValueError(
                "lines: neighbouring lines must be ordered by centre_mm and separated by at "
                f"least half a line width at every |y| <= {self.half_span_mm:g} mm"
            )

    # ------------------------------------------------------------------------ geometry
    def normals(self) -> FloatArray:
        r"""(K, 2) unit normals :math:`n_k = (\cos\beta_k, -\sin\beta_k)` (crossing direction)."""
        b = np.radians([ln.angle_deg for ln in self.lines])
        return np.stack([np.cos(b), -np.sin(b)], -1)

    def leading_edges(self) -> FloatArray:
        r"""(K,) offsets :math:`e_k = c_k\cos\beta_k - w/2` of the leading edges,
        :math:`n_k\cdot p = e_k` (design geometry, mm)."""
        c = np.array([ln.centre_mm for ln in self.lines])
        return c * self.normals()[:, 0] - 0.5 * self.line_width_mm

    def ink_extent(self) -> tuple[FloatArray, FloatArray]:
        """(K,) lowest and highest x of each line's ink over |y| ≤ H (design geometry)."""
        b = np.radians([ln.angle_deg for ln in self.lines])
        c = np.array([ln.centre_mm for ln in self.lines])
        reach = self.half_span_mm * np.abs(np.tan(b)) + 0.5 * self.line_width_mm / np.cos(b)
        return c - reach, c + reach

    def pieces(self) -> Pieces:
        """The printed ink (target frame): one stripe per line spanning |y| ≤ H, layer 0."""
        k, h = self.scale, self.half_span_mm
        out = []
        for ln in self.lines:
            t = np.tan(np.radians(ln.angle_deg))
            c = ln.centre_mm
            out.append(((c - h * t) * k, -h * k, (c + h * t) * k, h * k, self.line_width_mm * k, 0))
        return make_pieces(out, [])

    def marks(self) -> list[FloatArray]:
        """Guides (target frame): S as a cross, the robot outline at S and the driving arrow."""
        k = self.scale
        ang = np.linspace(0, 2 * np.pi, 73)
        out = [
            np.array([[-10.0, 0.0], [10.0, 0.0]]) * k,
            np.array([[0.0, -10.0], [0.0, 10.0]]) * k,
            np.c_[ROBOT_RADIUS_MM * np.cos(ang), ROBOT_RADIUS_MM * np.sin(ang)] * k,
        ]
        x0 = self.ink_extent()[0][0] - 60.0
        out.append(np.array([[x0, 0], [x0 + 40, 0], [x0 + 32, 5], [x0 + 40, 0], [x0 + 32, -5]]))
        return out

    def bbox(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of everything drawn (ink and marks), mm."""
        xy = np.vstack(self.pieces().outlines() + self.marks())
        lo, hi = xy.min(0), xy.max(0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def sensor_crossings(
    target: PoseTarget, start_pose: ArrayLike, offsets: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    r"""Where each sensor of a robot driving straight from ``start_pose`` meets each line.

    The axle moves along :math:`h = (\cos\theta, \sin\theta)`; sensor j (robot-frame offset
    :math:`o_j`) is at :math:`p_j(s) = p_0 + R(\theta)o_j + s h`, and meets line k's leading
    edge at :math:`s_{jk} = (e_k - n_k\cdot(p_0 + R(\theta)o_j)) / (n_k\cdot h)`.

    Parameters
    ----------
    target
        The design geometry.
    start_pose
        Axle pose ``(x, y, θ)`` in the target frame.
    offsets
        (5, 2) sensor positions ``(forward, lateral)`` in the robot frame, mm.

    Returns
    -------
    s, y
        (5, K) axle travel to each crossing (mm) and the sensor's y there (mm).
    """
    x, y, th = (float(v) for v in np.asarray(start_pose, float))
    off = np.asarray(offsets, float)
    c, s = np.cos(th), np.sin(th)
    p = np.c_[x + c * off[:, 0] - s * off[:, 1], y + s * off[:, 0] + c * off[:, 1]]
    n, e = target.normals(), target.leading_edges()
    travel = (e[None, :] - p @ n.T) / (n @ np.array([c, s]))[None, :]
    return travel, p[:, 1, None] + travel * s


def sensor_offsets(sensors: Sensors) -> FloatArray:
    """(5, 2) sensor positions ``(forward, lateral)`` of a scenario ``[sensors]`` table."""
    return np.c_[np.full(N_SENSORS, sensors.forward_offset_mm), np.asarray(sensors.spacing_mm)]


# ----------------------------------------------------------------------------------- station


def _concat(parts: list[Pieces]) -> Pieces:
    fields = ("centre", "along", "half_length", "half_width", "layer")
    arcs = ("arc_centre", "arc_radius", "arc_mid", "arc_half_sweep", "arc_half_width")
    cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in fields + arcs}
    cat["arc_layer"] = np.concatenate([p.arc_layer for p in parts])
    return Pieces(**cat)


def _placed(pieces: Pieces, placement: FloatArray) -> Pieces:
    """``pieces`` moved by the rigid ``placement`` (x, y, ψ); straight pieces only."""
    c, s = np.cos(placement[2]), np.sin(placement[2])
    along = pieces.along @ np.array([[c, s], [-s, c]])
    return Pieces(
        centre=track_to_world(pieces.centre, placement),
        along=along,
        half_length=pieces.half_length,
        half_width=pieces.half_width,
        layer=pieces.layer,
        arc_centre=pieces.arc_centre,
        arc_radius=pieces.arc_radius,
        arc_mid=pieces.arc_mid,
        arc_half_sweep=pieces.arc_half_sweep,
        arc_half_width=pieces.arc_half_width,
        arc_layer=pieces.arc_layer,
    )


class Station(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One printed hands-off station (see the module docstring).

    Attributes: ``circuit`` (the calibration circuit, station frame = its frame),
    ``approach_mm`` (T0 to S along −x, 300; at least the circuit's lead), ``square_side_mm``
    (the blind UMBmark square driven from S, 500; drawn as a grey guide), ``target``.
    ``scale`` is the circuit's (the print-scale error of the whole sheet set).
    """

    circuit: Circuit = Circuit()
    approach_mm: Annotated[float, msgspec.Meta(ge=100.0, le=2000.0)] = 300.0
    square_side_mm: Annotated[float, msgspec.Meta(ge=100.0, le=5000.0)] = 500.0
    target: PoseTarget = PoseTarget()

    def __post_init__(self) -> None:
        if self.approach_mm < self.circuit.lead_mm:
            raise ValueError("approach_mm: must be at least the circuit's lead_mm")
        lo, hi = self.target.ink_extent()
        if hi.max() > self.square_side_mm:
            raise ValueError("target: must lie within the square's first leg (square_side_mm)")

    @property
    def scale(self) -> float:
        return self.circuit.scale

    def umbmark_start(self) -> FloatArray:
        """The UMBmark start S as an axle pose ``(x, y, θ)``, station frame (heading −x)."""
        return np.array([-self.approach_mm * self.scale, 0.0, np.pi])

    def target_placement(self) -> FloatArray:
        """The target frame's pose in the station frame (origin S, x along −x)."""
        return self.umbmark_start()

    def start_pose(self) -> FloatArray:
        """Where a person places the robot once: the circuit's ccw start, on the approach."""
        return self.circuit.start_pose("ccw")

    def target_to_station(self, poses: ArrayLike) -> FloatArray:
        """Poses (..., 3) from the target frame to the station frame."""
        return pose_track_to_world(poses, self.target_placement())

    def pieces(self) -> Pieces:
        """The whole station's ink (station frame): circuit, approach extension, target."""
        k, lead = self.scale, self.circuit.lead_mm * self.scale
        w = self.circuit.line_width_mm * k
        approach = make_pieces([(-self.approach_mm * k, 0.0, -lead, 0.0, w, 0)], [])
        target = _placed(self.target.pieces(), self.target_placement())
        return _concat([self.circuit.pieces(), approach, target])

    def squares(self) -> list[FloatArray]:
        """The blind UMBmark squares from S (station frame): ccw (y < 0), then cw (y > 0)."""
        x0, a = -self.approach_mm * self.scale, self.square_side_mm * self.scale
        return [
            np.array([[x0, 0], [x0 - a, 0], [x0 - a, -a], [x0, -a], [x0, 0]], float),
            np.array([[x0, 0], [x0 - a, 0], [x0 - a, a], [x0, a], [x0, 0]], float),
        ]

    def marks(self) -> list[FloatArray]:
        """Guides (station frame): the start outline and arrow, the squares, S and the target's
        marks."""
        x, y, th = self.start_pose()
        ang = np.linspace(0, 2 * np.pi, 73)
        out = [np.c_[x + ROBOT_RADIUS_MM * np.cos(ang), y + ROBOT_RADIUS_MM * np.sin(ang)]]
        u, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
        p, tip = np.array([x, y]), np.array([x, y]) + 40 * u
        out.append(np.array([p, tip, tip - 8 * u + 5 * n, tip, tip - 8 * u - 5 * n]))
        out += self.squares()
        out += [track_to_world(m, self.target_placement()) for m in self.target.marks()]
        return out

    def bbox(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of everything drawn (ink and marks), mm."""
        xy = np.vstack(self.pieces().outlines() + self.marks())
        lo, hi = xy.min(0), xy.max(0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
