"""The fleet: stepping many robots together, placement, print scale, truth and measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.operator import SerialRunMeasurement
from odocal.simswarm.truth import SerialRunTruth

TRUE = {"wheel_radius_left_mm": 16.2, "wheel_radius_right_mm": 16.3, "half_wheelbase_mm": 42.9}


def clones(n: int, seed: int = 2, **changes) -> S.Scenario:
    return S.parse_scenario(f"seed = {seed}").replace(
        robot=[{"id": f"R{i}", **TRUE} for i in range(n)], **changes
    )


def test_truths_come_from_the_scenario():
    scn = S.parse_scenario("seed = 4\ngenerate = 7\n")
    fleet = Fleet(scn)
    assert fleet.ids == scn.robot_ids() and fleet.n == 7
    radii = fleet.physics.radius
    assert radii[0] == pytest.approx([t.wheel_radius_left_mm for t in fleet.truths])
    assert fleet.physics.counts_per_rev == pytest.approx(358.331, abs=1e-3)  # not the nominal
    assert fleet.firmware.cpr == pytest.approx(358.3)  # the firmware starts from the datasheet


def test_placement_error_each_time_a_robot_is_put_on_a_track():
    fleet = Fleet(clones(30, noise={"placement_sd_mm": 2.0, "placement_heading_sd_deg": 1.0}))
    starts = []
    for run in range(2):
        for i in range(fleet.n):
            fleet.send(i, sp.Run(seq=run, run_id=run, procedure=1, direction=0))
        fleet.step(1)  # handled and placed
        starts.append(fleet.physics.pose().copy())
        for i in range(fleet.n):
            fleet.send(i, sp.Stop(seq=9))
        fleet.step(1)
    nominal = np.asarray(fleet.tracks[1].start_pose("ccw"))
    err = np.concatenate(starts) - nominal
    assert not np.allclose(starts[0], starts[1])  # a new placement every time
    assert np.std(err[:, 0]) == pytest.approx(2.0, rel=0.3)
    assert np.degrees(np.std(err[:, 2])) == pytest.approx(1.0, rel=0.3)


def test_print_scale_error():
    fleet = Fleet(clones(1, seed=8, noise={"print_scale_sd": 0.01}))
    scales = np.array([t.scale for t in fleet.tracks])
    assert np.all(scales != 1.0) and np.all(np.abs(scales - 1) < 0.05)
    exact = Fleet(clones(1, seed=8, noise={"print_scale_sd": 0.0}))
    assert all(t.scale == 1.0 for t in exact.tracks)


def test_umbmark_measurement_is_truth_plus_ruler_noise():
    noise = {"ruler_sd_mm": 0.0, "angle_gauge_sd_deg": 0.0}
    fleet = Fleet(clones(2, noise=noise))
    got: list[SerialRunMeasurement] = []
    fleet.operator.on_measurement = got.append
    fleet.run_procedure(procedure=2, direction=[0, 1], laps=1, size_mm=200, telemetry_period_ms=0)
    assert len(got) == 2 and got == fleet.measurements
    for m in got:
        i = fleet.index[m.robot_id]
        end = fleet.true_end_pose(i)  # now: the robot has coasted a few µm since its Result
        assert (m.x_mm, m.y_mm) == pytest.approx(tuple(end[:2]), abs=0.01)
        th = math.degrees(math.remainder(end[2], 2 * math.pi))
        assert m.theta_deg == pytest.approx(th, abs=0.01)
        assert m.source == "simulator" and m.run_id == 1 + i
    noisy = Fleet(clones(2))
    noisy.run_procedure(procedure=2, direction=[0, 1], laps=1, size_mm=200, telemetry_period_ms=0)
    assert all(abs(m.x_mm) < 150 for m in noisy.measurements)


def test_truth_stream_batches():
    fleet = Fleet(clones(3), truth_period_ms=50, truth_batch=10)
    batches: list[SerialRunTruth] = []
    fleet.truth.on_batch = batches.append
    fleet.advance(0.5)
    assert batches == []  # nobody runs: no truth
    fleet.send(0, sp.Run(seq=0, run_id=7, procedure=0, direction=0))
    fleet.advance(2.0)
    assert {x.robot_id for x in batches} == {"R0"}  # only the robot with a run
    b = batches
    assert [len(x.t_ms) for x in b] == [10, 10, 10, 10]  # 40 samples in 2 s, 10 per batch
    assert all(x.run_id == 7 and x.track == "circuit" for x in b)
    assert np.all(np.diff(np.concatenate([x.t_ms for x in b])) == 50)
    xs = np.concatenate([x.x_mm for x in b])
    assert np.all(np.diff(xs[5:]) > 0)  # driving along +x on the first lead-in / straight


def test_truth_of_a_run_ends_with_it_and_flushes_on_demand():
    fleet = Fleet(clones(2), truth_period_ms=50, truth_batch=10)
    batches: list[SerialRunTruth] = []
    fleet.truth.on_batch = batches.append
    fleet.send(0, sp.Run(seq=0, run_id=3, procedure=1, direction=0, telemetry_period_ms=0))
    fleet.send(1, sp.Run(seq=0, run_id=4, procedure=1, direction=0, telemetry_period_ms=0))
    fleet.step(1)  # both accepted
    assert fleet.run_until(lambda: not fleet.firmware.mode.any(), 60)
    fleet.truth.flush(0)  # robot 0's last samples at once; robot 1's with the block
    n0 = sum(len(x.t_ms) for x in batches if x.robot_id == "R0")
    fleet.advance(1.0)
    got = {r: [x for x in batches if x.robot_id == r] for r in ("R0", "R1")}
    assert sum(len(x.t_ms) for x in got["R0"]) == n0  # nothing after its run
    assert {x.run_id for x in got["R0"]} == {3} and {x.run_id for x in got["R1"]} == {4}
    t0 = np.concatenate([x.t_ms for x in got["R0"]])
    t1 = np.concatenate([x.t_ms for x in got["R1"]])
    assert len(t0) > 100 and abs(len(t0) - len(t1)) <= 1  # about the same run length...
    assert np.all(np.diff(t0) == 50) and np.all(np.diff(t1) == 50)  # ...every sample once


def test_whole_fleet_steps_in_one_vectorised_pass():
    fleet = Fleet(clones(200))
    res = fleet.run_procedure(procedure=1, direction=[k % 2 for k in range(200)])
    results = [next(m for m in v if isinstance(m, sp.Result)) for v in res.values()]
    assert all(r.status == 0 for r in results)
    d = np.array([r.distance_um for r in results]) / 1000
    assert d.std() > 0.05  # robots are independent (noise differs)...
    assert np.abs(d - d.mean()).max() < 3.0  # ...but the same body


def test_power_cycle_resets_counts_but_not_eeprom():
    fleet = Fleet(clones(1))
    fleet.run_procedure(procedure=1)
    assert fleet.firmware.counts_now[:, 0].min() > 1000
    fleet.power_cycle(0)
    fleet.step(1)
    assert np.all(fleet.firmware.counts_now[:, 0] == 0)
    assert fleet.firmware.stored[0][1] == 16000
