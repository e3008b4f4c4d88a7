"""Statistics: identities with textbook tests, error rates under the null, fleet outliers."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import stats

from odocal.coordinator.estimation import statistics, synthetic
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.records import default_nominal


def test_before_after_linear_error_as_the_seed_reports_it():
    rng = np.random.default_rng(0)
    before = -7.7 + rng.normal(0, 1.2, 10)  # undershoot with datasheet radii
    after = rng.normal(0, 1.2, 10)
    paired, welch = statistics.linear_error_tests(before, after)
    ref = stats.ttest_rel(np.abs(before), np.abs(after), alternative="greater")
    assert paired.p_value == pytest.approx(ref.pvalue) and paired.statistic == pytest.approx(
        ref.statistic
    )
    assert paired.p_value < 1e-4 and welch.p_value < 1e-4
    assert paired.alternative == "greater" and paired.n == 10 and paired.df == (9.0,)
    d = np.abs(before) - np.abs(after)
    assert paired.effect_size == pytest.approx(d.mean() / d.std(ddof=1))
    assert welch.effect_size_name == "Cohen's d" and welch.effect_size > 2
    for r in (paired, welch):
        assert r.assumption.endswith(".") and len(r.assumption) > 30
    # no change: not significant; unequal lengths: Welch only
    same = statistics.linear_error_tests(rng.normal(0, 1, 10), rng.normal(0, 1, 10))
    assert all(r.p_value > 0.01 for r in same)
    assert len(statistics.linear_error_tests(before, after[:7])) == 1


def test_umbmark_before_after_uses_orientation_and_euclidean_errors():
    rng = np.random.default_rng(1)
    truth, nom = (16.2, 16.3, 42.95), default_nominal()
    calibrated = nom.with_dimensions(*truth, version=1, provenance=nom.provenance)
    before = [
        synthetic.umbmark_run(rng, truth, d, nominal=nom) for d in ("cw", "ccw") for _ in range(5)
    ]
    after = [
        synthetic.umbmark_run(rng, truth, d, nominal=calibrated)
        for d in ("cw", "ccw")
        for _ in range(5)
    ]
    th, eu = statistics.umbmark_errors(before)
    assert eu[0] == pytest.approx(math.hypot(before[0].x_mm, before[0].y_mm))
    res = statistics.umbmark_tests(before, after)
    assert [r.name.split(" before")[0] for r in res] == [
        "|orientation error|",
        "|orientation error|",
        "return error",
        "return error",
    ]
    assert all(r.p_value < 0.01 for r in res)


def test_cw_ccw_clustering_separates_unequal_radii_and_not_a_calibrated_robot():
    rng = np.random.default_rng(2)
    truth, nom = (16.15, 16.35, 42.8), default_nominal()

    def cluster(nominal):
        runs = {
            d: [synthetic.umbmark_run(rng, truth, d, nominal=nominal) for _ in range(5)]
            for d in ("cw", "ccw")
        }
        return [np.array([[r.x_mm, r.y_mm] for r in runs[d]]) for d in ("cw", "ccw")]

    ht, wx, wy = statistics.cw_ccw_clustering(*cluster(nom))
    assert ht.p_value < 1e-4 and ht.df == (2.0, 7.0) and ht.effect_size > 3
    assert wx.p_value >= wx.detail["p_raw"]  # Holm-adjusted
    cal = nom.with_dimensions(*truth, version=1, provenance=nom.provenance)
    assert statistics.cw_ccw_clustering(*cluster(cal))[0].p_value > 0.01


def test_hotelling_in_one_dimension_is_the_pooled_t_test_squared():
    rng = np.random.default_rng(3)
    a, b = rng.normal(0, 1, 7), rng.normal(0.8, 1, 9)
    ht = statistics.hotelling_t2(a[:, None], b[:, None], name="h")
    t = stats.ttest_ind(a, b, equal_var=True)
    assert ht.statistic == pytest.approx(t.statistic**2) and ht.p_value == pytest.approx(t.pvalue)


def test_welch_anova_of_two_groups_is_welchs_t_test():
    rng = np.random.default_rng(4)
    a, b = rng.normal(0, 1, 8), rng.normal(1, 3, 12)
    w = statistics.welch_anova([a, b], name="w")
    t = stats.ttest_ind(a, b, equal_var=False)
    assert w.statistic == pytest.approx(t.statistic**2) and w.p_value == pytest.approx(t.pvalue)
    assert np.isnan(statistics.welch_anova([a, np.ones(4)], name="w").p_value)


def test_holm():
    np.testing.assert_allclose(statistics.holm([0.01, 0.04, 0.03, 0.2]), [0.04, 0.09, 0.09, 0.2])
    np.testing.assert_allclose(statistics.holm([0.5, 0.9]), [1.0, 1.0])


def test_between_robot_tests_hold_their_size_under_the_null():
    rng = np.random.default_rng(5)
    rej = np.zeros(3)
    n_sim = 400
    for _ in range(n_sim):
        samples = {k: rng.normal(16.25, 0.03, 10) for k in "ABC"}
        c = statistics.compare_robots(samples, parameter="wheel_radius_left_mm")
        rej += [
            c.anova.p_value < 0.05,
            c.welch_anova.p_value < 0.05,
            min(p.p_value for p in c.pairwise) < 0.05,
        ]
    rate = rej / n_sim
    assert np.all((rate > 0.02) & (rate < 0.09)), rate  # family-wise 5 % (Holm is ≤ 5 %)


def test_between_robot_tests_find_a_real_difference():
    rng = np.random.default_rng(6)
    samples = {
        "A": rng.normal(42.8, 0.1, 10),
        "B": rng.normal(42.8, 0.1, 10),
        "C": rng.normal(43.2, 0.1, 10),
    }
    c = statistics.compare_robots(samples, parameter="half_wheelbase_mm")
    assert c.anova.p_value < 1e-5 and c.welch_anova.p_value < 1e-5
    by_pair = {p.name.split(": ")[1].split(",")[0]: p.p_value for p in c.pairwise}
    assert by_pair["A vs C"] < 1e-4 and by_pair["B vs C"] < 1e-4 and by_pair["A vs B"] > 0.05
    assert 0 < c.anova.effect_size < 1


def test_compare_estimates_uses_the_reported_uncertainty():
    rng = np.random.default_rng(8)
    a = joint_estimate(synthetic.campaign(rng, (16.2, 16.3, 42.9)))
    b = joint_estimate(synthetic.campaign(rng, (16.2, 16.3, 42.9)))
    c = joint_estimate(synthetic.campaign(rng, (16.2, 16.3, 43.3)))
    res = {
        r.name.split(": ")[1].split(",")[0]: r
        for r in statistics.compare_estimates(
            {"a": a, "b": b, "c": c}, parameter="half_wheelbase_mm"
        )
    }
    assert res["a vs c"].p_value < 1e-4 and res["a vs b"].p_value > 0.01
    assert res["a vs c"].detail["difference_mm"] == pytest.approx(a.values[2] - c.values[2])


def test_holm_leaves_a_test_that_could_not_be_computed_out_of_the_family():
    adj = statistics.holm([0.01, math.nan, 0.04])
    assert math.isnan(adj[1])
    np.testing.assert_allclose(adj[[0, 2]], [0.02, 0.04])


def test_benjamini_hochberg_matches_scipy_and_is_less_strict_than_holm():
    rng = np.random.default_rng(17)
    p = np.concatenate([rng.uniform(0, 1, 20), rng.uniform(0, 1e-3, 5)])
    q = statistics.benjamini_hochberg(p)
    np.testing.assert_allclose(q, stats.false_discovery_control(p, method="bh"))
    assert np.all(q <= statistics.holm(p) + 1e-15) and np.all(q >= p - 1e-15)
    np.testing.assert_allclose(statistics.benjamini_hochberg([0.01, 0.02, 0.5]), [0.03, 0.03, 0.5])
    q_nan = statistics.benjamini_hochberg([0.01, math.nan, 0.02])
    assert math.isnan(q_nan[1]) and q_nan[0] == pytest.approx(0.02)
    assert np.isnan(statistics.benjamini_hochberg([math.nan])).all()


def test_benjamini_hochberg_keeps_the_false_discovery_rate():
    rng = np.random.default_rng(18)
    fdp = []
    for _ in range(400):  # 20 robots: 15 where calibration did nothing, 5 where it worked
        p = np.concatenate([rng.uniform(0, 1, 15), stats.norm.sf(rng.normal(3.0, 1.0, 5))])
        found = statistics.benjamini_hochberg(p) <= 0.05
        fdp.append(found[:15].sum() / max(1, found.sum()))
    assert np.mean(fdp) <= 0.05 * 15 / 20 + 0.02  # BH: FDR = α·m0/m for independent tests


def test_quantised_samples_without_spread_warn_nothing_and_say_why_a_test_is_undefined():
    """Linear errors come from whole encoder counts: a short phase can repeat one value. scipy
    warns of precision loss there and returns t = ±inf, p = 0; odocal's tests do neither."""
    before, after = [-7.165] * 3, [0.437] * 3  # |error| before and after, all runs alike
    varied = [0.437, 0.579, 0.436]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paired, welch = statistics.linear_error_tests(before, after)
        one_flat = statistics.welch_t(
            [7.165] * 3, varied, name="one sample flat", alternative="greater"
        )
        comp = statistics.compare_robots({"A": [16.2] * 3, "B": [16.3] * 3}, parameter="r")
    for r in (paired, welch, comp.anova, comp.pairwise[0]):
        assert math.isnan(r.p_value) and math.isnan(r.statistic), r
        assert "no spread" in r.detail["note"]
    assert math.isnan(comp.welch_anova.p_value)
    # one sample without spread: Welch's test is still defined, and agrees with the textbook
    ref = stats.ttest_ind_from_stats(7.165, 0.0, 3, np.mean(varied), np.std(varied, ddof=1), 3,
                                     equal_var=False, alternative="greater")  # fmt: skip
    assert one_flat.p_value == pytest.approx(ref.pvalue) and "note" not in one_flat.detail
    assert statistics.holm([paired.p_value, one_flat.p_value])[1] == pytest.approx(one_flat.p_value)
