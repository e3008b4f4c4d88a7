"""The joint estimator: exact on expected data, honest intervals, better than the seed's."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from scipy import stats

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.joint import JointProblem, joint_estimate
from odocal.coordinator.estimation.records import (
    CampaignDesign,
    CircuitTrack,
    NoiseModel,
    RobotRuns,
    SegmentCounts,
)
from odocal.coordinator.estimation.seed import seed_estimate

NOISE = NoiseModel()
TRUTH = (16.21, 16.27, 42.95)


@pytest.mark.parametrize(
    ("radius", "offset", "lag"),
    [(150, 38, None), (150, 38, 0.37), (100, 40, None), (300, 26, None), (150, 0, None)],
)
def test_expected_campaign_gives_the_truth_exactly(radius, offset, lag):
    """Whatever the sensors' lead (the turn section up to 13 % short of π; 0.37 rad short in
    the simulator's default scenario), no bias."""
    design = CampaignDesign(circuit=CircuitTrack(arc_radius_mm=radius))
    camp = synthetic.campaign(np.random.default_rng(0), TRUTH, design=design, expected=True)
    if offset != synthetic.SENSOR_OFFSET_MM or lag is not None:
        circuits = tuple(
            synthetic.circuit_run(
                np.random.default_rng(0), TRUTH, r.direction, track=design.circuit,
                sensor_offset_mm=offset, lag_rad=lag, expected=True,
            )
            for r in camp.circuits
        )  # fmt: skip
        camp = msgspec.structs.replace(camp, circuits=circuits)
        r0 = camp.circuits[0]  # ccw: the turn section alone is short by the lag
        k = 2 * np.pi / r0.counts_per_rev
        turned = k * (TRUTH[1] * r0.turn.right - TRUTH[0] * r0.turn.left) / (2 * TRUTH[2])
        short = np.arcsin(offset / radius) if lag is None else lag
        assert turned == pytest.approx(np.pi - short, abs=1e-9)
    est = joint_estimate(camp, initial=(16.0, 16.0, 42.7))
    np.testing.assert_allclose(est.values, TRUTH, atol=1e-7)
    assert est.info["chi2"] < 1e-10
    assert est.n_runs == 30 and len(est.run_ids) == 30


def test_the_split_at_the_arc_exit_tick_does_not_matter():
    """Moving counts between the turn section and the second straight (same T1→T3 sums)
    changes nothing: neither section is used on its own."""
    camp = synthetic.campaign(np.random.default_rng(6), TRUTH)
    moved = tuple(
        msgspec.structs.replace(
            r,
            turn=SegmentCounts(left=r.turn.left - 40, right=r.turn.right + 25),
            straight1=SegmentCounts(left=r.straight1.left + 40, right=r.straight1.right - 25),
        )
        for r in camp.circuits
    )
    a = joint_estimate(camp, noise=NOISE)
    b = joint_estimate(msgspec.structs.replace(camp, circuits=moved), noise=NOISE)
    np.testing.assert_allclose(b.values, a.values, rtol=1e-12)
    np.testing.assert_allclose(b.cov, a.cov, rtol=1e-9)


@pytest.mark.parametrize(
    "noise", [NOISE, NoiseModel(heading_sd_rad=np.radians(0.7))], ids=["default", "heading"]
)
def test_circuit_residual_covariance_matches_the_noise_it_models(noise):
    """Σ = G D Gᵀ from the noise sources equals the scatter of synthetic residuals (the
    default model is slip-dominated; with 0.7° of heading noise per tick the shared tick T1
    makes the two heading residuals correlate by ≈ −0.4)."""
    rng = np.random.default_rng(1)
    runs = tuple(
        synthetic.circuit_run(rng, TRUTH, d, noise=noise)
        for d in ("ccw", "cw")
        for _ in range(1500)
    )
    prob = JointProblem(RobotRuns(circuits=runs), noise)
    blk = prob.blocks[0]
    p = np.array(TRUTH)[None]
    res = blk.residuals(p)[0]
    assert res.shape == (3000, 3)
    model = blk.covariance(p[0]).mean(axis=0)
    emp = np.cov(res.T)
    assert np.all(np.abs(res.mean(axis=0)) < 4 * np.sqrt(np.diag(model) / len(runs)))
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(model)), rtol=0.05)
    corr = emp[1, 2] / np.sqrt(emp[1, 1] * emp[2, 2])
    model_corr = model[1, 2] / np.sqrt(model[1, 1] * model[2, 2])
    assert corr == pytest.approx(model_corr, abs=0.05) and model_corr < 0
    if noise.heading_sd_rad > 0.01:
        assert model_corr < -0.3
    assert abs(emp[0, 1]) < 4 * np.sqrt(emp[0, 0] * emp[1, 1] / len(runs))


@pytest.mark.parametrize(
    "truth", [(14.03, 16.23, 42.39), (16.17, 16.20, 43.56)], ids=["tyre-removed", "wheels-levered"]
)
def test_table_one_robots_are_measured(truth):
    camp = synthetic.campaign(np.random.default_rng(11), truth)
    est = joint_estimate(camp, noise=NOISE)
    err = np.abs(np.array(est.values) - truth)
    assert np.all(err < 4 * np.array(est.se)), (est.values, est.se)
    assert np.all(err < (0.02, 0.02, 0.12))


def test_works_without_the_circuit():
    """UMBmark + linear only: an estimate independent of the circuit."""
    camp = synthetic.campaign(np.random.default_rng(2), TRUTH)
    est = joint_estimate(RobotRuns(linears=camp.linears, umbmarks=camp.umbmarks), noise=NOISE)
    assert np.all(np.abs(np.array(est.values) - TRUTH) < 4 * np.array(est.se))


def test_chi2_scaling_widens_intervals_when_the_noise_model_is_too_optimistic():
    loud = NoiseModel(tick_sd_mm=2.0, heading_sd_rad=np.radians(2.0), ruler_sd_mm=3.0)
    camp = synthetic.campaign(np.random.default_rng(3), TRUTH, noise=loud)
    auto = joint_estimate(camp, noise=NOISE, scale="auto")
    model = joint_estimate(camp, noise=NOISE, scale="model")
    assert auto.info["reduced_chi2"] > 2 and auto.info["fit_p_value"] < 1e-6
    assert auto.info["cov_scale"] == pytest.approx(auto.info["reduced_chi2"])
    assert auto.se[2] > 1.4 * model.se[2] and np.isfinite(auto.dof) and np.isinf(model.dof)


def test_group_scaling_reweights_only_the_data_type_that_is_noisier_than_stated():
    scrubby = NoiseModel(spot_turn_heading_sd_rad=np.radians(1.2))
    camp = synthetic.campaign(np.random.default_rng(4), TRUTH, noise=scrubby)
    est = joint_estimate(camp, noise=NOISE, scale="groups")
    assert est.info["scale_umbmark"] > 3
    assert est.info["scale_circuit"] < 1.5 and est.info["scale_linear"] < 2
    assert est.info["reduced_chi2"] < 1.5  # after re-weighting the model fits
    assert np.all(np.abs(np.array(est.values) - TRUTH) < 4 * np.array(est.se))


def test_empty_campaign_is_an_error():
    with pytest.raises(ValueError):
        joint_estimate(RobotRuns())


def _study(n_seeds: int, seed0: int):
    design = CampaignDesign()
    errs = {"seed": [], "joint": []}
    covers = []
    for s in range(n_seeds):
        camp = synthetic.campaign(
            np.random.default_rng(seed0 + s), TRUTH, design=design, noise=NOISE
        )
        j = joint_estimate(camp, noise=NOISE)
        sd = seed_estimate(camp.circuits, path_factor=NOISE.path_factor).estimate
        errs["joint"].append(np.array(j.values) - TRUTH)
        errs["seed"].append(np.array(sd.values) - TRUTH)
        covers.append(j.covers(TRUTH))
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in errs.items()}
    return np.mean(covers, axis=0), rms


def test_coverage_and_accuracy_against_the_seed():
    """Same data: 95 % intervals cover at the stated rate; RMS error below the seed's."""
    cov, rms = _study(150, 20_000)
    assert np.all((cov >= 0.90) & (cov <= 0.99)), cov
    ratio = rms["seed"] / rms["joint"]
    assert np.all(ratio[:2] > 1.15) and ratio[2] > 2.5, ratio


@pytest.mark.slow
def test_coverage_and_accuracy_over_many_seeds():
    cov, rms = _study(1000, 40_000)
    assert np.all(np.abs(cov - 0.95) < 0.02), cov
    ratio = rms["seed"] / rms["joint"]
    assert np.all(ratio[:2] > 1.25) and ratio[2] > 3.0, ratio


def test_block_fit_before_reweighting_names_the_data_type_that_does_not_fit():
    scrubby = NoiseModel(spot_turn_heading_sd_rad=np.radians(1.2))
    camp = synthetic.campaign(np.random.default_rng(4), TRUTH, noise=scrubby)
    info = joint_estimate(camp, noise=NOISE, scale="groups").info
    n_all = info["n_circuit"] + info["n_linear"] + info["n_umbmark"]
    for g in ("circuit", "linear", "umbmark"):
        assert info[f"chi2_stated_{g}"] == pytest.approx(info[f"chi2_{g}"] * info[f"scale_{g}"])
        assert info[f"dof_{g}"] == pytest.approx(info[f"n_{g}"] * (1 - 3 / n_all))
        assert info[f"p_{g}"] == pytest.approx(
            stats.chi2.sf(info[f"chi2_stated_{g}"], info[f"dof_{g}"])
        )
    assert info["p_umbmark"] < 1e-4 and info["p_circuit"] > 1e-3 and info["p_linear"] > 1e-3
    stated = sum(info[f"chi2_stated_{g}"] for g in ("circuit", "linear", "umbmark"))
    assert info["chi2_stated"] == pytest.approx(stated)
    assert info["p_stated"] == pytest.approx(stats.chi2.sf(stated, n_all - 3))


def test_block_p_values_are_uniform_when_the_data_follow_the_stated_model():
    p = np.array(
        [
            [
                joint_estimate(synthetic.campaign(np.random.default_rng(900 + k), TRUTH)).info[
                    f"p_{g}"
                ]
                for g in ("circuit", "linear", "umbmark")
            ]
            for k in range(24)
        ]
    )
    # 72 p-values from the stated model: none tiny, and spread over (0, 1) like uniform ones
    assert p.min() > 1e-3
    assert stats.kstest(p.ravel(), "uniform").pvalue > 0.01
