"""The printable tracks: a 1:1 SVG of each track (``odocal-coordinator tracks --out-dir DIR``).

Black ink (the track's :class:`~odocal.schemas.tracks.Pieces`), grey guides (its
:meth:`marks` and the labels below), a legend with the track's dimensions and a 100 mm check
bar. Units are mm; SVG y points down the page, so every track-frame y is negated.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np
from numpy.typing import NDArray

from odocal.schemas.station import PoseTarget, Station
from odocal.schemas.tracks import (
    DIRECTIONS,
    ROBOT_RADIUS_MM,
    Circuit,
    LinearStrip,
    Track,
    UMBmarkSquare,
)

FloatArray = NDArray[np.float64]
Drawable = Track | Station | PoseTarget


def _line_dims(track: Circuit | LinearStrip) -> str:
    return (
        f"line {track.line_width_mm:g} mm; ticks {track.tick_width_mm:g} mm wide x "
        f"{track.tick_length_mm:g} mm across; lead {track.lead_mm:g} mm; "
        f"scale {track.scale:.4f}"
    )


def _target_lines(target: PoseTarget) -> str:
    return "; ".join(
        f"line {k}: {ln.centre_mm:g} mm from S at {ln.angle_deg:g} deg"
        for k, ln in enumerate(target.lines)
    )


def legend(track: Drawable) -> list[str]:
    """The legend's lines: a title, then the dimensions and how to place the robot."""
    if isinstance(track, Station):
        t = track.target
        return [
            "odocal hands-off station",
            f"circuit: straight {track.circuit.straight_mm:g} mm, arc R = "
            f"{track.circuit.arc_radius_mm:g} mm; approach line T0 to S {track.approach_mm:g} mm",
            f"UMBmark squares ({track.square_side_mm:g} mm, grey) from S heading left; pose "
            f"target {t.line_width_mm:g} mm lines, {2 * t.half_span_mm:g} mm across",
            _target_lines(t) + f"; scale {track.scale:.4f}",
            "Place the robot once on the CCW start (circle, arrow) of the lower line.",
        ]
    if isinstance(track, PoseTarget):
        return [
            "odocal pose target",
            _target_lines(track) + " (at y = 0, from the UMBmark start S)",
            f"lines {track.line_width_mm:g} mm wide, {2 * track.half_span_mm:g} mm across; "
            f"scale {track.scale:.4f}",
            "Lay it with S (cross, circle) on the approach line's end, the arrow along the "
            "approach, away from the circuit.",
        ]
    if isinstance(track, Circuit):
        return [
            "odocal calibration circuit",
            f"straight d = {track.straight_mm:g} mm, 180 deg arc R = {track.arc_radius_mm:g} mm "
            f"(centreline), ticks T0..T3 centred on the section boundaries",
            _line_dims(track),
            "CCW: start on the lower lead-in (turn left). CW: start on the upper lead-in "
            "(turn right). Circle = robot, arrow = heading.",
        ]
    if isinstance(track, LinearStrip):
        return [
            "odocal linear test strip",
            f"ticks {track.length_mm:g} mm apart (centre to centre; rising edge to rising edge)",
            _line_dims(track),
            "Start on the left lead-in heading right (CW: right lead-in heading left).",
        ]
    return [
        "odocal UMBmark square",
        f"side {track.side_mm:g} mm; reference lines {track.mark_width_mm:g} mm, extended "
        f"{track.corner_mark_mm:g} mm past the corners; scale {track.scale:.4f}",
        "Place the robot centre on the origin (lower left): CCW heading right, CW heading up.",
        "Graduations at the origin: 1 mm steps (+-50 mm) for reading the end error.",
    ]


def labels(track: Drawable) -> list[tuple[float, float, str]]:
    """Guide labels ``(x, y, text)`` (track frame, mm): tick ids and start poses, for the
    UMBmark square the origin and the two start headings, for the target S and its lines."""
    if isinstance(track, PoseTarget):
        h = track.half_span_mm * track.scale + 4.0
        out = [(-8.0, -ROBOT_RADIUS_MM - 8.0, "S")]
        return out + [(ln.centre_mm * track.scale - 3.0, h, f"L{k}")
                      for k, ln in enumerate(track.lines)]  # fmt: skip
    if isinstance(track, Station):
        x, y, _ = track.start_pose()
        sx = track.umbmark_start()[0]
        return [
            (float(x) - 12.0, float(y) - ROBOT_RADIUS_MM - 7.0, "CCW start"),
            (float(sx) + 4.0, 6.0, "S"),
            (float(sx) - track.square_side_mm * track.scale + 6.0, -20.0, "CCW square"),
            (float(sx) - track.square_side_mm * track.scale + 6.0, 16.0, "CW square"),
        ]
    if isinstance(track, UMBmarkSquare):
        return [(44.0, 8.0, "CCW"), (8.0, 44.0, "CW"), (-60.0, -66.0, "origin (start)")]
    out = []
    ticks = track.ticks("ccw")
    mid = float(np.mean(ticks.centre[:, 1])) if len(ticks.centre) else 0.0
    reach = 0.5 * track.tick_length_mm * track.scale + 7.0
    for i, (x, y) in enumerate(ticks.centre):
        out.append((float(x) - 3.0, float(y) + (reach if y > mid else -reach - 3.0), f"T{i}"))
    for d in DIRECTIONS:
        x, y, _ = track.start_pose(d)
        dy = ROBOT_RADIUS_MM + 4.0 if y > mid else -ROBOT_RADIUS_MM - 7.0
        out.append((float(x) - 12.0, float(y) + dy, f"{d.upper()} start"))
    return out


def svg_size_mm(track: Drawable, margin_mm: float = 15.0) -> tuple[float, float]:
    """Page size of :func:`track_svg`: the track's bbox plus margins plus the legend band."""
    x0, y0, x1, y1 = track.bbox()
    legend_height = 8.0 + 7 + 5 * (len(legend(track)) - 1) + 6
    return (x1 - x0 + 2 * margin_mm, y1 - y0 + 2 * margin_mm + legend_height)


def _points(a: FloatArray) -> str:
    return " ".join(f"{x:.3f},{-y:.3f}" for x, y in a)


def _arc_path(c: FloatArray, r_in: float, r_out: float, a0: float, a1: float) -> str:
    """SVG path of an annulus sector (track frame, y flipped), split into <= 90° arcs."""
    n = max(1, math.ceil((a1 - a0) / (np.pi / 2) - 1e-9))
    angs = np.linspace(a0, a1, n + 1)

    def p(r: float, a: float) -> str:
        return f"{c[0] + r * math.cos(a):.3f},{-(c[1] + r * math.sin(a)):.3f}"

    d = [f"M {p(r_out, angs[0])}"]
    d += [f"A {r_out:.3f} {r_out:.3f} 0 0 0 {p(r_out, a)}" for a in angs[1:]]
    d.append(f"L {p(r_in, angs[-1])}")
    d += [f"A {r_in:.3f} {r_in:.3f} 0 0 1 {p(r_in, a)}" for a in angs[-2::-1]]
    return " ".join(d) + " Z"


def _drawing(track: Drawable) -> list[str]:
    """The ink (straights as polygons, arcs as paths), then the grey marks and labels."""
    pieces = track.pieces()
    body = []
    for poly in pieces.outlines()[: len(pieces.centre)]:
        body.append(f'<polygon points="{_points(poly[:-1])}" fill="black"/>')
    for c, r, m, hs, hw in pieces.arcs():
        body.append(f'<path d="{_arc_path(c, r - hw, r + hw, m - hs, m + hs)}" fill="black"/>')
    for poly in track.marks():
        body.append(
            f'<polyline points="{_points(poly)}" fill="none" stroke="#9a9a9a" stroke-width="0.4"/>'
        )
    for x, y, label in labels(track):
        body.append(
            f'<text x="{x:.3f}" y="{-y:.3f}" font-size="5" fill="#9a9a9a">{escape(label)}</text>'
        )
    return body


def _legend_block(lines: list[str], x0: float, ty: float, scale: float) -> list[str]:
    """The legend's text from page y ``ty`` down, then the check bar of ``100 × scale`` mm."""
    text = [
        f'<text x="{x0:.3f}" y="{ty:.3f}" font-size="6" font-weight="bold">'
        f"{escape(lines[0])}</text>"
    ]
    for i, line in enumerate(lines[1:]):
        text.append(
            f'<text x="{x0:.3f}" y="{ty + 7 + 5 * i:.3f}" font-size="4">{escape(line)}</text>'
        )
    bar_y = ty + 7 + 5 * (len(lines) - 1) + 1
    bar = 100.0 * scale
    text.append(f'<rect x="{x0:.3f}" y="{bar_y:.3f}" width="{bar:.3f}" height="3" fill="black"/>')
    text.append(
        f'<text x="{x0 + bar + 3:.3f}" y="{bar_y + 3:.3f}" font-size="4">'
        f"check: this bar is {bar:.1f} mm when printed at 100 %</text>"
    )
    return text


def track_svg(track: Drawable, margin_mm: float = 15.0) -> str:
    """A 1:1 printable SVG (mm units): black ink, grey guides, legend and a 100 mm check bar.

    Print at 100 % (no "fit to page"); the bar must measure 100 mm (scaled by ``scale``).

    Parameters
    ----------
    track
        The track to draw (its printed geometry, scale included).
    margin_mm
        White margin around the drawing and its legend.

    Returns
    -------
    str
        The SVG document.
    """
    x0, y0, x1, y1 = track.bbox()
    w, h = svg_size_mm(track, margin_mm)
    vx, vy = x0 - margin_mm, -y1 - margin_mm  # svg y = -track y
    lines = legend(track)
    text = _legend_block(lines, x0, -y0 + margin_mm + 8.0, track.scale)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w:.3f}mm" '
        f'height="{h:.3f}mm" viewBox="{vx:.3f} {vy:.3f} {w:.3f} {h:.3f}" '
        'font-family="sans-serif">\n'
        f"<title>{escape(lines[0])}</title>\n"
        f'<rect x="{vx:.3f}" y="{vy:.3f}" width="{w:.3f}" height="{h:.3f}" fill="white"/>\n'
        + "\n".join(_drawing(track) + text)
        + "\n</svg>\n"
    )


def write_track_files(
    out: Path,
    *,
    straight_mm: float = 500.0,
    arc_radius_mm: float = 150.0,
    side_mm: float = 500.0,
    strip_mm: float = 500.0,
    approach_mm: float = 300.0,
) -> list[str]:
    """``circuit.svg``, ``strip.svg``, ``square.svg``, ``station.svg`` and ``target.svg`` in
    ``out`` (created); one line per file with its printed size. ValueError (naming the station)
    when the station cannot be laid out with these dimensions."""
    circuit = Circuit(straight_mm=straight_mm, arc_radius_mm=arc_radius_mm)
    try:
        station = Station(circuit=circuit, approach_mm=approach_mm, square_side_mm=side_mm)
    except ValueError as exc:
        raise ValueError(f"station: {exc}") from None
    out.mkdir(parents=True, exist_ok=True)
    said = []
    for name, track in (
        ("circuit", circuit),
        ("strip", LinearStrip(length_mm=strip_mm)),
        ("square", UMBmarkSquare(side_mm=side_mm)),
        ("station", station),
        ("target", station.target),
    ):
        path = out / f"{name}.svg"
        path.write_text(track_svg(track))
        w, h = svg_size_mm(track)
        said.append(
            f"{path}: {w:.0f} x {h:.0f} mm; print at 100 % (the legend bar must measure 100 mm)"
        )
    return said
