"""The fleet's pooled noise factors recover a known variance scale from robots' joint fits."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from odocal.coordinator.estimation import fleet_noise as FN
from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.records import CampaignDesign, NoiseModel

TRUTH = (16.22, 16.28, 42.87)
#: 3 + 3 circuits, 4 linear, 3 + 3 one-lap UMBmarks on a 100 mm square: a small robot's runs
DESIGN = CampaignDesign(circuit_ccw=3, circuit_cw=3, linear_runs=4, umbmark_ccw=3,
                        umbmark_cw=3, umbmark_laps=1, umbmark_side_mm=200)  # fmt: skip


def _fleet_truth() -> NoiseModel:
    """UMBmark noise unlike the stated model's: the process twice as noisy, and a per-run
    position error of 2.2 mm and heading error of 1° (the ruler and a person's placement)."""
    nz = NoiseModel()
    return msgspec.structs.replace(
        nz,
        slip_var_per_mm=2 * nz.slip_var_per_mm,
        spot_turn_slip_var_per_mm=2 * nz.spot_turn_slip_var_per_mm,
        spot_turn_heading_sd_rad=math.sqrt(2) * nz.spot_turn_heading_sd_rad,
        ruler_sd_mm=2.2,
        angle_gauge_sd_rad=math.radians(1.0),
    )


def _fits(n_robots: int, noise: NoiseModel, seed: int = 40):
    """Synthetic robots (half on 100 mm one-lap squares, half on 500 mm two-lap ones) fitted
    at the stated model: their block fits and UMBmark residuals."""
    stated, fits, res = NoiseModel(), [], []
    for i in range(n_robots):
        design = (
            DESIGN
            if i % 2
            else msgspec.structs.replace(DESIGN, umbmark_laps=2, umbmark_side_mm=500)
        )
        camp = synthetic.campaign(
            np.random.default_rng(seed + i), TRUTH, design=design, noise=noise
        )
        est = joint_estimate(camp, noise=stated, scale="model")
        fits += FN.block_fits(f"r{i}", est.info)
        res += FN.umbmark_residuals(f"r{i}", camp, est.values, est.cov, stated)
    return fits, res


def test_pooling_recovers_the_umbmark_components_and_the_line_factors():
    """48 synthetic robots under the noise above: the fit finds the process scale and the
    per-run errors (over 6 such fleets: s 1.79, ρ 2.42 mm, γ 0.94°, each fleet within ±15 %:
    the leverage is the stated model's here, so a little of the process is read as per-run
    error); circuit and linear factors stay 1."""
    fits, res = _fits(48, _fleet_truth())
    um = FN.fit_umbmark(res, prior_runs=0.0)
    assert um.runs == 48 * 6 and um.robots == 48
    assert um.process_scale == pytest.approx(2.0, rel=0.25)
    assert um.position_sd_mm == pytest.approx(2.2, rel=0.25)
    assert math.degrees(um.heading_sd_rad) == pytest.approx(1.0, rel=0.15)
    pool = FN.pooled_factors(fits, prior_dof=0.0)
    for g in ("circuit", "linear"):
        assert pool[g].value == pytest.approx(1.0, abs=3 * math.sqrt(2 / pool[g].dof)), g
    model = FN.FleetNoise(factors=pool, umbmark=um).model()
    assert model.ruler_sd_mm == um.position_sd_mm
    assert model.slip_var_per_mm == pytest.approx(um.process_scale * NoiseModel().slip_var_per_mm)


def _log_distance(u: FN.UmbmarkNoise) -> float:
    nz = NoiseModel()
    return (
        abs(math.log(u.process_scale))
        + abs(math.log(u.position_sd_mm / nz.ruler_sd_mm))
        + abs(math.log(u.heading_sd_rad / nz.angle_gauge_sd_rad))
    )


def test_the_prior_holds_a_small_fleet_near_the_stated_model():
    _, res = _fits(2, _fleet_truth())
    free, held = FN.fit_umbmark(res, prior_runs=0.0), FN.fit_umbmark(res)
    assert _log_distance(held) < _log_distance(free)
    assert _log_distance(FN.fit_umbmark(res, prior_runs=1e5)) < 0.01
    stated = FN.fit_umbmark([])
    assert (stated.process_scale, stated.position_sd_mm) == (1.0, NoiseModel().ruler_sd_mm)


def test_no_robot_means_the_stated_model():
    fleet = FN.pooled([])
    assert fleet.block_scale() == dict.fromkeys(FN.FACTOR_TYPES, 1.0)
    assert fleet.model() == NoiseModel()


def test_a_robot_noisier_than_the_fleet_is_flagged():
    nz = NoiseModel()
    loud = msgspec.structs.replace(nz, line_slip_var_per_mm=6 * nz.line_slip_var_per_mm)
    camp = synthetic.campaign(np.random.default_rng(3), TRUTH, design=DESIGN, noise=loud)
    est = joint_estimate(camp, noise=nz, scale="model")
    p = FN.robot_misfit(FN.block_fits("x", est.info), FN.pooled([]))
    assert p["circuit"] < 1e-3


def _long_strip(seed: int, scale: float = 1.003):
    """A synthetic robot whose strip is printed ``scale`` times its nominal 500 mm (the
    records say 500 mm, as a user's would)."""
    camp = synthetic.campaign(
        np.random.default_rng(seed),
        TRUTH,
        design=msgspec.structs.replace(DESIGN, strip_mm=500 * scale),
    )
    lin = tuple(msgspec.structs.replace(x, strip_mm=500.0) for x in camp.linears)
    return msgspec.structs.replace(camp, linears=lin)


def test_the_fleet_measures_the_strip_over_circuit_print_ratio():
    """10 robots on a strip printed 0.3 % long: the pooled ratio finds it within 2.5 se; the
    joint estimate (model weights) on strips corrected by it has its mean radius back, the raw
    one does not."""
    nz = NoiseModel()
    offsets, camps = [], []
    for i in range(10):
        camp = _long_strip(70 + i)
        est = joint_estimate(camp, noise=nz, scale="model")
        offsets.append(FN.strip_offset(f"r{i}", camp, est.values, nz))
        camps.append(camp)
    ratio = FN.print_ratio(offsets)
    assert ratio.robots == 10 and ratio.se < 5e-4
    assert ratio.value == pytest.approx(1.003, abs=2.5 * ratio.se)
    fleet = FN.FleetNoise(strip_ratio=ratio)
    assert fleet.strip_scale() == ratio.value
    assert FN.FleetNoise(strip_ratio=msgspec.structs.replace(ratio, robots=2)).strip_scale() == 1.0
    raw, fixed = [], []
    for camp in camps:
        lin = tuple(msgspec.structs.replace(x, strip_mm=500 * ratio.value) for x in camp.linears)
        corrected = msgspec.structs.replace(camp, linears=lin)
        raw.append(np.mean(joint_estimate(camp, noise=nz, scale="model").values[:2]))
        fixed.append(np.mean(joint_estimate(corrected, noise=nz, scale="model").values[:2]))
    mean_radius = np.mean(TRUTH[:2])
    assert np.mean(raw) - mean_radius < -0.012  # −18 µm: pulled towards the long strip
    assert abs(np.mean(fixed) - mean_radius) < 0.004  # +1 µm, per robot sd 3 µm
