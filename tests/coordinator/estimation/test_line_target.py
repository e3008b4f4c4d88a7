"""The line-target UMBmark measurement on simulated ``umbmark_target`` runs, against the
simulator's truth.

Thirty generated robots (default tolerances: true radii N(16.25, 0.06²) mm against the
datasheet's 16 mm in force, so every baseline run measures a 1.6 % drive scale error) drive one
lap each, ccw and cw alternating (:mod:`benchmarks.target_runs`). The truth of a run is the true
pose when its last turn had settled, in the frame of its true start pose; the measurement
estimates Borenstein's :math:`x_{abs} - x_{calc}` (the odometry at the search's start, within
≈ 0.1 mm and 0.3° of its nominal end), ``TargetRun.relative_error``. Measured (seed 12):
position RMS 1.6 mm (x 0.35, y 1.6: the fixes' heading errors swing the ≈ 230 mm legs back to
S), heading RMS 0.42°, 29 of 30 inside the 95 % region; scored against :math:`x_{abs}`
itself the RMS are the same to 0.01 mm and 0.005°.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from benchmarks import target_runs as TR
from odocal.coordinator.estimation import inputs
from odocal.coordinator.estimation.line_target import (
    LineTargetError,
    line_target_measurement,
    predict_umbmark_error,
)
from odocal.schemas import bus
from odocal.schemas import serial_protocol as sp
from odocal.schemas.station import Station
from odocal.simswarm.world import TRACK_OF_PROCEDURE

N_ROBOTS = 30
CHI2_3_95 = 7.815
CHI2_3_999 = 16.27


@pytest.fixture(scope="module")
def simulated():
    fleet = TR.fleet(N_ROBOTS, 12)
    runs = TR.target_runs(fleet, [i % 2 for i in range(N_ROBOTS)], laps=1, run_id=100)
    assert all(r is not None for r in runs)
    return fleet, runs, [line_target_measurement(r.result) for r in runs]


def _errors(runs, measured, truth: str) -> tuple[np.ndarray, np.ndarray]:
    """(errors (n, 3) mm, mm, deg; Mahalanobis² under each measurement's covariance)."""
    errs, m2 = [], []
    for r, m in zip(runs, measured, strict=True):
        t = getattr(r, truth)
        e = np.array([m.x_mm - t[0], m.y_mm - t[1], m.theta_deg - math.degrees(t[2])])
        errs.append(e)
        m2.append(float(e @ np.linalg.solve(m.cov, e)))
    return np.array(errs), np.array(m2)


def test_the_line_target_error_recovers_the_simulated_truth(simulated) -> None:
    _, runs, measured = simulated
    for truth in ("relative_error", "true_error"):
        e, m2 = _errors(runs, measured, truth)
        pos = float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))
        head = float(np.sqrt(np.mean(e[:, 2] ** 2)))
        cover = float(np.mean(m2 <= CHI2_3_95))
        print(f"{truth}: position RMS {pos:.2f} mm (x {np.sqrt(np.mean(e[:, 0] ** 2)):.2f}, "
              f"y {np.sqrt(np.mean(e[:, 1] ** 2)):.2f}), heading RMS {head:.3f} deg, "
              f"95 % coverage {cover:.2f}")  # fmt: skip
        assert pos < 2.5 and head < 0.6
        assert cover >= 0.85 and m2.max() < CHI2_3_999
    # the stated uncertainty is the fixes' and the drive's, both of a useful size
    sd = np.array([np.sqrt(np.diag(m.cov)) for m in measured])
    assert np.all(sd[:, 0] < 1.0) and np.all(sd[:, 1] < 3.0) and np.all(sd[:, 2] < 0.7)
    drive = np.array([np.sqrt(np.diag(m.cov_drive)) for m in measured])
    assert np.all(drive > 0.02) and np.all(drive < sd)


def test_the_measuring_drive_scale_is_the_robots_wheels(simulated) -> None:
    """ḡ from the two fixes: the true radius over the datasheet's, to ≈ 0.2 % per wheel."""
    _, runs, measured = simulated
    for m in measured:  # the pose block of each fix's 5 × 5 is its pose covariance
        np.testing.assert_array_equal(m.end_fix.full_covariance[:3, :3], m.end_fix.covariance)
    g = np.array([m.drive_scale for m in measured])
    true = np.array([r.true_dims[:2] for r in runs]) / 16.0
    z = (g - true) / np.array([np.sqrt(np.diag(m.drive_scale_cov)) for m in measured])
    assert np.sqrt(np.mean((g - true) ** 2)) < 0.003
    assert np.mean(np.abs(z) < 1.96) > 0.85


def test_the_rest_pose_is_where_the_robot_stands(simulated) -> None:
    fleet, runs, measured = simulated
    station = fleet.tracks[TRACK_OF_PROCEDURE[sp.Procedure.UMBMARK_TARGET]]
    assert isinstance(station, Station)
    errs, m2 = [], []
    for r, m in zip(runs, measured, strict=True):
        end = [
            e
            for e in fleet.truth.events
            if e.robot == r.robot
            and isinstance(e.message, sp.Event)
            and e.message.run_id == r.result.serial_run_id
        ]
        truth = fleet.placements.run_frame(r.robot, np.array(end[-1].pose))  # fmt: skip
        truth[:2] /= station.target.scale  # the target's design units
        e = np.array(m.rest_pose) - truth
        e[2] = math.remainder(e[2], 2 * math.pi)
        errs.append([math.hypot(e[0], e[1]), math.degrees(e[2])])
        m2.append(float(e @ np.linalg.solve(m.rest_cov, e)))
    errs = np.array(errs)
    assert np.sqrt(np.mean(errs[:, 0] ** 2)) < 1.5 and np.sqrt(np.mean(errs[:, 1] ** 2)) < 0.5
    assert np.mean(np.array(m2) <= CHI2_3_95) >= 0.85


def test_the_predicted_error_is_the_simulated_one_without_noise(simulated) -> None:
    """The forward model from the true dimensions (run frame, either direction) explains the
    simulated ε up to the process noise: residual RMS under a fifth of ε's."""
    _, runs, _ = simulated
    pred = np.array([predict_umbmark_error(r.true_dims, r.result.params, r.result.direction, 1,
                                           500.0) for r in runs])  # fmt: skip
    truth = np.array([[*r.true_error[:2], math.degrees(r.true_error[2])] for r in runs])
    rms = np.sqrt(np.mean((pred - truth) ** 2, axis=0))
    assert np.all(rms < 0.2 * np.sqrt(np.mean(truth**2, axis=0))), rms


def test_a_target_run_becomes_a_line_target_record_not_its_stored_measurement(simulated) -> None:
    _, runs, measured = simulated
    stored = []
    for r in runs[:4]:  # a truth-like stored measurement of the run, deliberately off
        fake = {"x_mm": 999.0, "y_mm": -999.0, "theta_deg": 90.0, "source": "simulator"}
        stored.append(inputs.StoredRun("baseline", r.result, fake))
    camp = inputs.robot_runs(stored, ["baseline"])
    assert len(camp.umbmarks) == 4
    for u, m, r in zip(camp.umbmarks, measured, runs, strict=False):
        assert u.source == "line_target" and u.legs == m.legs and u.run_id == r.result.run_id
        x, y = inputs.measurement_to_track_frame(r.result.direction, m.x_mm, m.y_mm)
        np.testing.assert_allclose(u.error, [x, y, math.radians(m.theta_deg)], atol=1e-9)
        # the covariance rotates with the frame: the track frame's axis along the start
        # heading carries the run frame's x variance
        along = 0 if r.result.direction == "ccw" else 1
        assert u.covariance[along][along] == pytest.approx(m.cov[0, 0])
    msg = measured[0].measurement("r00")
    back = msgspec.json.decode(msgspec.json.encode(msg), type=bus.Measurement)
    assert back.source == "line_target" and back.sd_xy_mm == pytest.approx(measured[0].sd_xy_mm)


def test_what_gives_no_measurement_says_why(simulated) -> None:
    _, runs, _ = simulated
    r = runs[0].result

    def kind(result: bus.RunResult) -> tuple[str, str]:
        with pytest.raises(LineTargetError) as exc:
            line_target_measurement(result)
        return exc.value.kind, exc.value.fix_kind

    rep = msgspec.structs.replace
    assert kind(rep(r, procedure="umbmark")) == ("bad_input", "")
    assert kind(rep(r, status="aborted", abort_reason="target_not_found")) == ("aborted", "")
    assert kind(rep(r, counts_end_left=None)) == ("missing_data", "")
    no_end = [c for c in r.crossings if c.fix == 0]
    assert kind(rep(r, crossings=no_end)) == ("end_fix", "silent_sensor")
    missed = [c for c in r.crossings if not (c.fix == 0 and c.sensor == 2 and c.line == 2)]
    assert kind(rep(r, crossings=missed)) == ("start_fix", "missed_line")
    assert kind(rep(r, counts_start_left=r.counts_start_left + 10_000)) == ("inconsistent", "")
    # a run that gives nothing gives no record, and the others still do
    stored = [inputs.StoredRun("b", rep(r, crossings=missed)), inputs.StoredRun("b", r)]
    assert [u.run_id for u in inputs.robot_runs(stored, ["b"]).umbmarks] == [r.run_id]
