"""The drive-time model against the simulator: nominal robots (true body = parameters), every
procedure of both protocols, timed on the robot's clock from ``run_start`` to ``run_end``."""

from __future__ import annotations

import pytest

from odocal.coordinator.campaign import moves as M
from odocal.coordinator.campaign.drive_time import DriveTimes, run_times, trapezoid_s
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet

NOMINAL = "seed = {seed}\n" + "".join(
    f'[[robot]]\nid = "N{k}"\nwheel_radius_left_mm = 16.0\nwheel_radius_right_mm = 16.0\n'
    "half_wheelbase_mm = 42.7\ncounts_per_rev = 358.331\n"
    for k in range(3)
)
#: The model's stated agreement with the simulator, relative.
TOLERANCE = 0.015


class Timer:
    """A nominal fleet; :meth:`go` sends one request to every robot and returns each one's
    robot time (s) of that run."""

    def __init__(self, hands_off: bool, seed: int = 5) -> None:
        self.fleet = Fleet(S.parse_scenario(NOMINAL.format(seed=seed)), hands_off=hands_off)
        for i in range(self.fleet.n):
            self.fleet.connect(i)
        self.run_id = 100

    def go(self, make) -> list[float]:
        self.run_id += 1
        f = self.fleet
        for i in range(f.n):
            f.read(i)
            f.send(i, make(self.run_id))
        f.step(1)
        assert f.run_until(f.idle, 600, chunk=10)
        out = []
        for i in range(f.n):
            msgs = sp.FrameDecoder().feed(f.read(i))
            result = next(m for m in msgs if isinstance(m, sp.Result))
            assert result.status == 0, result
            t = {m.kind: m.t_ms for m in msgs if isinstance(m, sp.Event)}
            out.append((t[sp.EventKind.RUN_END] - t[sp.EventKind.RUN_START]) / 1000.0)
        return out


def _run(procedure: int, direction: int, v: int, laps: int = 1):
    def make(r: int) -> sp.Run:
        return sp.Run(seq=r, run_id=r, procedure=procedure, direction=direction, laps=laps,
                      speed_mm_s=v, size_mm=500, telemetry_period_ms=0)  # fmt: skip

    return make


def _close(predicted: float, measured: list[float]) -> None:
    mean = sum(measured) / len(measured)
    assert abs(predicted - mean) <= TOLERANCE * mean, (predicted, measured)


def test_the_straight_trapezoid_and_triangle() -> None:
    assert trapezoid_s(500, 70, 200) == pytest.approx(500 / 70 + 70 / 200)
    assert trapezoid_s(10, 70, 200) == pytest.approx(2 * (10 / 200) ** 0.5)  # never at 70
    assert trapezoid_s(0, 70, 200) == 0.0


@pytest.mark.parametrize("v", [40, 70, 120])
def test_attended_procedures_against_the_simulator(v: int) -> None:
    t = DriveTimes(CampaignConfig(speed_mm_s=v))
    timer = Timer(hands_off=False)
    _close(t.linear(), timer.go(_run(sp.Procedure.LINEAR, 0, v)))
    if v <= 70:  # faster, the simulated line follower loses the arc now and then
        _close(t.circuit(), timer.go(_run(sp.Procedure.CIRCUIT, 0, v)))
    _close(t.umbmark(1), timer.go(_run(sp.Procedure.UMBMARK, 0, v)))


@pytest.mark.parametrize("v", [40, 100])
def test_hands_off_procedures_against_the_simulator(v: int) -> None:
    t = DriveTimes(CampaignConfig(speed_mm_s=v, hands_off=True))
    timer = Timer(hands_off=True)
    _close(t.umbmark_target(), timer.go(_run(sp.Procedure.UMBMARK_TARGET, 0, v, laps=2)))
    for move in (M.Move(180.0, 435, -180.0), M.Move(0.0, 335, 0.0), M.Move(90.0, 300, -45.0)):
        measured = timer.go(
            lambda r, m=move: sp.Move(seq=r, run_id=r, turn_cdeg=round(m.turn_deg * 100),
                                      distance_mm=m.distance_mm,
                                      final_turn_cdeg=round(m.final_turn_deg * 100),
                                      speed_mm_s=v, telemetry_period_ms=0)
        )  # fmt: skip
        _close(t.move(move), measured)


def test_the_chain_of_circuits_and_turn_arounds_against_the_simulator() -> None:
    """Placed once: circuit ccw, turn_around, circuit cw, turn_around, circuit ccw — each from
    where the one before left the robot, as :func:`run_times` walks the chain."""
    cfg = CampaignConfig(hands_off=True, circuit_runs_per_direction=2, umbmark_runs_per_direction=0,
                         post_calibration=False)  # fmt: skip
    predicted = [(s.procedure, s.direction, d) for s, d in run_times(cfg)][:5]
    timer = Timer(hands_off=True)
    codes = {"circuit": sp.Procedure.CIRCUIT, "turn_around": sp.Procedure.TURN_AROUND}
    for procedure, direction, seconds in predicted:
        _close(seconds, timer.go(_run(codes[procedure], ["ccw", "cw"].index(direction), 70)))
