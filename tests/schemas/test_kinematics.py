"""Kinematics: the exact arc update equals the closed form; Euler converges to it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from odocal.schemas import kinematics

speeds = st.floats(-300, 300, allow_nan=False)


@given(speeds, speeds, st.floats(30, 60), st.floats(-np.pi, np.pi), st.integers(1, 200))
@settings(max_examples=200, deadline=None)
def test_arc_update_equals_closed_form_for_constant_wheel_speeds(vl, vr, L, th0, n):
    start = np.array([10.0, -5.0, th0])
    dt = 2.0 / n
    d_l, d_r = np.full(n, vl * dt), np.full(n, vr * dt)
    poses = kinematics.integrate_arcs(start, d_l, d_r, L)
    t = dt * np.arange(1, n + 1)
    exact = kinematics.constant_speed_pose(start, vl, vr, L, t)
    np.testing.assert_allclose(poses, exact, atol=1e-7, rtol=1e-9)
    # the one-step update agrees with the chained one
    one = start
    for k in range(min(n, 5)):
        one = kinematics.arc_update(one, d_l[k], d_r[k], L)
    np.testing.assert_allclose(one, poses[min(n, 5) - 1], atol=1e-9)


def test_euler_converges_to_the_arc_at_first_order():
    start, L, T = np.zeros(3), 42.7, 3.0
    vl, vr = 60.0, 80.0
    exact = kinematics.constant_speed_pose(start, vl, vr, L, T)
    errors = []
    for n in (10, 100, 1000):
        p = start
        for _ in range(n):
            p = kinematics.euler_update(p, vl * T / n, vr * T / n, L)
        errors.append(np.hypot(*(p[:2] - exact[:2])))
    assert errors[0] > errors[1] > errors[2]
    assert errors[0] / errors[1] == pytest.approx(10, rel=0.15)  # O(step)
    assert errors[2] < 1e-3 * 0.5 * (vl + vr) * T  # < 0.1 % of the path at 3 ms steps


def test_sign_convention_ccw_positive():
    # right wheel faster -> turn left (counter-clockwise), y grows
    p = kinematics.integrate_arcs(np.zeros(3), np.full(100, 1.0), np.full(100, 1.2), 42.7)[-1]
    assert p[2] > 0 and p[1] > 0
    # on-the-spot turn: no translation
    q = kinematics.arc_update(np.zeros(3), -10.0, 10.0, 40.0)
    np.testing.assert_allclose(q, [0.0, 0.0, 20.0 / 80.0])


def test_odometry_from_counts_and_wheel_travel():
    C = 358.331
    counts = np.arange(0, 3584, 10)  # ~10 revolutions straight
    poses = kinematics.odometry_from_counts(np.zeros(3), counts, counts, 16.0, 16.0, 42.7, C)
    assert poses.shape == (counts.size, 3)
    assert poses[-1, 0] == pytest.approx(2 * np.pi * 16.0 * counts[-1] / C)
    np.testing.assert_allclose(poses[:, 1:], 0.0, atol=1e-9)


def test_vectorised_over_robots():
    d = np.ones((4, 50))
    L = np.array([40.0, 42.0, 44.0, 46.0])
    out = kinematics.integrate_arcs(np.zeros((4, 3)), d, 1.1 * d, L)
    assert out.shape == (4, 50, 3)
    for i in range(4):
        np.testing.assert_allclose(
            out[i], kinematics.integrate_arcs(np.zeros(3), d[i], 1.1 * d[i], L[i])
        )


def test_wrap_angle():
    np.testing.assert_allclose(
        kinematics.wrap_angle([0, np.pi, -np.pi, 3 * np.pi, 7.0]),
        [0, np.pi, np.pi, np.pi, 7.0 - 2 * np.pi],
    )
