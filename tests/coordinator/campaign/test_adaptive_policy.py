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


def _design_of(truth, seed: int, settings: AdaptiveSettings = LOOSE) -> list[str]:
    pol = drive(RobotPolicy(settings, NOMINAL), truth, np.random.default_rng(seed), post=False)
    return [r.kind.key for r in pol.runs]


def test_the_design_does_not_read_the_noise():
    """Robots of one truth drive one run list whatever their noise: near-ties (a circuit's two
    directions, whose rates differ by < 0.2 % as p̂ moves) are broken by what was driven, not
    by p̂. Before ``design.untie`` a robot with R_r close to R_l drove one of two mirror
    designs (CW-heavy circuits with CCW-heavy squares, or the reverse) by the sign of its
    opening's errors, and the estimate's spread on each branch was not its information's."""
    truth = np.array([16.25, 16.26, 42.95])  # R_r ≈ R_l: the old code split 5 : 1 here
    designs = {tuple(_design_of(truth, seed)) for seed in range(6)}
    assert len(designs) == 1, designs
    (design,) = designs
    circuits = [k for k in design if k.startswith("circuit")]
    assert abs(circuits.count("circuit.ccw") - circuits.count("circuit.cw")) <= 1


def test_a_tie_goes_to_the_direction_driven_less():
    kind = {d: D.RunKind(procedure="circuit", direction=d) for d in ("ccw", "cw")}

    def choice(d: str, rate: float) -> D.Choice:
        return D.Choice(kind=kind[d], gain=rate, seconds=1.0, rate=rate, se_after=(0.0,) * 3,
                        criterion_after=0.0)  # fmt: skip

    ranked = [choice("cw", 1.0), choice("ccw", 0.995)]
    assert D.untie(ranked, {})[0].kind.direction == "ccw"  # even: the fixed order
    assert D.untie(ranked, {"circuit.ccw": 2, "circuit.cw": 1})[0].kind.direction == "cw"
    assert D.untie([choice("cw", 1.0), choice("ccw", 0.9)], {})[0].kind.direction == "cw"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_adaptive_intervals_cover_under_the_stated_model():
    """Coverage of the 95 % intervals over 300 synthetic robots (scenario truths, stated model,
    seeded), each within 3 binomial sd of 0.95 (± 0.038), and the z-scores' mean square within
    3 sd of 1 (± 0.24)."""
    from odocal.schemas import scenario as S

    n = 300
    sc = S.parse_scenario(f"seed = 7\ngenerate = {n}\n")
    z = []
    for i, robot in enumerate(sc.robots()):
        t = np.array(robot.dimensions(), dtype=float)
        t[:2] *= NOMINAL.counts_per_rev / robot.counts_per_rev
        pol = drive(RobotPolicy(LOOSE, NOMINAL), t, np.random.default_rng(10_000 + i), post=False)
        z.append((np.array(pol.estimate.values) - t) / np.array(pol.estimate.se))
    z = np.array(z)
    cover = (np.abs(z) <= 1.959964).mean(axis=0)
    sd = math.sqrt(0.95 * 0.05 / n)
    assert np.all(np.abs(cover - 0.95) <= 3 * sd), cover
    assert np.all(np.abs((z**2).mean(axis=0) - 1.0) <= 3 * math.sqrt(2 / n)), (z**2).mean(axis=0)
