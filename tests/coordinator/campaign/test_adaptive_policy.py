"""The adaptive policy on synthetic robots: opening, design, stop, estimate, sequential test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.campaign import adaptive_options as AO
from odocal.coordinator.campaign.adaptive_policy import RobotPolicy
from odocal.coordinator.campaign.adaptive_settings import AdaptiveSettings
from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import fleet_noise as FN
from odocal.coordinator.estimation.records import default_nominal
from odocal.schemas.params import Provenance
from odocal.schemas.serial_protocol import quantize_params

NOMINAL = default_nominal()
#: looser than the defaults, so a robot takes ≈ 15 runs (the defaults: ≈ 40)
LOOSE = AdaptiveSettings(target_se_radius_mm=0.006, target_se_half_wheelbase_mm=0.04)


def drive(policy: RobotPolicy, truth, rng, *, post: bool = True) -> RobotPolicy:
    """The walk's loop, on synthetic runs under the stated model."""
    while choices := policy.next_runs():
        kind = choices[0].kind
        rec = D.run_record(kind, truth, NOMINAL, rng=rng)
        policy.add(kind, rec, NOMINAL, policy.settings.durations.seconds(kind), why=choices[0])
    if not post:
        return policy
    est = policy.estimates()["joint"]
    applied = quantize_params(
        NOMINAL.with_dimensions(
            *est.values,
            version=1,
            provenance=Provenance(source="calibration", estimator="joint", campaign="t"),
        )
    )
    policy.start_post(applied)
    while choices := policy.next_posts():
        kind = choices[0].kind
        rec = D.run_record(kind, truth, applied, rng=rng)
        policy.add_post(kind, rec, applied, policy.settings.durations.seconds(kind), why=choices[0])
    return policy


def test_a_robot_is_calibrated_to_its_targets_and_its_improvement_shown():
    truth = np.array([16.21, 16.30, 42.95])
    pol = drive(RobotPolicy(LOOSE, NOMINAL), truth, np.random.default_rng(2))
    first = [e["kind"] for e in pol.trace[:5]]
    assert first == ["circuit.ccw", "circuit.cw", "linear", "umbmark.cw.1x100", "umbmark.ccw.1x100"]
    assert all(e["why"] == "opening" for e in pol.trace[:5])
    design = [e for e in pol.trace if e["why"] == "design"]
    assert design and all(e["expected_gain"] > 0 and e["gain_per_s"] > 0 for e in design)
    assert pol.stop_reason == "targets met"
    est = pol.estimate
    assert D.met(est.cov, pol.targets(est.values))
    assert np.all(np.abs(np.array(est.values) - truth) < 4 * np.array(est.se))
    # the standard errors fall run by run as the design predicted them
    se_l = [e["se_mm"][2] for e in pol.trace if e["phase"] == "calibration"]
    assert se_l[-1] < se_l[4] and design[-1]["predicted_se_mm"][2] == pytest.approx(
        se_l[-1], rel=0.1
    )
    summary = pol.summary()
    assert summary["improvement"]["decision"] == "improved"
    assert summary["driving_s"]["post"] <= 60 and summary["targets_met"]
    assert summary["driving_s"]["total"] < 0.4 * 1972  # the seed's protocol: 1,972 s
    post = [e for e in pol.trace if e["phase"] == "post"]
    assert post and post[-1]["decision"] == "improved" and "families" in post[-1]


def test_the_stored_estimate_carries_the_print_term_and_the_model_scales():
    pol = drive(
        RobotPolicy(LOOSE, NOMINAL),
        np.array([16.2, 16.25, 42.8]),
        np.random.default_rng(4),
        post=False,
    )
    ests = pol.estimates()
    joint = ests["joint"]
    stat = [
        joint.info[f"se_statistical_{p}"] for p in ("wheel_radius_left_mm", "half_wheelbase_mm")
    ]
    assert stat[0] == pytest.approx(pol.estimate.se[0]) and joint.se[0] > stat[0]
    assert "seed" in ests and joint.info["fleet_noise_own"] == 0.0


def test_the_budget_stops_a_robot():
    tight = AdaptiveSettings(
        target_se_radius_mm=0.001, target_se_half_wheelbase_mm=0.005, budget_s=200.0
    )
    pol = drive(
        RobotPolicy(tight, NOMINAL),
        np.array([16.2, 16.25, 42.8]),
        np.random.default_rng(1),
        post=False,
    )
    assert pol.stop_reason.startswith("budget spent")
    assert pol.driving_s() <= 200.0


def test_a_fleet_that_is_noisier_than_stated_makes_the_design_buy_more():
    """The fleet's UMBmark noise (2.2 mm and 1° a run, as the simulator's placement makes it)
    lowers what a small square is worth: the design drives more, or longer squares."""
    truth = np.array([16.21, 16.30, 42.95])
    noisy = FN.FleetNoise(
        umbmark=FN.UmbmarkNoise(position_sd_mm=2.2, heading_sd_rad=math.radians(1.0))
    )
    quiet = drive(RobotPolicy(LOOSE, NOMINAL), truth, np.random.default_rng(8), post=False)
    loud = drive(
        RobotPolicy(LOOSE, NOMINAL, fleet=lambda: noisy),
        truth,
        np.random.default_rng(8),
        post=False,
    )
    assert loud.driving_s() > quiet.driving_s()
    assert loud.estimate.se[2] <= LOOSE.target_se_half_wheelbase_mm
    assert loud.summary()["fleet_noise"]["umbmark"]["position_sd_mm"] == 2.2


def test_no_improvement_is_not_claimed():
    """Parameters "applied" that are the datasheet's again: the test says not improved."""
    truth = np.array([16.21, 16.30, 42.95])
    rng = np.random.default_rng(6)
    pol = drive(RobotPolicy(LOOSE, NOMINAL), truth, rng, post=False)
    pol.start_post(NOMINAL)
    while choices := pol.next_posts():
        kind = choices[0].kind
        pol.add_post(kind, D.run_record(kind, truth, NOMINAL, rng=rng), NOMINAL, 10.0)
    assert pol.test.decision == "not_improved"


def test_options_parse_and_refuse():
    assert AO.parse_target_se("radius=0.01,half_wheelbase=0.05") == (0.01, 0.05)
    assert AO.parse_target_se("half_wheelbase=0.03")[1] == 0.03
    for bad in ("radius=x", "wheel=0.1", "radius=0", "radius=2"):
        with pytest.raises(ValueError, match="--target-se"):
            AO.parse_target_se(bad)
    assert AO.parse_sides("500, 200") == (500, 200)
    with pytest.raises(ValueError, match="100–5000"):
        AO.parse_sides("50")
