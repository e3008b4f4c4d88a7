"""The design: run kinds, their durations and information, the criterion and its choices."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation.records import NoiseModel, default_nominal

TRUTH = np.array([16.22, 16.28, 42.87])
NOMINAL = default_nominal()


def test_durations_reproduce_the_simulators_runs():
    """Robot-clock run times measured in the simulator (default scenario, 70 mm/s)."""
    m = D.DurationModel()
    assert m.seconds(D.RunKind(procedure="circuit")) == pytest.approx(22.7, abs=0.1)
    assert m.seconds(D.RunKind(procedure="linear")) == pytest.approx(9.15, abs=0.05)
    for side, laps, measured in ((500, 1, 38.95), (500, 2, 78.15), (200, 1, 21.95), (200, 4, 87.6)):
        kind = D.RunKind(procedure="umbmark", laps=laps, size_mm=side)
        assert m.seconds(kind) == pytest.approx(measured, rel=0.015), (side, laps)
    fixed = 20 * 9.15 + 20 * 78.15 + 10 * 22.75  # the seed's protocol: 1,972 s per robot
    seed_runs = 20 * m.seconds(D.RunKind(procedure="linear")) + 10 * m.seconds(
        D.RunKind(procedure="circuit")
    )
    seed_runs += 20 * m.seconds(D.RunKind(procedure="umbmark", laps=2))
    assert seed_runs == pytest.approx(fixed, rel=0.01)


def test_kind_keys_name_every_choice_once():
    kinds = D.candidate_kinds(sides_mm=(500, 200), laps=(1, 2, 4))
    keys = [k.key for k in kinds]
    assert len(keys) == len(set(keys)) == 2 + 1 + 2 * 2 * 3
    assert "umbmark.cw.1x200" in keys and "linear" in keys and "circuit.ccw" in keys
    assert len(D.candidate_kinds(strip_mm=None)) == len(D.candidate_kinds()) - 1


def _umbmark_heading_information(side: float, nz: NoiseModel) -> float:
    """Hand calculation: one lap's end heading sees L through 4 turns of (π/2)(Lⁿ/L), and its
    noise is the turns' scrub, the sides' and the turns' slip (both wheels, over 2L), the gauge."""
    L = TRUTH[2]
    sens = 4 * (math.pi / 2) / L  # |∂θ/∂L|, rad/mm
    side_slip = 4 * 2 * nz.slip_var_per_mm * side / (2 * L) ** 2
    turn_slip = 4 * 2 * nz.spot_turn_slip_var_per_mm * (math.pi / 2) * L / (2 * L) ** 2
    var = 4 * nz.spot_turn_heading_sd_rad**2 + side_slip + turn_slip + nz.angle_gauge_sd_rad**2
    return sens**2 / var


@pytest.mark.parametrize("side", [200.0, 500.0])
def test_umbmark_information_on_l_matches_the_hand_calculation(side):
    nz = NoiseModel()
    for d in ("cw", "ccw"):
        kind = D.RunKind(procedure="umbmark", direction=d, laps=1, size_mm=side)
        info = D.information(D.run_record(kind, TRUTH, NOMINAL), TRUTH, nz)
        # the end position adds a little (its y carries the same heading error, lever ~S)
        assert info[2, 2] == pytest.approx(_umbmark_heading_information(side, nz), rel=0.1)


def test_information_adds_and_the_fleet_factor_divides_it():
    kind = D.RunKind(procedure="circuit", direction="cw")
    one = D.information(D.run_record(kind, TRUTH, NOMINAL), TRUTH)
    rec = D.run_record(kind, TRUTH, NOMINAL)
    two = D.information(
        type(rec)(circuits=rec.circuits * 2), TRUTH, factors={"circuit": 2.0, "umbmark": 7.0}
    )
    np.testing.assert_allclose(two, one, rtol=1e-6)


def test_the_criterion_is_the_excess_over_the_targets_and_zero_when_met():
    t = D.target_vector(0.003, 0.02)
    cov = np.diag([0.006**2, 0.002**2, 0.04**2])
    assert D.criterion(cov, t) == pytest.approx((4 - 1) + 0 + (4 - 1))
    assert not D.met(cov, t)
    assert D.met(np.diag([0.003**2, 0.001**2, 0.02**2]), t)
    assert D.criterion(cov, D.target_vector(math.nan, 0.02)) == pytest.approx(3.0)


def test_rank_picks_what_the_hand_calculation_says():
    """Diagonal case: radii met, L not; kind A buys L information at 10 s, kind B radius
    information at 1 s: only A reduces the criterion, by the hand-computed amount."""
    t = D.target_vector(0.01, 0.02)
    i0 = np.diag([1 / 0.005**2, 1 / 0.005**2, 1 / 0.04**2])
    a = (D.RunKind(procedure="umbmark"), np.diag([0, 0, 3 / 0.04**2]), 10.0)
    b = (D.RunKind(procedure="linear"), np.diag([1e6, 1e6, 0]), 1.0)
    ranked = D.rank(i0, [b, a], t)
    assert ranked[0].kind.procedure == "umbmark"
    var_now, var_after = 1 / (1 / 0.04**2 + 1 / D.PRIOR_SD_MM**2), 1 / (4 / 0.04**2 + 1)
    hand = (var_now / 0.02**2 - 1) - max(0.0, var_after / 0.02**2 - 1)
    assert ranked[0].gain == pytest.approx(hand, rel=1e-6)
    assert ranked[0].rate == pytest.approx(hand / 10.0)
    assert ranked[1].gain == pytest.approx(0.0, abs=1e-9)


def _after_opening() -> np.ndarray:
    runs = [
        D.RunKind(procedure="circuit", direction="ccw"),
        D.RunKind(procedure="circuit", direction="cw"),
        D.RunKind(procedure="linear"),
        D.RunKind(procedure="umbmark", direction="cw", size_mm=200),
        D.RunKind(procedure="umbmark", direction="ccw", size_mm=200),
    ]
    return sum(D.information(D.run_record(k, TRUTH, NOMINAL), TRUTH) for k in runs)


def _candidates():
    m = D.DurationModel()
    return [
        (k, D.information(D.run_record(k, TRUTH, NOMINAL), TRUTH), m.seconds(k))
        for k in D.candidate_kinds()
    ]


def test_for_l_the_design_turns_on_the_small_square():
    """Hand calculation (the test above): L information per second of one lap is ≈ 112/22 s
    on the 200 mm square, ≈ 85/39 s on the 500 mm one, a circuit's ≈ 52/23 s: the small
    square."""
    nz = NoiseModel()
    small = _umbmark_heading_information(200, nz) / D.DurationModel().seconds(
        D.RunKind(procedure="umbmark", size_mm=200)
    )
    big = _umbmark_heading_information(500, nz) / D.DurationModel().seconds(
        D.RunKind(procedure="umbmark", size_mm=500)
    )
    assert small > 2 * big
    best = D.rank(_after_opening(), _candidates(), D.target_vector(1.0, 0.01))[0]
    assert best.kind.procedure == "umbmark" and best.kind.size_mm == 200


def test_for_the_radii_the_design_takes_the_strip():
    """Hand calculation: a linear run's mean-radius information, (d/R̄)²/var ≈ 5,200 mm⁻² in
    9.1 s, beats a circuit's first straight (the same, in 22.7 s) and any UMBmark."""
    best = D.rank(_after_opening(), _candidates(), D.target_vector(0.002, 10.0))[0]
    assert best.kind.procedure == "linear"


def test_d_optimal_ranks_by_log_det_per_second():
    ranked = D.d_optimal_rank(_after_opening(), _candidates())
    assert ranked[0][1] >= ranked[-1][1] > 0
