r"""The 3pi+ firmware's behaviour, as the real firmware implements it, for ``n`` robots at once.

Everything a robot does is driven by serial messages (:mod:`odocal.schemas.serial_protocol`)
and observable only as serial messages; the simulator feeds it encoder counts and calibrated
line-sensor readings and takes motor commands, exactly the real firmware's I/O.

Control loop (every ``motion.control_period_ms``, default 10 ms), vectorised over robots
--------------------------------------------------------------------------------------------
1. **Odometry** from the encoder increments with the parameters **in force** (those stored in
   EEPROM): :math:`d_i = 2\pi R_i\,\Delta e_i / C`, exact arc update
   (:mod:`odocal.schemas.kinematics`). Never from the truth.
2. **Wheel speeds** from encoder edge **timestamps** (the encoder interrupt records
   ``micros()`` of each count): :math:`\hat v = k\,(c - c_e)/(t - t_e)` between the last edge
   of this period :math:`(c, t)` and the last edge of an earlier one :math:`(c_e, t_e)`, with
   :math:`k = 2\pi R/C`; without a new edge the estimate is bounded by
   :math:`k/(t_{now} - t_e)`. Count differences per period would quantise the speed to
   28 mm/s at 10 ms (one count is 0.28 mm), useless at the 40–70 mm/s the procedures use.
   A light low-pass (:attr:`FirmwareConfig.speed_filter`) follows.
3. **Line position** (mm, left positive) = weighted centroid of the five readings above a
   floor, inner sensors DN2..DN4 (:func:`odocal.simswarm.detection.line_offset_mm`); **ticks** =
   rising edges of DN1 and DN5 through ``threshold``, re-armed below ``threshold −
   hysteresis`` (:class:`odocal.simswarm.detection.EdgeDetector`, the seed's Fig. 2).
4. **Steering** ``u`` (mm/s, :math:`v_l = v - u`, :math:`v_r = v + u`): line PID on the line
   position; or heading hold :math:`u = L(k_\theta e_\theta - k_y e_y)` along an odometry leg;
   or an on-the-spot turn profile :math:`\omega = \operatorname{sign}(e)\min(\omega_{max},
   \sqrt{2\alpha|e|})` with :math:`\omega_{max} = v_{turn}/L`, :math:`\alpha = a/L`.
5. **Forward speed** ramps toward its target at ``accel_limit_mm_s2``: the commanded speed
   (cruise), :math:`\min(v, \sqrt{2a\,r})` with :math:`r` the distance left on a leg, or 0.
6. **Wheel-speed PID** with feed-forward :math:`u_{ff} = 400\,v/v_{top}` gives the integer motor
   commands (−400..400); a wheel whose set-point is 0 gets command 0 (brake), integrator
   cleared, and a command never opposes its set-point's sign (at a few mm/s the edge-timed
   speed lags by a count period, and an active reverse would back the wheel up).

Procedures (``Run.procedure``: circuit, linear, umbmark, umbmark_target) are described in
:mod:`odocal.simswarm.procedures`, the transitions (``turn_around``, and ``move`` from a
``Move``) in :mod:`odocal.simswarm.transitions`. Runs abort with ``Result(status=aborted)``
then ``Event(run_abort, reason)``: ``Stop``, the line lost for
:attr:`FirmwareConfig.line_lost_ms`, or a timeout (three times the expected duration plus
10 s); ``umbmark_target`` also with ``target_not_found``, ``turn_around`` with
``line_end_not_found``. ``Run`` with ``laps != 1`` for circuit or linear, ``umbmark_target``
with a side below :data:`~odocal.schemas.serial_protocol.TARGET_MIN_SIDE_MM`, or procedure 5
(a move comes as a ``Move``) is rejected (bad argument); any message while busy that needs an
idle robot (``Run``, ``Move``, ``ParamsSet``) is answered with ``Reject(busy)`` /
``Error(bad_state)``.

Cost: every step is one compiled loop over the robots (:mod:`odocal.simswarm.control_loop`);
blocks for modes no robot is in are skipped (counted with ``np.bincount``), per-robot Python
runs only for the few robots with an event this period.
"""

from __future__ import annotations

__all__ = [
    "FIRMWARE_VERSION",
    "Firmware",
    "FirmwareConfig",
    "FirmwareHooks",
    "geometry_from_scenario",
]

import msgspec
import numpy as np
from numpy.typing import NDArray

from odocal.schemas import params as P
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import sensors as SN
from odocal.simswarm.control_loop import (
    EV_CROSS0,
    EV_CROSS_ALL,
    EV_LEG_DONE,
    EV_LINE_LOST,
    EV_SETTLED,
    EV_TELEMETRY,
    EV_TICK_LEFT,
    EV_TICK_RIGHT,
    EV_TRAVEL,
    EV_TURN_DONE,
    control_period,
)
from odocal.simswarm.eeprom import Eeprom
from odocal.simswarm.firmware_host import FIRMWARE_VERSION, HostLink
from odocal.simswarm.physics import MOTOR_MAX
from odocal.simswarm.procedures import (
    CHECK_LEG,
    CHECK_SETTLE,
    CHECK_TURN,
    NEVER,
    RUNNING,
    STEER_HEADING,
    STEER_LINE,
    STEER_TURN,
    V_LEG,
    Procedures,
    RunContext,
    RunRequest,
)
from odocal.simswarm.transitions import Transitions

FloatArray = NDArray[np.float64]


class FirmwareConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Firmware constants (scenario ``[motion]``/``[sensors]`` plus the firmware's own).

    Attributes
    ----------
    control_period_ms
        Control loop period.
    turn_speed_mm_s, accel_limit_mm_s2
        Wheel speed of on-the-spot turns; acceleration limit of the set-points.
    line_pid, wheel_pid
        ``(kp, ki, kd)``; see :class:`odocal.schemas.scenario.Motion`.
    top_speed_mm_s
        Edition's nominal wheel speed at command 400 (feed-forward).
    geometry
        Sensor positions (the line centroid uses the inner sensors' lateral positions).
    threshold, hysteresis
        Tick rising-edge level and re-arm band (re-arm at ``threshold - hysteresis``).
    line_floor, line_seen
        :func:`odocal.simswarm.detection.line_offset_mm`: readings below ``line_floor`` weigh
        nothing; the line is seen when an inner sensor reads above ``line_seen``.
    speed_filter
        Wheel speed low-pass coefficient per control period.
    heading_kp, cross_track_k
        Heading hold gains: 1/s and rad/s per mm.
    turn_tolerance_rad, leg_tolerance_mm
        Completion tolerances of turns and legs.
    turn_coast_s
        A turn ends early by the yaw rate times this (what the robot turns while braking).
    settle_speed_mm_s, settle_steps
        A robot is at rest when both wheel speeds stay below this for this many periods.
    crossing_window_mm
        Travel over which rising edges belong to one tick crossing.
    line_lost_ms
        Abort a line-following run after this long without the line.
    """

    control_period_ms: int = 10
    turn_speed_mm_s: float = 40.0
    accel_limit_mm_s2: float = 200.0
    line_pid: tuple[float, float, float] = (4.0, 0.5, 0.05)
    wheel_pid: tuple[float, float, float] = (0.8, 8.0, 0.0)
    top_speed_mm_s: float = 1500.0
    geometry: SN.SensorGeometry = SN.SensorGeometry()
    threshold: float = 500.0
    hysteresis: float = 100.0
    line_floor: float = 50.0
    line_seen: float = 200.0
    speed_filter: float = 0.7
    heading_kp: float = 4.0
    cross_track_k: float = 0.05
    turn_tolerance_rad: float = 0.002
    turn_coast_s: float = 0.03
    leg_tolerance_mm: float = 0.3
    settle_speed_mm_s: float = 2.0
    settle_steps: int = 3
    crossing_window_mm: float = 40.0
    line_lost_ms: int = 500
    edition: str = "standard"

    @classmethod
    def from_scenario(cls, scenario: S.Scenario) -> FirmwareConfig:
        m, s = scenario.motion, scenario.sensors
        return cls(
            control_period_ms=m.control_period_ms,
            turn_speed_mm_s=m.turn_speed_mm_s,
            accel_limit_mm_s2=m.accel_limit_mm_s2,
            line_pid=(m.line_pid.kp, m.line_pid.ki, m.line_pid.kd),
            wheel_pid=(m.wheel_pid.kp, m.wheel_pid.ki, m.wheel_pid.kd),
            top_speed_mm_s=S.EDITION_TOP_SPEED_MM_S[scenario.edition],
            geometry=geometry_from_scenario(scenario),
            threshold=s.threshold,
            hysteresis=s.hysteresis,
            edition=scenario.edition,
        )


def geometry_from_scenario(scenario: S.Scenario) -> SN.SensorGeometry:
    """The sensor geometry of a scenario's ``[sensors]`` table (one row, one footprint)."""
    s = scenario.sensors
    return SN.SensorGeometry(
        forward_mm=(s.forward_offset_mm,) * 5,
        lateral_mm=tuple(s.spacing_mm),
        footprint_radius_mm=(s.footprint_radius_mm,) * 5,
    )


class FirmwareHooks:
    """What the world (the simulated fleet) is told by the firmware. Override what you need."""

    def run_accepted(self, i: int, run: RunRequest) -> None:
        """The robot accepted ``run`` (the operator puts it on the track now)."""

    def run_started(self, i: int, run: RunRequest) -> None:
        """The robot starts driving."""

    def search_started(self, i: int, run: RunRequest) -> None:
        """``umbmark_target``: the last turn has settled, the search for the end fix starts."""

    def run_finished(self, i: int, run: RunRequest, status: int) -> None:
        """The run ended (``status`` 0 ok, 1 aborted)."""


class Firmware(HostLink, Procedures, Transitions):
    """The firmware of ``n`` robots.

    Parameters
    ----------
    ids
        Robot ids, provisioned into each robot's EEPROM at "manufacture".
    config
        Constants.
    nominal
        The datasheet parameters provisioned into EEPROM (version 0).
    hooks
        Callbacks into the simulated world.

    Attributes
    ----------
    out
        Per robot, the messages sent and not yet collected (the serial TX queue).
    eeprom
        Per robot, its :class:`~odocal.simswarm.eeprom.Eeprom` (survives :meth:`boot`).
    ids
        Robot ids as stored in EEPROM.
    mode
        Robot state per robot (0 idle, 1 running, 2 waiting for button A).
    ox, oy, oth
        Odometry pose (mm, rad unwrapped), relative to the run's start.
    """

    def __init__(
        self,
        ids: list[str],
        config: FirmwareConfig,
        nominal: P.RobotParams,
        hooks: FirmwareHooks | None = None,
    ) -> None:
        n = len(ids)
        self.n = n
        self.config = config
        self.hooks = hooks or FirmwareHooks()
        self.dt = config.control_period_ms / 1000.0
        self.eeprom = [Eeprom() for _ in range(n)]
        w = sp.params_to_wire(sp.quantize_params(nominal))
        for i, rid in enumerate(ids):
            self.eeprom[i].store(
                rid,
                0,
                w["wheel_radius_left_um"],
                w["wheel_radius_right_um"],
                w["half_wheelbase_um"],
                w["counts_per_rev_milli"],
            )
        self.out: list[list[sp.RobotMessage]] = [[] for _ in range(n)]
        self.ids = list(ids)
        self._seq = [sp.SeqCounter() for _ in range(n)]
        self.ctx: list[RunContext | None] = [None] * n
        self.stored: list[tuple[int, int, int, int, int]] = [(0, 0, 0, 0, 0)] * n
        # tick edge detector (the rule of odocal.simswarm.detection.edge_step, on booleans):
        # ``low`` = armed; a robot in ``fresh`` takes its state from its next sample, no edge
        self._rise = config.threshold
        self._fall = config.threshold - config.hysteresis
        self._low = np.zeros((n, 2), dtype=bool)
        self._fresh = np.ones(n, dtype=bool)
        self._inner_y = np.asarray(config.geometry.lateral_mm, float)[1:4]
        self.pending: set[int] = set()  # robots with messages in ``out``
        self._allocate_ram(n)
        self._dirty = True
        self._refresh()
        self._state, self._consts = self._kernel_state(), self._kernel_consts()

    def _allocate_ram(self, n: int) -> None:
        """The per-robot arrays of the control loop (the robots' RAM), at their power-up values."""
        z, zi = np.zeros, np.zeros
        self.boot_step = zi(n, dtype=np.int64)
        self.c_off = zi((2, n), dtype=np.int64)
        self.c_prev = zi((2, n), dtype=np.int64)
        self.radius = np.full((2, n), 16.0)
        self.half_wheelbase = np.full(n, 42.7)
        self.cpr = np.full(n, 358.3)
        self.params_version = zi(n, dtype=np.int64)
        self.k_mm = z((2, n))
        self.inv_2l = z(n)
        self.ox, self.oy, self.oth = z(n), z(n), z(n)
        self.travel = z(n)
        self.v_meas = z((2, n))
        self.edge_c = zi((2, n), dtype=np.int64)
        self.edge_t = z((2, n))
        self.v_sp = z(n)
        self.u_sp = z(n)
        self.integ = z((2, n))
        self.e_prev = z((2, n))
        self.line_integ = z(n)
        self.line_prev = z(n)
        self.line_last = z(n)
        self.mode = zi(n, dtype=np.int64)
        self.steer = zi(n, dtype=np.int64)
        self.vmode = zi(n, dtype=np.int64)
        self.check = zi(n, dtype=np.int64)
        self.speed = np.full(n, 70.0)
        self.leg_x0, self.leg_y0, self.leg_dx, self.leg_dy = z(n), z(n), z(n), z(n)
        self.leg_len = z(n)
        self.h_target = z(n)
        self.turn_sign = z(n)
        self.settle_cnt = zi(n, dtype=np.int64)
        self.last_seen_ms = zi(n, dtype=np.int64)
        self.deadline_ms = np.full(n, NEVER)
        self.telem_period = zi(n, dtype=np.int64)
        self.telem_next = np.full(n, NEVER)
        self.crossing_end = np.full(n, -1.0)
        self.uses_ticks = np.zeros(n, dtype=bool)
        # pose-fix edges of all five sensors (umbmark_target), and the leg's slow stretch
        self.xing_on = np.zeros(n, dtype=bool)
        self.xlow = np.zeros((n, 5), dtype=bool)
        self.xfresh = np.ones(n, dtype=bool)
        self.slow_from = np.full(n, np.inf)
        self.travel_max = np.full(n, np.inf)  # turn_around: size_mm while it seeks the line's end
        self.readings = z((n, 5))
        self.t_ms = zi(n, dtype=np.int64)  # ms since boot (never wraps here)
        self.millis0 = zi(n, dtype=np.int64)  # millis() at boot: the wire clock, HostLink.millis
        self.commands = z((2, n))
        self._events = zi(n, dtype=np.int64)
        self.counts_now = self.c_prev  # the counts of the last control period

    def _refresh(self) -> None:
        """Masks of who is in which mode; recomputed only after a transition."""
        self._dirty = False
        self._n_run = int(np.count_nonzero(self.mode == RUNNING))
        self._sc = np.bincount(self.steer, minlength=4).tolist()
        self._cc = np.bincount(self.check, minlength=4).tolist()
        self._any_leg = bool((self.vmode == V_LEG).any())
        self._any_ticks = bool(self.uses_ticks.any())
        self._any_xing = bool(self.xing_on.any())

    def reset_edges(self, i: int) -> None:
        """Forget robot ``i``'s tick-sensor state: its next sample sets it without an edge."""
        self._fresh[i] = True

    def read_encoders(self, i: int, hw_counts: NDArray[np.int64]) -> None:
        """Robot ``i`` reads its encoder counters now (hardware counts ``(2,)``), between
        control periods: the next period's odometry counts from them."""
        self.c_prev[:, i] = np.asarray(hw_counts, np.int64) - self.c_off[:, i]

    # -------------------------------------------------------------------------- control loop
    def _kernel_state(self) -> tuple:
        """The per-robot arrays :func:`~odocal.simswarm.control_loop.control_period` works on
        (updated in place there and everywhere else: never rebound)."""
        return (
            self.c_off, self.c_prev, self.edge_c, self.boot_step, self.t_ms, self.mode,
            self.steer, self.vmode, self.check, self.k_mm, self.inv_2l, self.ox, self.oy,
            self.oth, self.travel, self.v_meas, self.edge_t, self.line_last, self.line_prev,
            self.line_integ, self.last_seen_ms, self.leg_x0, self.leg_y0, self.leg_dx,
            self.leg_dy, self.leg_len, self.h_target, self.turn_sign, self.speed,
            self.half_wheelbase, self.v_sp, self.u_sp, self.integ, self.e_prev, self.settle_cnt,
            self.deadline_ms, self.telem_next, self.uses_ticks, self._low, self._fresh,
            self._inner_y, self.xing_on, self.xlow, self.xfresh, self.slow_from, self.travel_max,
        )  # fmt: skip

    def _kernel_consts(self) -> tuple:
        """The constants of :func:`~odocal.simswarm.control_loop.control_period`, in its order."""
        cfg = self.config
        return (
            self.dt, cfg.speed_filter, cfg.line_floor, cfg.line_seen, *map(float, cfg.line_pid),
            cfg.heading_kp, cfg.cross_track_k, cfg.turn_speed_mm_s, cfg.accel_limit_mm_s2,
            *map(float, cfg.wheel_pid), float(MOTOR_MAX), cfg.top_speed_mm_s,
            cfg.leg_tolerance_mm, cfg.turn_tolerance_rad, cfg.turn_coast_s,
            cfg.settle_speed_mm_s, int(cfg.settle_steps), int(cfg.line_lost_ms),
            float(self._rise), float(self._fall), float(sp.TARGET_SPEED_MM_S),
        )  # fmt: skip

    def control(
        self,
        step: int,
        hw_counts: NDArray[np.int64],
        edge_age: FloatArray,
        readings: FloatArray,
    ) -> FloatArray:
        """One control period for every robot (:mod:`odocal.simswarm.control_loop`).

        Parameters
        ----------
        step
            Control step index (the robots' clocks: ``(step - boot_step) × period`` ms).
        hw_counts
            Hardware encoder counts ``(2, n)``.
        edge_age
            Seconds since each encoder's last count edge ``(2, n)`` (interrupt timestamps).
        readings
            Calibrated line-sensor readings ``(n, 5)``, 0..1000.

        Returns
        -------
        numpy.ndarray
            Integer-valued motor commands ``(2, n)`` for the next period.
        """
        if self._dirty:
            self._refresh()
        self.readings = readings
        sc, cc = self._sc, self._cc
        gates = (
            int(step), self.config.control_period_ms, self._n_run, sc[STEER_LINE] > 0,
            sc[STEER_LINE] == self.n, sc[STEER_HEADING] > 0, cc[CHECK_LEG] > 0,
            sc[STEER_TURN] > 0, cc[CHECK_TURN] > 0, self._any_leg, self._any_ticks,
            cc[CHECK_SETTLE] > 0, sc[STEER_LINE] > 0, self._any_xing,
        )  # fmt: skip
        flagged = control_period(
            self._state, hw_counts, edge_age, readings, gates, self._consts,
            self.commands, self._events,
        )  # fmt: skip
        if flagged:
            idx = np.flatnonzero(self._events)
            bits = self._events[idx]
            due = (bits & EV_TELEMETRY) != 0
            if due.any():
                self._telemetry(idx[due])
            rest = (bits & ~EV_TELEMETRY) != 0  # events, deadlines (telemetry needs no more)
            if rest.any():
                for i, b in zip(idx[rest].tolist(), bits[rest].tolist(), strict=True):
                    self._handle(i, b)
        return self.commands

    def _handle(self, i: int, bits: int) -> None:
        if bits & (EV_TICK_LEFT | EV_TICK_RIGHT):
            self._on_tick(i, bits & (EV_TICK_LEFT | EV_TICK_RIGHT))
        if bits & EV_CROSS_ALL:
            self._on_crossings(i, (bits & EV_CROSS_ALL) // EV_CROSS0)
        if self.mode[i] != RUNNING:
            return
        if self.t_ms[i] >= self.deadline_ms[i]:
            self._abort(i, sp.AbortReason.TIMEOUT)
        elif bits & EV_LINE_LOST:
            self._on_line_lost(i)
        elif bits & EV_TRAVEL:
            self._on_travel_limit(i)
        elif bits & EV_LEG_DONE and self.check[i] == CHECK_LEG:  # (a complete fix stopped it)
            self._on_leg_done(i)
        elif bits & EV_TURN_DONE:
            self._on_turn_done(i)
        elif bits & EV_SETTLED:
            self._on_settled(i)

    def _telemetry(self, idx: NDArray[np.intp]) -> None:
        """Telemetry for robots ``idx`` (fixed-point conversion vectorised)."""
        self.telem_next[idx] += self.telem_period[idx]
        lo, hi = -(2**31), 2**31 - 1
        xs = np.clip(np.rint(self.ox[idx] * 1000), lo, hi).astype(np.int64).tolist()
        ys = np.clip(np.rint(self.oy[idx] * 1000), lo, hi).astype(np.int64).tolist()
        ths = np.clip(np.rint(self.oth[idx] * 1e6), lo, hi).astype(np.int64).tolist()
        cl = self.counts_now[0, idx].tolist()
        cr = self.counts_now[1, idx].tolist()
        tm = ((self.t_ms[idx] + self.millis0[idx]) % sp.CLOCK_WRAP_MS).tolist()  # millis()
        rd = np.clip(np.rint(self.readings[idx]), 0, 1000).astype(np.int64).tolist()
        tel, out, seq = sp.Telemetry, self.out, self._seq
        ids = idx.tolist()
        self.pending.update(ids)
        for k, i in enumerate(ids):
            out[i].append(
                tel(
                    seq=seq[i](),
                    t_ms=tm[k],
                    counts_left=cl[k],
                    counts_right=cr[k],
                    x_um=xs[k],
                    y_um=ys[k],
                    theta_urad=ths[k],
                    sensors=rd[k],
                )
            )
