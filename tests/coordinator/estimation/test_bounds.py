"""Cramér–Rao bounds, design predictions, and Monte-Carlo efficiency of the estimators."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from odocal.coordinator.estimation import bounds
from odocal.coordinator.estimation.records import CampaignDesign, CircuitTrack, NoiseModel

DESIGN = CampaignDesign()


def test_fisher_is_symmetric_positive_definite_and_adds_over_runs():
    fi = bounds.fisher_information(DESIGN)
    np.testing.assert_allclose(fi, fi.T, rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(fi) > 0)
    double = msgspec.structs.replace(
        DESIGN, circuit_ccw=10, circuit_cw=10, linear_runs=20, umbmark_ccw=10, umbmark_cw=10
    )
    np.testing.assert_allclose(bounds.fisher_information(double), 2 * fi, rtol=1e-6)


def test_parts_add_up_to_the_whole():
    parts = [bounds.fisher_information(DESIGN, parts=[p]) for p in bounds.PARTS]
    np.testing.assert_allclose(sum(parts), bounds.fisher_information(DESIGN), rtol=1e-6)


def test_bound_matches_the_first_order_budget():
    """Circuit only: σ_L/L ≈ σ_α/α per run, σ_α the T1→T3 heading noise (two ticks' heading,
    both wheels' slip over ≈ 1,930 mm and quantisation at T1 and T3), shrinking with √n."""
    only = bounds.crlb(DESIGN, parts=["circuit"])
    nz, L = NoiseModel(), bounds.TYPICAL_TRUTH[2]
    k = 2 * np.pi * 16.25 / 358.33  # mm per count
    travel = 2 * (150 * np.pi + 500)  # both wheels, T1→T3
    var_alpha = (
        2 * nz.heading_sd_rad**2 + (nz.line_slip_var_per_mm * travel + 4 * k**2 / 12) / (2 * L) ** 2
    )
    budget = L * np.sqrt(var_alpha) / np.pi / np.sqrt(10)
    assert only.se[2] == pytest.approx(budget, rel=0.15)
    # more noise, looser bound; a bigger turn angle, a tighter L
    loud = bounds.crlb(DESIGN, noise=NoiseModel(tick_sd_mm=1.4), parts=["circuit"])
    assert loud.se[0] > only.se[0]
    two_pi = msgspec.structs.replace(DESIGN, circuit=CircuitTrack(turn_rad=2 * np.pi))
    assert bounds.crlb(two_pi, parts=["circuit"]).se[2] < 0.65 * only.se[2]


def test_constrained_bound_is_tighter_and_respects_the_constraint():
    full = bounds.crlb(DESIGN)
    known = bounds.crlb(DESIGN, known_mean_radius=True)
    assert np.all(np.array(known.se) <= np.array(full.se) + 1e-12)
    g = np.array([1 / 16.0, 1 / 16.0, 0.0])
    assert abs(g @ np.array(known.cov) @ g) < 1e-14


def test_predictions_and_runs_needed():
    pred = bounds.predict_standard_errors(DESIGN)
    assert set(pred) == {"all", "circuit", "circuit+linear", "umbmark (mean radius known)"}
    assert np.all(np.array(pred["all"]) <= np.array(pred["circuit+linear"]) + 1e-12)
    assert np.all(np.array(pred["circuit+linear"]) <= np.array(pred["circuit"]) + 1e-12)
    target = (np.nan, np.nan, pred["all"][2] / 2)
    k, scaled = bounds.runs_needed(target, DESIGN)
    assert k == 4 and scaled.circuit_ccw == 20 and scaled.umbmark_cw == 20
    assert bounds.crlb(scaled).se[2] <= target[2] * (1 + 1e-6)
    assert bounds.runs_needed((1.0, 1.0, 1.0), DESIGN)[0] == 1
    with pytest.raises(ValueError):
        bounds.runs_needed((1e-6, 1e-6, 1e-6), DESIGN)


def _check(mc: bounds.MonteCarlo, eff_max: float) -> None:
    joint, seed = mc.estimators["joint"], mc.estimators["seed"]
    assert np.all(np.array(joint.efficiency) <= eff_max), joint.efficiency
    assert np.all(np.array(joint.sd) < np.array(seed.sd)), (joint.sd, seed.sd)
    # the seed's estimator is far from the bound of the data it uses on L
    assert seed.efficiency[2] > 2.0
    for est in mc.estimators.values():
        assert np.all(np.abs(np.array(est.mean_se) / np.array(est.sd) - 1) < 0.25)


def test_joint_estimator_is_within_the_target_factor_of_the_bound():
    mc = bounds.monte_carlo((15.97, 16.03, 42.95), n_seeds=200, seed=70_000)
    _check(mc, 1.25)


@pytest.mark.slow
def test_efficiency_over_many_seeds():
    mc = bounds.monte_carlo((15.97, 16.03, 42.95), n_seeds=1000, seed=90_000)
    _check(mc, 1.2)
