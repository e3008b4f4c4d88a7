"""Intervals of a DimensionEstimate: t quantiles where the degrees of freedom are small."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.records import make_estimate, satterthwaite_dof
from odocal.coordinator.estimation.seed import seed_estimate

COV = np.diag([0.004, 0.005, 0.03]) ** 2
VALUES = (16.2, 16.3, 42.9)


@pytest.mark.parametrize("nu", [1.0, 2.0, 4.5, 30.0])
def test_small_dof_intervals_are_scipys_t_intervals(nu):
    e = make_estimate("x", VALUES, COV, 3, dof=nu)
    for j in range(3):
        ref = stats.t.interval(0.95, nu, loc=VALUES[j], scale=math.sqrt(COV[j, j]))
        assert e.ci95[j] == pytest.approx(ref, rel=1e-12)


def test_infinite_dof_is_normal_and_no_dof_gives_no_interval():
    e = make_estimate("x", VALUES, COV, 3)
    ref = stats.norm.interval(0.95, loc=VALUES[2], scale=0.03)
    assert e.ci95[2] == pytest.approx(ref, rel=1e-12)
    for nu in (math.nan, 0.0, -1.0):
        assert all(math.isnan(lo) and math.isnan(hi) for lo, hi in make_estimate(
            "x", VALUES, COV, 1, dof=nu).ci95)  # fmt: skip
    per = make_estimate("x", VALUES, COV, 3, ci_dof=(2.0, math.inf, 5.0)).ci95
    assert per[0] == pytest.approx(stats.t.interval(0.95, 2.0, loc=16.2, scale=0.004))
    assert per[1] == pytest.approx(stats.norm.interval(0.95, loc=16.3, scale=0.005))


def test_the_seed_estimate_from_three_runs_uses_t_with_two_dof():
    rng = np.random.default_rng(8)
    truth = (16.22, 16.28, 42.87)
    runs = [synthetic.circuit_run(rng, truth, d) for d in ("ccw", "cw", "ccw")]
    est = seed_estimate(runs).estimate
    assert est.dof == 2
    for j in range(3):
        ref = stats.t.interval(0.95, 2, loc=est.values[j], scale=est.se[j])
        assert est.ci95[j] == pytest.approx(ref, rel=1e-12)
    assert all(math.isnan(lo) for lo, _ in seed_estimate(runs[:1]).estimate.ci95)


def test_satterthwaite_dof_of_a_sum_of_variances():
    # a t-based variance (nu = 9) plus a known systematic one: nu grows with the known share
    v_stat, v_sys = 76e-3**2, 43e-3**2
    nu = satterthwaite_dof([v_stat, v_sys], [9.0, math.inf])
    assert nu == pytest.approx((v_stat + v_sys) ** 2 / (v_stat**2 / 9))
    assert 9 < nu < 20
    assert satterthwaite_dof([1.0, 2.0], [math.inf, math.inf]) == math.inf
    assert satterthwaite_dof([1.0, 1.0], [4.0, 4.0]) == pytest.approx(8.0)
    assert math.isnan(satterthwaite_dof([0.0], [3.0]))
