"""The transitions between runs on the hands-off station (``turn_around``, ``move``) and the
simulator's hands-off mode, against the simulator's truth.

Truth at a message is the :class:`~odocal.simswarm.truth.EventTruth` the fleet records when the
firmware sends it (the true pose at the control period it sampled). The station frame is the
circuit's: straight 1 on y = 0 (its line continues to S at x = −300), straight 2 on y = 300
(its line from x = −200), both times the print scale.
"""

from __future__ import annotations

import math
import queue
import subprocess
import sys

import numpy as np
import pytest
from tests_support import wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.schemas import bus as B
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport
from odocal.simswarm.busfleet import BusFleet
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.operator import classic_error
from odocal.simswarm.world import STATION

#: A robot whose true body is what its firmware believes (the nominal parameters).
TRUE_NOMINAL = """seed = {seed}
[nominal]
wheel_radius_mm = 16.0
half_wheelbase_mm = 42.7
counts_per_rev = 358.331
[[robot]]
id = "N"
wheel_radius_left_mm = {radius}
wheel_radius_right_mm = {radius}
half_wheelbase_mm = {half_wheelbase}
counts_per_rev = 358.331
"""


def _fleet(text: str, hands_off: bool = True) -> Fleet:
    fleet = Fleet(S.parse_scenario(text), hands_off=hands_off, record_event_truth=True)
    for i in range(fleet.n):
        fleet.connect(i)
    return fleet


def _generated(n: int, seed: int = 11) -> Fleet:
    return _fleet(f"seed = {seed}\ngenerate = {n}\n")


def _send_all(fleet: Fleet, make) -> dict[int, list[sp.RobotMessage]]:
    """Send ``make(i)`` to every robot, step until all are idle; each robot's messages."""
    for i in range(fleet.n):
        fleet.read(i)
        fleet.send(i, make(i))
    fleet.step(1)
    assert fleet.run_until(fleet.idle, 300, chunk=10)
    return {i: sp.FrameDecoder().feed(fleet.read(i)) for i in range(fleet.n)}


def _run(run_id: int, procedure: int, direction: int = 0, **fields) -> sp.Run:
    return sp.Run(seq=run_id % 65536, run_id=run_id, procedure=procedure, direction=direction,
                  telemetry_period_ms=0, **fields)  # fmt: skip


def _move(run_id: int, turn_cdeg: int, distance_mm: int, final_cdeg: int, **fields) -> sp.Move:
    return sp.Move(seq=run_id % 65536, run_id=run_id, turn_cdeg=turn_cdeg,
                   distance_mm=distance_mm, final_turn_cdeg=final_cdeg, telemetry_period_ms=0,
                   **fields)  # fmt: skip


def _result(msgs: list[sp.RobotMessage]) -> sp.Result:
    return next(m for m in msgs if isinstance(m, sp.Result))


def _last_event(msgs: list[sp.RobotMessage]) -> sp.Event:
    return [m for m in msgs if isinstance(m, sp.Event)][-1]


def _truth(fleet: Fleet, i: int, run_id: int, kind: type, event: int | None = None):
    """The true pose (station frame) at robot ``i``'s first ``kind`` message of ``run_id``."""
    return np.array(
        next(
            e.pose
            for e in fleet.truth.events
            if e.robot == i
            and isinstance(e.message, kind)
            and e.message.run_id == run_id
            and (event is None or e.message.kind == event)
        )
    )


def _deg(rad: float) -> float:
    return math.degrees(math.remainder(rad, 2 * math.pi))


def test_the_calibration_chain_turns_around_onto_the_next_circuit() -> None:
    """Placed once: ccw circuit, turn_around, cw circuit, turn_around, ccw circuit, each
    completed; each turn_around stops ~11 mm past the line's end, turns and faces +x on the
    line, sensors over it; the next run starts where it stopped."""
    fleet = _generated(4)
    k = fleet.tracks[STATION].scale
    chain = [(0, 0), (4, 0), (0, 1), (4, 1), (0, 0)]
    for n, (procedure, direction) in enumerate(chain):
        rid = 100 * (n + 1)
        fields = {"start_on_button": 1} if n == 0 else {"size_mm": 600} if procedure == 4 else {}
        out = _send_all(fleet, lambda i, p=procedure, d=direction, r=rid, f=fields: _run(  # noqa: B023
            r + i, p, d, **f))  # fmt: skip
        for i, msgs in out.items():
            res = _result(msgs)
            assert (res.status, res.procedure) == (sp.RunStatus.OK, procedure), msgs[-3:]
            assert not [m for m in msgs if isinstance(m, sp.Segment)] or procedure == 0
            if procedure != 4:
                continue
            assert not [m for m in msgs if isinstance(m, sp.Event) and m.kind == sp.EventKind.TICK]
            x, y, th = _truth(fleet, i, rid + i, sp.Result)
            line_y, line_end = (300 * k, -200 * k) if chain[n - 1][1] == 0 else (0.0, -300 * k)
            assert abs(y - line_y) < 5 and abs(_deg(th)) < 8, (x, y, math.degrees(th))
            assert 3 < line_end - x < 20  # the stop, past the end (its sensors back on the line)
            # odometry: ~180° to the left (ccw) or the right (cw) of its start heading
            turned = math.degrees(res.theta_urad / 1e6) * (1 if direction == 0 else -1)
            assert 172 < turned < 188
        if n > 1 and chain[n - 1][0] == 4:  # not placed again: it starts where it stopped
            for i in range(fleet.n):
                end = _truth(fleet, i, 100 * n + i, sp.Event, sp.EventKind.RUN_END)
                start = _truth(fleet, i, rid + i, sp.Event, sp.EventKind.RUN_START)
                np.testing.assert_allclose(start, end, atol=0.5)


def test_a_move_from_the_end_of_a_cw_circuit_to_s_serves_the_pose_target() -> None:
    """A cw circuit ends ~35 mm past T0 heading -x; a straight move of 335 mm puts the robot
    near S facing the target, from where umbmark_target (not placed again) finds both fixes."""
    fleet = _generated(3, seed=12)
    station = fleet.tracks[STATION]
    _send_all(fleet, lambda i: _run(10 + i, sp.Procedure.CIRCUIT, 1, start_on_button=1))
    out = _send_all(fleet, lambda i: _move(20 + i, 0, 335, 0))
    for i in range(fleet.n):
        assert _result(out[i]).status == sp.RunStatus.OK
        landed = classic_error(station.umbmark_start(), _truth(fleet, i, 20 + i, sp.Result))
        assert abs(landed[0]) < 15 and abs(landed[1]) < 30 and abs(landed[2]) < 6, landed
    out = _send_all(fleet, lambda i: _run(30 + i, sp.Procedure.UMBMARK_TARGET))
    for i, msgs in out.items():
        assert _result(msgs).status == sp.RunStatus.OK
        assert [m.fix for m in msgs if isinstance(m, sp.Crossing)] == [0] * 15 + [1] * 15
        np.testing.assert_allclose(_truth(fleet, i, 30 + i, sp.Event, sp.EventKind.RUN_START),
                                   _truth(fleet, i, 20 + i, sp.Result), atol=0.5)  # fmt: skip
    assert sorted(m.run_id for m in fleet.measurements if m.truth and not m.rest) == [30, 31, 32]
    assert sorted(m.run_id for m in fleet.measurements if m.rest) == [30, 31, 32]


def test_hands_off_places_a_robot_only_for_a_button_run() -> None:
    """Run 2 (no button) starts exactly where run 1's robot came to rest, in run 1's lighting;
    run 3 (button) is placed at the station's start, the lighting drawn again."""
    fleet = _generated(1, seed=5)
    station = fleet.tracks[STATION]
    assert not fleet.placed[0]
    _send_all(fleet, lambda i: _move(1, 0, 300, 0))  # never placed: placed
    assert fleet.placed[0] and fleet.placements.track_index[0] == STATION
    start1 = _truth(fleet, 0, 1, sp.Event, sp.EventKind.RUN_START)
    assert np.abs(start1 - station.start_pose()).max() < 4 * 3.0  # placement sd 3 mm, 1°
    fleet.advance(2.0)  # the wheels have run down
    rest, light = fleet.physics.pose()[0].copy(), fleet.placements.lighting.offset[0].copy()
    _send_all(fleet, lambda i: _move(2, 18000, 100, 0))
    np.testing.assert_array_equal(_truth(fleet, 0, 2, sp.Event, sp.EventKind.RUN_START), rest)
    np.testing.assert_array_equal(fleet.placements.lighting.offset[0], light)
    end2 = fleet.physics.pose()[0].copy()
    _send_all(fleet, lambda i: _move(3, 0, 50, 0, start_on_button=1))
    start3 = _truth(fleet, 0, 3, sp.Event, sp.EventKind.RUN_START)
    assert np.abs(start3 - station.start_pose()).max() < 12 and np.hypot(*(start3 - end2)[:2]) > 50
    assert not np.array_equal(fleet.placements.lighting.offset[0], light)
    # umbmark_target with the button is placed at S; its run frame is the target frame
    _send_all(fleet, lambda i: _run(4, sp.Procedure.UMBMARK_TARGET, start_on_button=1))
    start4 = _truth(fleet, 0, 4, sp.Event, sp.EventKind.RUN_START)
    assert np.abs(start4 - station.umbmark_start()).max() < 12
    np.testing.assert_allclose(fleet.placements.start_pose[0], station.umbmark_start())


def test_hands_off_runs_do_not_depend_on_when_they_are_sent() -> None:
    """The same runs sent at once or seconds later: the same frames, the same true poses."""

    def drive(pause_s: float) -> tuple[list, np.ndarray]:
        fleet = _generated(1, seed=8)
        _send_all(fleet, lambda i: _move(1, 18000, 120, 0, start_on_button=1))
        fleet.advance(pause_s)
        out = _send_all(fleet, lambda i: _run(2, sp.Procedure.TURN_AROUND, 1, size_mm=600))[0]
        t0 = next(m.t_ms for m in out if isinstance(m, sp.Event))
        frames = [_fields(m, t0) for m in out]
        return frames, _truth(fleet, 0, 2, sp.Result)

    a, b = drive(0.0), drive(2.37)
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])


def _fields(m: sp.RobotMessage, t0: int) -> tuple:
    """A message's fields with its time relative to ``t0`` and without its ``seq``."""
    values = [getattr(m, f) for f in m.__struct_fields__ if f != "seq"]
    if isinstance(m, sp.Event):
        values[2] -= t0
    return (type(m).__name__, *values)


@pytest.mark.parametrize("seed", [3, 4])
def test_a_move_lands_where_odometry_says_for_a_robot_that_is_what_it_believes(seed) -> None:
    fleet = _fleet(TRUE_NOMINAL.format(seed=seed, radius=16.0, half_wheelbase=42.7))
    moves = [(9000, 300, -4500), (-17000, 150, 0), (0, 400, 18000), (0, 250, 0), (4500, 0, 0)]
    for n, (turn, dist, final) in enumerate(moves):
        out = _send_all(fleet, lambda i, a=turn, d=dist, f=final, r=n + 1: _move(  # noqa: B023
            r, a, d, f, start_on_button=int(r == 1)))[0]  # fmt: skip
        res = _result(out)
        assert (res.status, res.procedure, res.n_segments) == (0, sp.Procedure.MOVE, 0)
        odo = (res.x_um / 1000, res.y_um / 1000, res.theta_urad / 1e6)
        # where the host asked it to go, by its odometry
        want = (
            dist * math.cos(math.radians(turn / 100)),
            dist * math.sin(math.radians(turn / 100)),
        )
        assert np.hypot(odo[0] - want[0], odo[1] - want[1]) < 0.6
        assert abs(_deg(odo[2] - math.radians((turn + final) / 100))) < 0.5
        true = classic_error(_truth(fleet, 0, n + 1, sp.Event, sp.EventKind.RUN_START),
                             _truth(fleet, 0, n + 1, sp.Result))  # fmt: skip
        assert np.hypot(true[0] - odo[0], true[1] - odo[1]) < 3.0, (true, odo)
        assert abs(math.remainder(true[2] - math.degrees(odo[2]), 360)) < 1.0


def test_a_move_with_mis_set_parameters_errs_as_the_kinematics_predict() -> None:
    """True wheels 2 % larger, half wheelbase 1.6 % shorter than in force: the true heading
    change is s = (R/R̂)(L̂/L) = 1.037 times the odometric one, every length R/R̂ = 1.02 times
    its odometric length. A 90° turn and 300 mm: it turns 3.3° too far and lands 6 mm long,
    to the left of where it believes it is."""
    fleet = _fleet(TRUE_NOMINAL.format(seed=3, radius=16.32, half_wheelbase=42.0))
    out = _send_all(fleet, lambda i: _move(1, 9000, 300, 0, start_on_button=1))[0]
    res = _result(out)
    odo = np.array([res.x_um / 1000, res.y_um / 1000, res.theta_urad / 1e6])
    true = np.array(classic_error(_truth(fleet, 0, 1, sp.Event, sp.EventKind.RUN_START),
                                  _truth(fleet, 0, 1, sp.Result)))  # fmt: skip
    k, s = 16.32 / 16.0, (16.32 / 16.0) * (42.7 / 42.0)
    assert true[2] == pytest.approx(s * math.degrees(odo[2]), abs=0.5)
    assert true[2] - math.degrees(odo[2]) == pytest.approx(90 * (s - 1), abs=0.5)  # +3.3°
    assert np.hypot(*true[:2]) == pytest.approx(k * np.hypot(*odo[:2]), abs=1.5)  # 6 mm long
    bearing, odo_bearing = math.atan2(true[1], true[0]), math.atan2(odo[1], odo[0])
    assert math.degrees(bearing) == pytest.approx(s * math.degrees(odo_bearing), abs=0.5)
    assert true[0] < odo[0] - 10  # the turn's excess swings the leg's end to its left


def test_a_move_of_nothing_finishes_at_once_and_a_turn_only_move_stays_put() -> None:
    fleet = _generated(1, seed=2)
    out = _send_all(fleet, lambda i: _move(1, 0, 0, 0, start_on_button=1))[0]
    kinds = [(type(m).__name__, getattr(m, "kind", None)) for m in out]
    assert kinds[-3:] == [("Event", sp.EventKind.RUN_START), ("Result", None),
                          ("Event", sp.EventKind.RUN_END)]  # fmt: skip
    assert _result(out).x_um == _result(out).theta_urad == 0
    out = _send_all(fleet, lambda i: _move(2, -9000, 0, 0))[0]
    res = _result(out)
    assert math.degrees(res.theta_urad / 1e6) == pytest.approx(-90, abs=0.4)
    assert np.hypot(res.x_um, res.y_um) < 300  # µm: on the spot


def test_turn_around_on_blank_floor_aborts_line_lost_at_its_first_sample() -> None:
    fleet = _generated(1, seed=4)
    fleet.send(0, _run(7, sp.Procedure.TURN_AROUND, start_on_button=1))
    fleet.step(1)  # accepted (placed on the station), waiting for the button
    fleet.placements.put(0, -1, fleet.placements.start_pose[0])  # the floor without the ink
    assert fleet.run_until(fleet.idle, 20)
    msgs = sp.FrameDecoder().feed(fleet.read(0))
    start = next(m for m in msgs if isinstance(m, sp.Event) and m.kind == sp.EventKind.RUN_START)
    abort = _last_event(msgs)
    assert (abort.kind, abort.arg) == (sp.EventKind.RUN_ABORT, sp.AbortReason.LINE_LOST)
    assert abort.t_ms == start.t_ms  # at its first sample, before it moved
    assert (_result(msgs).status, _result(msgs).x_um) == (sp.RunStatus.ABORTED, 0)


def test_a_line_that_does_not_end_within_size_mm_aborts_line_end_not_found() -> None:
    """From the station's start, heading +x, the line runs on round the circuit (1.8 m to its
    end): a turn_around allowed 400 mm gives up after 400 mm of travel."""
    fleet = _generated(1, seed=6)
    msgs = _send_all(fleet, lambda i: _run(9, sp.Procedure.TURN_AROUND, size_mm=400))[0]
    abort = _last_event(msgs)
    assert (abort.kind, abort.arg) == (sp.EventKind.RUN_ABORT, sp.AbortReason.LINE_END_NOT_FOUND)
    res = _result(msgs)
    assert res.status == sp.RunStatus.ABORTED and res.x_um / 1000 == pytest.approx(400, abs=3)
    x, y, _ = _truth(fleet, 0, 9, sp.Result)
    assert abs(y) < 5 and x == pytest.approx(-150 + 400 * 1.016, abs=15)  # true wheels ~1.6 % big


def test_a_run_asking_for_a_move_is_refused_and_a_move_out_of_bounds_is_a_bad_frame() -> None:
    fleet = _generated(1)
    fleet.send(0, _run(5, sp.Procedure.MOVE))
    fleet.step(1)
    (reply,) = sp.FrameDecoder().feed(fleet.read(0))
    assert isinstance(reply, sp.Reject) and reply.reason == sp.RejectReason.BAD_ARGUMENT
    for field, value in [("turn_cdeg", 18001), ("distance_mm", 5001), ("final_turn_cdeg", -18001),
                         ("speed_mm_s", 9)]:  # fmt: skip
        fields = {"turn_cdeg": 0, "distance_mm": 100, "final_turn_cdeg": 0, "speed_mm_s": 70}
        fleet.send(0, sp.Move(seq=1, run_id=6, **{**fields, field: value}))
        fleet.step(1)
        (reply,) = sp.FrameDecoder().feed(fleet.read(0))
        assert isinstance(reply, sp.Error) and reply.code == sp.ErrorCode.BAD_FRAME, field
    assert fleet.idle() and int(fleet.run_ordinal[0]) == 0 and not fleet.placed[0]
    # a Move while another run is in progress is busy; its retransmission is accepted again
    fleet.send(0, _move(8, 0, 300, 0))
    fleet.step(1)
    fleet.send(0, _move(9, 0, 300, 0))
    fleet.send(0, _move(8, 0, 300, 0))
    fleet.step(1)
    replies = [
        m for m in sp.FrameDecoder().feed(fleet.read(0)) if isinstance(m, sp.Reject | sp.Accept)
    ]
    assert [type(m).__name__ for m in replies] == ["Accept", "Reject", "Accept"]
    assert replies[1].reason == sp.RejectReason.BUSY


def test_the_truth_of_a_hands_off_umbmark_target_is_its_classic_error() -> None:
    """The operator's truth report: the true pose when the last turn settled (the search's
    start, sampled here step by step) in the frame of the true pose at the run's start (the
    EventTruth of its run_start)."""
    fleet = _generated(1, seed=9)
    fleet.send(0, _run(3, sp.Procedure.UMBMARK_TARGET, start_on_button=1))
    before, search = fleet.physics.pose()[0].copy(), None
    for _ in range(20_000):
        fleet.step(1)
        ctx = fleet.firmware.ctx[0]
        if search is None and ctx is not None and ctx.searching:
            search = before  # the pose at the sample of the period the search began
        if fleet.idle():
            break
        before = fleet.physics.pose()[0].copy()
    assert search is not None
    msgs = sp.FrameDecoder().feed(fleet.read(0))
    assert _result(msgs).status == sp.RunStatus.OK
    (truth,) = [m for m in fleet.measurements if m.truth and not m.rest]
    start = _truth(fleet, 0, 3, sp.Event, sp.EventKind.RUN_START)
    x, y, th = classic_error(start, search)
    assert (truth.run_id, truth.robot_id, truth.source) == (3, fleet.robot_id(0), "simulator")
    assert (truth.x_mm, truth.y_mm, truth.theta_deg) == pytest.approx((x, y, th), abs=1e-9)
    assert -180 < truth.theta_deg <= 180 and 0 < math.hypot(x, y) < 200
    # and where it came to rest, in the run frame (the target frame: origin S, x to the target)
    (rest,) = [m for m in fleet.measurements if m.rest]
    at_rest = classic_error(fleet.tracks[STATION].umbmark_start(), fleet.physics.pose()[0])
    # (at the Result; the wheels creep a few µm more before the fleet is idle)
    assert (rest.x_mm, rest.y_mm, rest.theta_deg) == pytest.approx(at_rest, abs=0.01)
    assert 400 < rest.x_mm < 480  # its sensors (38 mm ahead) past the last line's edge, 470.5
    # without hands-off mode there is no truth report
    plain = _fleet("seed = 9\ngenerate = 1\n", hands_off=False)
    _send_all(plain, lambda i: _run(3, sp.Procedure.UMBMARK_TARGET))
    assert not plain.measurements


def test_classic_error_is_the_end_in_the_start_frame() -> None:
    start = (-300.0, 10.0, math.pi)
    assert classic_error(start, (-310.0, 12.0, math.pi + 0.1)) == pytest.approx(
        (10.0, -2.0, math.degrees(0.1))
    )
    assert classic_error((0, 0, 0), (0, 0, -math.pi))[2] == 180.0
    assert classic_error((0, 0, 0), (0, 0, 3 * math.pi / 2))[2] == pytest.approx(-90.0)


# --- on the bus ---------------------------------------------------------------------------------
CHAIN = [
    B.RunCmd(run_id="h1", procedure="move", turn_deg=180.0, start_on_button=True,
             telemetry_period_ms=0),
    B.RunCmd(run_id="h2", procedure="turn_around", size_mm=600, telemetry_period_ms=0),
    B.RunCmd(run_id="h3", procedure="umbmark_target", start_on_button=True,
             telemetry_period_ms=0),
]  # fmt: skip


def _check_bus_chain(res: list, truth: B.Measurement, tracks: set[str]) -> None:
    """The RunResults of :data:`CHAIN` (a move of half a turn on the spot where the robot is
    placed, a turn_around to S and back, umbmark_target from S) and the truth of the last."""
    move, turn, target = res
    assert [r.status for r in res] == ["completed"] * 3, [(r.abort_reason, r.detail) for r in res]
    assert (move.procedure, turn.procedure) == ("move", "turn_around")
    for r in (move, turn):
        assert (r.segments, r.ticks, r.crossings, r.n_segments_reported) == ([], [], [], 0)
    assert move.theta_rad == pytest.approx(math.pi, abs=0.01) and abs(move.x_mm) < 0.5
    assert turn.x_mm == pytest.approx(160, abs=15)  # from x = -150 heading -x past S at -300
    assert turn.theta_rad == pytest.approx(math.pi, abs=0.15)
    assert len(target.crossings) == 30
    assert (truth.run_id, truth.source, truth.sd_xy_mm, truth.sd_theta_deg) == (
        "h3", "simulator", 0.0, 0.0
    )  # fmt: skip
    assert 0 < math.hypot(truth.x_mm, truth.y_mm) < 200
    assert tracks == {"station"}


def test_through_the_agent_on_the_bus_in_hands_off_mode() -> None:
    """The real agent in front of a hands-off BusFleet: RunCmd move and turn_around give
    completed RunResults; the umbmark_target's truth is published as a Measurement."""
    hub = Z.open_session(Z.loopback_config())
    bus = BC.BusClient(hub, "ho", name="transitions-test")
    results, measures, alive = queue.Queue(), queue.Queue(), queue.Queue()
    tracks: set[str] = set()
    bus.subscribe("result", B.RunResult, results.put)
    bus.subscribe("measure", B.Measurement, measures.put)
    bus.subscribe("truth", B.TruthBatch, lambda t: tracks.add(t.track))
    bus.watch_robots(lambda rid, up: alive.put(rid) if up else None)
    session = Z.open_session(Z.loopback_config(listen=[], connect=Z.listen_locators(hub)))
    bf = BusFleet(session, "default", fleet="ho", robots=["r01"], hands_off=True).start()
    try:
        assert bf.wait_ready(30) == ["r01"]
        wait_for(alive, lambda rid: rid == "r01")
        assert bf.host.fleet.hands_off
        res = []
        for cmd in CHAIN:
            assert bus.run("r01", cmd, timeout=10).status == "accepted"
            res.append(wait_for(results, lambda r, c=cmd: r.run_id == c.run_id, timeout=120))
        truth = wait_for(measures, lambda m: m.note == "truth")
    finally:
        bf.close()
        Z.close_session(session)
        bus.close()
        Z.close_session(hub)
        transport.forget_hosts()
    _check_bus_chain(res, truth, tracks)


def test_odocal_sim_run_hands_off_serves_the_transitions(tmp_path) -> None:
    """The whole ``odocal-sim run --hands-off`` path, in its own process, as a client sees it."""
    log = (tmp_path / "sim.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "odocal.simswarm.cli", "run", "default", "--hands-off",
         "--fleet", "hocli", "--robots", "r02", "--listen", "tcp/127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=log, text=True,
    )  # fmt: skip
    session = None
    try:
        line = proc.stdout.readline()
        assert line.startswith("odocal-sim: listening on tcp/127.0.0.1:"), line
        session = Z.open_session(Z.make_config(mode="client", connect=[line.split()[-1]]))
        bus = BC.BusClient(session, "hocli", name="transitions-cli-test")
        results, measures, alive = queue.Queue(), queue.Queue(), queue.Queue()
        tracks: set[str] = set()
        bus.subscribe("result", B.RunResult, results.put)
        bus.subscribe("measure", B.Measurement, measures.put)
        bus.subscribe("truth", B.TruthBatch, lambda t: tracks.add(t.track))
        bus.watch_robots(lambda rid, up: alive.put(rid) if up else None)
        wait_for(alive, lambda rid: rid == "r02", timeout=90)  # a loaded machine is slow
        res = []
        for cmd in CHAIN:
            assert bus.run("r02", cmd, timeout=10).status == "accepted"
            res.append(wait_for(results, lambda r, c=cmd: r.run_id == c.run_id, timeout=120))
        truth = wait_for(measures, lambda m: m.note == "truth", timeout=60)
        bus.close()
    except AssertionError as exc:
        raise AssertionError(
            f"{exc}\n--- odocal-sim:\n{(tmp_path / 'sim.log').read_text()}"
        ) from exc
    finally:
        try:
            if session is not None:
                Z.close_session(session)
        finally:  # the simulator goes whatever happened to the session
            proc.terminate()
            try:
                status = proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
                raise
            finally:
                log.close()
    assert status == 0, (tmp_path / "sim.log").read_text()[-3000:]
    _check_bus_chain(res, truth, tracks)
