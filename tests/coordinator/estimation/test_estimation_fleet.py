"""The fleet outlier rule, defaults and spread (coordinator/estimation/fleet.py).

Known fleets in, known verdicts out: the seed's Table I robots among normal ones, a fleet too
small to judge, a spread wider than the prior measured from the data, and the false-flag rate
of normal fleets against its nominal 5 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.fleet import (
    DATA_SPREAD_FROM,
    FleetPrior,
    RobotDimensions,
    assess_fleet,
    bonferroni_z,
    calibrated_z,
    qn_scale,
    spread_used,
)
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.seed import seed_estimate

SE = (0.004, 0.004, 0.025)
SEED_FLEET = {  # simswarm/scenarios/seed-fleet.toml's true dimensions
    "A": (16.21, 16.27, 42.95),
    "B": (16.28, 16.22, 42.80),
    "C": (16.24, 16.30, 42.87),
    "notyre": (14.03, 16.23, 42.39),
    "wide": (16.17, 16.20, 43.56),
}


def _fleet(values: dict, se=SE) -> dict[str, RobotDimensions]:
    return {r: RobotDimensions(values=v, se=se) for r, v in values.items()}


def test_the_seed_fleet_flags_the_missing_tyre_and_the_levered_wheels_and_nobody_else() -> None:
    a = assess_fleet(_fleet(SEED_FLEET))
    assert a.judged
    flagged = {(v.robot, v.label) for v in a.outliers}
    assert {("notyre", "R_l"), ("wide", "L")} <= flagged
    # Table I's tyreless robot also sits 0.48 mm (3.2 sd of the spread) low on L: a real
    # difference (the bare rim moves the contact point), flagged at the edge of z*
    assert flagged <= {("notyre", "R_l"), ("wide", "L"), ("notyre", "L")}
    defaults = {d.label: d for d in a.defaults}
    assert [d.label for d in a.defaults] == ["R_l", "R_r", "L", "R (mean of both wheels)"]
    assert defaults["R_l"].excluded == ("notyre",) and defaults["R_l"].n_robots == 4
    assert defaults["R_r"].excluded == ()  # excluded per parameter, not per robot
    assert "wide" in defaults["L"].excluded
    assert defaults["R (mean of both wheels)"].excluded == ("notyre",)
    assert defaults["R_l"].value == pytest.approx(np.mean([16.21, 16.28, 16.24, 16.17]))
    lo, hi = defaults["R_l"].ci95
    assert lo < defaults["R_l"].value < hi and hi - lo < 0.2


def test_three_normal_robots_flag_nobody_and_two_are_not_judged() -> None:
    three = {"r00": (16.23, 16.26, 42.80), "r01": (16.26, 16.23, 42.95), "r02": (16.29, 16.2, 42.9)}
    assert assess_fleet(_fleet(three)).outliers == ()
    two = assess_fleet(_fleet({"a": (16.2, 16.2, 42.8), "b": (14.0, 16.2, 42.8)}))
    assert not two.judged and two.outliers == () and "too few" in two.note
    assert two.z_critical is None and two.defaults[0].n_robots == 2


def test_a_missing_tyre_among_three_flags_only_that_wheel() -> None:
    values = {"a": (16.22, 16.25, 42.85), "b": (16.27, 16.24, 42.90), "c": (14.03, 16.23, 42.88)}
    a = assess_fleet(_fleet(values))
    assert {(v.robot, v.label) for v in a.outliers} == {("c", "R_l")}


def test_the_critical_value_is_bonferroni_for_large_fleets_and_calibrated_for_small() -> None:
    assert bonferroni_z(1000) == pytest.approx(4.3, abs=0.05)
    se = np.tile(SE, (5, 1))
    z5 = calibrated_z(se, [0.06, 0.06, 0.15], rng=np.random.default_rng(1))
    assert 2.5 < z5 < 4.0
    assert z5 == calibrated_z(se, [0.06, 0.06, 0.15], rng=np.random.default_rng(1))  # seeded
    big = assess_fleet(_fleet({f"r{i}": (16.25, 16.25, 42.87) for i in range(20)}))
    assert big.z_critical == pytest.approx(bonferroni_z(20))


def test_a_wider_spread_than_the_prior_is_measured_from_fifteen_robots() -> None:
    rng = np.random.default_rng(3)
    x = 42.87 + 0.40 * rng.standard_normal(40)
    tau, source = spread_used(x, np.full(40, 0.025), prior_tau=0.15)
    assert source == "data" and tau == pytest.approx(0.40, rel=0.3)
    assert spread_used(x[: DATA_SPREAD_FROM - 1], np.full(14, 0.025), 0.15) == (0.15, "prior")
    spread = {s.label: s for s in assess_fleet(_fleet({f"r{i}": (16.25, 16.25, v) for i, v in
                                                        enumerate(x)})).spread}  # fmt: skip
    assert spread["L"].source == "data"
    lo, hi = spread["L"].ci95
    assert lo < spread["L"].tau_measured_mm < hi


def test_qn_is_a_normal_samples_sd_robust_to_outliers_and_less_noisy_than_the_mad() -> None:
    rng = np.random.default_rng(7)
    for n in (15, 16, 100, 1000):
        est = np.array([qn_scale(0.15 * rng.standard_normal(n)) for _ in range(400)])
        assert np.mean(est) == pytest.approx(0.15, rel=0.03), n  # consistent, small n included
    x = 0.15 * rng.standard_normal((2000, 100))
    qn = np.array([qn_scale(row) for row in x])
    mad = 1.4826 * np.median(np.abs(x - np.median(x, axis=1, keepdims=True)), axis=1)
    assert np.std(qn) < 0.75 * np.std(mad)  # 82 % against 37 % efficiency: ≈ 0.67
    spoilt = x[0].copy()
    spoilt[:30] += 5.0  # 30 % wild values
    assert qn_scale(spoilt) < 2 * qn_scale(x[0])


def test_the_prior_is_an_option() -> None:
    values = {"a": (16.25, 16.25, 42.6), "b": (16.25, 16.25, 42.87), "c": (16.25, 16.25, 42.88),
              "d": (16.25, 16.25, 42.86), "e": (16.25, 16.25, 43.14)}  # fmt: skip
    assert assess_fleet(_fleet(values)).outliers == ()
    tight = assess_fleet(_fleet(values), FleetPrior(tau_half_wheelbase_mm=0.05))
    assert {v.robot for v in tight.outliers} == {"a", "e"}


@pytest.mark.parametrize("n", [3, 6])
def test_normal_fleets_are_flagged_at_about_the_nominal_family_rate(n: int) -> None:
    rng = np.random.default_rng([7, n])
    reps, flagged = 600, 0
    for _ in range(reps):
        truth = np.array([16.25, 16.25, 42.87]) + [0.06, 0.06, 0.15] * rng.standard_normal((n, 3))
        est = truth + np.array(SE) * rng.standard_normal((n, 3))
        flagged += bool(
            assess_fleet(_fleet({f"r{i}": tuple(v) for i, v in enumerate(est)})).outliers
        )
    rate = flagged / reps
    assert rate < 0.05 + 3 * math.sqrt(0.05 * 0.95 / reps)  # 3 sd above the nominal 5 %
    assert rate > 0.005  # not a rule that never flags anything


def _synthetic_fleet(rng, n=12):
    """True dimensions drawn like the scenario's default tolerances + the seed's Table I."""
    truths = {
        f"r{i:02d}": (
            16.25 + 0.06 * rng.standard_normal(),
            16.25 + 0.06 * rng.standard_normal(),
            42.87 + 0.15 * rng.standard_normal(),
        )
        for i in range(n)
    }
    truths["tyre"] = (14.03, 16.23, 42.39)
    truths["lever"] = (16.17, 16.20, 43.56)
    return truths


def _fleet_estimates(rng, estimator):
    """Each robot's joint (or seed) estimate from a synthetic campaign: values and se."""
    est = {}
    for rid, truth in _synthetic_fleet(rng).items():
        camp = synthetic.campaign(rng, truth)
        e = joint_estimate(camp) if estimator == "joint" else seed_estimate(camp.circuits).estimate
        est[rid] = RobotDimensions(values=e.values, se=e.se)
    return est


def _flagged(est):
    return {(v.robot, v.parameter) for v in assess_fleet(est).outliers}


def test_table_one_robots_are_flagged_as_fleet_outliers():
    est = _fleet_estimates(np.random.default_rng(7), "joint")
    flagged = _flagged(est)
    assert ("tyre", "wheel_radius_left_mm") in flagged
    assert ("lever", "half_wheelbase_mm") in flagged
    assert not any(r.startswith("r") and p.startswith("wheel_radius") for r, p in flagged)
    defaults = {d.label: d for d in assess_fleet(est).defaults}
    assert "tyre" in defaults["R_l"].excluded and "lever" in defaults["L"].excluded
    assert defaults["R (mean of both wheels)"].value == pytest.approx(16.25, abs=0.05)
    assert defaults["L"].value == pytest.approx(42.87, abs=0.15)


def test_the_seed_estimator_flags_the_missing_tyre():
    assert ("tyre", "wheel_radius_left_mm") in _flagged(
        _fleet_estimates(np.random.default_rng(7), "seed")
    )


@pytest.mark.slow
def test_detection_rates_over_many_fleets():
    """A 4.6-σ wheelbase (fleet sd 0.15 mm) is flagged in most 14-robot fleets by the joint
    estimator, less often by the seed's (its L is three times noisier); a missing tyre always."""
    rates = {}
    for name in ("joint", "seed"):
        hits = np.zeros(2)
        for k in range(60):
            fl = _flagged(_fleet_estimates(np.random.default_rng(300 + k), name))
            hits += [("tyre", "wheel_radius_left_mm") in fl, ("lever", "half_wheelbase_mm") in fl]
        rates[name] = hits / 60
    assert rates["joint"][0] == 1.0 and rates["seed"][0] == 1.0
    assert rates["joint"][1] >= 0.85 and rates["joint"][1] >= rates["seed"][1]
