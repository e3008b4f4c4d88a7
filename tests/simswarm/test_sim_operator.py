"""The simulated operator (:mod:`odocal.simswarm.operator`): placement, delays, measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.operator import SimOperator, perturb_pose


def operator(**noise) -> SimOperator:
    scn = S.parse_scenario("seed = 1").replace(noise=noise)
    return SimOperator(scn.noise, np.random.default_rng(3), 10, button_delay_s=0.05)


def test_perturb_pose_adds_the_placement_error() -> None:
    rng = np.random.default_rng(5)
    p = perturb_pose(np.zeros((20000, 3)), rng, 2.0, 0.01)
    assert p.std(0) == pytest.approx([2.0, 2.0, 0.01], rel=0.03)


def test_button_presses_fall_due_once_after_the_delay() -> None:
    op = operator()
    op.press_button_later(2, step=100)
    assert op.buttons_due(104) == []
    assert op.buttons_due(105) == [2] and op.buttons_due(106) == []


def test_measurements_fall_due_and_a_power_cycle_forgets_them() -> None:
    op = operator()
    run = sp.Run(seq=0, run_id=7, procedure=sp.Procedure.UMBMARK, direction=0)
    op.measure_later(0, step=0, run=run)
    op.measure_later(1, step=0, run=run)
    assert op.busy() and op.measurements_due(99) == []
    op.forget(1)
    assert op.measurements_due(100) == [(0, run)] and not op.busy()


def test_measure_is_truth_plus_ruler_and_gauge_noise() -> None:
    exact = operator(ruler_sd_mm=0.0, angle_gauge_sd_deg=0.0)
    got = []
    exact.on_measurement = got.append
    m = exact.measure("r1", 4, [1.5, -2.0, 2 * math.pi + 0.1])
    assert (m.x_mm, m.y_mm) == (1.5, -2.0) and m.theta_deg == pytest.approx(math.degrees(0.1))
    assert got == exact.measurements == [m] and m.run_id == 4 and m.source == "simulator"
    noisy = operator(ruler_sd_mm=0.5, angle_gauge_sd_deg=0.2)
    xs = np.array([noisy.measure("r1", 1, [0.0, 0.0, 0.0]).x_mm for _ in range(4000)])
    assert xs.std() == pytest.approx(0.5, rel=0.05)
