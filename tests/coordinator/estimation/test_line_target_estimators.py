"""The estimators fed line-target UMBmark runs recover known dimensions as well as with a ruler.

Synthetic (the stated model, :func:`~odocal.coordinator.estimation.synthetic.umbmark_target_run`):
the same robots, the same circuits, UMBmark runs measured either by the pose target or by a
person's ruler (sd 1 mm, gauge 0.1°). Simulated (slow): the simulator's robots, circuits and
``umbmark_target`` runs; the "ruler" reads the simulator's true end pose of the very same runs.
Also the hands-off linear samples from circuit straights.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import target_runs as TR
from odocal.coordinator.estimation import borenstein, inputs, synthetic
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.records import RobotRuns, UmbmarkRun
from odocal.coordinator.estimation.umbmark import centroid_weights

TYPICAL = np.array([16.25, 16.25, 42.87])


def _robot(rng: np.random.Generator) -> np.ndarray:
    """A robot of the fleet (radii sd 0.04 mm: its one-lap ε stays within the target's range)."""
    return TYPICAL + rng.standard_normal(3) * [0.04, 0.04, 0.15]


def _campaigns(rng: np.random.Generator, truth: np.ndarray) -> dict[str, RobotRuns]:
    circ = tuple(synthetic.circuit_run(rng, truth, d) for d in ("ccw", "cw") for _ in range(5))
    target = tuple(synthetic.umbmark_target_run(rng, truth, d) for d in ("ccw", "cw")
                   for _ in range(5))  # fmt: skip
    ruler = tuple(synthetic.umbmark_run(rng, truth, d, laps=1) for d in ("ccw", "cw")
                  for _ in range(5))  # fmt: skip
    return {
        "line_target": RobotRuns(circuits=circ, umbmarks=target),
        "ruler": RobotRuns(circuits=circ, umbmarks=ruler),
        "circuit": RobotRuns(circuits=circ),
    }


def test_joint_with_line_target_umbmarks_is_as_good_as_with_a_ruler() -> None:
    """40 robots, the same circuits with either kind of UMBmark: the stated standard error of L
    with line-target UMBmarks within 10 % of the ruler's (both well below the circuits'
    alone), the radii's within 5 %; the errors scatter as stated, intervals cover, and the
    line-target block's χ² is its degrees of freedom. Measured: se R_l / R_r / L 4.7 / 4.7 /
    31.5 µm (line target), 4.7 / 4.7 / 30.6 (ruler), 4.9 / 4.9 / 46.9 (circuits); RMS error
    of L 35 / 28 / 48 µm (40 robots: ± 11 %); χ²/ν 1.01."""
    rng = np.random.default_rng(5)
    err: dict[str, list] = {"line_target": [], "ruler": [], "circuit": []}
    se: dict[str, list] = {k: [] for k in err}
    covers, chi2 = [], []
    for _ in range(40):
        truth = _robot(rng)
        for name, camp in _campaigns(rng, truth).items():
            e = joint_estimate(camp)
            err[name].append(np.array(e.values) - truth)
            se[name].append(e.se)
            if name == "line_target":
                covers.append(e.covers(tuple(truth)))
                chi2.append(e.info["chi2_stated_line_target"] / e.info["dof_line_target"])
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) * 1000 for k, v in err.items()}
    sd = {k: np.mean(v, axis=0) * 1000 for k, v in se.items()}
    print({k: v.round(1).tolist() for k, v in rms.items()},
          {k: v.round(1).tolist() for k, v in sd.items()}, np.mean(chi2))  # fmt: skip
    assert sd["line_target"][2] < 1.1 * sd["ruler"][2]
    assert np.all(sd["line_target"][:2] < 1.05 * sd["ruler"][:2])
    assert sd["line_target"][2] < 0.8 * sd["circuit"][2]
    ratio = rms["line_target"] / sd["line_target"]
    assert np.all((ratio > 0.7) & (ratio < 1.35)), ratio
    assert np.all(np.mean(covers, axis=0) >= 0.85)
    assert np.mean(chi2) == pytest.approx(1.0, abs=0.12)


def test_borenstein_with_line_target_runs_weighs_them_and_recovers_the_robot() -> None:
    """Borenstein & Feng's correction on line-target runs (ε at the fixes' wheel scales, each
    weighted by its process and measurement covariance) recovers E_d and E_b as well as from
    ruler runs; mixing both kinds in one direction weighs the ruler's better θ."""
    rng = np.random.default_rng(9)
    err: dict[str, list] = {"line_target": [], "ruler": []}
    for _ in range(30):
        truth = _robot(rng)
        for name, camp in _campaigns(rng, truth).items():
            if name == "circuit":
                continue
            b = borenstein.borenstein_correction(list(camp.umbmarks), method="xy")
            err[name].append(np.array(b.estimate.values) - truth)
    # UMBmark alone cannot see the mean radius (m = 1): compare the ratio and L/R̄
    ratio = {k: np.array(v) for k, v in err.items()}
    rms = {k: np.sqrt(np.mean(v**2, axis=0)) for k, v in ratio.items()}
    assert np.all(rms["line_target"] < 1.25 * rms["ruler"] + 1e-3), rms
    camp = _campaigns(rng, _robot(rng))
    mixed = [*camp["line_target"].umbmarks[:3], *camp["ruler"].umbmarks[:3]]
    w = centroid_weights([u for u in mixed if u.direction == "ccw"])
    np.testing.assert_allclose(w.sum(axis=0), np.eye(3), atol=1e-12)
    assert w[-1, 2, 2] > w[0, 2, 2]  # the angle gauge's 0.1° beats the target's 0.4°


def test_linear_samples_from_circuits_are_the_first_straights() -> None:
    """Each completed circuit gives its first straight as a linear sample (D with the
    parameters in force); the second straight, which starts at T2 while the axle is still in
    the arc, reads long by the sensors' lead (why it is not a default sample)."""
    fleet = TR.fleet(6, 3)
    results = TR.circuit_results(fleet, [i % 2 for i in range(6)], run_id=10)
    lin = inputs.linears_from_circuits(results)
    assert [x.run_id for x in lin] == [f"{r.run_id}/s0" for r in results]
    both = inputs.linears_from_circuits(results, straights=(0, 2), track_scale=1.001)
    assert len(both) == 12 and both[0].strip_mm == pytest.approx(500.5)
    true_travel = {0: [], 2: []}
    for r in results:
        rl, rr, _ = fleet.truths[fleet.robot(r.robot_id)].dimensions()
        for s in r.segments:
            if s.kind == "straight":
                k = 2 * math.pi / r.params.counts_per_rev
                true_travel[s.index].append(0.5 * k * (rl * s.delta_left + rr * s.delta_right))
        seg0 = next(s for s in r.segments if s.index == 0)
        x = next(x for x in lin if x.run_id == f"{r.run_id}/s0")
        n = r.params
        d = math.pi * (n.wheel_radius_left_mm * seg0.delta_left
                       + n.wheel_radius_right_mm * seg0.delta_right) / n.counts_per_rev  # fmt: skip
        assert x.error_mm == pytest.approx(d - 500.0)
    assert abs(np.mean(true_travel[0]) - 500.0) < 1.0  # the strip's quantity
    assert np.mean(true_travel[2]) - 500.0 > 4.0  # the arc's end in it


def _operator_run(rng: np.random.Generator, t: TR.TargetRun) -> UmbmarkRun:
    """A ruler reading (sd 1 mm, gauge 0.1°) of the true end pose of the same run, against the
    robot's odometry when the last turn had settled (as a ``umbmark`` run's Result gives it)."""
    r = t.result
    x, y = inputs.measurement_to_track_frame(r.direction, *(t.true_error[:2] + rng.normal(0, 1, 2)))
    ox, oy = inputs.measurement_to_track_frame(r.direction, *t.odometry_at_search[:2])
    theta = math.degrees(math.remainder(t.true_error[2], 2 * math.pi)) + rng.normal(0, 0.1)
    return UmbmarkRun(direction=r.direction, nominal=r.params, x_mm=x, y_mm=y, theta_deg=theta,
                      laps=r.laps, side_mm=float(r.size_mm), odometry_x_mm=ox, odometry_y_mm=oy,
                      odometry_theta_deg=math.degrees(t.odometry_at_search[2]),
                      run_id=r.run_id)  # fmt: skip


@pytest.mark.slow
def test_simulated_robots_calibrate_as_well_from_the_target_as_from_a_ruler() -> None:
    """16 simulated robots, 10 circuits and 10 one-lap ``umbmark_target`` runs each (5 + 5):
    the joint estimate from circuits and line-target ε against the same with a ruler reading
    the very same runs' true end poses (the circuit's print scale known, as ``--track-scale``
    gives it). Measured (seed 21): RMS error R_l / R_r / L 5.2 / 4.5 / 24.2 µm (line target),
    5.3 / 4.4 / 23.9 µm (ruler); intervals cover 15, 15, 16 of 16."""
    n, rng = 16, np.random.default_rng(2)
    fleet = TR.fleet(n, 21)
    scale = fleet.tracks[0].scale  # the circuit's print: a person measures it (--track-scale)
    circuits: list[list] = [[] for _ in range(n)]
    target: list[list] = [[] for _ in range(n)]
    for k in range(10):
        dirs = [(i + k) % 2 for i in range(n)]
        for i, r in enumerate(TR.circuit_results(fleet, dirs, run_id=1000 * (k + 1))):
            if r.status == "completed":
                circuits[i].append(inputs.circuit_run(r, track_scale=scale))
        for i, t in enumerate(TR.target_runs(fleet, dirs, run_id=1000 * (k + 1) + 500)):
            if t is not None:
                target[i].append(t)
    err: dict[str, list] = {"line_target": [], "ruler": [], "circuit": []}
    se: dict[str, list] = {k: [] for k in err}
    covers = []
    for i in range(n):
        truth = np.array(fleet.truths[i].dimensions())
        runs = {
            "line_target": tuple(inputs.umbmark_target_run(t.result) for t in target[i]),
            "ruler": tuple(_operator_run(rng, t) for t in target[i]),
            "circuit": (),
        }
        for name, umb in runs.items():
            e = joint_estimate(RobotRuns(circuits=tuple(circuits[i]), umbmarks=umb))
            err[name].append(np.array(e.values) - truth)
            se[name].append(e.se)
            if name == "line_target":
                covers.append(e.covers(tuple(truth)))
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) * 1000 for k, v in err.items()}
    sd = {k: np.mean(v, axis=0) * 1000 for k, v in se.items()}
    print({k: v.round(1).tolist() for k, v in rms.items()},
          {k: v.round(1).tolist() for k, v in sd.items()}, np.mean(covers, axis=0))  # fmt: skip
    assert sd["line_target"][2] < 1.15 * sd["ruler"][2]
    assert rms["line_target"][2] < 1.3 * rms["ruler"][2] + 3.0
    assert rms["line_target"][2] < 0.85 * rms["circuit"][2]
    assert np.all(rms["line_target"][:2] < 1.3 * rms["ruler"][:2] + 1.0)
    assert np.all(np.mean(covers, axis=0) >= 0.75)
