"""The bridge's pure core: a run's frames assembled into one RunResult; telemetry batches."""

from __future__ import annotations

import pytest

from odocal.agent import assembly as A
from odocal.schemas import bus as B
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp

K = sp.EventKind


def _run(procedure: str = "circuit") -> A.RunAssembly:
    return A.RunAssembly(
        robot_id="A", fleet="f", cmd=B.RunCmd(run_id="r1", procedure=procedure, direction="cw"),
        serial_run_id=77, params=P.datasheet(), requested_unix_s=100.0,
    )  # fmt: skip


def _ev(kind: int, t: int, cl: int, cr: int, arg: int = 0) -> sp.Event:
    return sp.Event(seq=0, run_id=77, kind=kind, t_ms=t, counts_left=cl, counts_right=cr, arg=arg)


def _seg(i: int, kind: int, dl: int, dr: int) -> sp.Segment:
    return sp.Segment(seq=0, run_id=77, index=i, kind=kind, delta_left=dl, delta_right=dr,
                      duration_ms=1000 + i)  # fmt: skip


def _result(status: int = 0, n: int = 3) -> sp.Result:
    return sp.Result(seq=0, run_id=77, procedure=0, status=status, n_segments=n, x_um=-1500,
                     y_um=300200, theta_urad=3141593, distance_um=0)  # fmt: skip


def _circuit(run: A.RunAssembly, skip_segment: int | None = None) -> None:
    run.on_event(_ev(K.RUN_START, 1000, 10, 20), 101.0)
    for i, (kind, dl, dr) in enumerate([(0, 3560, 3570), (1, 4870, 5800), (0, 3561, 3569)]):
        run.on_event(_ev(K.TICK, 2000 + 10 * i, 100 * i, 100 * i, arg=3), 102.0)
        if i != skip_segment:
            run.on_segment(_seg(i, kind, dl, dr), 102.5)
        run.on_event(_ev(K.SEGMENT_END, 2005 + 10 * i, 0, 0, arg=i), 102.5)
    run.on_event(_ev(K.TICK, 2100, 400, 410, arg=1), 103.0)


def test_complete_circuit_in_wire_order() -> None:
    run = _run()
    _circuit(run)
    run.on_result(_result(), 104.0)
    assert run.missing() == "" and run.seen_frames
    run.on_event(_ev(K.RUN_END, 26000, 12000, 13000), 104.1)
    res = run.finish(105.0)
    assert B.decode(B.encode(res)) == res  # a valid bus message
    assert (res.status, res.abort_reason, res.detail) == ("completed", "", "")
    assert [s.kind for s in res.segments] == ["straight", "turn", "straight"]
    assert res.segments[1].delta_right == 5800 and res.segments[2].duration_ms == 1002
    assert len(res.ticks) == 4 and res.ticks[-1].mask == 1
    assert (res.x_mm, res.y_mm, res.theta_rad) == (-1.5, 300.2, pytest.approx(3.141593))
    assert (res.counts_start_left, res.counts_end_right) == (10, 13000)
    assert (res.t_start_ms, res.t_end_ms) == (1000, 26000)
    assert res.params_version == 0 and res.direction == "cw" and res.serial_run_id == 77
    assert (res.requested_unix_s, res.started_unix_s, res.ended_unix_s) == (100.0, 101.0, 105.0)


def test_a_lost_segment_or_result_makes_the_run_aborted_with_its_data() -> None:
    run = _run()
    _circuit(run, skip_segment=1)
    run.on_result(_result(), 104.0)
    res = run.finish(105.0)
    assert (res.status, res.abort_reason) == ("aborted", "frames_lost")
    assert "segment(s) 1 lost" in res.detail and len(res.segments) == 2
    run = _run()
    _circuit(run)
    res = run.finish(105.0)
    assert (res.status, res.abort_reason, res.detail) == (
        "aborted",
        "frames_lost",
        "no Result frame",
    )
    assert res.x_mm is None and res.n_segments_reported == -1 and len(res.ticks) == 4


def test_robot_abort_and_agent_abort() -> None:
    run = _run("linear")
    run.on_event(_ev(K.RUN_START, 1000, 0, 0), 101.0)
    run.on_result(_result(status=1, n=0), 102.0)  # the firmware: Result(aborted), run_abort
    run.on_event(_ev(K.RUN_ABORT, 1500, 50, 52, arg=sp.AbortReason.LINE_LOST), 102.1)
    res = run.finish(103.0)
    assert (res.status, res.abort_reason) == ("aborted", "line_lost") and run.ended
    run = _run()
    _circuit(run)
    res = run.finish(104.0, abort_reason="link_lost", frames_dropped=3, detail="unplugged")
    assert (res.status, res.abort_reason, res.detail) == ("aborted", "link_lost", "unplugged")
    assert res.frames_dropped == 3 and len(res.segments) == 3


def _crossing(fix: int, line: int, sensor: int, cl: int, cr: int) -> sp.Crossing:
    return sp.Crossing(seq=0, run_id=77, fix=fix, line=line, sensor=sensor, counts_left=cl,
                       counts_right=cr)  # fmt: skip


def test_umbmark_target_keeps_every_crossing_in_arrival_order() -> None:
    run = _run("umbmark_target")
    run.on_event(_ev(K.RUN_START, 1000, 0, 0), 101.0)
    sent = [(0, k, j, 800 + 350 * k + j, 790 + 350 * k + j) for k in range(3) for j in range(5)]
    sent += [(1, 0, 4, 14000, 14500), (1, 0, 2, 14003, 14501)]  # an incomplete end fix
    for c in sent:
        run.on_crossing(_crossing(*c), 102.0)
    run.on_result(sp.Result(seq=0, run_id=77, procedure=3, status=0, n_segments=0, x_um=430000,
                            y_um=100, theta_urad=6283185), 103.0)  # fmt: skip
    run.on_event(_ev(K.RUN_END, 60000, 15000, 15600), 103.1)
    res = run.finish(104.0)
    assert B.decode(B.encode(res)) == res
    assert (res.status, res.procedure, res.segments, res.ticks) == (
        "completed", "umbmark_target", [], []
    )  # fmt: skip
    got = [(c.fix, c.line, c.sensor, c.counts_left, c.counts_right) for c in res.crossings]
    assert got == sent  # the host decides what an incomplete fix is worth
    assert res.x_mm == 430.0 and res.theta_rad == pytest.approx(6.283185)


def test_umbmark_target_search_that_finds_nothing_is_aborted_target_not_found() -> None:
    run = _run("umbmark_target")
    run.on_event(_ev(K.RUN_START, 1000, 0, 0), 101.0)
    run.on_crossing(_crossing(0, 0, 2, 830, 829), 102.0)
    run.on_result(sp.Result(seq=0, run_id=77, procedure=3, status=1, n_segments=0, x_um=750100,
                            y_um=0, theta_urad=6283185), 103.0)  # fmt: skip
    run.on_event(_ev(K.RUN_ABORT, 90000, 17000, 17600, arg=sp.AbortReason.TARGET_NOT_FOUND),
                 103.1)  # fmt: skip
    res = run.finish(104.0)
    assert (res.status, res.abort_reason) == ("aborted", "target_not_found")
    assert len(res.crossings) == 1 and res.x_mm == 750.1
    assert A.abort_reason_name(sp.AbortReason.TARGET_NOT_FOUND) == "target_not_found"
    assert A.PROCEDURE_CODE["umbmark_target"] == sp.Procedure.UMBMARK_TARGET


def test_a_move_command_becomes_a_serial_move_with_its_turns_in_centidegrees() -> None:
    cmd = B.RunCmd(run_id="m1", procedure="move", turn_deg=-12.344, distance_mm=250,
                   final_turn_deg=179.996, speed_mm_s=40, telemetry_period_ms=0,
                   start_on_button=True)  # fmt: skip
    assert A.run_request(cmd, 5, 77) == sp.Move(
        seq=5, run_id=77, turn_cdeg=-1234, distance_mm=250, final_turn_cdeg=18000,
        speed_mm_s=40, telemetry_period_ms=0, start_on_button=1,
    )  # fmt: skip
    turn = B.RunCmd(run_id="t1", procedure="turn_around", direction="cw", size_mm=600)
    assert A.run_request(turn, 6, 78) == sp.Run(
        seq=6, run_id=78, procedure=sp.Procedure.TURN_AROUND, direction=sp.Direction.CW,
        size_mm=600,
    )  # fmt: skip
    for msg in (A.run_request(cmd, 5, 77), A.run_request(turn, 6, 78)):
        assert sp.FrameDecoder().feed(sp.encode(msg)) == [msg]


@pytest.mark.parametrize(("procedure", "code"), [("turn_around", 4), ("move", 5)])
def test_a_transition_result_is_its_final_odometry_pose(procedure: str, code: int) -> None:
    run = _run(procedure)
    run.on_event(_ev(K.RUN_START, 1000, 10, 20), 101.0)
    run.on_result(sp.Result(seq=0, run_id=77, procedure=code, status=0, n_segments=0,
                            x_um=246873, y_um=-1502, theta_urad=3143012), 103.0)  # fmt: skip
    run.on_event(_ev(K.RUN_END, 9000, 900, 2100), 103.1)
    res = run.finish(104.0)
    assert B.decode(B.encode(res)) == res
    assert (res.status, res.procedure, res.segments, res.ticks, res.crossings) == (
        "completed", procedure, [], [], []
    )  # fmt: skip
    assert (res.x_mm, res.y_mm, res.theta_rad) == (246.873, -1.502, pytest.approx(3.143012))
    assert (res.n_segments_reported, res.counts_end_right) == (0, 2100)
    assert A.PROCEDURE[code] == procedure


def test_a_turn_around_without_a_line_end_is_aborted_line_end_not_found() -> None:
    run = _run("turn_around")
    run.on_event(_ev(K.RUN_START, 1000, 0, 0), 101.0)
    run.on_result(sp.Result(seq=0, run_id=77, procedure=4, status=1, n_segments=0,
                            x_um=600100, y_um=0, theta_urad=0), 103.0)  # fmt: skip
    run.on_event(_ev(K.RUN_ABORT, 9000, 2140, 2150, arg=sp.AbortReason.LINE_END_NOT_FOUND),
                 103.1)  # fmt: skip
    res = run.finish(104.0)
    assert (res.status, res.abort_reason, res.x_mm) == ("aborted", "line_end_not_found", 600.1)
    ev = A.event_to_bus(_ev(K.RUN_ABORT, 9000, 2140, 2150, arg=6), "A", "r1", 3, 1.0)
    assert ev.abort_reason == "line_end_not_found"


def test_event_to_bus_names_every_field() -> None:
    tick = A.event_to_bus(_ev(K.TICK, 5, 1, 2, arg=2), "A", "r1", 9, 1.0)
    assert (tick.kind, tick.tick_mask, tick.segment_index, tick.event_seq) == ("tick", 2, -1, 9)
    end = A.event_to_bus(_ev(K.SEGMENT_END, 5, 1, 2, arg=1), "A", "r1", 10, 1.0)
    assert (end.kind, end.segment_index, end.tick_mask) == ("segment_end", 1, 0)
    abort = A.event_to_bus(_ev(K.RUN_ABORT, 5, 1, 2, arg=sp.AbortReason.STOP), "A", "r1", 11, 1.0)
    assert (abort.kind, abort.abort_reason) == ("run_abort", "stop")
    assert A.abort_reason_name(99) == "reason_99"


def _tel(t: int) -> sp.Telemetry:
    return sp.Telemetry(seq=0, t_ms=t, counts_left=t, counts_right=-t, x_um=1500, y_um=-2500,
                        theta_urad=1_000_000, sensors=[0, 1, 2, 3, 1000])  # fmt: skip


def test_telemetry_batches_by_size_age_and_run() -> None:
    buf = A.TelemetryBuffer("A", max_samples=3, max_age_s=0.5)
    assert buf.add(_tel(1), "r1", 10.0) == [] and buf.add(_tel(2), "r1", 10.1) == []
    (full,) = buf.add(_tel(3), "r1", 10.2)
    assert full.t_ms == [1, 2, 3] and full.batch_seq == 0 and full.run_id == "r1"
    assert full.x_mm == [1.5] * 3 and full.y_mm == [-2.5] * 3 and full.theta_rad == [1.0] * 3
    assert full.counts_right == [-1, -2, -3] and full.sensors[0] == [0, 1, 2, 3, 1000]
    assert buf.add(_tel(4), "r1", 11.0) == []
    assert not buf.due(11.4) and buf.due(11.5)
    (changed,) = buf.add(_tel(5), "", 11.6)  # the run ended: the old run's samples go first
    assert changed.t_ms == [4] and changed.run_id == "r1" and changed.batch_seq == 1
    last = buf.flush(12.0)
    assert last is not None and last.t_ms == [5] and last.run_id == ""
    assert buf.flush(12.1) is None and buf.samples == 5
