"""Per robot, per run random streams (:mod:`odocal.simswarm.streams`): a robot's run is its own.

The fleet-level tests drive robot A through a linear test (started by button A) and a one-lap
UMBmark square and compare everything A sends about its runs (events with their times taken
from the run's first event, segments, results), the truth at each of those messages and the
operator's measurement, bit for bit, across: robot B running at the same time, B running
earlier, B not running at all; A's first run starting at simulated t = 1 s or t = 7.3 s; A's
second run sent the moment the first one's result arrives (its wheels still turning) or 2.5 s
later. A run of another seed must differ, so the comparison can fail.
"""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from tests_support import ROBOTS_AB

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet
from odocal.simswarm.physics import Physics, PhysicsConfig
from odocal.simswarm.streams import DrawBlocks, run_stream

SCENARIO = "seed = {seed}\n" + ROBOTS_AB + "[noise]\nencoder_glitch_rate = {glitch}\n"

A, B = 0, 1
LINEAR = {"procedure": sp.Procedure.LINEAR, "direction": 0, "start_on_button": 1}
SQUARE = {"procedure": sp.Procedure.UMBMARK, "direction": 1, "size_mm": 300, "speed_mm_s": 100}


def _run(run_id: int, fields: dict) -> sp.Run:
    return sp.Run(seq=run_id, run_id=run_id, telemetry_period_ms=100, **fields)


class Driver:
    """Steps a two-robot fleet one control period at a time, decoding what A sends."""

    def __init__(self, scenario: S.Scenario) -> None:
        self.fleet = Fleet(scenario, record_event_truth=True)
        for i in (A, B):
            self.fleet.connect(i)
        self.decoder = sp.FrameDecoder()
        self.a_messages: list[sp.RobotMessage] = []

    def step(self) -> None:
        self.fleet.step(1)
        self.fleet.read(B)
        self.a_messages += self.decoder.feed(self.fleet.read(A))

    def until(self, done, max_s: float = 200.0) -> None:
        for _ in range(round(max_s * 100)):
            if done():
                return
            self.step()
        raise AssertionError("timed out")

    def a_ended(self, run_id: int) -> bool:
        return any(isinstance(m, sp.Result) and m.run_id == run_id for m in self.a_messages)


def drive_a(seed: int, glitch: float, *, a_at: float, b: str, gap: float) -> dict:
    """A's two runs (module docstring); ``b`` is "none", "same" (B's run sent with A's first)
    or "earlier" (B's run sent at 0.1 s, still going when A starts)."""
    d = Driver(S.parse_scenario(SCENARIO.format(seed=seed, glitch=glitch)))
    fleet = d.fleet
    if b == "earlier":
        d.until(lambda: fleet.t >= 0.1)
        fleet.send(B, _run(100, SQUARE))
    d.until(lambda: fleet.t >= a_at)
    fleet.send(A, _run(1, LINEAR))
    if b == "same":
        fleet.send(B, _run(100, LINEAR))
    d.until(lambda: d.a_ended(1))
    t_end = fleet.t
    d.until(lambda: fleet.t >= t_end + gap)
    fleet.send(A, _run(2, SQUARE))
    d.until(lambda: d.a_ended(2) and not fleet.operator.busy())
    d.until(lambda: fleet.idle())  # B too: its runs never touch A's
    return _record_of_a(fleet, d.a_messages)


def _record_of_a(fleet: Fleet, messages: list[sp.RobotMessage]) -> dict:
    """A's messages about its runs with event times from each run's first event, the truth at
    each, and the measurements of A."""
    t0: dict[int, int] = {}

    def relative(msg: sp.RobotMessage) -> sp.RobotMessage:
        if isinstance(msg, sp.Event):
            t0.setdefault(msg.run_id, msg.t_ms)
            return msgspec.structs.replace(msg, t_ms=msg.t_ms - t0[msg.run_id])
        return msg

    runs = [relative(m) for m in messages if isinstance(m, sp.Event | sp.Segment | sp.Result)]
    truth = [(relative(e.message), e.path_mm, e.pose) for e in fleet.truth.events if e.robot == A]
    return {
        "messages": runs,
        "truth": truth,
        "measurements": [m for m in fleet.measurements if m.robot_id == "A"],
    }


@pytest.mark.parametrize("glitch", [0.0, 0.002], ids=["fused-physics", "glitches"])
def test_a_robots_runs_do_not_depend_on_the_others_nor_on_when_they_start(glitch):
    ref = drive_a(5, glitch, a_at=1.0, b="none", gap=0.0)
    kinds = [m.kind for m in ref["messages"] if isinstance(m, sp.Event)]
    assert sp.EventKind.TICK in kinds and len(ref["measurements"]) == 1  # both runs completed
    assert [m.status for m in ref["messages"] if isinstance(m, sp.Result)] == [0, 0]
    for a_at, b, gap in [(1.0, "same", 0.0), (7.3, "none", 2.5), (7.3, "earlier", 0.0),
                         (1.0, "earlier", 2.5)]:  # fmt: skip
        got = drive_a(5, glitch, a_at=a_at, b=b, gap=gap)
        for key in ref:
            assert got[key] == ref[key], (a_at, b, gap, key)
    other = drive_a(6, glitch, a_at=1.0, b="none", gap=0.0)
    assert other["measurements"] != ref["measurements"] and other["truth"] != ref["truth"]


def test_run_streams_are_per_robot_run_and_use():
    draw = {
        key: run_stream(3, *key).standard_normal(4).tolist()
        for key in [(5, 0, 0), (5, 0, 1), (5, 1, 0), (7, 0, 0)]
    }
    assert len({tuple(v) for v in draw.values()}) == 4
    assert run_stream(3, 5, 0, 1).standard_normal(4).tolist() == draw[(5, 0, 1)]
    with pytest.raises(ValueError, match="run ordinal"):
        run_stream(3, 5, 0, -1)


def test_draw_blocks_follow_each_robots_stream_whatever_the_others_take():
    """Robot 0's draws are its stream's, in order, across refills, however much robot 1 takes."""
    for others in (0, 3):
        blocks = DrawBlocks(2, block=4, width=2)
        for i in range(2):
            blocks.start(i, np.random.default_rng(i))
        mine = []
        for _ in range(6):
            mine.append(blocks.take(0, 1))
            for _ in range(others):
                blocks.take(1, 1)
        expected = np.random.default_rng(0).standard_normal((8, 2))
        assert np.array_equal(np.concatenate(mine)[:4], expected[:4])
        assert np.array_equal(np.concatenate(mine)[4:], expected[4:6])  # second block
    unstarted = DrawBlocks(1, block=2)
    with pytest.raises(RuntimeError, match="no random stream"):
        unstarted.refill(0)
    with pytest.raises(ValueError, match="kind"):
        DrawBlocks(1, block=2, kind="poisson")


def _physics(n: int) -> Physics:
    cfg = PhysicsConfig(slip_sd=0.01, slip_length_mm=5.0)
    return Physics(np.full((2, n), 16.25), np.full(n, 42.9), np.full(n, 358.331),
                   np.ones((2, n)), cfg, np.random.default_rng(1))  # fmt: skip


def test_a_robots_physics_ignores_what_the_others_are_commanded():
    """Robot 0 braking to rest moves exactly as it does whether robot 1 drives or stands."""
    runs = []
    for other in (0.0, 200.0):
        ph = _physics(2)
        for k in range(300):
            cmd = np.array([[150.0 if k < 100 else 0.0, other], [140.0 if k < 100 else 0.0, other]])
            ph.advance(cmd, 0.005, 2)
        runs.append((ph.enc[:, 0].copy(), ph.q[:, 0].copy(), ph.omega[:, 0].copy()))
    assert all(np.array_equal(a, b) for a, b in zip(*runs, strict=True))
    assert not runs[0][2].any()  # it came to rest (the 1e-6 rad/s snap is the robot's own)


def test_spin_down_ends_where_coasting_in_steps_ends():
    coast, lifted = _physics(2), _physics(2)
    for ph in (coast, lifted):
        for _ in range(50):
            ph.advance(np.array([[200.0, 100.0], [180.0, 100.0]]), 0.005, 2)
    while coast.omega[:, 0].any():
        coast.advance(np.array([[0.0, 100.0], [0.0, 100.0]]), 0.005, 2)
    periods = lifted.spin_down(0, 0.005, 2)
    assert periods > 10 and not lifted.omega[:, 0].any()
    assert np.array_equal(lifted.enc[:, 0], coast.enc[:, 0])
    assert lifted.omega[:, 1].tolist() != coast.omega[:, 1].tolist()  # robot 1 left alone


def _lifted_run(start_s: float) -> list[sp.RobotMessage]:
    """A's circuit run started at ``start_s``, the robot lifted off the line 2 s in."""
    d = Driver(S.parse_scenario(SCENARIO.format(seed=5, glitch=0.0)))
    d.until(lambda: d.fleet.t >= start_s)
    d.fleet.send(A, _run(1, {"procedure": sp.Procedure.CIRCUIT, "direction": 0}))
    d.until(lambda: d.fleet.t >= start_s + 2.0)
    d.fleet.physics.place(A, 250.0, 150.0, 0.0)
    d.until(lambda: d.a_ended(1))
    return _record_of_a(d.fleet, d.a_messages)["messages"]


def test_a_line_lost_abort_comes_as_long_after_the_start_whenever_the_run_starts():
    """Lifted off the line 2 s into its run, the robot aborts after the same time, with the same
    result, whether its run started at a multiple of five control periods or not."""
    got = [_lifted_run(start_s) for start_s in (1.0, 7.33)]
    assert got[0] == got[1]
    assert got[0][-1].kind == sp.EventKind.RUN_ABORT and got[0][-1].arg == sp.AbortReason.LINE_LOST
