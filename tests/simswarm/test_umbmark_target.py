"""The ``umbmark_target`` procedure in the simulator: the square from the station's start S with
the start fix on leg 1 and the end fix after the search; the host's pose fix against the truth.

The truth of a fix is the simulator's true pose at the control period whose sample fired the
fix's first crossing (the fix's reference instant), in the run frame (the target frame: S at
the origin, x towards the target). The pose fix uses the target's design geometry, so a printed
target scaled by k about S puts the robot at its true position divided by k. "Within 3 sigma" is
judged as a pose (x, y and θ are correlated): the squared Mahalanobis distance of the truth
under the fix's stated covariance within chi²(3)'s 3-sigma quantile. Measured over 200 robots
(seed 12, default noise), per component the stated sigma is a little optimistic for y (1 sigma
holds 56-64 % of the errors, 3 sigma 98.5-99.5 %), so a per-component 3-sigma test of six fixes
would fail about one seed in nine; the joint one held for 399 of 400 fixes.
"""

from __future__ import annotations

import math
import queue

import numpy as np
import pytest
from tests_support import wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.coordinator.estimation.pose_fix import CrossingNoise, fix_pose
from odocal.schemas import bus as B
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.schemas.station import Crossing, Station, sensor_offsets
from odocal.simswarm import transport
from odocal.simswarm.busfleet import BusFleet
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.world import TRACK_OF_PROCEDURE

STATION = TRACK_OF_PROCEDURE[sp.Procedure.UMBMARK_TARGET]
CHI2_3_THREE_SIGMA = 14.16  # chi²(3) quantile at 0.9973, the two-sided 3-sigma probability


def _scenario(n: int, seed: int = 5) -> S.Scenario:
    return S.parse_scenario(f"seed = {seed}\ngenerate = {n}\n")


def _crossings(msgs, fix: int) -> list[Crossing]:
    return [
        Crossing(m.line, m.sensor, m.counts_left, m.counts_right)
        for m in msgs
        if isinstance(m, sp.Crossing) and m.fix == fix
    ]


def fix_truth(fleet: Fleet, i: int, run_id: int, fix: int) -> np.ndarray:
    """The true pose (target frame, design units) at the sample of the fix's first crossing."""
    first = next(
        e
        for e in fleet.truth.events
        if e.robot == i
        and isinstance(e.message, sp.Crossing)
        and e.message.run_id == run_id
        and e.message.fix == fix
    )
    pose = fleet.placements.run_frame(i, np.array(first.pose))
    station = fleet.tracks[STATION]
    assert isinstance(station, Station)
    pose[:2] /= station.target.scale
    pose[2] = math.remainder(pose[2], 2 * math.pi)
    return pose


def assert_fix_within_3_sigma(fleet: Fleet, i: int, run_id: int, crossings, fix: int) -> None:
    station = fleet.tracks[STATION]
    scn = fleet.scenario
    got = fix_pose(crossings, station.target, scn.nominal_params(), sensor_offsets(scn.sensors),
                   CrossingNoise.from_sensor_model(noise_sd=scn.noise.sensor_noise))  # fmt: skip
    truth = fix_truth(fleet, i, run_id, fix)
    err = got.pose - truth
    sd = np.sqrt(np.diag(got.covariance))
    m2 = got.mahalanobis2(truth)
    print(f"robot {i} fix {fix}: error {err[0]:+.2f} mm {err[1]:+.2f} mm "
          f"{math.degrees(err[2]):+.3f}°, stated sd {sd[0]:.2f} {sd[1]:.2f} "
          f"{math.degrees(sd[2]):.3f}°, Mahalanobis² {m2:.2f}")  # fmt: skip
    # within 3 sigma as a pose: the error's Mahalanobis distance under the stated covariance
    # inside the 3-sigma tail of chi²(3) (0.27 %), and no component beyond 4 of its sigmas
    assert m2 <= CHI2_3_THREE_SIGMA, (err, sd)
    assert np.all(np.abs(err) <= 4 * sd), (err, sd)
    assert sd[0] < 0.5 and sd[1] < 1.5 and sd[2] < math.radians(0.5)  # a useful fix


def test_both_fixes_are_reported_and_the_pose_fix_recovers_the_true_poses() -> None:
    fleet = Fleet(_scenario(2), record_event_truth=True)
    out = fleet.run_procedure(procedure=sp.Procedure.UMBMARK_TARGET, direction=[0, 1],
                              run_id=40, telemetry_period_ms=0, max_seconds=200)  # fmt: skip
    for i, msgs in out.items():
        kinds = [type(m).__name__ for m in msgs if not isinstance(m, sp.Crossing)]
        assert kinds == ["Accept", "Event", "Result", "Event"]
        res = next(m for m in msgs if isinstance(m, sp.Result))
        assert (res.procedure, res.status) == (sp.Procedure.UMBMARK_TARGET, sp.RunStatus.OK)
        # a full turn either way, then the search forward, stopped just past the target's last
        # line (432.5 mm of travel from S for the centre sensor) short of the search's limit
        turn = 2 * math.pi * (1 if i == 0 else -1)
        assert res.theta_urad / 1e6 == pytest.approx(turn, abs=0.05)
        assert 300_000 < res.x_um < 1000 * sp.SEARCH_MAX_MM - 100_000 and abs(res.y_um) < 5_000
        # every crossing lies between run_start and the Result, 15 per fix, k-th edge = line k
        start = next(k for k, m in enumerate(msgs) if isinstance(m, sp.Event))
        end = next(k for k, m in enumerate(msgs) if isinstance(m, sp.Result))
        xs = [m for m in msgs if isinstance(m, sp.Crossing)]
        assert all(start < msgs.index(m) < end for m in xs)
        assert [m.fix for m in xs] == [0] * 15 + [1] * 15
        for fix in (0, 1):
            lines = sorted((m.sensor, m.line) for m in xs if m.fix == fix)
            assert lines == [(j, k) for j in range(5) for k in range(3)]
            assert_fix_within_3_sigma(fleet, i, 40 + i, _crossings(msgs, fix), fix)
        # the start fix is crossed at the target speed: 30 mm/s ± 5 % between L0 and L2
        first = [m for m in xs if m.fix == 0 and m.sensor == 2]
        d_counts = 0.5 * ((first[2].counts_left - first[0].counts_left)
                          + (first[2].counts_right - first[0].counts_right))  # fmt: skip
        assert d_counts * 2 * math.pi * 16.0 / 358.33 == pytest.approx(200.0, rel=0.03)


def test_the_target_is_crossed_at_the_target_speed() -> None:
    """Both fixes at 30 mm/s: the robot's own telemetry (odometric distance against its clock)
    between the first and the last crossing of each fix."""
    fleet = Fleet(_scenario(1, seed=6))
    out = fleet.run_procedure(procedure=sp.Procedure.UMBMARK_TARGET, run_id=1,
                              telemetry_period_ms=100, max_seconds=200)  # fmt: skip
    msgs = out[0]
    tel = [m for m in msgs if isinstance(m, sp.Telemetry)]
    k = 2 * math.pi * 16.0 / 358.331  # the robot's nominal mm per count
    for fix in (0, 1):
        xs = [m for m in msgs if isinstance(m, sp.Crossing) and m.fix == fix]
        lo, hi = (0.5 * (m.counts_left + m.counts_right) for m in (xs[0], xs[-1]))
        inside = [m for m in tel if lo <= 0.5 * (m.counts_left + m.counts_right) <= hi]
        assert len(inside) > 40  # > 4 s on the target
        t = np.array([m.t_ms for m in inside]) / 1000
        d = k * np.array([0.5 * (m.counts_left + m.counts_right) for m in inside])
        speed = np.polyfit(t, d, 1)[0]
        assert speed == pytest.approx(sp.TARGET_SPEED_MM_S, rel=0.03), fix


def test_a_station_without_the_target_aborts_the_search_with_target_not_found() -> None:
    fleet = Fleet(_scenario(1, seed=7), record_event_truth=True)
    fleet.connect(0)
    fleet.send(0, sp.Run(seq=1, run_id=3, procedure=sp.Procedure.UMBMARK_TARGET, direction=0,
                         telemetry_period_ms=0))  # fmt: skip
    fleet.step(1)  # accepted: put on the station at S
    assert fleet.placements.track_index[0] == STATION
    fleet.placements.put(0, -1, fleet.placements.start_pose[0])  # the floor without the ink
    fleet.run_until(fleet.idle, 200, chunk=50)
    msgs = sp.FrameDecoder().feed(fleet.read(0))
    assert not [m for m in msgs if isinstance(m, sp.Crossing)]
    res = next(m for m in msgs if isinstance(m, sp.Result))
    assert res.status == sp.RunStatus.ABORTED
    abort = msgs[-1]
    assert isinstance(abort, sp.Event) and abort.kind == sp.EventKind.RUN_ABORT
    assert abort.arg == sp.AbortReason.TARGET_NOT_FOUND
    # it gave up after the search's full travel, straight ahead of where it believed S was
    assert res.x_um / 1000 == pytest.approx(sp.SEARCH_MAX_MM, abs=15)


def test_a_side_too_short_for_the_target_is_a_bad_argument() -> None:
    fleet = Fleet(_scenario(1))
    fleet.connect(0)
    fleet.send(0, sp.Run(seq=1, run_id=3, procedure=sp.Procedure.UMBMARK_TARGET, direction=0,
                         size_mm=sp.TARGET_MIN_SIDE_MM - 1))  # fmt: skip
    fleet.step(1)
    (reply,) = sp.FrameDecoder().feed(fleet.read(0))[-1:]
    assert isinstance(reply, sp.Reject) and reply.reason == sp.RejectReason.BAD_ARGUMENT
    assert fleet.idle()


def test_through_the_agent_the_run_result_carries_both_fixes() -> None:
    """A simulated robot behind the real agent code (one agent on the bus, ``sim://`` port):
    the bus RunResult holds the 30 crossings in order; the host's fixes match the truth."""
    hub = Z.open_session(Z.loopback_config())
    bus = BC.BusClient(hub, "ut", name="umbmark-target-test")
    results: queue.Queue = queue.Queue()
    bus.subscribe("result", B.RunResult, results.put)
    alive: queue.Queue = queue.Queue()
    bus.watch_robots(lambda rid, up: alive.put(rid) if up else None)
    session = Z.open_session(Z.loopback_config(listen=[], connect=Z.listen_locators(hub)))
    bf = BusFleet(
        session, "default", fleet="ut", robots=["r00"], clock="virtual", publish_truth=False
    ).start()
    try:
        assert bf.wait_ready(30) == ["r00"]
        wait_for(alive, lambda rid: rid == "r00")
        fleet: Fleet = bf.host.fleet
        fleet.truth.record_events = True
        cmd = B.RunCmd(run_id="t1", procedure="umbmark_target", telemetry_period_ms=0)
        reply = bus.run("r00", cmd)
        assert reply.status == "accepted", reply
        res = wait_for(results, lambda r: r.run_id == "t1", timeout=120)
    finally:
        bf.close()
        Z.close_session(session)
        bus.close()
        Z.close_session(hub)
        transport.forget_hosts()
    assert (res.status, res.procedure, res.abort_reason) == ("completed", "umbmark_target", "")
    assert [c.fix for c in res.crossings] == [0] * 15 + [1] * 15
    sent = [e.message for e in fleet.truth.events if isinstance(e.message, sp.Crossing)]
    assert [(c.fix, c.line, c.sensor, c.counts_left, c.counts_right) for c in res.crossings] == [
        (m.fix, m.line, m.sensor, m.counts_left, m.counts_right) for m in sent
    ]
    i = fleet.robot("r00")
    for fix in (0, 1):
        got = [Crossing(c.line, c.sensor, c.counts_left, c.counts_right)
               for c in res.crossings if c.fix == fix]  # fmt: skip
        assert_fix_within_3_sigma(fleet, i, res.serial_run_id, got, fix)
