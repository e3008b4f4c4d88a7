"""The seed's estimator (eq. 2 on T0→T1, eq. 3 on T1→T3): exact on noise-free runs with the
sensors ahead of the axle (where the literal sections are biased), honest intervals, Table I."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.records import (
    CircuitRun,
    CircuitTrack,
    NoiseModel,
    SegmentCounts,
    direction_sign,
)
from odocal.coordinator.estimation.seed import seed_estimate, seed_run_estimate
from odocal.schemas import kinematics

NOISE = NoiseModel()
TRUTH = (16.21, 16.27, 42.95)


def _circuits(rng, truth, n_per_dir=5, noise=NOISE, expected=False):
    return [
        synthetic.circuit_run(rng, truth, d, noise=noise, expected=expected, run_id=f"{d}{i}")
        for d in ("ccw", "cw")
        for i in range(n_per_dir)
    ]


def _eq3(counts: SegmentCounts, rl: float, rr: float, run: CircuitRun) -> float:
    return abs(
        math.pi * (counts.left * rl - counts.right * rr) / (run.turn_rad * run.counts_per_rev)
    )


def _literal_seed(run: CircuitRun, path_factor: float = NOISE.path_factor):
    """The seed's equations on its own sections: eq. 2 on both straights, eq. 3 on T1→T2."""
    c, d = run.counts_per_rev, run.straight_mm * path_factor
    rl = c * 2 * d / (2 * math.pi * (run.straight0.left + run.straight1.left))
    rr = c * 2 * d / (2 * math.pi * (run.straight0.right + run.straight1.right))
    return np.array([rl, rr, _eq3(run.turn, rl, rr, run)])


@pytest.mark.parametrize("direction", ["ccw", "cw"])
@pytest.mark.parametrize(("radius", "offset"), [(150, 38), (100, 40), (300, 40), (150, 0)])
def test_noise_free_run_gives_the_true_dimensions(direction, radius, offset):
    track = CircuitTrack(arc_radius_mm=radius)
    run = synthetic.circuit_run(
        np.random.default_rng(0), TRUTH, direction, track=track, sensor_offset_mm=offset,
        expected=True,
    )  # fmt: skip
    est = seed_run_estimate(run, path_factor=NOISE.path_factor)
    np.testing.assert_allclose(est.dimensions(), TRUTH, rtol=1e-12)
    # without the path factor (the seed's κ = 1) the radii are low by exactly κ
    raw = seed_run_estimate(run)
    assert raw.wheel_radius_left_mm == pytest.approx(TRUTH[0] / NOISE.path_factor, rel=1e-12)


@pytest.mark.parametrize(("radius", "short"), [(100, 0.131), (150, 0.086), (300, 0.043)])
def test_the_literal_turn_section_is_short_and_the_span_to_the_last_tick_is_not(radius, short):
    """Sensors 40 mm ahead of the axle: eq. 3 on the turn section T1→T2 alone underestimates
    L by the lag asin(a/ρ)/π (13 / 8.6 / 4.3 %) even with exact radii; eq. 2 on the second
    straight splits the radii by ±(0.5–2) %, which biases the literal L further; eq. 2 on
    T0→T1 and eq. 3 on T1→T3 are exact."""
    track = CircuitTrack(arc_radius_mm=radius)
    for direction in ("ccw", "cw"):
        run = synthetic.circuit_run(
            np.random.default_rng(0), TRUTH, direction, track=track, sensor_offset_mm=40,
            expected=True,
        )  # fmt: skip
        new = seed_run_estimate(run, path_factor=NOISE.path_factor)
        np.testing.assert_allclose(new.dimensions(), TRUTH, rtol=1e-12)
        rl, rr = new.wheel_radius_left_mm, new.wheel_radius_right_mm
        assert _eq3(run.turn, rl, rr, run) / TRUTH[2] - 1 == pytest.approx(-short, abs=0.001)
        literal = _literal_seed(run)
        split = (literal[:2] / TRUTH[:2] - 1) * direction_sign(direction)
        assert split[0] > 0.004 and split[1] < -0.004  # straight1 still turns
        assert literal[2] / TRUTH[2] - 1 < -short - 0.03


def test_noisy_runs_with_the_real_split_bias_the_old_equations_and_not_the_new_ones():
    """10 noisy runs (5 + 5) at ρ = 150, a = 40: the old turn-only eq. 3 (even with the new
    radii) is 8.6 % (≈ 20 se) low, the fully literal one 12 %; the new estimate is within its
    own uncertainty."""
    rng = np.random.default_rng(5)
    runs = [
        synthetic.circuit_run(rng, TRUTH, d, sensor_offset_mm=40, run_id=f"{d}{i}")
        for d in ("ccw", "cw")
        for i in range(5)
    ]
    new = seed_estimate(runs, path_factor=NOISE.path_factor)
    err = np.array(new.estimate.values) - TRUTH
    assert np.all(np.abs(err) < 4 * np.array(new.estimate.se)), (err, new.estimate.se)
    turn_only = np.mean(
        [_eq3(r.turn, p.wheel_radius_left_mm, p.wheel_radius_right_mm, r)
         for r, p in zip(runs, new.per_run, strict=True)]
    )  # fmt: skip
    assert turn_only / TRUTH[2] - 1 == pytest.approx(-0.086, abs=0.01)
    assert TRUTH[2] - turn_only > 10 * new.estimate.se[2]
    literal = np.array([_literal_seed(r) for r in runs])
    assert literal[:, 2].mean() / TRUTH[2] - 1 == pytest.approx(-0.124, abs=0.01)


def test_eq3_is_half_the_wheel_travel_difference_over_the_turn_to_the_last_tick():
    run = CircuitRun(
        direction="ccw",
        straight0=SegmentCounts(left=1780, right=1775),
        turn=SegmentCounts(left=1100, right=1950),
        straight1=SegmentCounts(left=1730, right=1850),
    )
    est = seed_run_estimate(run)
    span = run.turn_span
    assert (span.left, span.right) == (2830, 3800)
    d_l = kinematics.wheel_travel(span.left, est.wheel_radius_left_mm, run.counts_per_rev)
    d_r = kinematics.wheel_travel(span.right, est.wheel_radius_right_mm, run.counts_per_rev)
    assert est.half_wheelbase_mm == pytest.approx(abs(d_r - d_l) / (2 * math.pi), rel=1e-12)
    # eq. 2 on the first straight only
    r_l = run.counts_per_rev * 500.0 / (2 * math.pi * 1780)
    assert est.wheel_radius_left_mm == pytest.approx(r_l, rel=1e-12)


def test_aggregate_is_mean_sd_and_t_interval_over_both_directions():
    runs = _circuits(np.random.default_rng(3), TRUTH)
    res = seed_estimate(runs, path_factor=NOISE.path_factor)
    x = np.array([p.dimensions() for p in res.per_run])
    assert res.n == 10 and res.estimate.dof == 9 and res.estimate.n_runs == 10
    np.testing.assert_allclose(res.estimate.values, x.mean(axis=0))
    np.testing.assert_allclose(res.sd, x.std(axis=0, ddof=1))
    np.testing.assert_allclose(res.estimate.se, x.std(axis=0, ddof=1) / math.sqrt(10))
    lo, hi = res.estimate.ci95[2]
    half = 2.2621571627 * res.estimate.se[2]  # t(0.975, 9)
    assert (hi - lo) / 2 == pytest.approx(half, rel=1e-8)
    np.testing.assert_allclose(res.mean_ccw, x[:5].mean(axis=0))
    np.testing.assert_allclose(res.mean_cw, x[5:].mean(axis=0))
    assert res.estimate.run_ids == tuple(r.run_id for r in runs)


def test_no_runs_is_an_error():
    with pytest.raises(ValueError):
        seed_estimate([])


@pytest.mark.parametrize(
    ("truth", "tol"),
    [((14.03, 16.23, 42.39), (0.03, 0.03, 0.3)), ((16.17, 16.20, 43.56), (0.03, 0.03, 0.3))],
    ids=["tyre-removed", "wheels-levered"],
)
def test_table_one_robots_are_measured(truth, tol):
    """The seed's Table I: the altered dimension is found within its own uncertainty."""
    res = seed_estimate(_circuits(np.random.default_rng(11), truth), path_factor=NOISE.path_factor)
    err = np.abs(np.array(res.estimate.values) - truth)
    assert np.all(err < tol)
    assert np.all(err < 4 * np.array(res.estimate.se))


def _coverage(n_seeds: int) -> np.ndarray:
    hits = []
    for s in range(n_seeds):
        runs = _circuits(np.random.default_rng(1000 + s), TRUTH)
        hits.append(seed_estimate(runs, path_factor=NOISE.path_factor).estimate.covers(TRUTH))
    return np.mean(hits, axis=0)


def test_95_percent_intervals_cover_the_truth_at_the_stated_rate():
    cov = _coverage(200)
    assert np.all((cov >= 0.90) & (cov <= 0.99)), cov


@pytest.mark.slow
def test_coverage_over_many_seeds():
    cov = _coverage(2000)
    assert np.all(np.abs(cov - 0.95) < 0.015), cov
