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
each count passed is missed or doubled with probability :math:`p` (±1, equally likely): per
wheel and step that passed :math:`m` counts, the number of glitches :math:`h \sim B(m, p)` and
the number of doubled counts among them :math:`B(h, 1/2)`, each by inversion of its CDF from
one uniform of the robot's glitch stream.

Slip
----
Ground travel is rim travel times :math:`1 - s`. Per wheel, :math:`s = \sigma_s z` with
:math:`z \sim N(0, 1)` redrawn every ``noise.slip_length_mm`` of wheel travel (so the slip
process does not depend on the time step) and

.. math::

    \sigma_s = \sigma_0 + k_a |a| + k_\omega |\dot\theta|

(``slip_sd``, ``slip_accel_gain`` per m/s² of wheel acceleration, ``slip_turn_gain`` per rad/s
of yaw rate): slip grows under acceleration and on turns.

Random streams
--------------
Every draw of robot :math:`i` comes from its own streams (:mod:`odocal.simswarm.streams`): the
slip draws :math:`z` and the glitch uniforms from per-robot blocks
(:class:`~odocal.simswarm.streams.DrawBlocks`) that :meth:`Physics.start_run` points at the
streams of the robot's run, so a robot's draws never depend on the other robots' motion. A run
starts with fresh slip draws and no slip travel; the encoders keep their phase (the robot's
own history). :meth:`Physics.spin_down` lets a robot's wheels run down to rest under zero
commands exactly as the fleet's steps would, so a robot lifted early and one left to stop
carry the same encoder phase into their next run.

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
from collections.abc import Sequence

import msgspec
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas import scenario as S
from odocal.simswarm.encoders import GLITCH_RESERVE, apply_glitches
from odocal.simswarm.streams import DrawBlocks

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Full-scale motor command of the Pololu 3pi+ library.
MOTOR_MAX = 400
#: Draws per robot and block of the slip and glitch streams, and how many slip draws must be
#: left after a step (a step takes at most 2 per robot; glitches: :data:`GLITCH_RESERVE`).
SLIP_BLOCK, SLIP_RESERVE, GLITCH_BLOCK = 64, 2, 256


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
        The encoder phases and first slip draws come from it, and each robot's slip and glitch
        streams are spawned from it until :meth:`start_run` gives the robot its run's.
    rows, of
        These are robots ``rows`` of a fleet of ``of`` (a shard): ``rng`` draws for all ``of``,
        these rows are kept, so each robot starts as in the whole fleet (default: all ``n``).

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
        rows: Sequence[int] | None = None,
        of: int | None = None,
    ) -> None:
        self.radius = np.array(radius_mm, dtype=float).reshape(2, -1)
        n = self.radius.shape[1]
        self.n = n
        if rows is None:
            rows, of = range(n), n
        elif len(rows) != n or of is None or not all(0 <= r < of for r in rows):
            raise ValueError(f"rows must be {n} indices below of={of}, got {rows!r}")
        rows = np.asarray(rows, dtype=np.intp)
        self.half_wheelbase = np.broadcast_to(np.asarray(half_wheelbase_mm, float), (n,)).copy()
        self.counts_per_rev = np.broadcast_to(np.asarray(counts_per_rev, float), (n,)).copy()
        gain = np.broadcast_to(np.asarray(motor_gain, float), (2, n))
        self.config = config
        # steady-state rad/s per command unit
        self._k_motor = gain * (config.top_speed_mm_s / MOTOR_MAX / config.nominal_radius_mm)
        self._max_dw = config.max_wheel_accel_mm_s2 / self.radius  # rad/s^2
        self._cpr_2pi = self.counts_per_rev / (2.0 * math.pi)
        self._inv_2l = 0.5 / self.half_wheelbase
        self.q = np.zeros((3, n))  # rows x, y, theta; q.T is the (n, 3) pose array (a view)
        self.x, self.y, self.theta = self.q[0], self.q[1], self.q[2]
        self._consts: dict[tuple[float, int], tuple] = {}
        self.omega = np.zeros((2, n))
        self.enc = rng.random((2, of))[:, rows]
        self._glitch = np.zeros((2, n), dtype=np.int64)
        self.path_mm = np.zeros((2, n))
        self._slip_z = rng.standard_normal((2, of))[:, rows]
        self._slip_travel = np.zeros((2, n))
        self.slip_draws = DrawBlocks(n, SLIP_BLOCK)
        self.glitch_draws = DrawBlocks(n, GLITCH_BLOCK, kind="uniform")
        streams = rng.spawn(2 * of)
        for i, r in enumerate(rows.tolist()):
            self.slip_draws.start(i, streams[2 * r])
            self.glitch_draws.start(i, streams[2 * r + 1])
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
        return _edge_age(self.enc, self.omega, self._cpr_2pi, max_age, np.empty_like(self.enc))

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

    def start_run(self, i: int, slip: np.random.Generator, glitch: np.random.Generator) -> None:
        """Robot ``i`` starts a run: its slip and glitch draws come from ``slip`` and
        ``glitch`` from now on, with a fresh slip draw per wheel and no slip travel."""
        self.slip_draws.start(i, slip)
        self.glitch_draws.start(i, glitch)
        self._slip_z[:, i] = self.slip_draws.take(i, 2)[:, 0]
        self._slip_travel[:, i] = 0.0

    def spin_down(self, i: int, dt: float, k: int, max_periods: int = 100_000) -> int:
        """Let robot ``i``'s wheels run down to rest under zero commands, one call of
        :meth:`advance` (``k`` sub-steps of ``dt``) at a time, the other robots untouched.

        The same arithmetic the fleet's steps apply to a robot whose commands are zero (each
        robot's update is its own), so the encoder phase it ends with does not depend on when
        the operator lifts it. Returns the number of periods it took.
        """
        zero = np.zeros((2, 1))
        for done in range(max_periods):
            if not self.omega[:, i].any():
                return done
            self._advance_cols(zero, dt, k, i, i + 1)
        raise RuntimeError(f"robot {i}'s wheels still turn after {max_periods} periods")

    # --- dynamics ----------------------------------------------------------------------------
    def step(self, command: NDArray[np.float64], dt: float) -> None:
        """Advance every robot by ``dt`` seconds under motor commands ``command`` ``(2, n)``."""
        self._step_cols(command, dt, 0, self.n)
        self.t += dt

    def _step_cols(self, command: NDArray[np.float64], dt: float, i0: int, i1: int) -> None:
        """:meth:`step` of robots ``i0 .. i1 - 1`` (``command`` holds their columns only)."""
        cfg, c = self.config, slice(i0, i1)
        omega, enc, radius, q = self.omega[:, c], self.enc[:, c], self.radius[:, c], self.q[:, c]
        target = self._k_motor[:, c] * command
        dw = (target - omega) * (1.0 - math.exp(-dt / cfg.motor_time_constant_s))
        lim = self._max_dw[:, c] * dt
        np.clip(dw, -lim, lim, out=dw)
        dphi = (omega + 0.5 * dw) * dt
        omega += dw
        # a robot coasting to rest (both commands 0): what is below 1e-6 rad/s snaps to 0
        omega[(np.abs(omega) < 1e-6) & ~command.any(axis=0)] = 0.0
        if cfg.encoder_glitch_rate > 0:
            before = np.floor(enc)
            enc += dphi * self._cpr_2pi[c]
            passed = np.abs(np.floor(enc) - before).astype(np.int64)
            g, rate = self.glitch_draws, cfg.encoder_glitch_rate
            if apply_glitches(passed, g.values, g.cursor, rate, self._glitch, i0):
                g.refill_low(GLITCH_RESERVE)
        else:
            enc += dphi * self._cpr_2pi[c]
        rim = radius * dphi
        # slip: sigma grows with wheel acceleration (m/s^2) and yaw rate (rad/s)
        sigma = cfg.slip_sd + (cfg.slip_accel_gain * 1e-3 / dt) * np.abs(dw * radius)
        if cfg.slip_turn_gain:
            yaw = np.abs(rim[1] - rim[0]) * (self._inv_2l[c] / dt)
            sigma += cfg.slip_turn_gain * yaw
        d = rim * (1.0 - sigma * self._slip_z[:, c])
        self.path_mm[:, c] += d
        self._slip_travel[:, c] += np.abs(d)
        z = self.slip_draws
        if _renew_slip(self._slip_travel, self._slip_z, cfg.slip_length_mm, z.values, z.cursor,
                       i0, i1):  # fmt: skip
            z.refill_low(SLIP_RESERVE)
        # exact arc update of the true pose
        dl, dr = d[0], d[1]
        s = 0.5 * (dl + dr)
        dth = (dr - dl) * self._inv_2l[c]
        u2 = 0.25 * dth * dth
        chord = s * (1.0 - u2 * (1.0 / 6.0 - u2 * (1.0 / 120.0)))
        thm = q[2] + 0.5 * dth
        q[0] += chord * np.cos(thm)
        q[1] += chord * np.sin(thm)
        q[2] += dth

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
                (cfg.slip_turn_gain / dt) * self._inv_2l,  # per mm of rim difference (0: none)
            )
            self._consts[(dt, k)] = got
        return got

    def advance(self, command: NDArray[np.float64], dt: float, k: int) -> None:
        """``k`` steps of ``dt`` under one held command: :meth:`step` ``k`` times, fused.

        The same equations as :meth:`step` for each sub-step (the motor recursion, the
        mid-point wheel angle, one exact arc per sub-step), compiled into one loop over the
        robots (:func:`_advance_substeps`); the slip draw is renewed once per call (it changes
        every ``slip_length_mm`` of travel, ≫ the few mm of one call).
        """
        self._advance_cols(command, dt, k, 0, self.n)
        self.t += k * dt

    def _advance_cols(self, command: NDArray[np.float64], dt: float, k: int, i0: int, i1: int):
        """:meth:`advance` of robots ``i0 .. i1 - 1`` (``command`` holds their columns only)."""
        if k == 1 or self.config.encoder_glitch_rate > 0:
            for _ in range(k):
                self._step_cols(command, dt, i0, i1)
            return
        cfg, z = self.config, self.slip_draws
        decay, lo, hi, acc_k, yaw_k = self._period_consts(dt, k)
        low = _advance_substeps(
            self.omega, self.enc, self.path_mm, self._slip_travel, self._slip_z, self.q,
            command, self._k_motor, self.radius, self._cpr_2pi, self._inv_2l,
            decay, lo, hi, acc_k, cfg.slip_sd, yaw_k, k, dt, cfg.slip_length_mm,
            z.values, z.cursor, i0, i1,
        )  # fmt: skip
        if low:
            z.refill_low(SLIP_RESERVE)


# --- compiled inner loops ---------------------------------------------------------------------
# One pass over the robots in machine code (numba) instead of a few dozen numpy calls on small
# arrays: at fleet sizes of 10-1,000 the per-call overhead, not the arithmetic, was the cost.
@numba.njit(cache=True, error_model="numpy")
def _advance_substeps(
    omega, enc, path_mm, slip_travel, slip_z, q, command, k_motor, radius, cpr_2pi, inv_2l,
    decay, lo, hi, acc_k, slip_sd, yaw_k, k, dt, slip_length_mm, z_values, z_cursor, i0, i1,
):  # fmt: skip
    r"""The loop of :meth:`Physics.advance`: ``k`` sub-steps of robots ``i0 .. i1 - 1``, in
    place (``command`` holds their columns only).

    Per robot and sub-step :math:`j`, for each wheel: :math:`\omega_{j+1} = \omega_j +
    \operatorname{clip}((k_m u - \omega_j)(1 - e^{-\Delta t/\tau}), lo, hi)`, the mid-point
    angle :math:`\Delta\varphi_j = (\omega_j + \omega_{j+1})\Delta t/2`, rim travel
    :math:`r_j = R\,\Delta\varphi_j`, slip :math:`\sigma_j = \sigma_0 + k_a|\omega_{j+1} -
    \omega_j| + k_\omega|r_{r,j} - r_{l,j}|`, ground travel :math:`d_j = r_j - \sigma_j z r_j`;
    then one exact arc of :math:`(d_{l,j}, d_{r,j})` from the pose (sinc by its Taylor series).
    Encoder, path and slip-travel increments are summed over the sub-steps, then added. A robot
    with both commands 0 snaps speeds below 1e-6 rad/s to 0 (coasting to rest). A wheel past
    ``slip_length_mm`` since its last slip draw takes the robot's next one
    (:func:`_renew_slip`). Returns how many robots have fewer than :data:`SLIP_RESERVE` draws
    left in their block (the caller refills them).
    """
    half_dt = 0.5 * dt
    low = 0
    for i in range(i0, i1):
        ci = i - i0
        coasting = command[0, ci] == 0.0 and command[1, ci] == 0.0
        wl, wr = omega[0, i], omega[1, i]
        tl, tr = k_motor[0, i] * command[0, ci], k_motor[1, i] * command[1, ci]
        phi_l = phi_r = d_l = d_r = a_l = a_r = 0.0
        theta, cum, sx, sy = q[2, i], 0.0, 0.0, 0.0
        for _ in range(k):
            wl1 = wl + min(max((tl - wl) * decay, lo[0, i]), hi[0, i])
            wr1 = wr + min(max((tr - wr) * decay, lo[1, i]), hi[1, i])
            pl = (wl1 + wl) * half_dt
            pr = (wr1 + wr) * half_dt
            phi_l += pl
            phi_r += pr
            rl = pl * radius[0, i]
            rr = pr * radius[1, i]
            yaw = abs(rr - rl) * yaw_k[i]
            dl = rl - (abs(wl1 - wl) * acc_k[0, i] + slip_sd + yaw) * slip_z[0, i] * rl
            dr = rr - (abs(wr1 - wr) * acc_k[1, i] + slip_sd + yaw) * slip_z[1, i] * rr
            d_l += dl
            d_r += dr
            a_l += abs(dl)
            a_r += abs(dr)
            s = (dl + dr) * 0.5
            dth = (dr - dl) * inv_2l[i]
            u2 = dth * dth * 0.25
            chord = s * (1.0 - u2 * (1.0 / 6.0 - u2 * (1.0 / 120.0)))
            cum += dth
            thm = cum - 0.5 * dth + theta
            sx += chord * math.cos(thm)
            sy += chord * math.sin(thm)
            wl, wr = wl1, wr1
        if coasting:
            wl = 0.0 if abs(wl) < 1e-6 else wl
            wr = 0.0 if abs(wr) < 1e-6 else wr
        omega[0, i], omega[1, i] = wl, wr
        enc[0, i] += phi_l * cpr_2pi[i]
        enc[1, i] += phi_r * cpr_2pi[i]
        path_mm[0, i] += d_l
        path_mm[1, i] += d_r
        slip_travel[0, i] += a_l
        slip_travel[1, i] += a_r
        low += _renew_one(i, slip_travel, slip_z, slip_length_mm, z_values, z_cursor)
        q[0, i] += sx
        q[1, i] += sy
        q[2, i] = theta + cum
    return low


@numba.njit(cache=True, inline="always")
def _renew_one(i, slip_travel, slip_z, slip_length_mm, z_values, z_cursor):
    """Robot ``i``: each wheel (left first) past ``slip_length_mm`` of travel since its last
    slip draw takes the next draw of the robot's block. Returns 1 if fewer than
    :data:`SLIP_RESERVE` draws are left."""
    for w in range(2):
        if slip_travel[w, i] > slip_length_mm:
            slip_z[w, i] = z_values[i, z_cursor[i], 0]
            z_cursor[i] += 1
            slip_travel[w, i] -= slip_length_mm
    return 1 if z_cursor[i] > z_values.shape[1] - SLIP_RESERVE else 0


@numba.njit(cache=True)
def _renew_slip(slip_travel, slip_z, slip_length_mm, z_values, z_cursor, i0, i1):
    """:func:`_renew_one` for robots ``i0 .. i1 - 1``; returns how many are low on draws."""
    low = 0
    for i in range(i0, i1):
        low += _renew_one(i, slip_travel, slip_z, slip_length_mm, z_values, z_cursor)
    return low


@numba.njit(cache=True, error_model="numpy")
def _edge_age(enc, omega, cpr_2pi, max_age, out):
    """:meth:`Physics.edge_age` into ``out`` (a wheel at rest: ``max_age``; 0/0 stays NaN)."""
    for wheel in range(2):
        for i in range(enc.shape[1]):
            e = enc[wheel, i]
            frac = e - math.floor(e)
            rate = omega[wheel, i] * cpr_2pi[i]
            if rate < 0:
                frac = 1.0 - frac
            age = frac / abs(rate)
            out[wheel, i] = max_age if age > max_age else age
    return out


def physics_from_truths(
    truths: list[S.RobotTruth],
    config: PhysicsConfig,
    rng: np.random.Generator,
    rows: Sequence[int] | None = None,
    of: int | None = None,
) -> Physics:
    """A :class:`Physics` for a scenario's robots (:func:`odocal.schemas.scenario.robot_truths`);
    ``rows``/``of``: these are the robots at ``rows`` of a scenario of ``of`` (a shard)."""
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
        rows,
        of,
    )
