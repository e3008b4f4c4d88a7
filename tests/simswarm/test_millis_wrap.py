"""The simulated robot's clock on the wire is its millis(): a uint32 that wraps at 2**32 ms."""

from __future__ import annotations

import numpy as np

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet

WRAP = sp.CLOCK_WRAP_MS
ONE = {"id": "R0", "wheel_radius_left_mm": 16.2, "wheel_radius_right_mm": 16.3,
       "half_wheelbase_mm": 42.9}  # fmt: skip


def test_a_run_across_the_wrap_sends_wrapped_uint32_times() -> None:
    fleet = Fleet(S.parse_scenario("seed = 3").replace(robot=[ONE]))
    fleet.set_millis("R0", WRAP - 2_000)  # 2 s before the wrap; the run takes longer
    out = fleet.run_procedure(procedure=sp.Procedure.LINEAR, telemetry_period_ms=100)[0]
    times = [m.t_ms for m in out if isinstance(m, sp.Telemetry | sp.Event)]
    assert all(0 <= t < WRAP for t in times)  # every one a valid wire value: none dropped
    assert sp.FrameDecoder().feed(b"".join(map(sp.encode, out))) == out
    steps = np.diff(times) % WRAP
    assert times[0] > WRAP - 2_100 and times[-1] < 60_000  # it did wrap
    assert steps.max() < 1_000  # read modulo 2**32, the clock only ever moved on a little
    tel = [m.t_ms for m in out if isinstance(m, sp.Telemetry)]
    assert set(np.diff(tel) % WRAP) == {100}  # the telemetry period, across the wrap too
    result = next(m for m in out if isinstance(m, sp.Result))
    assert result.status == 0  # the firmware's own deadlines run on time since boot


def test_a_power_cycle_starts_millis_at_zero() -> None:
    fleet = Fleet(S.parse_scenario("seed = 3").replace(robot=[ONE]))
    fleet.set_millis("R0", WRAP - 500)
    fleet.power_cycle("R0")
    out = fleet.run_procedure(procedure=sp.Procedure.LINEAR, telemetry_period_ms=100)[0]
    start = next(m for m in out if isinstance(m, sp.Event))
    assert start.t_ms < 1_000
