"""Move planning from a rest pose to a goal, the frames, a circuit's end, the capture check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.coordinator.campaign import moves as M
from odocal.schemas import bus
from odocal.schemas.params import datasheet
from odocal.schemas.station import Station


def test_a_planned_move_lands_on_its_goal():
    rng = np.random.default_rng(3)
    for _ in range(200):
        rest = (*rng.uniform(-600, 600, 2), rng.uniform(-math.pi, math.pi))
        goal = (*rng.uniform(-600, 600, 2), rng.uniform(-math.pi, math.pi))
        mv = M.plan_move(rest, goal)
        assert -180 < mv.turn_deg <= 180 and -180 < mv.final_turn_deg <= 180
        end = M.move_end(rest, mv)
        # whole millimetres and centidegrees: within 0.5 mm + the heading rounding's sweep
        assert math.dist(end[:2], goal[:2]) <= 0.5 + 1e-4 * math.dist(rest[:2], goal[:2]) + 1e-6
        assert abs(M.wrap_deg(math.degrees(end[2] - goal[2]))) < 0.02


def test_a_compensated_move_lands_on_its_goal_despite_the_robots_errors():
    rng = np.random.default_rng(4)
    plain_err, heading_err = [], []
    for _ in range(300):
        true = (rng.normal(16.25, 0.3), rng.normal(16.25, 0.3), rng.normal(42.9, 0.4))
        scale = M.DriveScale.of(true, (16.0, 16.0, 42.7))
        rest = (*rng.uniform(-100, 600, 2), rng.uniform(-math.pi, math.pi))
        goal = (*rng.uniform(-100, 100, 2), rng.uniform(-0.5, 0.5))
        end = M.move_end(rest, M.plan_move(rest, goal, scale), scale)
        plain = M.move_end(rest, M.plan_move(rest, goal), scale)
        heading_err.append(abs(M.wrap_deg(math.degrees(end[2] - goal[2]))))
        assert math.dist(end[:2], goal[:2]) < 1.0 + 0.002 * math.dist(rest[:2], goal[:2])
        plain_err.append(abs(M.wrap_deg(math.degrees(plain[2] - goal[2]))))
    # a turn the ±180° bound clips (a half turn by a robot that under-turns) loses a little
    assert np.percentile(heading_err, 90) < 0.05 and max(heading_err) < 4.0
    assert np.median(plain_err) > 1.0  # uncompensated: degrees off
    assert M.DriveScale.of((16.0, 16.0, 42.7), (16.0, 16.0, 42.7)) == M.DriveScale()


def test_known_moves():
    # from past T0 (target frame, heading towards the target) to the UMBmark start: straight on
    mv = M.plan_move((-280.0, 0.0, 0.0), M.UMBMARK_START)
    assert (mv.turn_deg, mv.distance_mm, mv.final_turn_deg) == (0.0, 280, 0.0)
    # from beyond the target back to the approach line, facing the station's +x
    mv = M.plan_move((560.0, 0.0, 0.0), M.APPROACH_POSE)
    assert (abs(mv.turn_deg), mv.distance_mm, mv.final_turn_deg) == (180.0, 580, 0.0)
    # a robot already there turns only
    mv = M.plan_move((2.0, 1.0, math.radians(10)), M.UMBMARK_START)
    assert (mv.turn_deg, mv.distance_mm, mv.final_turn_deg) == (0.0, 0, -10.0) and mv.needed
    assert not M.plan_move(M.UMBMARK_START, M.UMBMARK_START).needed
    assert M.plan_move((0, 0, 0), (9000, 0, 0)).distance_mm == M.MAX_LEG_MM


def test_station_to_target_agrees_with_the_station():
    st = Station()
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = (*rng.uniform(-300, 300, 2), rng.uniform(-3, 3))
        back = st.target_to_station(np.array(M.station_to_target(p, st.approach_mm)))
        assert np.allclose(back[:2], p[:2])
        assert abs(math.remainder(back[2] - p[2], 2 * math.pi)) < 1e-9
    assert np.allclose(M.station_to_target(st.umbmark_start(), st.approach_mm), (0, 0, 0))
    # the agreed approach pose: station (−280, 0, 0)
    assert np.allclose(M.station_to_target((-280, 0, 0), 300)[:2], M.APPROACH_POSE[:2])


def _circuit_result(overrun_counts: int) -> bus.RunResult:
    p = datasheet()
    tick = bus.TickRecord(t_ms=1000, counts_left=5000, counts_right=5020, mask=3)
    return bus.RunResult(
        robot_id="A", fleet="f", run_id="r", serial_run_id=1, procedure="circuit",
        direction="cw", laps=1, speed_mm_s=70, size_mm=500, status="completed", ticks=[tick],
        counts_end_left=5000 + overrun_counts, counts_end_right=5020 + overrun_counts, params=p,
    )  # fmt: skip


def test_overrun_and_the_pose_after_a_circuit():
    p = datasheet()
    res = _circuit_result(200)
    want = math.pi * 2 * 200 * p.wheel_radius_left_mm / p.counts_per_rev
    assert M.overrun_mm(res) == pytest.approx(want)
    no_ticks = bus.RunResult(**{**_fields(res), "ticks": []})
    assert M.overrun_mm(no_ticks) is None
    # cw: past T0 on straight 1 heading −x; 300 mm approach: the axle at 47.5 − overrun
    x, y, th = M.after_circuit("cw", want, 300.0, 300.0)
    assert (x, y, th) == pytest.approx((want - M.TICK_LEAD_MM - 300.0, 0.0, 0.0))
    x, y, th = M.after_circuit("ccw", None, 300.0, 300.0)
    assert (x, y) == pytest.approx((M.NOMINAL_OVERRUN_MM - M.TICK_LEAD_MM - 300.0, -300.0))


def _fields(r: bus.RunResult) -> dict:
    return {f: getattr(r, f) for f in r.__struct_fields__}


def test_capture_check():
    ok = M.capture_check({"cw": (20.0, -35.0, 2.5), "ccw": (-150.0, 190.0, -14.0)})
    assert ok.measurable and ok.reason == ""
    assert ok.search_start["ccw"] == pytest.approx((-150.0, 190.0, -14.0))
    # the design's corners are caught; a seed robot's two laps (≈ 23° near the axis) too
    for corner in [(sx * 200, sy * 200, st * 15) for sx in (-1, 1) for sy in (-1, 1)
                   for st in (-1, 1)]:  # fmt: skip
        assert M.CAPTURE.problem(corner) == "", corner
    assert M.CAPTURE.problem((85.0, 115.0, -23.2)) == ""
    # notyre-like: far outside in one direction
    bad = M.capture_check({"cw": (185.0, 10.0, 1.0), "ccw": (400.0, -900.0, 20.0)})
    assert not bad.measurable and ": CW:" not in bad.reason
    assert "CCW: x +400 mm: a sensor already past the first line" in bad.reason
    # short and beside the approach line, heading onto it: a false line 0 (seen in simulation)
    assert "approach line" in M.CAPTURE.problem((-50.0, 55.0, -20.0))
    assert M.CAPTURE.problem((-37.0, 0.0, -1.0)) == ""  # on it from the start: no edge
    assert M.CAPTURE.problem((-37.0, 60.0, 2.0)) == ""  # beside it, driving away
    assert "a sensor" in M.CAPTURE.problem((-200.0, 300.0, 25.0))  # leaves the lines' span
    assert "search" in M.CAPTURE.problem((-600.0, 0.0, 0.0))  # too far back
    assert M.CAPTURE.problem((0.0, 0.0, 31.0)).startswith("θ +31.0°")
    d = bad.as_dict()
    assert d["measurable"] is False and d["predicted_error"]["ccw"] == [400.0, -900.0, 20.0]
