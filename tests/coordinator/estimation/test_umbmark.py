"""UMBmark: the firmware forward model, the end-point statistics, and Borenstein & Feng's
correction in odocal's frame."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from odocal.coordinator.estimation import borenstein, synthetic, umbmark
from odocal.coordinator.estimation.records import NoiseModel, UmbmarkRun, default_nominal

NOM = default_nominal()
NOISE = NoiseModel()


def _design(direction, laps=2, final_turn=True, nominal=NOM):
    return UmbmarkRun(
        direction=direction,
        nominal=nominal,
        x_mm=0,
        y_mm=0,
        theta_deg=0,
        laps=laps,
        final_turn=final_turn,
    )


def _noise_free_runs(dims, laps=2, nominal=NOM):
    out = []
    for d in ("cw", "ccw"):
        e = umbmark.end_pose_error(dims, _design(d, laps, nominal=nominal))
        out.append(
            msgspec.structs.replace(
                _design(d, laps, nominal=nominal),
                x_mm=float(e[0]),
                y_mm=float(e[1]),
                theta_deg=math.degrees(float(e[2])),
            )
        )
    return out * 3


@pytest.mark.parametrize("direction", ["ccw", "cw"])
def test_nominal_robot_returns_to_the_origin(direction):
    np.testing.assert_allclose(
        umbmark.end_pose_error(NOM.dimensions(), _design(direction)), 0, atol=1e-9
    )


def test_one_arc_per_segment_is_exact():
    dims = (16.1, 16.3, 43.2)
    for d in ("ccw", "cw"):
        one = umbmark.end_pose_error(dims, _design(d))
        fine = umbmark.end_pose_error(dims, _design(d), steps=64)
        np.testing.assert_allclose(one, fine, atol=1e-9)


def test_signs_match_the_first_order_analysis_in_the_track_frame():
    """Per lap: ccw (x, y) = 2S(β−α)(1, −1), cw = 2S(β+α)(1, −1), θ = 4(β ∓ α)."""
    S_, n = 500.0, 2
    # wheelbase larger than nominal: the robot under-turns (α > 0), no curvature
    dims = (16.0, 16.0, 42.7 * 1.002)
    alpha = math.pi / 2 * (1 - 1 / 1.002)
    ccw, cw = (
        umbmark.end_pose_error(dims, _design("ccw")),
        umbmark.end_pose_error(dims, _design("cw")),
    )
    np.testing.assert_allclose(
        ccw, [-2 * n * S_ * alpha, 2 * n * S_ * alpha, -4 * n * alpha], rtol=0.02
    )
    np.testing.assert_allclose(
        cw, [2 * n * S_ * alpha, -2 * n * S_ * alpha, 4 * n * alpha], rtol=0.02
    )
    # right wheel larger: sides curve left (β > 0); turns over-turn by the mean radius
    dims = (16.0, 16.0 * 1.0005, 42.7)
    beta = S_ * 0.0005 / (2 * 42.7)
    a = math.pi / 2 * (1 - 1.00025)
    ccw, cw = (
        umbmark.end_pose_error(dims, _design("ccw")),
        umbmark.end_pose_error(dims, _design("cw")),
    )
    np.testing.assert_allclose(ccw[2], 4 * n * (beta - a), rtol=1e-6)  # headings add exactly
    np.testing.assert_allclose(cw[2], 4 * n * (beta + a), rtol=1e-6)
    np.testing.assert_allclose(ccw[:2], 2 * n * S_ * (beta - a) * np.array([1, -1]), rtol=0.05)


def test_two_laps_double_the_error_and_the_last_turn_only_moves_the_heading():
    dims = (16.0, 16.01, 42.75)
    one, two = (
        umbmark.end_pose_error(dims, _design("ccw", 1)),
        umbmark.end_pose_error(dims, _design("ccw", 2)),
    )
    np.testing.assert_allclose(two[:2], 2 * one[:2], rtol=0.05)
    no_last = umbmark.end_pose_error(dims, _design("ccw", 2, final_turn=False))
    # unequal radii: an "on-the-spot" turn creeps a little (s ≠ 0)
    np.testing.assert_allclose(no_last[:2], two[:2], atol=0.05)
    spot = (16.0, 16.0, 42.75)
    np.testing.assert_allclose(
        umbmark.end_pose_error(spot, _design("cw", 2, final_turn=False))[:2],
        umbmark.end_pose_error(spot, _design("cw", 2))[:2],
        atol=1e-9,
    )
    last_turn_error = math.pi / 2 * (1.0 + 0.01 / 32) * 42.7 / 42.75 - math.pi / 2
    assert two[2] - no_last[2] == pytest.approx(last_turn_error, rel=1e-6)
    assert umbmark.n_turns(_design("ccw", 2, final_turn=False)) == 7


@pytest.mark.parametrize(
    ("e_d", "e_b"),
    [(1.00084, 1.0), (1.0, 1.01), (1.003, 1.01), (0.995, 0.99), (1.002, 0.995)],
)
@pytest.mark.parametrize("method", ["x", "xy", "theta"])
def test_borenstein_correction_recovers_known_ed_and_eb(e_d, e_b, method):
    dims = borenstein.dims_from_factors(NOM, e_d, e_b)
    runs = _noise_free_runs(dims)
    exact = borenstein.borenstein_correction(runs, method=method, refine=True)
    assert exact.e_d == pytest.approx(e_d, abs=2e-6)
    assert exact.e_b == pytest.approx(e_b, abs=2e-6)
    np.testing.assert_allclose(exact.estimate.values, dims, atol=1e-4)
    first = borenstein.borenstein_correction(runs, method=method, refine=False)
    # first order: errors of a few % of the deviations (the x-form alone is the worst: its
    # second-order terms couple Type A and Type B)
    tol = (0.25 if method == "x" else 0.1) * (abs(e_d - 1) + abs(e_b - 1)) + 1e-6
    assert abs(first.e_d - e_d) < tol
    assert abs(first.e_b - e_b) < tol
    # the classic wheel factors keep the mean diameter
    assert (first.c_left + first.c_right) / 2 == pytest.approx(1.0, abs=1e-12)
    assert first.c_right / first.c_left == pytest.approx(first.e_d, rel=1e-12)


def test_sign_conventions_of_alpha_and_beta():
    big_b = borenstein.borenstein_correction(
        _noise_free_runs(borenstein.dims_from_factors(NOM, 1.0, 1.01))
    )
    assert big_b.alpha_rad > 0 and abs(big_b.beta_rad) < 1e-5  # under-turning
    big_r = borenstein.borenstein_correction(
        _noise_free_runs(borenstein.dims_from_factors(NOM, 1.002, 1.0))
    )
    assert big_r.beta_rad > 0 and big_r.e_d > 1 and big_r.radius_mm > 0  # curves left (CCW)


def test_summary_centroids_and_emax():
    runs = [
        msgspec.structs.replace(_design("cw"), x_mm=3.0, y_mm=4.0),
        msgspec.structs.replace(_design("cw"), x_mm=3.0, y_mm=4.0, theta_deg=2.0),
        msgspec.structs.replace(_design("ccw"), x_mm=-1.0, y_mm=0.0),
    ]
    s = umbmark.summarize(runs)
    assert (s.n_cw, s.n_ccw) == (2, 1)
    assert s.r_cw == pytest.approx(5.0) and s.r_ccw == pytest.approx(1.0)
    assert s.e_max_syst_mm == pytest.approx(5.0) and s.theta_mean_cw_deg == pytest.approx(1.0)


def test_rejects_mixed_designs_and_a_missing_direction():
    runs = _noise_free_runs(NOM.dimensions())
    with pytest.raises(ValueError):
        borenstein.borenstein_correction([r for r in runs if r.direction == "cw"])
    with pytest.raises(ValueError):
        borenstein.borenstein_correction([*runs, msgspec.structs.replace(runs[0], laps=1)])


def test_end_pose_covariance_matches_the_scatter_of_synthetic_runs():
    rng = np.random.default_rng(4)
    dims = (16.2, 16.3, 42.9)
    ends = np.array(
        [
            [r.x_mm, r.y_mm, math.radians(r.theta_deg)]
            for r in (synthetic.umbmark_run(rng, dims, "ccw") for _ in range(1500))
        ]
    )
    cov = umbmark.end_pose_covariance(dims, _design("ccw"), NOISE)
    np.testing.assert_allclose(np.sqrt(np.diag(np.cov(ends.T))), np.sqrt(np.diag(cov)), rtol=0.06)
    corr = np.cov(ends.T)[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])
    assert corr == pytest.approx(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]), abs=0.06)


def test_mean_radius_from_linear_tests():
    rng = np.random.default_rng(2)
    truth = (16.2, 16.3, 42.9)
    runs = [synthetic.linear_run(rng, truth) for _ in range(10)]
    m, se = borenstein.mean_radius_factor_from_linear(runs, path_factor=NOISE.path_factor)
    assert abs(m - 16.25 / 16.0) < 4 * se and se < 0.001


def _coverage(n_seeds: int, truth=(15.97, 16.03, 42.95)) -> np.ndarray:
    """Truth with the nominal mean radius: Borenstein's assumption holds."""
    hits = []
    for s in range(n_seeds):
        rng = np.random.default_rng(5000 + s)
        runs = [synthetic.umbmark_run(rng, truth, d) for d in ("cw", "ccw") for _ in range(5)]
        hits.append(borenstein.borenstein_correction(runs).estimate.covers(truth))
    return np.mean(hits, axis=0)


def test_95_percent_intervals_cover_the_truth_at_the_stated_rate():
    cov = _coverage(200)
    assert np.all((cov >= 0.90) & (cov <= 0.99)), cov


@pytest.mark.slow
def test_coverage_over_many_seeds():
    cov = _coverage(1500)
    assert np.all(np.abs(cov - 0.95) < 0.02), cov
