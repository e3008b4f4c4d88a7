"""Printed track geometry: sections, ticks, start poses, scale, pieces, polylines, transforms."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from odocal.schemas.tracks import (
    Circuit,
    LinearStrip,
    Track,
    UMBmarkSquare,
    direction_of,
    pose_track_to_world,
    pose_world_to_track,
    track_to_world,
    world_to_track,
)
from odocal.simswarm.ink import piece_bounds, track_coverage

ALL = [Circuit(), LinearStrip(), UMBmarkSquare(), Circuit(arc_radius_mm=120.0, scale=1.02)]


def polyline_length(p: np.ndarray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


# ----------------------------------------------------------------------------- circuit


def test_circuit_centreline_length_and_ticks() -> None:
    c = Circuit()
    assert c.path_length_mm() == pytest.approx(1000 + math.pi * 150, abs=1e-9)
    (line,) = c.centreline()
    # the polyline includes both 200 mm leads; 1-degree chords shorten the arc by ~6e-3 mm
    assert polyline_length(line) - 400 == pytest.approx(1000 + math.pi * 150, abs=0.01)
    t = c.ticks("ccw")
    np.testing.assert_allclose(t.centre, [[0, 0], [500, 0], [500, 300], [0, 300]])
    np.testing.assert_allclose(t.s, [0, 500, 500 + 150 * math.pi, 1000 + 150 * math.pi])
    np.testing.assert_allclose(t.heading, [0, 0, math.pi, math.pi])
    # the ticks sit on section boundaries: the arc starts/ends exactly at T1 and T2
    assert np.isclose(line, [500, 0]).all(1).any() and np.isclose(line, [500, 300]).all(1).any()
    cw = c.ticks("cw")
    np.testing.assert_allclose(cw.centre, t.centre[::-1])
    np.testing.assert_allclose(cw.s, t.s)


def test_circuit_start_poses_and_sections() -> None:
    c = Circuit()
    np.testing.assert_allclose(c.start_pose("ccw"), [-150, 0, 0])
    np.testing.assert_allclose(c.start_pose(1), [-150, 300, 0])
    for d, sign in (("ccw", 1), ("cw", -1)):
        s = c.sections(d)
        assert [x.kind for x in s] == ["straight", "turn", "straight"]
        assert s[0].length_mm == s[2].length_mm == 500.0
        assert s[1].angle_rad == pytest.approx(sign * math.pi)
        assert s[1].radius_mm == 150.0
    # cw is the mirror image of ccw about y = R: mirrored start pose, same first-tick distance
    ccw, cw = c.start_pose("ccw"), c.start_pose("cw")
    assert cw[1] == 2 * 150 - ccw[1] and cw[0] == ccw[0]
    assert c.ticks("cw").centre[0][0] - cw[0] == c.ticks("ccw").centre[0][0] - ccw[0] == 150
    # the start poses are on the lead-in line, robot fully before the first tick
    for d in ("ccw", "cw"):
        p = c.start_pose(d)
        assert track_coverage(c, p[:2], 4.0) == pytest.approx(1.0)


def test_scale_scales_every_printed_dimension_but_not_the_nominal() -> None:
    k = 1.013
    a, b = Circuit(), Circuit(scale=k)
    ia, ib = a.pieces(), b.pieces()
    for name in (
        "centre",
        "half_length",
        "half_width",
        "arc_centre",
        "arc_radius",
        "arc_half_width",
    ):
        np.testing.assert_allclose(getattr(ib, name), k * getattr(ia, name), err_msg=name)
    np.testing.assert_allclose(ib.arc_half_sweep, ia.arc_half_sweep)
    np.testing.assert_allclose(b.ticks().centre, k * a.ticks().centre)
    np.testing.assert_allclose(b.ticks().s, k * a.ticks().s)
    np.testing.assert_allclose(b.start_pose("cw")[:2], k * a.start_pose("cw")[:2])
    assert b.path_length_mm() == pytest.approx(k * a.path_length_mm())
    assert b.sections() == a.sections()  # estimators use the nominal design
    np.testing.assert_allclose(piece_bounds(b.pieces(), 0), k * piece_bounds(a.pieces(), 0))
    s, u = LinearStrip(scale=k), UMBmarkSquare(scale=k)
    assert np.diff(s.ticks().centre[:, 0])[0] == pytest.approx(500 * k)
    np.testing.assert_allclose(u.pieces().half_length, k * UMBmarkSquare().pieces().half_length)


# ---------------------------------------------------------------------- strip and square


def test_linear_strip() -> None:
    s = LinearStrip()
    np.testing.assert_allclose(s.ticks().centre, [[0, 0], [500, 0]])
    np.testing.assert_allclose(s.start_pose("ccw"), [-150, 0, 0])
    np.testing.assert_allclose(s.start_pose("cw"), [650, 0, math.pi])
    np.testing.assert_allclose(s.ticks("cw").centre, [[500, 0], [0, 0]])
    assert s.sections() == (s.sections()[0],) and s.sections()[0].length_mm == 500
    assert polyline_length(s.centreline()[0]) == pytest.approx(900)
    assert track_coverage(s, [250, 0], 4) == 1.0 and track_coverage(s, [250, 30], 4) == 0.0


def test_umbmark_square() -> None:
    u = UMBmarkSquare()
    np.testing.assert_allclose(u.start_pose("ccw"), [0, 0, 0])
    np.testing.assert_allclose(u.start_pose("cw"), [0, 0, math.pi / 2])
    for d, sign in (("ccw", 1), ("cw", -1)):
        secs = u.sections(d)
        assert len(secs) == 8
        assert sum(x.length_mm for x in secs if x.kind == "straight") == 2000
        assert sum(x.angle_rad for x in secs) == pytest.approx(sign * 2 * math.pi)
    # reference lines through every corner, extended past it
    for x, y in [(0, 0), (500, 0), (500, 500), (0, 500)]:
        assert track_coverage(u, [x, y], 0.5) == pytest.approx(1.0)
        assert track_coverage(u, [x - 30, y], 0.5) == pytest.approx(1.0)
        assert track_coverage(u, [x + 5, y + 5], 0.5) == 0.0
    assert len(u.ticks().centre) == 0


def test_polylines_for_rerun() -> None:
    for t in ALL:
        pl = t.polylines()
        assert set(pl) == {"centreline", "ticks", "outline", "marks"}
        for arrays in pl.values():
            for a in arrays:
                assert a.ndim == 2 and a.shape[1] == 2 and np.isfinite(a).all()
    c = Circuit().polylines()
    assert len(c["ticks"]) == 4
    for seg in c["ticks"]:
        assert polyline_length(seg) == pytest.approx(120)
    for o in c["outline"]:
        np.testing.assert_allclose(o[0], o[-1])  # closed


# ------------------------------------------------------------------- schema and bounds


def test_tracks_convert_from_scenario_tables() -> None:
    t = msgspec.convert({"kind": "circuit", "arc_radius_mm": 120, "scale": 1.01}, Track)
    assert t == Circuit(arc_radius_mm=120.0, scale=1.01)
    assert msgspec.convert({"kind": "umbmark"}, Track) == UMBmarkSquare()
    with pytest.raises(msgspec.ValidationError, match="arc_radius_mm"):
        msgspec.convert({"kind": "circuit", "arc_radius_mm": 20}, Track)
    with pytest.raises(msgspec.ValidationError, match="scale"):
        msgspec.convert({"kind": "linear", "scale": 1.5}, Track)
    with pytest.raises(msgspec.ValidationError, match="radius"):
        msgspec.convert({"kind": "circuit", "radius": 150}, Track)
    with pytest.raises(ValueError, match="start_offset_mm"):
        Circuit(start_offset_mm=300.0)
    assert direction_of(0) == "ccw" and direction_of(1) == "cw" and direction_of("cw") == "cw"
    with pytest.raises(ValueError, match="direction"):
        direction_of("left")


# ------------------------------------------------------------------------- transforms


def test_transforms_round_trip_and_known_values() -> None:
    rng = np.random.default_rng(5)
    placement = np.array([100.0, 50.0, math.pi / 2])
    np.testing.assert_allclose(track_to_world([10.0, 0.0], placement), [100.0, 60.0])
    np.testing.assert_allclose(world_to_track([100.0, 60.0], placement), [10.0, 0.0], atol=1e-12)
    pl = np.c_[rng.normal(0, 100, (7, 2)), rng.uniform(-4, 4, 7)]
    pts = rng.normal(0, 300, (7, 5, 2))
    back = world_to_track(track_to_world(pts, pl[:, None, :]), pl[:, None, :])
    np.testing.assert_allclose(back, pts, atol=1e-9)
    poses = np.c_[rng.normal(0, 300, (7, 2)), rng.uniform(-4, 4, 7)]
    w = pose_track_to_world(poses, pl)
    np.testing.assert_allclose(pose_world_to_track(w, pl), poses, atol=1e-9)
    np.testing.assert_allclose(w[:, :2], track_to_world(poses[:, :2], pl))
