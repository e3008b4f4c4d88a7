"""The printable tracks (:mod:`odocal.coordinator.results.track_svg`): 1:1, byte-stable."""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from odocal.coordinator.results.track_svg import svg_size_mm, track_svg
from odocal.schemas.station import PoseTarget, Station
from odocal.schemas.tracks import Circuit, LinearStrip, Track, UMBmarkSquare

SVG_NS = "{http://www.w3.org/2000/svg}"
ALL = [Circuit(), LinearStrip(), UMBmarkSquare(), Circuit(arc_radius_mm=120.0, scale=1.02)]


def _svg_arc_centre(x1, y1, rx, large, sweep, x2, y2):  # SVG 1.1 F.6.5, circular arcs
    mx, my = (x1 - x2) / 2, (y1 - y2) / 2
    k = math.sqrt(max(rx * rx - mx * mx - my * my, 0.0) / (mx * mx + my * my))
    if large == sweep:
        k = -k
    return (x1 + x2) / 2 + k * my, (y1 + y2) / 2 - k * mx


@pytest.mark.parametrize("track", ALL, ids=lambda t: f"{type(t).__name__}-{t.scale}")
def test_svg_is_well_formed_and_1_to_1(track: Track) -> None:
    svg = track_svg(track, margin_mm=15.0)
    root = ET.fromstring(svg)
    assert root.tag == f"{SVG_NS}svg"
    w, h = (float(root.attrib[k].removesuffix("mm")) for k in ("width", "height"))
    assert root.attrib["width"].endswith("mm") and root.attrib["height"].endswith("mm")
    vb = [float(v) for v in root.attrib["viewBox"].split()]
    assert vb[2:] == pytest.approx([w, h])  # 1 user unit = 1 mm
    x0, y0, x1, y1 = track.bbox()
    assert w == pytest.approx(x1 - x0 + 30, abs=1e-3)
    assert h > y1 - y0 + 30  # plus the legend band
    assert (w, h) == pytest.approx(svg_size_mm(track, 15.0), abs=1e-3)
    texts = " ".join(t.text or "" for t in root.iter(f"{SVG_NS}text"))
    assert "odocal" in texts and f"scale {track.scale:.4f}" in texts
    # the check bar is 100 mm (times the print scale)
    bars = [r for r in root.iter(f"{SVG_NS}rect") if r.attrib.get("height") == "3"]
    assert float(bars[0].attrib["width"]) == pytest.approx(100 * track.scale)
    labels = [t.text for t in root.iter(f"{SVG_NS}text")]
    assert "CCW start" in labels or "CCW" in labels
    for t in root.iter(f"{SVG_NS}text"):
        x, y = float(t.attrib["x"]), float(t.attrib["y"])
        assert vb[0] <= x <= vb[0] + vb[2] and vb[1] + 4 <= y <= vb[1] + vb[3]
    # every ink piece is drawn, all inside the page
    ink = track.pieces()
    shapes = list(root.iter(f"{SVG_NS}polygon")) + list(root.iter(f"{SVG_NS}path"))
    assert len(shapes) == len(ink.centre) + len(ink.arc_centre)
    for poly in root.iter(f"{SVG_NS}polygon"):
        xy = np.array([p.split(",") for p in poly.attrib["points"].split()], float)
        assert (xy[:, 0] >= vb[0]).all() and (xy[:, 0] <= vb[0] + vb[2]).all()
        assert (xy[:, 1] >= vb[1]).all() and (xy[:, 1] <= vb[1] + vb[3]).all()


def test_svg_arc_is_the_printed_annulus() -> None:
    c = Circuit()
    root = ET.fromstring(track_svg(c))
    (path,) = root.iter(f"{SVG_NS}path")
    tok = path.attrib["d"].split()
    pen, i, arcs = None, 0, 0
    while i < len(tok):
        if tok[i] in "ML":
            pen = (float(tok[i + 1].split(",")[0]), float(tok[i + 1].split(",")[1]))
            i += 2
        elif tok[i] == "A":
            rx, large, sweep = float(tok[i + 1]), int(tok[i + 4]), int(tok[i + 5])
            end = tuple(float(v) for v in tok[i + 6].split(","))
            cx, cy = _svg_arc_centre(*pen, rx, large, sweep, *end)
            assert (cx, cy) == pytest.approx((500.0, -150.0), abs=1e-3)  # svg y = -track y
            assert rx in (pytest.approx(159.5), pytest.approx(140.5))
            # the arc bulges to +x (the U's closed end), never towards the straights
            a1 = math.atan2(pen[1] - cy, pen[0] - cx)
            a2 = math.atan2(end[1] - cy, end[0] - cx)
            d = (a2 - a1) % (2 * math.pi) if sweep else -((a1 - a2) % (2 * math.pi))
            assert abs(d) == pytest.approx(math.pi / 2)
            assert cx + rx * math.cos(a1 + d / 2) > 500 + 0.7 * rx
            pen, i, arcs = end, i + 7, arcs + 1
        else:
            i += 1
    assert arcs == 4  # 180 degrees in two quarter-arcs, outer and inner


#: SHA-256 (first 32 hex digits) of the SVG of each track at the default margin and at 5 mm:
#: the drawing is the printed artefact, so any byte of it changing must be deliberate.
GOLDEN = [
    (Circuit(), "8280b6adc059d0a4809743a726d57045", "478b7b19b5fc65c9cfc42559d54fe9fd"),
    (LinearStrip(), "cc1f4dc93b436517066ed8006309514a", "677e8f9155f9cd809d9413351671655a"),
    (UMBmarkSquare(), "009fed93291096730f69d330317d2418", "3a6f640e9dddab4eb117bca64e3284cc"),
    (
        Circuit(scale=1.013, straight_mm=400),
        "c1dbbc9f668325422b661fb1ca15587c",
        "6dfe6ad301a8585fa16df865473b26d6",
    ),
    (
        LinearStrip(scale=0.987, length_mm=700),
        "ff704dde6f3b07343c07d93cb245a659",
        "4093e834d0d2cfa07455a8ee64ff5789",
    ),
    (
        UMBmarkSquare(scale=1.02, side_mm=800),
        "2f448c50670ba6ed26042458cedf53d2",
        "ea3488c3401b73e4f249abe8bfad39aa",
    ),
]


@pytest.mark.parametrize(("track", "default", "narrow"), GOLDEN, ids=lambda v: str(v)[:24])
def test_svg_bytes_are_stable(track: Track, default: str, narrow: str) -> None:
    def digest(svg: str) -> str:
        return hashlib.sha256(svg.encode()).hexdigest()[:32]

    assert digest(track_svg(track)) == default
    assert digest(track_svg(track, margin_mm=5.0)) == narrow


STATION_DRAWINGS = [Station(), Station().target, Station(approach_mm=400.0, square_side_mm=600.0)]


@pytest.mark.parametrize("drawing", STATION_DRAWINGS, ids=lambda d: type(d).__name__)
def test_station_and_target_svg_are_1_to_1_with_every_piece(drawing: Station | PoseTarget) -> None:
    root = ET.fromstring(track_svg(drawing))
    w, h = (float(root.attrib[k].removesuffix("mm")) for k in ("width", "height"))
    vb = [float(v) for v in root.attrib["viewBox"].split()]
    assert vb[2:] == pytest.approx([w, h]) and (w, h) == pytest.approx(svg_size_mm(drawing))
    ink = drawing.pieces()
    shapes = list(root.iter(f"{SVG_NS}polygon")) + list(root.iter(f"{SVG_NS}path"))
    assert len(shapes) == len(ink.centre) + len(ink.arc_centre)
    texts = [t.text or "" for t in root.iter(f"{SVG_NS}text")]
    assert any("odocal" in t for t in texts) and "S" in texts
    assert any("line 1: 380 mm from S at 8.5 deg" in t for t in texts)
    # the target's lines as printed: polygons whose svg x spans the design (target frame, or
    # the station frame's -x from S)
    polys = [np.array([p.split(",") for p in g.attrib["points"].split()], float)
             for g in root.iter(f"{SVG_NS}polygon")]  # fmt: skip
    for poly in polys:
        assert (poly[:, 0] >= vb[0]).all() and (poly[:, 0] <= vb[0] + vb[2]).all()
        assert (poly[:, 1] >= vb[1]).all() and (poly[:, 1] <= vb[1] + vb[3]).all()
    target = drawing if isinstance(drawing, PoseTarget) else drawing.target
    spans = [float(np.ptp(p[:, 1])) for p in polys]  # the lines across: 880 mm
    assert sum(abs(s - 2 * target.half_span_mm) < 1e-3 for s in spans) == 2


def test_tracks_command_writes_station_and_target(tmp_path) -> None:
    from odocal.coordinator.cli import main

    assert main(["tracks", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["circuit.svg", "square.svg", "station.svg", "strip.svg", "target.svg"]
    assert (tmp_path / "target.svg").read_text() == track_svg(Station().target)
    assert main(["tracks", str(tmp_path / "bad"), "--approach", "150"]) == 2


STATION_GOLDEN = [
    (Station(), "a4197c31fd6eaab6b8ec62776430664d", "fc34af175362fd3e70703cf3586ac91e"),
    (PoseTarget(), "173ad7cb4e62b3a82d64e5f3ff6ce652", "a92dd7ca4d845ee3bd2e7dc20489c371"),
]


@pytest.mark.parametrize(
    ("drawing", "default", "narrow"), STATION_GOLDEN, ids=lambda v: str(v)[:24]
)
def test_station_svg_bytes_are_stable(drawing, default: str, narrow: str) -> None:
    def digest(svg: str) -> str:
        return hashlib.sha256(svg.encode()).hexdigest()[:32]

    assert digest(track_svg(drawing)) == default
    assert digest(track_svg(drawing, margin_mm=5.0)) == narrow
