"""The pose fix (:mod:`odocal.coordinator.estimation.pose_fix`): known poses recovered, stated
uncertainty honest, every failure named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.estimation.pose_fix import CrossingNoise, PoseFixError, fix_pose
from odocal.schemas.params import datasheet
from odocal.schemas.scenario_tables import Sensors
from odocal.schemas.station import Crossing, PoseTarget, sensor_crossings, sensor_offsets

TARGET = PoseTarget()
OFFSETS = sensor_offsets(Sensors())
PARAMS = datasheet()
NOISE = CrossingNoise()


def synthetic(
    start: tuple[float, float, float],
    radii: tuple[float, float] = (16.0, 16.0),
    rng: np.random.Generator | None = None,
    noise: CrossingNoise = NOISE,
) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of a straight drive from ``start`` and the true pose at the first one.

    Without ``rng``: every edge at its model position (mean lag, no penetration) and exact
    (fractional) counts. With it: the noise model's draws (penetration per run and per sensor,
    edge jitter, sampling on a 10 ms grid of random phase, counts floored from a random phase).
    """
    travel, _ = sensor_crossings(TARGET, start, OFFSETS)
    th = start[2]
    if rng is None:
        s, enc0 = travel + 0.5 * noise.lag_mm, np.zeros(2)
    else:
        nh = TARGET.normals() @ np.array([math.cos(th), math.sin(th)])
        pen = noise.run_sd_mm * rng.standard_normal() + noise.sensor_sd_mm * rng.standard_normal(5)
        edge = pen[:, None] + noise.edge_sd_mm * rng.standard_normal(travel.shape)
        step = noise.lag_mm
        phase = rng.uniform(0, step)
        s = phase + step * np.ceil((travel + edge / nh - phase) / step)
        enc0 = rng.uniform(0, 1, 2)
    per_mm = PARAMS.counts_per_rev / (2 * math.pi * np.asarray(radii))
    counts = enc0 + s[..., None] * per_mm  # (5, K, 2)
    if rng is not None:
        counts = np.floor(counts)
    rows = [(k, j, *counts[j, k]) for j in range(5) for k in range(len(TARGET.lines))]
    s0 = s.min()
    truth = np.array([start[0] + s0 * math.cos(th), start[1] + s0 * math.sin(th), th])
    return np.array(rows, float), truth


@pytest.mark.parametrize(
    "start",
    [
        (0, 0, 0),
        (-200, 200, math.radians(15)),
        (200, -200, math.radians(-15)),
        (-120, -180, math.radians(8)),
        (150, 60, math.radians(-3)),
    ],  # fmt: skip
)
def test_noise_free_crossings_give_the_exact_pose(start) -> None:
    rows, truth = synthetic(start, radii=(16.2, 16.3))  # an uncalibrated drive: g_l != g_r
    fix = fix_pose(rows, TARGET, PARAMS, OFFSETS)
    np.testing.assert_allclose(fix.pose, truth, atol=1e-6)
    np.testing.assert_allclose(fix.wheel_scale, np.array([16.2, 16.3]) / 16.0, rtol=1e-7)
    assert fix.chi2 < 1e-9 and fix.dof == 10


def test_noisy_crossings_are_covered_by_the_stated_95_percent_region() -> None:
    rng = np.random.default_rng(7)
    d2, err = [], []
    for _ in range(120):
        start = (rng.uniform(-200, 200), rng.uniform(-200, 200), math.radians(rng.uniform(-15, 15)))
        radii = tuple(16.25 + 0.06 * rng.standard_normal(2))
        rows, truth = synthetic(start, radii, rng)
        crossings = [Crossing(int(r[0]), int(r[1]), int(r[2]), int(r[3])) for r in rows]
        fix = fix_pose(crossings, TARGET, PARAMS, OFFSETS)
        d2.append(fix.mahalanobis2(truth))
        err.append(fix.pose - truth)
        assert fix.reference_counts == tuple(
            int(v) for v in rows[np.argmin(rows[:, 2:].sum(1)), 2:]
        )
    coverage = np.mean(np.array(d2) <= 7.815)  # chi2(3) 95 %
    assert 0.89 <= coverage <= 0.99
    e = np.array(err)
    assert math.hypot(*np.sqrt((e[:, :2] ** 2).mean(0))) < 1.0
    assert math.degrees(np.sqrt((e[:, 2] ** 2).mean())) < 0.3
    assert abs(e[:, 1].mean()) < 0.2  # no bias in the lateral position


def test_noise_model_follows_from_the_sensor_model() -> None:
    z = CrossingNoise.from_sensor_model()
    assert z.edge_sd_mm == pytest.approx(NOISE.edge_sd_mm, abs=1e-3)
    assert z.run_sd_mm == pytest.approx(NOISE.run_sd_mm, abs=1e-3)
    assert z.sensor_sd_mm == pytest.approx(NOISE.sensor_sd_mm, abs=1e-3)
    # 3 mm footprint: 4.71 mm of edge per unit of coverage at the 0.5 threshold
    assert z.run_sd_mm == pytest.approx(3 * math.pi / 2 * 40 / 940, rel=1e-6)
    assert CrossingNoise.from_sensor_model(ambient_mean=200).run_sd_mm > z.run_sd_mm
    with pytest.raises(ValueError, match="edge_sd_mm"):
        CrossingNoise(edge_sd_mm=0.0)


def _drop(rows: np.ndarray, sensor: int, line: int | None = None) -> np.ndarray:
    keep = rows[:, 1] != sensor
    if line is not None:
        keep |= rows[:, 0] != line
    out = rows[keep].copy()
    if line is not None:  # the robot counts what it saw: later lines move down one
        later = (out[:, 1] == sensor) & (out[:, 0] > line)
        out[later, 0] -= 1
    return out


def test_every_failure_is_named() -> None:
    rows, _ = synthetic((0, 50, 0.1), rng=np.random.default_rng(3))
    cases = {
        "silent_sensor": _drop(rows, 2),
        "missed_line": _drop(rows, 0, line=1),
        "extra_line": np.vstack([rows, [[3, 4, rows[-1, 2] + 90, rows[-1, 3] + 90]]]),
        "bad_input": rows[:, :3],
    }
    backwards = rows.copy()
    j0 = np.flatnonzero(backwards[:, 1] == 1)
    backwards[j0[2], 2:] = backwards[j0[0], 2:] - 5  # DN2's third edge before its first
    cases["out_of_order"] = backwards
    bumped = rows.copy()
    bumped[np.flatnonzero(bumped[:, 1] == 3)[1], 2:] += 20  # DN4 on the diagonal 5.6 mm late
    cases["inconsistent"] = bumped
    cases["outside_range"] = synthetic((0, 430, 0.0))[0]  # DN1 "crosses" beyond the lines
    messages = {
        "silent_sensor": "DN3 saw no line",
        "missed_line": "DN1 saw 2 of 3 lines",
        "extra_line": "DN5 saw 4 rising edges",
        "out_of_order": "DN2",
        "inconsistent": "DN4 line 1",
        "outside_range": "beyond the lines",
        "bad_input": "expected",
    }
    for kind, data in cases.items():
        with pytest.raises(PoseFixError, match=messages[kind]) as info:
            fix_pose(data, TARGET, PARAMS, OFFSETS)
        assert info.value.kind == kind
    with pytest.raises(PoseFixError, match="offsets"):
        fix_pose(rows, TARGET, PARAMS, OFFSETS[:4])
    with pytest.raises(PoseFixError, match="heading"):
        fix_pose(synthetic((0, 0, 0.6))[0], TARGET, PARAMS, OFFSETS)
    fix_pose(rows, TARGET, PARAMS, OFFSETS)  # the unaltered crossings are fine
