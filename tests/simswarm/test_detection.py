"""The firmware's sensor rules (:mod:`odocal.simswarm.detection`): rising edges, line position,
where a tick is detected — on readings from the sensor model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas.tracks import Circuit, LinearStrip
from odocal.simswarm.detection import (
    EdgeDetector,
    edge_penetration_mm,
    edge_step,
    line_offset_mm,
    line_position,
    steady_arc_turn,
)
from odocal.simswarm.sensors import (
    OUTER,
    Lighting,
    LineSensors,
    SensorGeometry,
    SensorResponse,
)

SPEED = 70.0  # mm/s, the seed's speed
DT = 0.005  # 200 Hz control rate
STEP = SPEED * DT  # 0.35 mm per sample


@pytest.fixture(scope="module")
def strip_sensors() -> LineSensors:
    return LineSensors([LinearStrip(), Circuit()])


def drive_straight(
    sensors: LineSensors,
    lighting: Lighting,
    rng: np.random.Generator,
    lateral_mm: np.ndarray,
    heading: np.ndarray | float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Robots (one per row of ``lighting``) drive +x along the strip; returns, per robot and
    outer sensor, the sensor's x at every rising edge (list per channel) and the edge count."""
    n = len(lateral_mm)
    x = np.arange(-150.0, 700.0, STEP)
    det = EdgeDetector(n)
    edges_x: list[list[list[float]]] = [[[], []] for _ in range(n)]
    for xi in x:
        poses = np.c_[np.full(n, xi), lateral_mm, np.broadcast_to(heading, (n,))]
        v = sensors.read(poses, 0, lighting, rng)
        e = det.update(v[:, list(OUTER)])
        if e.any():
            pts = sensors.points(poses)
            for i, ch in zip(*np.nonzero(e), strict=True):
                edges_x[i][ch].append(float(pts[i, OUTER[ch], 0]))
    counts = np.array([[len(c) for c in row] for row in edges_x])
    return edges_x, counts


# ---------------------------------------------------------------------------- geometry


def test_edge_rule_with_hysteresis() -> None:
    s = np.full(3, -1, np.int8)
    s, e = edge_step(s, [0, 600, 400])  # first sample only sets the state
    assert not e.any() and s.tolist() == [0, 1, 0]
    s, e = edge_step(s, [500, 350, 499])
    assert e.tolist() == [True, False, False] and s.tolist() == [1, 1, 0]
    s, e = edge_step(s, [301, 300, 1000])
    assert e.tolist() == [False, False, True] and s.tolist() == [1, 0, 1]
    s, e = edge_step(s, [600, 500, 200])
    assert e.tolist() == [False, True, False]
    det = EdgeDetector(2)
    det.update(np.array([[0, 0], [0, 0]]))
    det.reset(np.array([True, False]))
    assert det.state.tolist() == [[-1, -1], [0, 0]]
    with pytest.raises(ValueError, match="fall"):
        EdgeDetector(1, rise=300, fall=300)


def test_noise_hovering_at_the_threshold_gives_one_edge() -> None:
    rng = np.random.default_rng(3)
    det = EdgeDetector(500, 2)
    det.update(np.zeros((500, 2)))
    total = np.zeros((500, 2), int)
    for _ in range(1000):
        total += det.update(500 + 30 * rng.standard_normal((500, 2)))  # 2.5x the default sd
    assert (total == 1).all()


def test_driving_over_ticks_gives_one_edge_per_tick_and_outer_sensor(strip_sensors) -> None:
    rng = np.random.default_rng(4)
    n = 24
    noisy = LineSensors(
        [LinearStrip()], response=SensorResponse(noise_sd=35.0, ambient_sd_run=80.0)
    )
    for sensors in (strip_sensors, noisy):
        light = sensors.draw_lighting(rng, n)
        edges, counts = drive_straight(
            sensors, light, rng, rng.normal(0, 5, n), rng.normal(0, 0.02, n)
        )
        assert (counts == 2).all()  # two ticks, each seen once by DN1 and by DN5
        for row in edges:
            for xs in row:
                assert -12 < xs[0] < -7 and 488 < xs[1] < 493  # at the leading edges (±9.5)


def test_rising_edge_distance_is_robust_to_ambient_light(strip_sensors) -> None:
    """The seed's Fig. 2 argument: where an edge fires depends on the ambient offset, the
    distance between two rising edges does not."""
    rng = np.random.default_rng(5)
    offsets = np.linspace(-150, 250, 9)
    n = len(offsets)
    gain = np.full((n, 5), 940.0)
    light = Lighting(np.repeat(offsets[:, None], 5, 1), gain)
    quiet = LineSensors([LinearStrip()], response=SensorResponse(noise_sd=0.0))
    for sensors in (quiet, strip_sensors):
        edges, counts = drive_straight(sensors, light, rng, np.zeros(n))
        assert (counts == 2).all()
        first = np.array([[row[ch][0] for ch in range(2)] for row in edges])
        dist = np.array([[row[ch][1] - row[ch][0] for ch in range(2)] for row in edges])
        # the first edge's position does move with ambient light (by > 1 mm over this range),
        # as predicted by the penetration depth δ* = r F⁻¹((rise − a)/g) plus a sampling lag
        assert np.ptp(first) > 1.0
        lag = first - (-9.5 + edge_penetration_mm(offsets, 940.0, 4.0))[:, None]
        slope = np.polyfit(np.repeat(offsets, 2), dist.ravel(), 1)[0]
        assert abs(slope) * np.ptp(offsets) < 0.2  # no trend of the distance with ambient
        if sensors is quiet:  # only sampling: each edge lags by [0, one step)
            assert (lag >= -1e-6).all() and (lag < STEP + 1e-6).all()
            assert np.abs(dist - 500).max() < STEP
        else:  # plus noise jitter, about 12 / (940 F'(0)) = 0.08 mm per edge
            assert np.abs(lag - STEP / 2).max() < 0.5
            assert np.abs(dist - 500).max() < 0.6
            assert abs(dist.mean() - 500) < 0.15


def test_edge_penetration() -> None:
    # default lighting: rise 500 = 30 + 940 / 2, so the edge fires with the disc half covered
    assert edge_penetration_mm(30.0, 940.0, 4.0) == pytest.approx(0.0, abs=1e-3)
    deeper = edge_penetration_mm([-200.0, 0.0, 200.0, 600.0], 940.0, 4.0)
    assert (np.diff(deeper) < 0).all()  # brighter offset: fires earlier
    assert deeper[-1] == -4.0  # above threshold on white paper: at first contact


# ---------------------------------------------------------------------- line position


def test_line_position_like_pololu() -> None:
    v = np.array(
        [
            [0, 0, 1000, 0, 0],
            [1000, 0, 0, 0, 0],
            [0, 0, 0, 0, 1000],
            [0, 500, 500, 0, 0],
            [40, 40, 40, 40, 40],  # lost (nothing > 200)
            [40, 40, 40, 40, 40],
            [0, 0, 1000, 49, 300],  # 49 is below the noise floor
        ]
    )
    last = np.array([0, 0, 0, 0, 1000, 3000, 0])
    pos, new_last = line_position(v, last)
    assert pos.tolist() == [2000, 0, 4000, 1500, 0, 4000, (2000 * 1000 + 4000 * 300) // 1300]
    assert new_last[4] == 1000 and new_last[5] == 3000 and new_last[0] == 2000


def test_line_offset_from_inner_sensors() -> None:
    ls = LineSensors([LinearStrip()], response=SensorResponse(noise_sd=0.0))
    light = Lighting(np.full((1, 5), 30.0), np.full((1, 5), 940.0))
    rng = np.random.default_rng(0)
    lateral = np.linspace(-14, 14, 57)  # robot left of the line: the line is to its right
    est = []
    for e in lateral:
        v = ls.read(np.array([[250.0, e, 0.0]]), 0, light, rng)
        off, seen = line_offset_mm(v, ls.geometry)
        assert seen[0]
        est.append(off[0])
    est = np.array(est)
    assert est[len(est) // 2] == pytest.approx(0.0, abs=1e-9)
    d = np.diff(est)
    assert (d <= 0).all() and (d[np.abs(lateral[1:]) < 11] < 0).all()  # monotone, opposite sign
    assert est[0] > 0 > est[-1]
    v = ls.read(np.array([[250.0, 60.0, 0.0]]), 0, light, rng)
    off, seen = line_offset_mm(v, ls.geometry)
    assert not seen[0] and off[0] == 0.0


# ------------------------------------------------------------------ detection geometry


def test_steady_arc_turn_matches_a_simulated_circle() -> None:
    c = Circuit()
    g = SensorGeometry()
    ls = LineSensors([c], response=SensorResponse(noise_sd=0.0))
    light = Lighting(np.full((1, 5), 30.0), np.full((1, 5), 940.0))  # penetration 0
    r, cx, cy = 150.0, 500.0, 150.0
    ra = math.sqrt(r * r - g.forward_mm[2] ** 2)
    psi = np.arange(0.2, 1.9, 0.0002)  # axle angle about the arc centre, ccw
    poses = np.c_[cx + ra * np.cos(psi), cy + ra * np.sin(psi), psi + math.pi / 2]
    v = ls.read(poses, 0, light, np.random.default_rng(0))
    on_arc = psi < math.pi / 2 - math.asin(40 / r) - 0.05
    np.testing.assert_allclose(v[on_arc, 2], 970, atol=1)  # DN3 stays on the centreline
    up = (v[:, list(OUTER)] >= 500).argmax(0)
    heading_at_edge = poses[up, 2]  # heading change since the entry tick (heading 0)
    expect = steady_arc_turn(c, g)
    np.testing.assert_allclose(heading_at_edge, expect, atol=2 * 0.0002)
    assert (expect < math.pi - 0.15).all()  # far from the nominal α = π


def _resample(line: np.ndarray, ds: float) -> np.ndarray:
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.arange(0, s[-1], ds)
    return np.c_[np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])]


@pytest.mark.parametrize("direction", ["ccw", "cw"])
def test_ideal_follower_round_the_circuit_sees_exactly_the_four_ticks(direction) -> None:
    """DN3 dragged along the centreline (the axle trails it as a tractrix): every outer sensor
    fires exactly once per tick, never on the arc's line; the heading change between the first
    and last tick is π, while the turn section's edges are ≈ :func:`steady_arc_turn` apart."""
    c = Circuit()
    g = SensorGeometry()
    ls = LineSensors([c], response=SensorResponse(noise_sd=0.0))
    light = Lighting(np.full((1, 5), 30.0), np.full((1, 5), 940.0))
    line = c.centreline()[0]
    if direction == "cw":
        line = line[::-1]
    f = g.forward_mm[2]
    start = c.start_pose(direction)
    path = _resample(line, STEP)
    path = path[np.argmin(np.hypot(*(path - start[:2] - [f, 0]).T)) :]
    axle = start[:2].copy()
    det = EdgeDetector(1)
    headings, fired = [], []
    for p in path[:-40]:
        u = p - axle
        axle = p - f * u / np.hypot(*u)
        th = math.atan2(*(p - axle)[::-1])
        headings.append(th)
        e = det.update(
            ls.read(np.array([[*axle, th]]), 0, light, np.random.default_rng(0))[:, [0, 4]]
        )
        fired.append(e[0])
    heading = np.unwrap(headings)
    fired = np.array(fired)
    assert fired.sum(0).tolist() == [4, 4]
    k = [np.nonzero(fired[:, ch])[0] for ch in range(2)]
    th_edges = np.array([heading[k[ch]] for ch in range(2)])  # (channel, tick)
    sign = 1 if direction == "ccw" else -1
    np.testing.assert_allclose(th_edges[:, 3] - th_edges[:, 0], sign * math.pi, atol=2e-3)
    turn = sign * (th_edges[:, 2] - th_edges[:, 1])
    expect = steady_arc_turn(c, g)  # (DN1, DN5) on a ccw run
    if direction == "cw":
        expect = expect[::-1]
    np.testing.assert_allclose(turn, expect, atol=0.01)
