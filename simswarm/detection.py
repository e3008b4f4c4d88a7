r"""The firmware's line-sensor rules on arrays: rising-edge ticks, line position, where edges fire.

The firmware runs these rules inside its compiled control loop
(:mod:`odocal.simswarm.control_loop`); the functions here state them on arrays, for the tests
and for reasoning about where a tick is detected.

Rising-edge rule (the firmware's, see :func:`edge_step`)
--------------------------------------------------------
Per outer sensor a state ∈ {unknown, low, high}; after a reset it is *unknown* and the first
sample sets it (high if :math:`v \ge` ``rise``, else low) without an edge. Then: low and
:math:`v \ge` ``rise`` → **rising edge**, high; high and :math:`v \le` ``fall`` → low; otherwise
unchanged. Defaults ``rise = 500``, ``fall = 300``: 200 units of hysteresis against ~12 units
of noise, so noise near the threshold cannot produce a second edge.

The edge fires when the footprint has penetrated :math:`\delta^* = r F^{-1}((rise - a)/g)` past
the tick's leading edge (:func:`edge_penetration_mm`; F is the disc-segment fraction): it depends
on the ambient offset and gain, but identically for two ticks of one run, so rising-edge to
rising-edge distances do not (the seed's Fig. 2 argument). Sampling adds a lag of
[0, v·Δt) per edge.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas.tracks import Circuit
from odocal.simswarm.ink import disc_edge_fraction
from odocal.simswarm.sensors import INNER, N_SENSORS, OUTER, SensorGeometry

FloatArray = NDArray[np.float64]

UNKNOWN, LOW, HIGH = -1, 0, 1
RISE_THRESHOLD = 500.0
FALL_THRESHOLD = 300.0


def edge_step(
    state: NDArray[np.int8],
    readings: ArrayLike,
    rise: float = RISE_THRESHOLD,
    fall: float = FALL_THRESHOLD,
) -> tuple[NDArray[np.int8], NDArray[np.bool_]]:
    """One step of the rising-edge detector (pure). Returns ``(new_state, edges)``.

    ``state`` ∈ {-1 unknown, 0 low, 1 high}, any shape; ``readings`` the same shape.
    unknown → high if v ≥ rise else low (no edge); low ∧ v ≥ rise → edge, high;
    high ∧ v ≤ fall → low. Requires ``fall < rise``.
    """
    v = np.asarray(readings)
    up = v >= rise
    edges = state == LOW
    edges &= up
    hold = state == HIGH
    hold &= v > fall
    hold |= up  # new state: high if v >= rise, or if high and not yet down to fall
    return hold.view(np.int8), edges


class EdgeDetector:
    """Stateful wrapper of :func:`edge_step` for (n_robots, n_channels) readings."""

    def __init__(
        self,
        n_robots: int,
        n_channels: int = len(OUTER),
        rise: float = RISE_THRESHOLD,
        fall: float = FALL_THRESHOLD,
    ) -> None:
        if not fall < rise:
            raise ValueError("fall: must be below rise (hysteresis)")
        self.rise, self.fall = float(rise), float(fall)
        self.state = np.full((n_robots, n_channels), UNKNOWN, np.int8)

    def reset(self, robots: ArrayLike | None = None) -> None:
        """Forget the state (of the given robots, a bool mask or indices, or all)."""
        if robots is None:
            self.state[:] = UNKNOWN
        else:
            self.state[robots] = UNKNOWN

    def update(self, readings: ArrayLike) -> NDArray[np.bool_]:
        """Feed one sample (n_robots, n_channels); returns the rising edges (bool, same shape)."""
        self.state, edges = edge_step(self.state, readings, self.rise, self.fall)
        return edges


def line_position(
    readings: ArrayLike, last_position: ArrayLike
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Pololu ``readLineBlack`` on calibrated readings (n, 5): 0..4000, 2000 = centred.

    Weights ``v > 50`` by index·1000 (DN1 = 0, i.e. a line under the left sensor gives 0);
    if no sensor reads > 200 the line is lost and the result is 0 or 4000 by the side of
    ``last_position``, which is then kept. Integer division as on the robot.
    Returns ``(position, new_last_position)``.
    """
    v = np.asarray(readings).astype(np.int64)
    last = np.asarray(last_position, np.int64)
    w = np.where(v > 50, v, 0)
    total = w.sum(-1)
    on_line = (v > 200).any(-1)
    pos = (w @ (1000 * np.arange(N_SENSORS))) // np.maximum(total, 1)
    lost = np.where(last < 2000, 0, 4000)
    return np.where(on_line, pos, lost), np.where(on_line, pos, last)


def line_offset_mm(
    readings: ArrayLike, geometry: SensorGeometry, floor: float = 50.0, seen: float = 200.0
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Lateral line offset (n,) in mm from the inner sensors DN2..DN4 (+ = line to the left).

    Weighted mean of the inner sensors' lateral positions with weights ``v − floor`` (v >
    floor). ``seen`` is False where no inner sensor reads above ``seen``; the offset is then 0
    and the caller keeps its last value. Use this for the line-following PID: the outer
    sensors also see ticks.
    """
    v = np.asarray(readings, float)[..., list(INNER)]
    w = np.maximum(v - floor, 0.0)
    y = np.asarray(geometry.lateral_mm, float)[list(INNER)]
    total = w.sum(-1)
    off = np.where(total > 0, (w @ y) / np.maximum(total, 1e-12), 0.0)
    return off, (v > seen).any(-1)


# ------------------------------------------------------------------------- detection geometry


def edge_penetration_mm(
    offset: ArrayLike, gain: ArrayLike, radius_mm: float, rise: float = RISE_THRESHOLD
) -> FloatArray:
    r"""How far past an ink edge a footprint's centre is when the reading reaches ``rise``,
    noise-free: :math:`\delta^* = r F^{-1}((rise - a)/g)` (negative: fires before the edge)."""
    c = np.clip((rise - np.asarray(offset, float)) / np.asarray(gain, float), 0.0, 1.0)
    u = np.linspace(-1.0, 1.0, 4001)
    return radius_mm * np.interp(c, disc_edge_fraction(u, 1.0), u)


def steady_arc_turn(
    circuit: Circuit, geometry: SensorGeometry | None = None, penetration_mm: float = 0.0
) -> FloatArray:
    r"""Heading change between the two turn-section tick rising edges, ideal steady follower.

    Assumes DN3 on the centreline everywhere, heading exactly 0 when the entry tick fires
    (still on the straight) and steady circling at the exit tick: axle radius
    :math:`R_a = \sqrt{R^2 - f_3^2}`. An outer sensor at (f, y) (y towards the centre) is at
    :math:`\rho = \sqrt{f^2 + (R_a - y)^2}` and leads the axle by
    :math:`\mathrm{atan2}(f, R_a - y)`; it fires :math:`w/2 - \delta^*` before the exit tick's
    radial centre line, so

    .. math:: \Delta\theta = \pi - \arcsin\frac{w/2 - \delta^*}{\rho} - \mathrm{atan2}(f, R_a - y).

    Returns (2,) for DN1, DN5 on a ccw run (inner/outer side; swap them for cw). It is well
    short of π: turn-section deltas between ticks must not be used with α = π.
    """
    g = geometry or SensorGeometry()
    k = circuit.scale
    r, half_w = circuit.arc_radius_mm * k, 0.5 * circuit.tick_width_mm * k
    ra = np.sqrt(r * r - g.forward_mm[2] ** 2)
    f = np.array([g.forward_mm[0], g.forward_mm[4]])
    y = np.array([g.lateral_mm[0], g.lateral_mm[4]])
    rho = np.hypot(f, ra - y)
    return np.pi - np.arcsin((half_w - penetration_mm) / rho) - np.arctan2(f, ra - y)
