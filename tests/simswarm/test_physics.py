"""Physics of the simulated robots: motors, encoders at fractional C, slip, exact arcs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas import kinematics
from odocal.schemas import params as P
from odocal.simswarm.physics import Physics, PhysicsConfig

C_TRUE = P.STANDARD_COUNTS_PER_REV  # 358.331...


def make(n=1, radius=(16.25, 16.25), half=42.87, gain=(1.0, 1.0), seed=0, **cfg) -> Physics:
    config = PhysicsConfig(**{"slip_sd": 0.0, "slip_accel_gain": 0.0, "slip_turn_gain": 0.0, **cfg})
    r = np.tile(np.asarray(radius, float)[:, None], (1, n))
    g = np.tile(np.asarray(gain, float)[:, None], (1, n))
    return Physics(r, np.full(n, half), np.full(n, C_TRUE), g, config, np.random.default_rng(seed))


def drive(ph: Physics, command, seconds: float, dt: float = 0.005) -> None:
    cmd = np.broadcast_to(np.asarray(command, float).reshape(2, -1), (2, ph.n)).copy()
    for _ in range(round(seconds / dt)):
        ph.step(cmd, dt)


def test_encoder_honours_fractional_counts_per_rev():
    ph = make()
    drive(ph, [[40.0], [40.0]], 30.0)  # ~160 mm/s for 30 s: ~47 wheel revolutions
    revs = ph.path_mm / (2 * math.pi * 16.25)  # no slip: ground travel = rim travel
    counts = ph.counts()[:, 0]
    expected = np.floor(ph.enc[:, 0])
    assert np.array_equal(counts, expected)
    # counts track revs * 358.331 to within one count; rounding C to 358 would be 15 counts off
    assert np.all(np.abs(counts - revs[:, 0] * C_TRUE) <= 1.0)
    assert np.all(np.abs(counts - revs[:, 0] * 358.0) > 10)


def test_first_order_response_and_gain():
    ph = make(n=2, gain=(1.0, 1.1), max_wheel_accel_mm_s2=1e9)
    cmd = 20.0
    v_inf = cmd * 1500.0 / 400.0 * 16.25 / 16.0  # rim speed: angular gain times true radius
    drive(ph, [[cmd], [cmd]], 0.05)  # one time constant
    v = ph.omega[:, 0] * 16.25
    assert v[0] == pytest.approx(v_inf * (1 - math.exp(-1)), rel=1e-9)
    drive(ph, [[cmd], [cmd]], 1.0)
    v = ph.omega[:, 0] * 16.25
    assert v[0] == pytest.approx(v_inf, rel=1e-6)
    assert v[1] / v[0] == pytest.approx(1.1, rel=1e-6)  # per-motor gain spread


def test_acceleration_limit():
    ph = make(max_wheel_accel_mm_s2=500.0)
    prev = ph.omega.copy()
    for _ in range(40):
        ph.step(np.full((2, 1), 400.0), 0.005)
        accel = (ph.omega - prev) * 16.25 / 0.005
        assert np.all(accel <= 500.0 + 1e-6)
        prev = ph.omega.copy()
    assert ph.omega[0, 0] * 16.25 == pytest.approx(500.0 * 0.2, rel=1e-9)


def test_true_pose_is_exact_arc_at_constant_wheel_speeds():
    ph = make(radius=(16.1, 16.4), half=43.0, max_wheel_accel_mm_s2=1e9)
    drive(ph, [[10.0], [30.0]], 2.0)  # reach steady speeds (e^-40)
    start = ph.pose()[0].copy()
    v = ph.omega[:, 0] * ph.radius[:, 0]
    drive(ph, [[10.0], [30.0]], 3.0)
    expect = kinematics.constant_speed_pose(start, v[0], v[1], 43.0, 3.0)
    assert np.allclose(ph.pose()[0], expect, atol=1e-6)


def test_slip_grows_with_acceleration_and_turning():
    def slip_sd(command, seconds=10.0, **cfg):
        ph = make(n=200, seed=3, slip_sd=0.002, slip_length_mm=5.0, **cfg)
        rim0 = ph.enc.copy()
        drive(ph, command, seconds)
        rim = (ph.enc - rim0) * 2 * math.pi * 16.25 / C_TRUE
        return float(np.std(ph.path_mm / rim - 1.0))

    straight = slip_sd([[20.0], [20.0]])
    turning = slip_sd([[-20.0], [20.0]], slip_turn_gain=0.01)
    assert turning > 1.5 * straight
    # acceleration: a command that flips sign every 0.5 s keeps the wheels accelerating
    ph = make(n=200, seed=3, slip_sd=0.0, slip_accel_gain=0.05, slip_length_mm=5.0)
    rim0 = ph.enc.copy()
    for k in range(20):
        drive(ph, [[60.0 if k % 2 else 5.0], [60.0 if k % 2 else 5.0]], 0.5)
    rim = (ph.enc - rim0) * 2 * math.pi * 16.25 / C_TRUE
    assert np.std(ph.path_mm / rim - 1.0) > 1e-4  # exactly 0 without the acceleration term


def test_encoder_glitches():
    ph = make(n=50, seed=5, encoder_glitch_rate=0.01)
    drive(ph, [[40.0], [40.0]], 5.0)
    diff = ph.counts() - np.floor(ph.enc)
    assert np.abs(diff).sum() > 0
    passed = np.floor(ph.enc).sum()
    assert np.abs(diff).mean() < 0.05 * passed / ph.enc.size  # about rate * sqrt(counts)


def test_deterministic_given_the_generator():
    a, b = make(n=5, seed=9, slip_sd=0.01), make(n=5, seed=9, slip_sd=0.01)
    for ph in (a, b):
        drive(ph, [[30.0], [35.0]], 2.0)
    assert np.array_equal(a.pose(), b.pose()) and np.array_equal(a.counts(), b.counts())


def test_place_and_rest():
    ph = make()
    drive(ph, [[30.0], [30.0]], 1.0)
    ph.place(0, 10.0, 20.0, 0.5)
    assert ph.at_rest() and np.allclose(ph.pose()[0], [10.0, 20.0, 0.5])
    drive(ph, [[0.0], [0.0]], 0.1)
    assert ph.at_rest() and np.allclose(ph.pose()[0], [10.0, 20.0, 0.5])


@pytest.mark.parametrize("k", [2, 3])
def test_fused_substeps_equal_the_single_step_equations(k):
    """``advance`` (compiled, fused sub-steps) reproduces ``step`` k times, slip and turn
    gains on, through acceleration, cruise, braking and coasting to rest (the slip draw held:
    ``step`` redraws every ``slip_length_mm``, ``advance`` once per call)."""
    rng = np.random.default_rng(7)
    n, dt = 12, 0.005
    cfg = {"slip_sd": 0.003, "slip_accel_gain": 0.005, "slip_turn_gain": 0.002}
    radius = (16.1, 16.3)
    one = make(n, radius=radius, seed=3, slip_length_mm=1e9, **cfg)
    fused = make(n, radius=radius, seed=3, slip_length_mm=1e9, **cfg)
    one.radius *= 1 + 0.01 * rng.standard_normal((2, n))  # every robot its own wheels
    fused.radius[:] = one.radius
    fused._max_dw[:] = one._max_dw = one.config.max_wheel_accel_mm_s2 / one.radius
    names = ("omega", "enc", "path_mm", "_slip_travel", "q")

    def run(commands):
        for cmd in commands:
            for _ in range(k):
                one.step(cmd, dt)
            fused.advance(cmd, dt, k)

    run([rng.integers(-400, 401, (2, n)).astype(float) for _ in range(60)])
    for name in names:  # driving: the same arithmetic, rounding apart
        np.testing.assert_allclose(getattr(fused, name), getattr(one, name), rtol=1e-12, atol=1e-9)
    run([np.zeros((2, n))] * 200)  # brake and coast until the wheels snap to rest
    for name in names:  # ``step`` snaps |ω| < 1e-6 rad/s each sub-step, ``advance`` per call
        np.testing.assert_allclose(getattr(fused, name), getattr(one, name), rtol=0, atol=1e-6)
    assert fused.at_rest() and one.at_rest()
    assert fused.t == pytest.approx(one.t)


def test_edge_age_is_time_since_the_last_count_boundary():
    ph = make(3)
    ph.enc[:] = [[10.25, 3.5, 7.0], [2.75, 0.4, 1.0]]
    ph.omega[:] = [[2.0, -1.0, 0.0], [1.0, 0.0, -3.0]]
    rate = ph.omega * ph._cpr_2pi
    age = ph.edge_age(0.01)
    frac = ph.enc - np.floor(ph.enc)
    with np.errstate(divide="ignore", invalid="ignore"):
        expect = np.where(rate < 0, 1.0 - frac, frac) / np.abs(rate)
    np.testing.assert_allclose(age, np.minimum(expect, 0.01))
    assert age[1, 1] == 0.01  # a wheel at rest: the cap
    assert age[0, 2] != age[0, 2]  # at rest exactly on a boundary: 0/0 stays NaN, as before
