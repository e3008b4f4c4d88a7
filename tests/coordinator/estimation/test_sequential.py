"""The sequential before/after test: its reference, its error rates, its evidence per run."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from scipy import stats

from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import sequential as SQ
from odocal.coordinator.estimation.records import NoiseModel, default_nominal

TRUTH = np.array([16.22, 16.28, 42.87])
NOMINAL = default_nominal()


def test_the_noncentrality_bound_covers():
    rng = np.random.default_rng(3)
    lam, d, alpha = 6.0, 3, 0.1
    t = stats.ncx2.rvs(d, lam, size=1500, random_state=rng)
    covered = np.mean([SQ.ncp_lower_bound(x, d, alpha) <= lam for x in t])
    assert covered == pytest.approx(1 - alpha, abs=0.025)
    assert SQ.ncp_lower_bound(0.5, 3, 0.05) == 0.0


def _robot(rng, lam_b: float, lam_post: float, *, m=2, d=3, lam1=0.1, alpha=0.05, n_max=15):
    """One null or alternative robot: m baseline runs at λ_b, post runs at λ_post in an
    unrelated direction (the worst case for a test of a norm)."""
    mu = rng.standard_normal(d)
    mu *= np.sqrt(lam_b) / np.linalg.norm(mu)
    base = [mu + rng.standard_normal(d) for _ in range(m)]
    test = SQ.ImprovementTest({("k", "heading"): base}, alpha=alpha, beta=0.05)
    post = rng.standard_normal(d)
    post *= np.sqrt(lam_post) / np.linalg.norm(post)
    for n in range(n_max):
        if test.decision != "undecided":
            return test.decision, n
        test.update("k", "heading", post + rng.standard_normal(d), lam1)
    return test.decision, n_max


@pytest.mark.parametrize("lam_b", [4.0, 12.0, 60.0])
def test_type_one_error_is_below_alpha_under_no_improvement(lam_b):
    """H0 at its boundary (the post error as large as the baseline's), 600 robots each, every
    run looked at: "improved" at most α = 0.05 of the time (binomial margin 2.5 sd)."""
    rng = np.random.default_rng(int(lam_b))
    got = Counter(_robot(rng, lam_b, lam_b)[0] for _ in range(600))
    alpha, n = 0.05, 600
    assert got["improved"] / n <= alpha + 2.5 * np.sqrt(alpha * (1 - alpha) / n), got
    if lam_b >= 12:  # a baseline clearly off: the test says "not improved" instead
        assert got["not_improved"] / n > 0.8, got


def test_an_improvement_is_shown_in_a_run_or_two():
    rng = np.random.default_rng(7)
    res = [_robot(rng, 60.0, 0.1) for _ in range(300)]
    assert Counter(d for d, _ in res)["improved"] >= 297
    assert np.mean([n for _, n in res]) <= 2.0


def test_a_baseline_within_noise_is_not_off():
    test = SQ.ImprovementTest({("k", "heading"): [np.array([0.3, -0.2, 0.1])]}, alpha=0.05)
    assert test.decision == "not_off"
    assert test.update("k", "heading", [0.0, 0.0, 0.0], 0.1) is None


def test_every_off_family_must_show_it():
    """Intersection–union: distance shown, heading not yet → undecided; both → improved."""
    base = {("a", "distance"): [[20.0]], ("b", "heading"): [[8.0, 0.0, 0.0]]}
    test = SQ.ImprovementTest(base, alpha=0.05)
    assert test.update("a", "distance", [0.1], 0.01).decision == "improved"
    assert test.decision == "undecided"
    for _ in range(5):
        if test.decision == "undecided":
            test.update("b", "heading", [0.2, -0.1, 0.3], 0.05)
    assert test.decision == "improved"
    assert test.summary()["families"]["distance"]["decision"] == "improved"


def test_the_expected_log_lr_is_the_mean_of_the_run_log_lr():
    rng = np.random.default_rng(11)
    d, lam1, lam_low = 2, 0.3, 9.0
    z = stats.ncx2.rvs(d, lam1, size=20000, random_state=rng)
    mc = np.mean(SQ.log_density(z, d, lam1) - SQ.log_density(z, d, lam_low))
    assert SQ.expected_log_lr(d, lam1, lam_low) == pytest.approx(mc, rel=0.03)
    assert SQ.expected_log_lr(d, 5.0, 4.0) == 0.0


def test_whitened_errors_are_unit_normal_at_the_truth_and_carry_the_systematic_error():
    """Synthetic circuits and UMBmarks: at q = truth y ~ N(0, I); at the datasheet parameters
    its mean is the first-order prediction J (q − p*)."""
    rng, nz = np.random.default_rng(5), NoiseModel()
    for kind in (
        D.RunKind(procedure="circuit", direction="cw"),
        D.RunKind(procedure="umbmark", direction="ccw", size_mm=200),
    ):
        at_truth, at_nominal = [], []
        for _ in range(400):
            rec = D.run_record(kind, TRUTH, NOMINAL, rng=rng, noise=nz)
            nominal_dims = np.asarray(NOMINAL.dimensions())
            if kind.procedure == "circuit":  # a circuit's odometry can be re-evaluated at any q
                at_truth.append(SQ.whitened_error(rec, TRUTH, TRUTH, nz)[0])
            at_nominal.append(SQ.whitened_error(rec, nominal_dims, TRUTH, nz)[0])
        y = np.array(at_nominal)
        _, jac = SQ.whitened_error(D.run_record(kind, TRUTH, NOMINAL), nominal_dims, TRUTH, nz)
        expected = SQ.whitened_error(D.run_record(kind, TRUTH, NOMINAL), nominal_dims, TRUTH)[0]
        np.testing.assert_allclose(y.mean(axis=0), expected, atol=4 * 1 / np.sqrt(400))
        np.testing.assert_allclose(y.std(axis=0), 1.0, atol=0.12)
        assert jac.shape == (3, 3)
        if at_truth:
            t = np.array(at_truth)
            np.testing.assert_allclose(t.mean(axis=0), 0.0, atol=4 / np.sqrt(400))
            np.testing.assert_allclose(np.cov(t.T), np.eye(3), atol=0.15)
