"""Line sensor model: geometry, raster lookup, readings (:mod:`odocal.simswarm.sensors`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas.tracks import Circuit, LinearStrip, UMBmarkSquare
from odocal.simswarm.ink import track_coverage
from odocal.simswarm.sensors import (
    Lighting,
    LineSensors,
    SensorGeometry,
    sensor_points,
)


def test_sensor_points_follow_the_pose() -> None:
    g = SensorGeometry()
    np.testing.assert_allclose(sensor_points([[0.0, 0.0, 0.0]], g)[0], g.offsets())
    p = sensor_points([[10.0, 20.0, math.pi / 2]], g)[0]
    np.testing.assert_allclose(p, np.c_[10 - g.offsets()[:, 1], 20 + g.offsets()[:, 0]])
    assert g.lateral_mm[0] > 0 > g.lateral_mm[4]  # DN1 on the robot's left
    ls = LineSensors([LinearStrip()])
    rng = np.random.default_rng(0)
    poses = np.c_[rng.normal(0, 100, (9, 2)), rng.uniform(-4, 4, 9)]
    np.testing.assert_allclose(ls.points(poses), sensor_points(poses, g))


def test_raster_matches_exact_coverage() -> None:
    rng = np.random.default_rng(1)
    tracks = [Circuit(), LinearStrip(), UMBmarkSquare()]
    ls = LineSensors(tracks)
    for t, track in enumerate(tracks):
        poses = np.c_[
            rng.uniform(-260, 720, 4000), rng.uniform(-120, 620, 4000), rng.uniform(-4, 4, 4000)
        ]
        exact = track_coverage(track, ls.points(poses), 4.0)
        got = ls.coverage(poses, t)
        assert np.abs(got - exact).max() < 6e-3
        mid = (exact > 0.2) & (exact < 0.8)  # around the detection threshold
        assert mid.sum() > 10 and np.abs(got - exact)[mid].max() < 4e-3
        np.testing.assert_array_equal(ls.coverage(poses, np.full(4000, t)), got)
        np.testing.assert_allclose(ls.coverage_at(ls.points(poses), t), got, atol=1e-12)
    # per-robot tracks and "no track"
    poses = np.array([[250.0, 0.0, 0.0]] * 3)
    cov = ls.coverage(poses, np.array([1, -1, 0]))
    assert cov[0, 2] == pytest.approx(1.0) and (cov[1] == 0).all()
    far = ls.coverage(np.array([[5000.0, -3000.0, 0.0]]), 0)
    assert (far == 0).all()


def test_per_sensor_footprint_radii() -> None:
    g = SensorGeometry(footprint_radius_mm=(2.0, 4.0, 4.0, 4.0, 6.0))
    ls = LineSensors([LinearStrip()], geometry=g)
    # put every sensor 1 mm outside the left edge of the tick at x = 0
    poses = np.array([[-9.5 - 1.0 - f, 0.0, 0.0] for f in g.forward_mm])
    cov = ls.coverage(poses, 0)
    pts = ls.points(poses)
    for j, r in enumerate(g.footprint_radius_mm):
        assert cov[j, j] == pytest.approx(
            float(track_coverage(LinearStrip(), pts[j, j], r)), abs=2e-3
        )
    assert cov[0, 0] < cov[4, 4]


# ---------------------------------------------------------------------------- readings


def test_readings_model_and_determinism() -> None:
    ls = LineSensors([LinearStrip()])
    rng = np.random.default_rng(2)
    light = ls.draw_lighting(rng, 4000)
    p = ls.response
    assert light.offset.mean() == pytest.approx(p.ambient_mean, abs=3)
    common = light.offset.mean(1)
    assert common.std() == pytest.approx(
        math.hypot(p.ambient_sd_run, p.ambient_sd_sensor / math.sqrt(5)), rel=0.05
    )
    assert (light.gain / p.gain - 1).std() == pytest.approx(p.gain_sd_run, rel=0.05)
    n = 200
    on_line = np.c_[np.full(n, 250.0), np.zeros(n), np.zeros(n)]  # DN3 on the line
    fixed = Lighting(np.full((n, 5), 100.0), np.full((n, 5), 800.0))
    v = ls.read(on_line, 0, fixed, rng)
    assert v.dtype == float and (v == np.rint(v)).all() and v.min() >= 0 and v.max() <= 1000
    assert v[:, 2].mean() == pytest.approx(900, abs=3)  # 100 + 800 * 1
    assert v[:, 2].std() == pytest.approx(p.noise_sd, rel=0.15)
    assert v[:, 0].mean() == pytest.approx(100, abs=3)  # DN1 on white paper
    # a fixed number of draws, the same stream for the same seed
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    ls.read(on_line, 0, fixed, a)
    b.standard_normal((n, 5))
    assert a.standard_normal() == b.standard_normal()
    r1 = ls.read(on_line, 0, fixed, np.random.default_rng(4))
    r2 = ls.read(on_line, 0, fixed, np.random.default_rng(4))
    np.testing.assert_array_equal(r1, r2)
    clipped = ls.read(on_line, 0, Lighting(np.full((n, 5), 300.0), np.full((n, 5), 900.0)), rng)
    assert clipped[:, 2].max() == 1000


# -------------------------------------------------------------------------- edge rule


def test_sparse_raster_scales_with_ink_not_extent() -> None:
    big = UMBmarkSquare(side_mm=2000.0)
    ls = LineSensors([big])
    assert ls.raster_nbytes < 8e6  # a dense 0.5 mm grid would be 70 MB
    rng = np.random.default_rng(8)
    pts = np.c_[rng.uniform(-80, 2080, (3000, 1)), rng.uniform(-80, 2080, (3000, 1))]
    pts = np.repeat(pts[:, None, :], 5, 1)
    pts[::3, :, 1] = rng.uniform(-3, 3, (1000, 1))  # a third near the bottom side
    exact = track_coverage(big, pts, 4.0)
    assert (exact > 0).sum() > 500
    np.testing.assert_allclose(ls.coverage_at(pts, 0), exact, atol=6e-3)
