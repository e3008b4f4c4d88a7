r"""Rigid-body physics of a fleet of simulated 3pi+ robots, vectorised over robots.

Every array has the robots on its last axis; wheel quantities have shape ``(2, n)`` with row 0
the left wheel and row 1 the right one, so each row is contiguous.

Motors
------
The firmware's integer motor command :math:`u \in [-400, 400]` (the Pololu library's range)
sets a steady-state wheel angular speed :math:`\omega_\infty = k\,g\,u` with the edition's
nominal gain :math:`k = v_{top} / (400\,R_{nom})` (Standard: 1500 mm/s at 400 on 16 mm wheels)
and a per-robot, per-motor gain :math:`g \approx 1` (scenario ``noise.motor_gain_sd``). The
wheel follows it to first order with time constant :math:`\tau`
(``motion.motor_time_constant_s``), its angular acceleration clipped to
:math:`a_{max}/R` (:attr:`PhysicsConfig.max_wheel_accel_mm_s2`, a grip/torque limit):

.. math::

    \Delta\omega = \operatorname{clip}\bigl((\omega_\infty - \omega)(1 - e^{-\Delta t/\tau}),
    \pm a_{max}\Delta t / R\bigr), \qquad
    \Delta\varphi = (\omega + \tfrac12\Delta\omega)\,\Delta t .

Encoders
--------
A wheel turning :math:`\Delta\varphi` advances its encoder by :math:`C\,\Delta\varphi / 2\pi`
counts with the **true, fractional** counts per revolution :math:`C` (Standard 358.331). The
fractional position is accumulated in float64 and the integer count the firmware sees is its
floor, so a wheel revolution yields 358 or 359 counts, 358.331 on average. Each encoder starts
at a random phase in :math:`[0, 1)` count. With ``noise.encoder_glitch_rate`` :math:`p > 0`
each count passed is missed or doubled with probability :math:`p` (±1, equally likely).

Slip
----
Ground travel is rim travel times :math:`1 - s`. Per wheel, :math:`s = \sigma_s z` with
:math:`z \sim N(0, 1)` redrawn every ``noise.slip_length_mm`` of wheel travel (so the slip
process does not depend on the time step) and

.. math::

    \sigma_s = \sigma_0 + k_a |a| + k_\omega |\dot\theta|

(``slip_sd``, ``slip_accel_gain`` per m/s² of wheel acceleration, ``slip_turn_gain`` per rad/s
of yaw rate): slip grows under acceleration and on turns.

True pose
---------
Per step the body moves by the exact constant-curvature arc of the two ground travels
(:func:`odocal.schemas.kinematics.arc_update`, inlined): with :math:`s = (d_l + d_r)/2`,
:math:`\Delta\theta = (d_r - d_l)/(2L)`, the chord :math:`s\,\mathrm{sinc}(\Delta\theta/2)`
along :math:`\theta + \Delta\theta/2`. The sinc is evaluated by its Taylor series
:math:`1 - u^2/6 + u^4/120`, whose error :math:`u^6/5040` is below float64 resolution for the
:math:`|u| < 0.1` rad a step can reach.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas import scenario as S

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Full-scale motor command of the Pololu 3pi+ library.
MOTOR_MAX = 400


class PhysicsConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Constants of the physical model (defaults: Standard edition, scenario defaults).

    Attributes
    ----------
    motor_time_constant_s
        First-order wheel response time constant :math:`\\tau`, s.
    top_speed_mm_s
        Wheel rim speed at full command (400) on a wheel of ``nominal_radius_mm``.
    nominal_radius_mm
        Radius the top speed refers to (the gear motor's speed is an angular speed).
    max_wheel_accel_mm_s2
        Grip/torque limit on the rim acceleration, mm/s² (an estimate: 0.3 g).
    slip_sd, slip_length_mm, slip_accel_gain, slip_turn_gain, encoder_glitch_rate
        See the module docstring and :class:`odocal.schemas.scenario.Noise`.
    """

    motor_time_constant_s: float = 0.05
    top_speed_mm_s: float = 1500.0
    nominal_radius_mm: float = 16.0
    max_wheel_accel_mm_s2: float = 3000.0
    slip_sd: float = 0.002
    slip_length_mm: float = 50.0
    slip_accel_gain: float = 0.005
    slip_turn_gain: float = 0.001
    encoder_glitch_rate: float = 0.0

    @classmethod
    def from_scenario(cls, scenario: S.Scenario) -> PhysicsConfig:
        """The configuration a scenario file describes."""
        n = scenario.noise
        return cls(
            motor_time_constant_s=scenario.motion.motor_time_constant_s,
            top_speed_mm_s=S.EDITION_TOP_SPEED_MM_S[scenario.edition],
            nominal_radius_mm=scenario.nominal.wheel_radius_mm,
            slip_sd=n.slip_sd,
            slip_length_mm=n.slip_length_mm,
            slip_accel_gain=n.slip_accel_gain,
            slip_turn_gain=n.slip_turn_gain,
            encoder_glitch_rate=n.encoder_glitch_rate,
        )


class Physics:
    """True state of ``n`` robots, advanced together by :meth:`step`.

    Parameters
    ----------
    radius_mm
        True wheel radii, shape ``(2, n)`` (left row, right row).
    half_wheelbase_mm
        True half-wheelbases :math:`L`, shape ``(n,)``.
    counts_per_rev
        True encoder counts per wheel revolution, shape ``(n,)`` (fractional).
    motor_gain
        Per-motor gain factors :math:`g`, shape ``(2, n)``.
    config
        Model constants.
    rng
        Source of every random draw (encoder phases, slip, glitches).

    Attributes
    ----------
    x, y, theta
        True pose in the world (track) frame, mm and rad (unwrapped), shape ``(n,)``.
    omega
        Wheel angular speeds, rad/s, shape ``(2, n)``.
    enc
        Fractional encoder positions, counts, shape ``(2, n)``; :meth:`counts` floors them.
    path_mm
        Cumulative signed ground travel of each wheel, mm, shape ``(2, n)``.
    """

    def __init__(
        self,
        radius_mm: ArrayLike,
        half_wheelbase_mm: ArrayLike,
        counts_per_rev: ArrayLike,
        motor_gain: ArrayLike,
        config: PhysicsConfig,
        rng: np.random.Generator,
    ) -> None:
        self.radius = np.array(radius_mm, dtype=float).reshape(2, -1)
        n = self.radius.shape[1]
        self.n = n
        self.half_wheelbase = np.broadcast_to(np.asarray(half_wheelbase_mm, float), (n,)).copy()
        self.counts_per_rev = np.broadcast_to(np.asarray(counts_per_rev, float), (n,)).copy()
        gain = np.broadcast_to(np.asarray(motor_gain, float), (2, n))
        self.config = config
        self.rng = rng
        # steady-state rad/s per command unit
        self._k_motor = gain * (config.top_speed_mm_s / MOTOR_MAX / config.nominal_radius_mm)
        self._max_dw = config.max_wheel_accel_mm_s2 / self.radius  # rad/s^2
        self._cpr_2pi = self.counts_per_rev / (2.0 * math.pi)
        self._inv_2l = 0.5 / self.half_wheelbase
        self.q = np.zeros((3, n))  # rows x, y, theta; q.T is the (n, 3) pose array (a view)
        self.x, self.y, self.theta = self.q[0], self.q[1], self.q[2]
        self._consts: dict[tuple[float, int], tuple] = {}
        self.omega = np.zeros((2, n))
        self.enc = rng.random((2, n))
        self._glitch = np.zeros((2, n), dtype=np.int64)
        self.path_mm = np.zeros((2, n))
        self._slip_z = rng.standard_normal((2, n))
        self._slip_travel = np.zeros((2, n))
        self.t = 0.0

    # --- state access ------------------------------------------------------------------------
    def counts(self) -> IntArray:
        """Integer encoder counts the hardware shows, shape ``(2, n)``."""
        c = np.floor(self.enc).astype(np.int64)
        if self.config.encoder_glitch_rate > 0:
            c += self._glitch
        return c

    def edge_age(self, max_age: float) -> FloatArray:
        r"""Time since each encoder's most recent count edge, s, shape ``(2, n)``, at most
        ``max_age``.

        What the firmware's encoder interrupt timestamps (``micros()``) give it. Computed from
        the fractional encoder position past the last boundary and the current count rate:
        :math:`(e - \lfloor e \rfloor) / \dot e` forwards, :math:`(\lceil e \rceil - e) /
        (-\dot e)` backwards (the rate changes little within one count: τ ≫ count period).
        """
        frac = self.enc - np.floor(self.enc)
        rate = self.omega * self._cpr_2pi
        back = rate < 0
        frac[back] = 1.0 - frac[back]
        with np.errstate(divide="ignore", over="ignore"):  # a wheel at (near) rest: age ∞
            age = frac / np.abs(rate)
        return np.minimum(age, max_age, out=age)

    def at_rest(self) -> bool:
        """True when no wheel turns (then :meth:`step` under zero commands changes nothing)."""
        return not self.omega.any()

    def pose(self) -> FloatArray:
        """True poses, shape ``(n, 3)`` (x mm, y mm, θ rad unwrapped), a copy."""
        return self.q.T.copy()

    def place(self, i: int | ArrayLike, x: ArrayLike, y: ArrayLike, theta: ArrayLike) -> None:
        """Put robot(s) ``i`` down at a pose, wheels at rest (encoders keep their counts)."""
        self.x[i] = x
        self.y[i] = y
        self.theta[i] = theta
        self.omega[:, i] = 0.0

    # --- dynamics ----------------------------------------------------------------------------
    def step(self, command: NDArray[np.float64], dt: float) -> None:
        """Advance every robot by ``dt`` seconds under motor commands ``command`` ``(2, n)``."""
        cfg = self.config
        omega = self.omega
        target = self._k_motor * command
        dw = (target - omega) * (1.0 - math.exp(-dt / cfg.motor_time_constant_s))
        lim = self._max_dw * dt
        np.clip(dw, -lim, lim, out=dw)
        dphi = (omega + 0.5 * dw) * dt
        omega += dw
        if not command.any():  # coasting to rest: snap what is below 1e-6 rad/s to 0
            omega[np.abs(omega) < 1e-6] = 0.0
        if cfg.encoder_glitch_rate > 0:
            before = np.floor(self.enc)
            self.enc += dphi * self._cpr_2pi
            self._glitches(np.abs(np.floor(self.enc) - before).astype(np.int64))
        else:
            self.enc += dphi * self._cpr_2pi
        rim = self.radius * dphi
        # slip: sigma grows with wheel acceleration (m/s^2) and yaw rate (rad/s)
        sigma = cfg.slip_sd + (cfg.slip_accel_gain * 1e-3 / dt) * np.abs(dw * self.radius)
        if cfg.slip_turn_gain:
            yaw = np.abs(rim[1] - rim[0]) * (self._inv_2l / dt)
            sigma += cfg.slip_turn_gain * yaw
        d = rim * (1.0 - sigma * self._slip_z)
        self.path_mm += d
        self._slip_travel += np.abs(d)
        redraw = self._slip_travel > cfg.slip_length_mm
        if redraw.any():
            self._slip_z[redraw] = self.rng.standard_normal(int(redraw.sum()))
            self._slip_travel[redraw] -= cfg.slip_length_mm
        # exact arc update of the true pose
        dl, dr = d[0], d[1]
        s = 0.5 * (dl + dr)
        dth = (dr - dl) * self._inv_2l
        u2 = 0.25 * dth * dth
        chord = s * (1.0 - u2 * (1.0 / 6.0 - u2 * (1.0 / 120.0)))
        thm = self.theta + 0.5 * dth
        self.x += chord * np.cos(thm)
        self.y += chord * np.sin(thm)
        self.theta += dth
        self.t += dt

    def _period_consts(self, dt: float, k: int) -> tuple:
        got = self._consts.get((dt, k))
        if got is None:
            cfg = self.config
            lim = self._max_dw * dt
            got = (
                1.0 - math.exp(-dt / cfg.motor_time_constant_s),
                -lim,
                lim,
                (cfg.slip_accel_gain * 1e-3 / dt) * self.radius,  # per rad/s of dω
                (cfg.slip_turn_gain / dt) * self._inv_2l,  # per mm of rim difference
            )
            self._consts[(dt, k)] = got
        return got

    def advance(self, command: NDArray[np.float64], dt: float, k: int) -> None:
        """``k`` steps of ``dt`` under one held command: :meth:`step` ``k`` times, batched.

        The same equations as :meth:`step` for each sub-step (the motor recursion, the
        mid-point wheel angle, one exact arc per sub-step), evaluated on ``(k, 2, n)`` arrays so
        the cost is that of about one step; the slip draw is renewed once per call (it changes
        every ``slip_length_mm`` of travel, ≫ the few mm of one call).
        """
        if k == 1 or self.config.encoder_glitch_rate > 0:
            for _ in range(k):
                self.step(command, dt)
            return
        cfg = self.config
        decay, lo, hi, acc_k, yaw_k = self._period_consts(dt, k)
        target = self._k_motor * command
        w = np.empty((k + 1, 2, self.n))
        w[0] = self.omega
        for j in range(k):
            dw = target - w[j]
            dw *= decay
            np.maximum(dw, lo, out=dw)
            np.minimum(dw, hi, out=dw)
            np.add(w[j], dw, out=w[j + 1])
        self.omega[...] = w[k]
        if not command.any():  # coasting to rest: snap what is below 1e-6 rad/s to 0
            self.omega[np.abs(self.omega) < 1e-6] = 0.0
        dphi = w[1:] + w[:-1]
        dphi *= 0.5 * dt  # (k, 2, n) mid-point wheel angles
        sigma = np.abs(w[1:] - w[:-1])
        sigma *= acc_k
        sigma += cfg.slip_sd
        self.enc += dphi.sum(axis=0) * self._cpr_2pi
        rim = dphi
        rim *= self.radius
        if cfg.slip_turn_gain:
            yaw = np.abs(rim[:, 1] - rim[:, 0])
            yaw *= yaw_k
            sigma += yaw[:, None, :]
        sigma *= self._slip_z
        sigma *= rim
        d = rim - sigma  # ground travel per sub-step
        self.path_mm += d.sum(axis=0)
        self._slip_travel += np.abs(d).sum(axis=0)
        redraw = self._slip_travel > cfg.slip_length_mm
        if redraw.any():
            self._slip_z[redraw] = self.rng.standard_normal(int(redraw.sum()))
            self._slip_travel[redraw] -= cfg.slip_length_mm
        dl, dr = d[:, 0], d[:, 1]
        s = dl + dr
        s *= 0.5
        dth = dr - dl
        dth *= self._inv_2l
        u2 = dth * dth
        u2 *= 0.25
        chord = s * (1.0 - u2 * (1.0 / 6.0 - u2 * (1.0 / 120.0)))
        cum = np.cumsum(dth, axis=0)
        thm = cum - 0.5 * dth
        thm += self.theta
        self.x += (chord * np.cos(thm)).sum(axis=0)
        self.y += (chord * np.sin(thm)).sum(axis=0)
        self.theta += cum[-1]
        self.t += k * dt

    def _glitches(self, passed: IntArray) -> None:
        """Add ±1 count errors, each count passed glitching with the configured probability."""
        if not passed.any():
            return
        hits = self.rng.binomial(passed, self.config.encoder_glitch_rate)
        if hits.any():
            idx = np.nonzero(hits)
            signs = self.rng.integers(0, 2, size=(int(hits[idx].sum()),)) * 2 - 1
            # distribute signs over the hit wheels (one sign per glitch)
            per = np.repeat(np.arange(len(idx[0])), hits[idx])
            np.add.at(self._glitch, (idx[0][per], idx[1][per]), signs)


def physics_from_truths(
    truths: list[S.RobotTruth], config: PhysicsConfig, rng: np.random.Generator
) -> Physics:
    """A :class:`Physics` for a scenario's robots (:func:`odocal.schemas.scenario.robot_truths`)."""
    radius = np.array(
        [[t.wheel_radius_left_mm for t in truths], [t.wheel_radius_right_mm for t in truths]]
    )
    gain = np.array([[t.motor_gain_left for t in truths], [t.motor_gain_right for t in truths]])
    return Physics(
        radius,
        [t.half_wheelbase_mm for t in truths],
        [t.counts_per_rev for t in truths],
        gain,
        config,
        rng,
    )
