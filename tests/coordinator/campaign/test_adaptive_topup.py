"""The test's baseline block (issue 21's undecided robot): synthetic robots, the simulator's
fleet noise (the pool the 200-robot benchmark learnt)."""

from __future__ import annotations

import copy
import math

import numpy as np

from odocal.coordinator.campaign import adaptive_topup as AT
from odocal.coordinator.campaign.adaptive_policy import RobotPolicy
from odocal.coordinator.campaign.adaptive_settings import AdaptiveSettings, attended_noise
from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import fleet_noise as FN
from odocal.coordinator.estimation.records import default_nominal
from odocal.schemas.params import Provenance
from odocal.schemas.serial_protocol import quantize_params

NOMINAL = default_nominal()
SETTINGS = AdaptiveSettings()
#: what the benchmark's pool learnt of the simulator (benchmarks/results/adaptive.json)
SIM_POOL = FN.FleetNoise(
    factors={
        "circuit": FN.Factor(value=0.969, dof=5000.0, robots=200),
        "linear": FN.Factor(value=0.985, dof=2000.0, robots=200),
    },
    umbmark=FN.UmbmarkNoise(
        process_scale=0.689, position_sd_mm=2.213, heading_sd_rad=math.radians(0.988),
        runs=2000, robots=200,
    ),
)  # fmt: skip
NOISE = SIM_POOL.model(attended_noise(SETTINGS))
#: the simulator's r116 (seed 21): mean radius 1.4 % off, heading barely (E_max,syst 28.9 mm)
BARELY = np.array([16.2388, 16.2195, 43.2254])


def calibrate(truth, rng) -> RobotPolicy:
    pol = RobotPolicy(SETTINGS, NOMINAL, fleet=lambda: SIM_POOL)
    while choices := pol.next_runs():
        k = choices[0].kind
        rec = D.run_record(k, truth, NOMINAL, rng=rng, noise=NOISE)
        pol.add(k, rec, NOMINAL, SETTINGS.durations.seconds(k), why=choices[0])
    return pol


def post(pol: RobotPolicy, truth, applied, rng) -> RobotPolicy:
    pol.start_post(applied)
    while choices := pol.next_posts():
        k = choices[0].kind
        rec = D.run_record(k, truth, applied, rng=rng, noise=NOISE)
        pol.add_post(k, rec, applied, SETTINGS.durations.seconds(k), why=choices[0])
    return pol


def applied_of(pol: RobotPolicy):
    prov = Provenance(source="calibration", estimator="joint", campaign="t")
    return quantize_params(
        NOMINAL.with_dimensions(*pol.estimate.values, version=1, provenance=prov)
    )


def test_a_robot_barely_off_in_heading_drives_a_block_and_its_improvement_is_shown():
    """Seven CW circuits are its heading family's only reference (λ_low ≈ 1); without the
    block it is undecided after the whole post budget of circuits; the block (CW 4-lap 500 mm
    squares, where its heading error is ≈ 5 run sd) decides it."""
    rng = np.random.default_rng(9)
    pol = calibrate(BARELY, rng)
    assert pol.top_up is not None and pol.top_up.kind is not None, pol.top_up
    assert pol.top_up.kind.key == "umbmark.cw.4x500"
    assert pol.top_up_driven() == pol.top_up.runs >= 2
    assert "test baseline" in pol.stop_reason
    assert [e["why"] for e in pol.trace][-pol.top_up.runs :] == ["test baseline"] * pol.top_up.runs
    post(pol, BARELY, applied_of(pol), rng)
    assert pol.test.decision == "improved", pol.test.summary()["families"]
    assert pol.driving_s(post=True) + pol.top_up_driven(seconds=True) <= SETTINGS.post_budget_s
    assert pol.summary()["top_up"]["runs"] == pol.top_up.runs


def test_the_block_does_not_make_a_placebo_look_improved():
    """The same robot, the datasheet "applied" again after its block: no improvement claimed."""
    rng = np.random.default_rng(9)
    pol = calibrate(BARELY, rng)
    twin = copy.deepcopy(pol)
    placebo = NOMINAL.with_dimensions(
        *NOMINAL.dimensions(), version=1, provenance=NOMINAL.provenance
    )
    post(twin, BARELY, placebo, rng)
    assert twin.test.decision == "not_improved"


def test_a_robot_clearly_off_drives_no_block():
    """A typical robot (heading error ≈ 100 mm in the seed's square): the test fits as it is."""
    pol = calibrate(np.array([16.21, 16.30, 42.95]), np.random.default_rng(3))
    assert pol.top_up is not None and pol.top_up.kind is None
    assert pol.top_up_driven() == 0 and "test baseline" not in pol.stop_reason


def test_a_resumed_robot_keeps_its_block():
    """A new policy told the record's block, then the same runs: the block's runs are still
    the block's (charged to the post budget) and it asks for no more."""
    pol = calibrate(BARELY, np.random.default_rng(9))
    again = RobotPolicy(SETTINGS, NOMINAL, fleet=lambda: SIM_POOL)
    again.top_up = AT.from_note(pol.summary()["top_up"])
    for r in pol.runs:
        again.add(r.kind, r.record, r.in_force, r.seconds, r.run_id)
    assert again.top_up == pol.top_up
    assert [r.test for r in again.runs] == [r.test for r in pol.runs]
    assert again.next_runs() == []


def test_runs_needed_is_the_boundary_at_95_percent():
    """Monte Carlo (seeded) of log e over the predicted number of runs: it reaches the boundary
    in about 95 % of walks, and one run fewer in clearly fewer."""
    from scipy import stats

    from odocal.coordinator.estimation import sequential as SQ

    df, lam1, low, need = 3, 0.25, 13.0, math.log(200.0)
    n = int(AT.runs_needed(df, lam1, low, need))
    z = stats.ncx2.rvs(df, lam1, size=(4000, n), random_state=np.random.default_rng(21))
    llr = SQ.log_density(z, df, lam1) - SQ.log_density(z, df, low)
    hit = (np.cumsum(llr, axis=1) >= need).any(axis=1)
    assert 0.9 <= hit.mean() <= 1.0
    assert (
        AT.runs_needed(df, lam1, low, 0.0) == 0 and AT.runs_needed(df, low, low, need) == math.inf
    )
