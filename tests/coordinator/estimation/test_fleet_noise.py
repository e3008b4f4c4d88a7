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
#: 3 + 3 circuits, 4 linear, 3 + 3 one-lap UMBmarks on a 200 mm square: a small robot's runs
DESIGN = CampaignDesign(circuit_ccw=3, circuit_cw=3, linear_runs=4, umbmark_ccw=3,
                        umbmark_cw=3, umbmark_laps=1, umbmark_side_mm=200)  # fmt: skip


def _umbmark_noisier(factor: float) -> NoiseModel:
    """Every UMBmark noise source's variance times ``factor`` (the block's covariance too)."""
    nz, s = NoiseModel(), math.sqrt(factor)
    return msgspec.structs.replace(
        nz,
        slip_var_per_mm=nz.slip_var_per_mm * factor,
        spot_turn_slip_var_per_mm=nz.spot_turn_slip_var_per_mm * factor,
        spot_turn_heading_sd_rad=nz.spot_turn_heading_sd_rad * s,
        ruler_sd_mm=nz.ruler_sd_mm * s,
        angle_gauge_sd_rad=nz.angle_gauge_sd_rad * s,
    )


def test_pooling_recovers_the_umbmark_variance_factor_and_keeps_the_others():
    """12 synthetic robots whose UMBmark noise is twice the stated model's: the pooled factor
    is 2 within its sampling error, the circuit's and linear test's 1."""
    noisy, stated = _umbmark_noisier(2.0), NoiseModel()
    fits = []
    for i in range(12):
        camp = synthetic.campaign(np.random.default_rng(40 + i), TRUTH, design=DESIGN, noise=noisy)
        est = joint_estimate(camp, noise=stated, scale="model")
        fits += FN.block_fits(f"r{i}", est.info)
    pool = FN.pooled(fits, prior_dof=0.0)
    um = pool["umbmark"]
    assert um.robots == 12 and um.dof > 150
    assert um.value == pytest.approx(2.0, abs=3 * 2.0 * math.sqrt(2 / um.dof))
    for g in ("circuit", "linear"):
        assert pool[g].value == pytest.approx(1.0, abs=3 * math.sqrt(2 / pool[g].dof)), g
    # the prior pulls a fleet of few robots towards the stated model
    assert (
        1.0
        < FN.pooled(fits[:3], prior_dof=20.0)["umbmark"].value
        < FN.pooled(fits[:3], 0.0)["umbmark"].value
    )


def test_no_robot_means_the_stated_model():
    pool = FN.pooled([])
    assert {g: f.value for g, f in pool.items()} == dict.fromkeys(FN.DATA_TYPES, 1.0)


def test_a_robot_noisier_than_the_fleet_is_flagged():
    camp = synthetic.campaign(
        np.random.default_rng(3), TRUTH, design=DESIGN, noise=_umbmark_noisier(6.0)
    )
    est = joint_estimate(camp, noise=NoiseModel(), scale="model")
    p = FN.robot_misfit(FN.block_fits("x", est.info), FN.pooled([]))
    assert p["umbmark"] < 1e-3 < p["circuit"]
