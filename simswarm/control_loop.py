r"""The firmware's control period for every robot at once, compiled (numba).

:meth:`odocal.simswarm.firmware.Firmware.control` calls :func:`control_period` once per control
period; it runs steps 1–6 of the firmware's loop (described in :mod:`odocal.simswarm.firmware`)
for every robot, in place on the firmware's per-robot arrays, and reports which robots have
something to handle in Python (an event, a deadline, telemetry due). One loop over the robots in
machine code replaces ~150 numpy calls on arrays of ``n``, whose per-call overhead (not their
arithmetic) was the simulator's cost at 10–1,000 robots.

Per robot :math:`i`, with the parameters in force (:math:`k = 2\pi R/C` mm per count, half
wheelbase :math:`L`):

1. **Odometry**: counts :math:`c = c_{hw} - c_{off}`, increments :math:`\Delta c`; exact arc of
   :math:`d = k\,\Delta c` (sinc by its Taylor series); travel :math:`\mathrel{+}= |s|`.
2. **Wheel speed** from edge timestamps: where a wheel counted this period,
   :math:`\hat v = k(c - c_e)/\max(t_{edge} - t_e, 10^{-4})` and :math:`(c_e, t_e) \leftarrow
   (c, t_{edge})`; elsewhere the previous estimate bounded by :math:`k/\max(t - t_e, 10^{-4})`;
   then the low-pass :math:`v \mathrel{+}= f(\hat v - v)`.
3. **Steering** :math:`u`: line PID on the centroid of DN2..DN4 (held when not seen), heading
   hold :math:`L(k_\theta e_\theta - k_y e_\perp)` along a leg (both scaled by
   :math:`\operatorname{clip}(v_{sp}/v, 0, 1)`), or the turn profile
   :math:`L\operatorname{sign}(e)\min(v_{turn}/L, \sqrt{2(0.8a/L)|e|})`; ramped at
   :math:`a\,\Delta t` per period except when following the line.
4. **Forward speed** set-point ramped at :math:`a\,\Delta t` towards the cruise speed, or
   :math:`\min(v, \sqrt{2a\,r})` on a leg with :math:`r` left, or 0.
5. **Wheel PID** with feed-forward :math:`400\,v_{sp}/v_{top}` on :math:`v_{sp} \mp u_{sp}`,
   integrator cleared and clamped to :math:`\pm 400/k_i`, command rounded to an integer in
   ±400, 0 where the set-point is 0 and never against the set-point's sign.
6. **Detection**: DN1/DN5 rising edges (armed below ``fall``, fire at ``rise``; a robot marked
   fresh takes its state from this sample without an edge), leg done
   (:math:`r \le` tolerance), turn done (:math:`|e| \le \max(tol, t_{coast}\dot\theta)` or
   overshot), settled (both speeds below the threshold with zero set-points for ``settle_steps``
   periods), line lost (checked every period, as the C++ firmware does: a check on a grid of
   absolute time would make when a run aborts depend on when it started); while a robot
   records a pose fix (``xing_on``, from ``slow_from`` of progress along its leg) the rising
   edges of all five sensors by the same rule (their own armed state ``xlow``, fresh at the
   fix's first sample); the travel limit (``travel`` at least ``travel_max``, :math:`+\infty`
   but while a ``turn_around`` looks for the line's end).

On a leg the forward speed is capped at the target speed ``slow_speed`` once the progress along
the leg :math:`\ell - r` reaches ``slow_from`` (``umbmark_target``: the pose target's stretch of
leg 1 and the search; :math:`+\infty` elsewhere).

Where the firmware's vectorised numpy version updated a block's state for every robot whenever
any robot was in that mode (line memory, tick detectors, settle counters), this does the same,
so the two agree robot for robot; such state is reset before it is next used.

Event bits (``events``): :data:`EV_TICK_LEFT`, :data:`EV_TICK_RIGHT` (DN1, DN5 rising edge while
the run uses ticks), :data:`EV_CROSS0` shifted by the sensor index (DN1..DN5 rising edges while
a pose fix records: the bits of :data:`EV_CROSS_ALL`), :data:`EV_LEG_DONE`,
:data:`EV_TURN_DONE`, :data:`EV_SETTLED`, :data:`EV_LINE_LOST`, :data:`EV_TRAVEL` (the travel
limit reached); :data:`EV_DEADLINE` (the run's deadline passed), :data:`EV_TELEMETRY`
(telemetry due).
"""

from __future__ import annotations

import math

import numba
import numpy as np

EV_TICK_LEFT, EV_TICK_RIGHT, EV_LEG_DONE, EV_TURN_DONE, EV_SETTLED, EV_LINE_LOST = (
    1, 2, 4, 8, 16, 32,
)  # fmt: skip
EV_DEADLINE, EV_TELEMETRY = 64, 128  # the run's deadline passed; telemetry is due
EV_CROSS0 = 256  # sensor j's rising edge over the pose target: EV_CROSS0 << j
EV_CROSS_ALL = 31 * EV_CROSS0
EV_TRAVEL = 32 * EV_CROSS0  # the travel limit reached (turn_around: no line end in size_mm)
_LINE, _HEADING, _TURN = 1, 2, 3  # procedures.STEER_*
_CRUISE, _LEG = 1, 2  # procedures.V_*
_C_LEG, _C_TURN, _C_SETTLE = 1, 2, 3  # procedures.CHECK_*
_RUNNING = 1


@numba.njit(cache=True, error_model="numpy")
def control_period(state, hw_counts, edge_age, readings, gates, consts, commands, events):
    """One control period of every robot (module docstring), in place.

    Parameters
    ----------
    state
        The firmware's arrays, in the order of :meth:`Firmware._kernel_state` (mutated).
    hw_counts, edge_age, readings
        Hardware counts ``(2, n)``, seconds since each encoder's last edge ``(2, n)``,
        calibrated readings ``(n, 5)``.
    gates
        ``(step, period_ms, n_run, any_line, all_line, any_heading, any_check_leg, any_turn,
        any_check_turn, any_leg, any_ticks, any_settle, check_lost, any_xing)``: the control
        step and period (a robot's clock is ``(step - boot_step) × period_ms``), how many robots
        run, and which blocks run (a block no robot needs is skipped).
    consts
        Firmware constants (:meth:`Firmware._kernel_consts`).
    commands, events
        Outputs: motor commands ``(2, n)`` (integer-valued floats), event bits ``(n,)``.

    Returns
    -------
    int
        How many robots have something to handle this period (``events > 0``): an event bit,
        :data:`EV_DEADLINE` or :data:`EV_TELEMETRY`.
    """
    (c_off, c_prev, edge_c, boot_step, t_ms, mode, steer, vmode, check, k_mm, inv_2l, ox, oy, oth,
     travel, v_meas, edge_t, line_last, line_prev, line_integ, last_seen_ms, leg_x0, leg_y0,
     leg_dx, leg_dy, leg_len, h_target, turn_sign, speed, half_wheelbase, v_sp, u_sp, integ,
     e_prev, settle_cnt, deadline_ms, telem_next, uses_ticks, low, fresh,
     inner_y, xing_on, xlow, xfresh, slow_from, travel_max) = state  # fmt: skip
    (step, period_ms, n_run, any_line, all_line, any_heading, any_check_leg, any_turn,
     any_check_turn, any_leg, any_ticks, any_settle, check_lost, any_xing) = gates  # fmt: skip
    (dt, speed_filter, line_floor, line_seen, kp_l, ki_l, kd_l, heading_kp, cross_k, turn_speed,
     accel, kp_w, ki_w, kd_w, motor_max, top_speed, leg_tol, turn_tol, turn_coast, settle_speed,
     settle_steps, line_lost_ms, rise, fall, slow_speed) = consts  # fmt: skip
    n = t_ms.shape[0]
    flagged = 0
    a_dt = accel * dt
    lim = motor_max / max(ki_w, 1e-9)
    for i in range(n):
        t = (step - boot_step[i]) * period_ms
        t_ms[i] = t
        # 1. odometry with the parameters in force
        cl = hw_counts[0, i] - c_off[0, i]
        cr = hw_counts[1, i] - c_off[1, i]
        dcl, dcr = cl - c_prev[0, i], cr - c_prev[1, i]
        c_prev[0, i], c_prev[1, i] = cl, cr
        dl, dr = dcl * k_mm[0, i], dcr * k_mm[1, i]
        s = (dl + dr) * 0.5
        dth = (dr - dl) * inv_2l[i]
        u2 = 0.25 * dth * dth
        chord = s * (1.0 - u2 * (1.0 / 6.0 - u2 * (1.0 / 120.0)))
        thm = oth[i] + 0.5 * dth
        ox[i] += chord * math.cos(thm)
        oy[i] += chord * math.sin(thm)
        oth[i] += dth
        travel[i] += abs(s)
        # 2. wheel speeds from edge timestamps
        for w in range(2):
            c, dc = (cl, dcl) if w == 0 else (cr, dcr)
            age = edge_age[w, i]
            t_edge = t * 1e-3 - age
            if dc != 0:
                v = (c - edge_c[w, i]) * k_mm[w, i] / max(t_edge - edge_t[w, i], 1e-4)
                edge_c[w, i] = c
                edge_t[w, i] = t_edge
            else:
                bound = k_mm[w, i] / max(t_edge + age - edge_t[w, i], 1e-4)
                v = min(max(v_meas[w, i], -bound), bound)
            if speed_filter < 1.0:
                v_meas[w, i] += (v - v_meas[w, i]) * speed_filter
            else:
                v_meas[w, i] = v
    if n_run == 0:
        commands[:] = 0.0
        events[:] = 0
        return 0
    for i in range(n):
        t = t_ms[i]
        st = steer[i]
        lw = half_wheelbase[i]
        # 3. steering target u (mm/s)
        u = 0.0
        if any_line:
            w1 = max(readings[i, 1] - line_floor, 0.0)
            w2 = max(readings[i, 2] - line_floor, 0.0)
            w3 = max(readings[i, 3] - line_floor, 0.0)
            if max(w1, w2, w3) > line_seen - line_floor:
                pos = (w1 * inner_y[0] + w2 * inner_y[1] + w3 * inner_y[2]) / max(
                    w1 + w2 + w3, 1e-12
                )
                last_seen_ms[i] = t
            else:
                pos = line_last[i]
            line_last[i] = pos
            if st == _LINE:
                line_integ[i] += pos * dt
                u = kp_l * pos + ki_l * line_integ[i] + (kd_l / dt) * (pos - line_prev[i])
            line_prev[i] = pos
        rem_leg = 0.0
        if any_heading or any_check_leg:
            ex, ey = ox[i] - leg_x0[i], oy[i] - leg_y0[i]
            rem_leg = leg_len[i] - (ex * leg_dx[i] + ey * leg_dy[i])
            if any_heading and st == _HEADING:
                cross = leg_dx[i] * ey - leg_dy[i] * ex
                u = (heading_kp * (h_target[i] - oth[i]) - cross_k * cross) * lw
        if any_line or any_heading:  # line and heading act in proportion to forward speed
            u *= min(max(v_sp[i] / speed[i], 0.0), 1.0)
        e_th = 0.0
        if any_turn or any_check_turn:
            e_th = h_target[i] - oth[i]
            if any_turn and st == _TURN:
                sign = 1.0 if e_th > 0 else (-1.0 if e_th < 0 else 0.0)
                w_max = turn_speed / lw
                alpha = (0.8 * accel) / lw
                u = sign * min(w_max, math.sqrt(2.0 * alpha * abs(e_th))) * lw
        if all_line or st == _LINE:
            u_sp[i] = u
        else:
            u_sp[i] += min(max(u - u_sp[i], -a_dt), a_dt)
        # 4. forward speed target, ramped
        vt = 0.0
        if vmode[i] == _CRUISE:
            vt = speed[i]
        elif any_leg and vmode[i] == _LEG:
            vt = min(speed[i], math.sqrt((2.0 * accel) * max(rem_leg, 0.0)))
            if leg_len[i] - rem_leg >= slow_from[i]:
                vt = min(vt, slow_speed)
        v_sp[i] += min(max(vt - v_sp[i], -a_dt), a_dt)
        # 5. wheel-speed PID with feed-forward; a zero set-point brakes (command 0)
        running = mode[i] == _RUNNING
        for w in range(2):
            spw = (v_sp[i] - u_sp[i] if w == 0 else v_sp[i] + u_sp[i]) if running else 0.0
            active = spw != 0.0
            e = spw - v_meas[w, i]
            g = (integ[w, i] + e * dt) if active else 0.0
            integ[w, i] = min(max(g, -lim), lim)
            cmd = (motor_max / top_speed) * spw + kp_w * e + ki_w * integ[w, i]
            if kd_w:
                cmd += (kd_w / dt) * (e - e_prev[w, i])
                e_prev[w, i] = e
            cmd = np.rint(min(max(cmd, -motor_max), motor_max))
            commands[w, i] = cmd if (active and cmd * spw >= 0.0) else 0.0
        # 6. events
        ev = 0
        if any_ticks:
            for k in range(2):
                v = readings[i, 4 * k]
                if fresh[i]:
                    low[i, k] = v < rise
                if low[i, k] and v >= rise:
                    low[i, k] = False
                    if uses_ticks[i]:
                        ev |= EV_TICK_LEFT if k == 0 else EV_TICK_RIGHT
                if v <= fall:
                    low[i, k] = True
            fresh[i] = False
        if any_xing and xing_on[i] and leg_len[i] - rem_leg >= slow_from[i]:
            for j in range(5):
                v = readings[i, j]
                if xfresh[i]:
                    xlow[i, j] = v < rise
                if xlow[i, j] and v >= rise:
                    xlow[i, j] = False
                    ev |= EV_CROSS0 << j
                if v <= fall:
                    xlow[i, j] = True
            xfresh[i] = False
        if any_check_leg and check[i] == _C_LEG and rem_leg <= leg_tol:
            ev |= EV_LEG_DONE
        if any_check_turn and check[i] == _C_TURN:
            yaw = abs(v_meas[1, i] - v_meas[0, i]) * inv_2l[i]
            if abs(e_th) <= max(turn_tol, turn_coast * yaw) or e_th * turn_sign[i] < 0:
                ev |= EV_TURN_DONE
        if any_settle:
            still = (
                abs(v_meas[0, i]) < settle_speed
                and abs(v_meas[1, i]) < settle_speed
                and v_sp[i] == 0.0
                and u_sp[i] == 0.0
                and check[i] == _C_SETTLE
            )
            settle_cnt[i] = settle_cnt[i] + 1 if still else 0
            if settle_cnt[i] >= settle_steps:
                ev |= EV_SETTLED
        if check_lost and st == _LINE and running and t - last_seen_ms[i] >= line_lost_ms:
            ev |= EV_LINE_LOST
        if travel[i] >= travel_max[i]:
            ev |= EV_TRAVEL
        if t >= deadline_ms[i]:
            ev |= EV_DEADLINE
        if t >= telem_next[i]:
            ev |= EV_TELEMETRY
        flagged += ev != 0
        events[i] = ev
    return flagged
