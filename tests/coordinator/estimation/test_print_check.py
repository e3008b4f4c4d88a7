"""The print check: the strip's print scale over the circuit's, from calibrated robots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.estimate import estimate_all
from odocal.coordinator.estimation.print_check import (
    PrintCheckInput,
    robot_ratio,
    strip_over_circuit,
)
from odocal.coordinator.estimation.records import (
    CampaignDesign,
    CircuitRun,
    RobotRuns,
    SegmentCounts,
    default_nominal,
)
from odocal.coordinator.estimation.seed import seed_estimate
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp

NOMINAL = default_nominal()
MEAN = np.array([16.25, 16.25, 42.87])
SPREAD = np.array([0.06, 0.06, 0.15])
CIRCUITS_ONLY = CampaignDesign(linear_runs=0, umbmark_ccw=0, umbmark_cw=0)
UMBMARK_ONLY = CampaignDesign(linear_runs=0, circuit_ccw=0, circuit_cw=0)


def _calibrated_robot(rng: np.random.Generator, s_c: float, s_s: float) -> PrintCheckInput:
    """One robot's campaign on prints at scales s_c (circuit) and s_s (strip), calibrated with
    the joint estimator (which also fits the baseline strip runs), then 10 linear tests.

    A print at scale s is a world scaled by s: the robot's lengths relative to it are 1/s.
    """
    truth = MEAN + SPREAD * rng.standard_normal(3)
    circ = synthetic.campaign(rng, truth / s_c, design=CIRCUITS_ONLY, nominal=NOMINAL)
    umb = synthetic.campaign(rng, truth, design=UMBMARK_ONLY, nominal=NOMINAL)
    lin = tuple(synthetic.linear_run(rng, truth / s_s, nominal=NOMINAL) for _ in range(10))
    est = estimate_all(RobotRuns(circuits=circ.circuits, linears=lin, umbmarks=umb.umbmarks))
    applied = NOMINAL.with_dimensions(
        *est["joint"].values, version=1, provenance=NOMINAL.provenance
    )
    post = [synthetic.linear_run(rng, truth / s_s, nominal=applied).error_mm for _ in range(10)]
    return PrintCheckInput(
        linear_errors_mm=tuple(post),
        seed_mean_radius_mm=float(np.mean(est["seed"].values[:2])),
        applied_mean_radius_mm=0.5 * (applied.wheel_radius_left_mm + applied.wheel_radius_right_mm),
    )


def test_recovers_the_ratio_of_drawn_print_scales_from_a_jointly_calibrated_fleet():
    rng = np.random.default_rng(2024)
    s_c, s_s = 1.0 + 0.002 * rng.standard_normal(2)  # the prints, drawn like the simulator's
    robots = {f"r{i}": _calibrated_robot(rng, s_c, s_s) for i in range(5)}
    check = strip_over_circuit(robots)
    lo, hi = check.ci95
    assert check.judged and check.n_robots == 5 and check.dof == 4
    assert lo <= s_s / s_c <= hi and hi - lo < 2e-3
    assert not check.consistent and "--track-scale" in check.advice  # 1 is outside
    y = np.array(list(check.per_robot.values()))
    assert check.value == pytest.approx(y.mean()) and check.se == pytest.approx(
        y.std(ddof=1) / math.sqrt(5)
    )
    assert hi - check.value == pytest.approx(stats.t.ppf(0.975, 4) * check.se)
    # the post-calibration error alone understates the ratio: the joint fit used the strip too
    alone = np.mean([1 + np.mean(r.linear_errors_mm) / 500 for r in robots.values()])
    assert abs(alone - 1) < 0.95 * abs(s_s / s_c - 1)


def test_identical_prints_are_consistent_and_get_no_advice():
    rng = np.random.default_rng(7)
    robots = {f"r{i}": _calibrated_robot(rng, 1.0013, 1.0013) for i in range(3)}
    check = strip_over_circuit(robots)
    assert check.consistent and check.advice is None
    assert check.ci95[0] <= 1.0 <= check.ci95[1]


def test_robots_not_runs_are_the_units():
    # three robots whose residual calibration errors differ: a run-level interval would be
    # ~1/sqrt(10) as wide and miss; the robot-level one is wide and covers
    rng = np.random.default_rng(3)
    offsets = [+8e-4, -6e-4, +1e-4]
    robots = {
        f"r{i}": PrintCheckInput(
            linear_errors_mm=tuple(500 * off + rng.normal(0, 0.05, 10)),
            seed_mean_radius_mm=16.25,
            applied_mean_radius_mm=16.25,
        )
        for i, off in enumerate(offsets)
    }
    check = strip_over_circuit(robots)
    assert check.dof == 2 and check.consistent
    assert check.ci95[1] - check.ci95[0] > 2e-3


def test_track_scale_and_strip_length_are_divided_out():
    d = PrintCheckInput(linear_errors_mm=(2.0, 2.0), seed_mean_radius_mm=16.3,
                        applied_mean_radius_mm=16.2)  # fmt: skip
    assert robot_ratio(d) == pytest.approx((1 + 2 / 500) * 16.3 / 16.2)
    assert robot_ratio(d, strip_mm=1000, track_scale=0.999) == pytest.approx(
        (1 + 2 / 1000) / 0.999 * 16.3 / 16.2
    )


def test_fewer_than_three_robots_cannot_be_judged_and_bad_input_is_an_error():
    d = PrintCheckInput(linear_errors_mm=(1.0,), seed_mean_radius_mm=16.0,
                        applied_mean_radius_mm=16.0)  # fmt: skip
    check = strip_over_circuit({"a": d, "b": d})
    assert not check.judged and check.value is None and "3 or more" in check.note
    with pytest.raises(ValueError, match="without post-calibration"):
        robot_ratio(PrintCheckInput(linear_errors_mm=(), seed_mean_radius_mm=16.0,
                                    applied_mean_radius_mm=16.0))  # fmt: skip
    with pytest.raises(ValueError, match="positive"):
        robot_ratio(d, track_scale=0.0)


def _segments(msgs: list) -> list[SegmentCounts]:
    return [
        SegmentCounts(left=m.delta_left, right=m.delta_right)
        for m in msgs
        if isinstance(m, sp.Segment)
    ]


def test_on_the_simulated_fleet_the_check_recovers_the_drawn_print_scales():
    """Three simulated robots (serial protocol, physics, sensors) on prints drawn at sd 0.3 %:
    calibrated by the seed's equations on the circuit, then linear tests with the new radii
    (the distance the firmware reports is π(R_l Δe_l + R_r Δe_r)/C of the counts)."""
    from odocal.simswarm.fleet import Fleet  # the simulator, only for this test

    text = "seed = 31\ngenerate = 3\n[noise]\nprint_scale_sd = 0.003\n"
    fleet = Fleet(S.parse_scenario(text), record_event_truth=False)
    s_c, s_s = fleet.tracks[0].scale, fleet.tracks[1].scale
    circuits: dict[int, list[CircuitRun]] = {i: [] for i in range(fleet.n)}
    for k in range(6):
        dirs = [(i + k) % 2 for i in range(fleet.n)]
        res = fleet.run_procedure(procedure=0, direction=dirs, run_id=1000 * (k + 1),
                                  telemetry_period_ms=0)  # fmt: skip
        for i, msgs in res.items():
            seg = _segments(msgs)
            circuits[i].append(CircuitRun(
                direction="ccw" if dirs[i] == 0 else "cw",
                straight0=seg[0], turn=seg[1], straight1=seg[2],
            ))  # fmt: skip
    seeds = {i: seed_estimate(c).estimate.values for i, c in circuits.items()}
    errors: dict[int, list[float]] = {i: [] for i in range(fleet.n)}
    for k in range(6):
        res = fleet.run_procedure(procedure=1, run_id=90000 + 100 * k, telemetry_period_ms=0)
        for i, msgs in res.items():
            s = _segments(msgs)[0]
            rl, rr, _ = seeds[i]
            d = math.pi * (rl * s.left + rr * s.right) / NOMINAL.counts_per_rev
            errors[i].append(d - 500.0)
    robots = {
        str(i): PrintCheckInput(
            linear_errors_mm=tuple(e),
            seed_mean_radius_mm=float(np.mean(seeds[i][:2])),
            applied_mean_radius_mm=float(np.mean(seeds[i][:2])),
        )
        for i, e in errors.items()
    }
    check = strip_over_circuit(robots)
    assert abs(s_s / s_c - 1) > 1e-3  # the draw makes the prints disagree
    assert check.ci95[0] <= s_s / s_c <= check.ci95[1]
    assert not check.consistent


@pytest.mark.slow
def test_interval_coverage_over_many_fleets_of_three():
    rng = np.random.default_rng(77)
    hits = []
    for _ in range(200):
        s_c, s_s = 1.0 + 0.002 * rng.standard_normal(2)
        check = strip_over_circuit({f"r{i}": _calibrated_robot(rng, s_c, s_s) for i in range(3)})
        hits.append(check.ci95[0] <= s_s / s_c <= check.ci95[1])
    assert 0.91 <= np.mean(hits) <= 0.99
