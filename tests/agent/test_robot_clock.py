"""The robot clock unwrapped: millis() is a uint32 that wraps every 49.7 days."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from odocal.agent.robot_clock import RobotClock
from odocal.schemas import serial_protocol as sp

WRAP = sp.CLOCK_WRAP_MS


def _tel(t: int) -> sp.Telemetry:
    return sp.Telemetry(seq=0, t_ms=t, counts_left=0, counts_right=0, x_um=0, y_um=0,
                        theta_urad=0, sensors=[0, 0, 0, 0, 0])  # fmt: skip


def test_times_before_the_first_wrap_are_the_wire_values() -> None:
    clock = RobotClock()
    assert [clock.unwrap(t) for t in (1234, 1334, 99_000)] == [1234, 1334, 99_000]
    msg = _tel(99_100)
    assert clock.stamp(msg) is msg  # nothing to change: the message itself
    assert clock.epoch == 0


def test_across_the_wrap_time_keeps_growing_by_the_true_step() -> None:
    clock = RobotClock()
    raw = [(WRAP - 250 + 100 * k) % WRAP for k in range(6)]  # ..., 2**32 - 50, 50, 150, ...
    assert raw[3] == 50
    t = [clock.unwrap(r) for r in raw]
    assert t == [WRAP - 250 + 100 * k for k in range(6)]
    assert clock.epoch == 1
    stamped = clock.stamp(_tel(250))
    assert stamped.t_ms == WRAP + 250
    ack = sp.Ack(seq=3, ref_seq=1)
    assert clock.stamp(ack) is ack  # no robot time in it


def test_a_small_step_back_stays_a_small_step_back() -> None:
    clock = RobotClock()
    assert clock.unwrap(10) == 10
    assert clock.unwrap(WRAP - 5) == -5  # 15 ms earlier, not 49.7 days later
    assert clock.epoch == -1
    assert clock.unwrap(20) == 20 and clock.epoch == 0


def test_reset_starts_a_new_session() -> None:
    clock = RobotClock()
    clock.unwrap(WRAP - 10)
    assert clock.unwrap(10) == WRAP + 10
    clock.reset()  # the robot rebooted: its millis() starts again
    assert clock.unwrap(500) == 500 and clock.epoch == 0


@given(st.integers(0, 3 * WRAP), st.lists(st.integers(0, 60_000), min_size=1, max_size=50))
def test_any_uptime_and_any_frame_spacing_unwraps_exactly(start: int, gaps: list[int]) -> None:
    true = start + np.cumsum([0, *gaps])
    clock = RobotClock()
    t = [clock.unwrap(int(x) % WRAP) for x in true]
    assert np.array_equal(np.diff(t), np.diff(true))
    assert t[0] == start % WRAP
