"""The simulator reproduces the seed paper's experiment (issue #3, "Must show").

Every test drives the robots only through serial frames (:meth:`Fleet.run_procedure`), uses
identical-body clones run in parallel (one vectorised fleet), and is seeded.
"""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.truth import EventTruth


def clones(n, rl, rr, hl, *, nominal_r=16.0, nominal_l=42.7, seed=3, **changes) -> S.Scenario:
    robots = [
        {"id": f"R{i}", "wheel_radius_left_mm": rl, "wheel_radius_right_mm": rr,
         "half_wheelbase_mm": hl}
        for i in range(n)
    ]  # fmt: skip
    nominal = {
        "wheel_radius_mm": nominal_r,
        "half_wheelbase_mm": nominal_l,
        "counts_per_rev": 358.3,
    }
    return S.parse_scenario(f"seed = {seed}").replace(robot=robots, nominal=nominal, **changes)


def results(res: dict[int, list]) -> list[sp.Result]:
    return [next(m for m in msgs if isinstance(m, sp.Result)) for msgs in res.values()]


def segments(res: dict[int, list]) -> dict[int, list[sp.Segment]]:
    return {i: [m for m in msgs if isinstance(m, sp.Segment)] for i, msgs in res.items()}


# --------------------------------------------------------------------------- linear test
@pytest.mark.parametrize(("nominal_r", "expected"), [(16.0, 500 * (16 / 16.25 - 1)), (16.25, 0.0)])
def test_linear_test_undershoots_by_the_radius_error(nominal_r, expected):
    fleet = Fleet(clones(10, 16.25, 16.25, 42.87, nominal_r=nominal_r))
    res = results(fleet.run_procedure(procedure=1))
    assert all(r.status == sp.RunStatus.OK and r.n_segments == 1 for r in res)
    d = np.array([r.distance_um for r in res]) / 1000
    err = d - 500.0
    if expected:
        assert err.mean() == pytest.approx(expected, abs=0.5)  # -7.7 mm, the seed's Fig. 6
    else:
        assert abs(err.mean()) < 1.0  # nominal = truth: within a millimetre on average
    printed = fleet.tracks[1].length_mm * fleet.tracks[1].scale
    assert (d.mean() - printed * nominal_r / 16.25) == pytest.approx(0.0, abs=0.3)
    assert 0.05 < err.std() < 1.0  # run-to-run noise: sampling, slip, quantisation


# ------------------------------------------------------------------------------- UMBmark
def test_unequal_radii_separate_the_umbmark_clusters_and_calibration_collapses_them():
    rl, rr, hl = 16.20, 16.30, 42.87
    n = 12  # robots 0..5 keep the datasheet parameters, 6..11 get their true dimensions
    fleet = Fleet(clones(n, rl, rr, hl))
    um = {"wheel_radius_left_um": round(rl * 1000), "wheel_radius_right_um": round(rr * 1000)}
    for i in range(n // 2, n):
        fleet.send(i, sp.ParamsSet(seq=1, version=1, half_wheelbase_um=round(hl * 1000),
                                   counts_per_rev_milli=358331, **um))  # fmt: skip
    fleet.step(1)
    dirs = [i % 2 for i in range(n)]  # 0 ccw, 1 cw
    fleet.run_procedure(procedure=2, direction=dirs, laps=2, telemetry_period_ms=0)
    assert len(fleet.measurements) == n
    end = {fleet.index[m.robot_id]: (m.x_mm, m.y_mm, m.theta_deg) for m in fleet.measurements}

    def clusters(robots):
        return {d: np.array([end[i] for i in robots if dirs[i] == d]) for d in (0, 1)}

    base, cal = clusters(range(n // 2)), clusters(range(n // 2, n))
    centre = {d: base[d][:, :2].mean(axis=0) for d in (0, 1)}
    spread = max(base[d][:, :2].std(axis=0).max() for d in (0, 1))
    separation = float(np.hypot(*(centre[0] - centre[1])))
    assert separation > 4 * spread and separation > 50.0  # two clusters (the seed's Fig. 5)
    cal_centre = {d: cal[d][:, :2].mean(axis=0) for d in (0, 1)}
    assert np.hypot(*(cal_centre[0] - cal_centre[1])) < separation / 5
    worst = max(np.hypot(*centre[d]) for d in (0, 1))
    for d in (0, 1):  # (one direction may look good uncalibrated: its errors partly cancel)
        assert np.hypot(*cal_centre[d]) < min(15.0, worst / 3)  # toward the origin
    assert max(abs(cal[d][:, 2].mean()) for d in (0, 1)) < max(
        abs(base[d][:, 2].mean()) for d in (0, 1)
    )


# ---------------------------------------------------------------- circuit: encoder deltas
def crossing_truth(fleet: Fleet, robot: int) -> list[EventTruth]:
    """Ground truth at the first tick event of every crossing (where the Segments cut)."""
    mine = [e for e in fleet.truth.events if e.robot == robot]
    ticks = [e for e in mine if isinstance(e.message, sp.Event) and e.message.kind == 1]
    segs = [e.message for e in mine if isinstance(e.message, sp.Segment)]
    firsts = [ticks[0]]
    for t in ticks[1:]:
        if len(firsts) > len(segs):
            break
        prev, seg = firsts[-1].message, segs[len(firsts) - 1]
        dl = t.message.counts_left - prev.counts_left
        dr = t.message.counts_right - prev.counts_right
        if (dl, dr) == (seg.delta_left, seg.delta_right):
            firsts.append(t)
    return firsts


@pytest.mark.parametrize("slip", [True, False])
def test_circuit_encoder_deltas_match_the_true_wheel_paths(slip):
    no_slip = {"slip_sd": 0.0, "slip_accel_gain": 0.0, "slip_turn_gain": 0.0}
    changes = {} if slip else {"noise": no_slip}
    rl, rr, hl = 16.21, 16.27, 42.95
    fleet = Fleet(clones(6, rl, rr, hl, **changes), record_event_truth=True)
    res = fleet.run_procedure(
        procedure=0, direction=[i % 2 for i in range(6)], telemetry_period_ms=0
    )
    c = fleet.physics.counts_per_rev[0]
    errors = []
    for i, segs in segments(res).items():
        firsts = crossing_truth(fleet, i)
        assert len(segs) == 3 and len(firsts) == 4
        for k, s in enumerate(segs):
            true = np.subtract(firsts[k + 1].path_mm, firsts[k].path_mm)
            enc = 2 * math.pi * np.array([rl * s.delta_left, rr * s.delta_right]) / c
            errors.append(enc - true)
    errors = np.abs(np.array(errors))
    one_count = 2 * math.pi * 16.3 / c  # 0.29 mm
    if slip:
        assert errors.max() < 3.0 and errors.mean() < 1.0  # slip + one count
    else:
        assert errors.max() <= one_count + 1e-6  # only the integer counts remain


# ------------------------------------------------------------- the seed's eqs. (2) and (3)
def test_seed_equations_recover_the_true_dimensions():
    rl, rr, hl = 16.20, 16.30, 42.90
    n = 20
    fleet = Fleet(clones(n, rl, rr, hl))
    res = fleet.run_procedure(
        procedure=0, direction=[i % 2 for i in range(n)], telemetry_period_ms=0
    )
    circuit = fleet.tracks[0]
    d = circuit.straight_mm * circuit.scale  # the printed straight
    c = 358.3  # the firmware's C: the radii come out in its units (its R/C is what matters)
    segs = list(segments(res).values())
    # eq. (2) on the first straight
    de = np.array([[s[0].delta_left, s[0].delta_right] for s in segs])
    radii = c * d / (2 * math.pi * de)
    r_est = radii.mean(axis=0) * 358.331 / c  # back to true-C units for the comparison
    noise = radii.std(axis=0) / math.sqrt(n)
    assert r_est == pytest.approx([rl, rr], abs=max(0.02, 5 * noise.max()))
    # eq. (3) from the turn's entry tick to the last tick: both on straights, alpha = pi exactly
    r0, r1 = radii.mean(axis=0)
    el = np.array([s[1].delta_left + s[2].delta_left for s in segs])
    er = np.array([s[1].delta_right + s[2].delta_right for s in segs])
    half = np.abs(math.pi * (el * r0 - er * r1) / (math.pi * c))
    assert half.mean() == pytest.approx(hl, abs=max(0.15, 5 * half.std() / math.sqrt(n)))
    # on the turn section alone the heading change is not pi: the tick sensors lead the axle
    el1 = np.array([s[1].delta_left for s in segs])
    er1 = np.array([s[1].delta_right for s in segs])
    naive = np.abs(math.pi * (el1 * r0 - er1 * r1) / (math.pi * c)).mean()
    assert naive < 0.95 * hl


# ------------------------------------------------------------------------- determinism
def transcript(seed: int) -> list[bytes]:
    fleet = Fleet(clones(4, 16.2, 16.3, 42.9, seed=seed))
    out = [bytearray() for _ in range(fleet.n)]
    for i in range(fleet.n):
        fleet.connect(i)
        fleet.send(i, sp.HelloReq(seq=0))
        run = sp.Run(seq=1, run_id=1, procedure=i % 3, direction=i % 2, telemetry_period_ms=50)
        fleet.send(i, run)
    for _ in range(12):
        fleet.advance(1.0)
        for i in range(fleet.n):
            out[i] += fleet.read(i)
    return [bytes(b) for b in out]


def test_same_scenario_and_seed_give_byte_identical_serial_output():
    a, b = transcript(5), transcript(5)
    assert all(len(x) > 3000 for x in a) and a == b
    assert transcript(6) != a


# --------------------------------------------------------------------------- benchmark
def test_benchmark_emits_json(tmp_path, monkeypatch):
    import benchmarks.__main__ as bench_main
    from benchmarks import bench_sim

    monkeypatch.setattr(bench_sim, "run", bench_sim.run)
    wall, cpu = bench_sim.measure(3, 0.2, telemetry_ms=100, repeats=2)
    assert len(wall) == 2 and all(v > 0 for v in wall + cpu)
    out = tmp_path / "bench.json"
    monkeypatch.setattr(bench_sim, "measure", lambda n, s, t=0, r=1: ([float(n)], [float(n)]))
    assert bench_main.main(["--quick", "--only", "sim", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "odocal.benchmarks/1" and doc["machine"]["cpu_count"] >= 1
    figs = doc["benchmarks"]["sim"]["figures"]
    robots = {f["params"]["robots"] for f in figs}
    assert robots == {1, 10, 100, 1000} and all(f["unit"] == "robot-s/s" for f in figs)
    assert all({"median", "min", "max"} <= set(f) for f in figs)


@pytest.mark.slow
def test_demo_measures_and_calibrates():
    from rich.console import Console

    from odocal.simswarm import transport
    from odocal.simswarm.demo import run_demo

    try:
        got = run_demo("seed-fleet", "A", runs=1, console=Console(file=io.StringIO()))
    finally:
        transport.forget_hosts()
    assert got["linear_error_mm_datasheet"] == pytest.approx(-7.5, abs=1.5)
    assert abs(got["linear_error_mm_calibrated"]) < 1.5
    assert got["R_left"] == pytest.approx(16.21, abs=0.05)
    assert got["L"] == pytest.approx(42.95, abs=0.4)
