r"""The pose fix: a robot's pose from its line sensors' crossings of the printed pose target.

The robot drives (roughly straight, at a known slow speed v) across the target
(:class:`~odocal.schemas.station.PoseTarget`) and reports each rising edge of each sensor as a
:class:`~odocal.schemas.station.Crossing`: line k, sensor j and the encoder counts of the control
period that fired it. This module estimates the axle pose :math:`(x_0, y_0, \theta_0)` in the
target frame at the **reference instant**, the sample of the first crossing, by least squares
over every crossing.

Model
-----
Samples :math:`m = 0..M-1` (distinct count pairs, in driving order) carry the integer counts
:math:`c_m`; the wheels' true positions are :math:`c_m + q_m` with the quantisation
:math:`q_m \sim U(0, 1)` per wheel (prior :math:`N(\tfrac12, \tfrac1{12})`). The path between
consecutive samples is the exact arc (:func:`odocal.schemas.kinematics.integrate_arcs`) of the
wheel travels :math:`d = g\,k\,\Delta(c + q)`, with the nominal :math:`k = 2\pi R/C`, the nominal
half-wheelbase L and **free wheel scale factors** :math:`g_l, g_r`: the odometry of the
measuring drive is itself uncalibrated, so its scale (fixed by the known spacing of the lines
across the approach) and its drift in heading (fixed by the heading seen at each of them) are
estimated, not assumed. Sensor j sits at :math:`o_j` (forward, lateral) in the robot frame.

Crossing i (sensor j, line k, sample m) fires when the footprint has penetrated
:math:`\delta_j = \delta_0 + \eta_j` past the leading edge (ambient light and gain: per run
:math:`\delta_0 \sim N(0, \sigma_{run}^2)`, per sensor :math:`\eta_j \sim N(0, \sigma_s^2)`)
plus the sampling lag :math:`u \sim U(0, v\Delta t)` along the path, so with
:math:`p_{ij} = (x_m, y_m) + R(\theta_m) o_j` and :math:`h_m = (\cos\theta_m, \sin\theta_m)`

.. math::

    r_i = \frac{n_k\cdot p_{ij} - e_k - \delta_j - \tfrac12 v\Delta t\,(n_k\cdot h_m)}{\sigma_i},
    \qquad \sigma_i^2 = \sigma_e^2 + \frac{(v\Delta t)^2}{12}(n_k\cdot h_m)^2,

with :math:`\sigma_e` the edge jitter of one sample's reading noise. The priors enter as
normalised pseudo-residuals, the solution minimises :math:`\sum r^2` (Levenberg–Marquardt from a
grid search over y and θ), and the covariance is :math:`(J^\top J)^{-1}` at the solution (the
pose block is returned). :math:`\chi^2 = \sum r^2` has :math:`N - 5` degrees of freedom (N
crossings; x, y, θ, g_l, g_r free).

Why the accuracy follows (default target, sensors, 30 mm/s, 10 ms): one crossing is good to
:math:`\sigma_c \approx (0.09^2 + 0.075^2 + 0.087^2)^{1/2} \approx 0.15` mm along x. Heading:
five sensors over a lateral baseline :math:`\sqrt{\sum (l_j - \bar l)^2} = 36.5` mm give
:math:`\sigma_c / 36.5 \approx 4` mrad per line across (its per-sensor part repeats on every
line, so lines do not average it away; the diagonal adds independent heading information).
Lateral: the diagonal's crossing relative to the two lines across moves by
:math:`\tan\beta = 0.149` mm per mm of y, so :math:`\sigma_y \approx 1.2\,\sigma_c / (\tan\beta
\sqrt 5) \approx 0.5` mm. Along: the lines across fix x to
:math:`\approx (\sigma_{run}^2 + \sigma_c^2/10)^{1/2} \approx 0.2` mm. The run-level δ₀ and
any error in the sensors' forward offset shift x alike at every fix of one run, so they cancel
in a UMBmark error taken between two fixes crossing in the same direction.

Failures raise :class:`PoseFixError` with a ``kind``: ``bad_input``, ``silent_sensor`` (a
sensor saw no line), ``missed_line`` (a sensor saw fewer lines than printed), ``extra_line``
(more rising edges than lines), ``out_of_order`` (a sensor's edges go backwards),
``outside_range`` (the fitted pose is beyond the range the target serves) and ``inconsistent``
(the fit is rejected by its χ² or one residual).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, stats

from odocal.coordinator.estimation.numerics import central_jacobian, relative_steps
from odocal.schemas.kinematics import integrate_arcs
from odocal.schemas.params import RobotParams
from odocal.schemas.station import N_SENSORS, Crossing, PoseTarget

FloatArray = NDArray[np.float64]
SENSOR_NAMES = ("DN1", "DN2", "DN3", "DN4", "DN5")
N_FIXED = 11  # x, y, θ, g_l, g_r, δ0, η_0..η_4; then q_l, q_r per sample
MAX_HEADING_RAD = 0.5  # the grid search and the order argument cover |θ| ≤ 28.6°


class PoseFixError(ValueError):
    """Crossings the pose fix cannot use; ``kind`` names the failure (module docstring)."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"pose fix ({kind}): {detail}")
        self.kind = kind


@dataclass(frozen=True)
class CrossingNoise:
    r"""The crossing noise model (mm, mm/s, ms).

    ``speed_mm_s`` v and ``period_ms`` Δt give the sampling lag :math:`U(0, v\Delta t)`;
    ``edge_sd_mm`` σ_e is one sample's reading noise as edge position, ``run_sd_mm`` and
    ``sensor_sd_mm`` the penetration's per-run and per-sensor spread, ``count_sd`` the
    quantisation of a count (:math:`1/\sqrt{12}`). ``scale_sd``: a prior sd of the wheel scale
    factors about 1 (``None``: free). Defaults: :meth:`from_sensor_model` at the defaults.
    """

    speed_mm_s: float = 30.0
    period_ms: float = 10.0
    edge_sd_mm: float = 0.075
    run_sd_mm: float = 0.20
    sensor_sd_mm: float = 0.087
    count_sd: float = 1.0 / math.sqrt(12.0)
    scale_sd: float | None = None

    def __post_init__(self) -> None:
        for name in ("edge_sd_mm", "run_sd_mm", "sensor_sd_mm", "count_sd"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive")
        if self.speed_mm_s <= 0 or self.period_ms < 0:
            raise ValueError("speed_mm_s must be positive and period_ms non-negative")

    @property
    def lag_mm(self) -> float:
        """The sampling step :math:`v\\Delta t` (mm)."""
        return self.speed_mm_s * self.period_ms * 1e-3

    @classmethod
    def from_sensor_model(
        cls,
        *,
        speed_mm_s: float = 30.0,
        period_ms: float = 10.0,
        radius_mm: float = 3.0,
        gain: float = 940.0,
        gain_sd_run: float = 0.03,
        ambient_mean: float = 30.0,
        ambient_sd_run: float = 40.0,
        ambient_sd_sensor: float = 10.0,
        noise_sd: float = 15.0,
        rise: float = 500.0,
    ) -> CrossingNoise:
        r"""The noise of the simulator's reading model (:mod:`odocal.simswarm.sensors`).

        The edge fires at :math:`\delta^* = r F^{-1}(c^*)`, :math:`c^* = (rise - a)/g`, so a
        reading change dv moves it by :math:`dv / (g F'(u^*)/r)` with
        :math:`F'(u) = \tfrac2\pi\sqrt{1-u^2}`: σ_e from ``noise_sd``, σ_run from
        ``ambient_sd_run``, σ_s from ``ambient_sd_sensor`` and the gain's spread
        (:math:`c^*\sigma_g`).
        """
        c = min(max((rise - ambient_mean) / gain, 1e-3), 1 - 1e-3)
        u = float(optimize.brentq(lambda t: _segment(t) - c, -1.0, 1.0))
        per_unit = radius_mm / (2.0 / math.pi * math.sqrt(1.0 - u * u))  # mm per unit coverage
        return cls(
            speed_mm_s=speed_mm_s,
            period_ms=period_ms,
            edge_sd_mm=per_unit * noise_sd / gain,
            run_sd_mm=per_unit * ambient_sd_run / gain,
            sensor_sd_mm=per_unit * math.hypot(ambient_sd_sensor / gain, c * gain_sd_run),
        )


def _segment(u: float) -> float:
    return 0.5 + (u * math.sqrt(1.0 - u * u) + math.asin(u)) / math.pi


@dataclass(frozen=True, eq=False)
class PoseFix:
    """A pose fix: the axle pose in the target frame at the reference sample.

    ``pose`` (x, y, θ) mm, mm, rad; ``covariance`` (3, 3); ``reference_counts`` the encoder
    counts (left, right) of the reference sample (the first crossing's); ``wheel_scale`` the
    fitted :math:`g_l, g_r`; ``residuals`` (N,) normalised crossing residuals; ``chi2``,
    ``dof``, ``p_value`` the goodness of fit; ``full_covariance`` (5, 5) of
    :math:`(x, y, \theta, g_l, g_r)` (the wheel scales are correlated with the pose: a line
    fixes them together).
    """

    pose: FloatArray
    covariance: FloatArray
    reference_counts: tuple[int, int]
    wheel_scale: FloatArray
    residuals: FloatArray
    chi2: float
    dof: int
    p_value: float
    full_covariance: FloatArray | None = None

    def position_sd_mm(self) -> float:
        """RMS position uncertainty :math:`\\sqrt{\\sigma_x^2 + \\sigma_y^2}`."""
        return float(math.sqrt(self.covariance[0, 0] + self.covariance[1, 1]))

    def heading_sd_rad(self) -> float:
        return float(math.sqrt(self.covariance[2, 2]))

    def mahalanobis2(self, pose: ArrayLike) -> float:
        """:math:`e^\\top C^{-1} e` of ``pose`` − the fix (χ²₃ if the covariance is right)."""
        e = np.asarray(pose, float) - self.pose
        return float(e @ np.linalg.solve(self.covariance, e))


# ------------------------------------------------------------------------------ the data


class _Data:
    """Validated crossings: per crossing line, sensor, sample index; per sample the counts."""

    def __init__(self, crossings: Sequence[Crossing] | ArrayLike, n_lines: int) -> None:
        rows = [
            (c.line, c.sensor, c.counts_left, c.counts_right) if isinstance(c, Crossing) else c
            for c in crossings  # type: ignore[union-attr]
        ]
        a = np.asarray(rows, float)
        if a.ndim != 2 or a.shape[1] != 4 or len(a) == 0:
            raise PoseFixError("bad_input", f"expected (N, 4) crossings, got shape {a.shape}")
        line, sensor = a[:, 0].astype(int), a[:, 1].astype(int)
        if (sensor < 0).any() or (sensor >= N_SENSORS).any() or (line < 0).any():
            raise PoseFixError("bad_input", "sensor must be 0..4 and line >= 0")
        for j in range(N_SENSORS):
            seen = np.sort(line[sensor == j])
            name = SENSOR_NAMES[j]
            if len(seen) == 0:
                raise PoseFixError("silent_sensor", f"{name} saw no line of {n_lines}")
            if seen.max() >= n_lines:
                raise PoseFixError(
                    "extra_line", f"{name} saw {seen.max() + 1} rising edges, {n_lines} lines"
                )
            if len(np.unique(seen)) != len(seen):
                raise PoseFixError("bad_input", f"{name} reports line {seen.tolist()} twice")
            if len(seen) < n_lines:
                raise PoseFixError(
                    "missed_line", f"{name} saw {len(seen)} of {n_lines} lines ({seen.tolist()})"
                )
            travel = a[sensor == j][np.argsort(line[sensor == j])][:, 2:].sum(1)
            if (np.diff(travel) <= 0).any():
                raise PoseFixError("out_of_order", f"{name}'s counts do not grow line by line")
        samples, index = np.unique(a[:, 2:], axis=0, return_inverse=True)
        order = np.argsort(samples.sum(1), kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        self.line, self.sensor = line, sensor
        self.sample = rank[index.ravel()]
        self.counts = samples[order]  # (M, 2) in driving order; sample 0 is the reference
        if (np.diff(self.counts, axis=0) < 0).any():
            raise PoseFixError("out_of_order", "a wheel's counts go backwards between crossings")


# ----------------------------------------------------------------------------- the model


class _Model:
    """Residuals of the module docstring for parameter sets ``(P, 11 + 2M)``."""

    def __init__(
        self,
        data: _Data,
        target: PoseTarget,
        params: RobotParams,
        offsets: FloatArray,
        noise: CrossingNoise,
    ) -> None:
        self.data, self.noise, self.offsets = data, noise, offsets
        c = params.counts_per_rev
        self.k = 2 * math.pi * np.array(params.dimensions()[:2]) / c
        self.half_wheelbase = params.half_wheelbase_mm
        self.n = target.normals()[data.line]  # (N, 2)
        self.e = target.leading_edges()[data.line]
        self.off = offsets[data.sensor]  # (N, 2)
        self.m = len(data.counts)
        self.sigma = np.full(len(data.line), noise.edge_sd_mm)
        self.n_par = N_FIXED + 2 * self.m

    def set_heading(self, theta: float) -> None:
        """Fix each σ_i at the heading ``theta`` (it varies with n·h only to second order)."""
        nh = self.n @ np.array([math.cos(theta), math.sin(theta)])
        self.sigma = np.sqrt(self.noise.edge_sd_mm**2 + self.noise.lag_mm**2 / 12.0 * nh**2)

    def poses(self, p: FloatArray) -> FloatArray:
        """(P, M, 3) axle poses at every sample."""
        m = self.m
        wheels = self.data.counts.T[None] + np.stack(
            [p[:, N_FIXED : N_FIXED + m], p[:, N_FIXED + m :]], 1
        )  # (P, 2, M)
        d = np.diff(wheels, axis=-1) * (self.k[None, :, None] * p[:, 3:5, None])
        rest = integrate_arcs(p[:, :3], d[:, 0], d[:, 1], self.half_wheelbase)
        return np.concatenate([p[:, None, :3], rest], 1)

    def crossing_part(self, p: FloatArray) -> FloatArray:
        """(P, N) normalised crossing residuals."""
        q = self.poses(p)[:, self.data.sample]  # (P, N, 3)
        c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
        px = q[..., 0] + c * self.off[:, 0] - s * self.off[:, 1]
        py = q[..., 1] + s * self.off[:, 0] + c * self.off[:, 1]
        nh = self.n[:, 0] * c + self.n[:, 1] * s
        delta = p[:, 5, None] + p[:, 6:N_FIXED][:, self.data.sensor]
        r = self.n[:, 0] * px + self.n[:, 1] * py - self.e - delta - 0.5 * self.noise.lag_mm * nh
        return r / self.sigma

    def residuals(self, p: FloatArray) -> FloatArray:
        """(P, N + priors) every normalised residual: crossings, then the priors."""
        z = self.noise
        parts = [
            self.crossing_part(p),
            p[:, 5:6] / z.run_sd_mm,
            p[:, 6:N_FIXED] / z.sensor_sd_mm,
            (p[:, N_FIXED:] - 0.5) / z.count_sd,
        ]
        if z.scale_sd is not None:
            parts.append((p[:, 3:5] - 1.0) / z.scale_sd)
        return np.concatenate(parts, 1)

    def start(self, y: FloatArray, theta: FloatArray) -> FloatArray:
        """Parameter sets (P, n_par) at the priors' means for the given y, θ, with x solved
        in closed form (the crossing residuals are affine in x)."""
        p = np.zeros((len(y), self.n_par))
        p[:, 1], p[:, 2], p[:, 3:5], p[:, N_FIXED:] = y, theta, 1.0, 0.5
        r0 = self.crossing_part(p)
        b = self.n[:, 0] / self.sigma
        p[:, 0] = -(r0 @ b) / (b @ b)
        return p


def fix_pose(
    crossings: Sequence[Crossing] | ArrayLike,
    target: PoseTarget,
    params: RobotParams,
    offsets: ArrayLike,
    noise: CrossingNoise | None = None,
    *,
    min_p_value: float = 1e-6,
    max_residual: float = 6.0,
) -> PoseFix:
    """The robot's pose at its first crossing, by least squares over every crossing.

    Parameters
    ----------
    crossings
        :class:`~odocal.schemas.station.Crossing` s, or an (N, 4) array of
        ``(line, sensor, counts_left, counts_right)`` (float counts allowed).
    target
        The target's design geometry.
    params
        The robot's parameters in force (nominal radii, half-wheelbase, counts per rev).
    offsets
        (5, 2) sensor positions ``(forward, lateral)`` in the robot frame, mm
        (:func:`odocal.schemas.station.sensor_offsets` of the scenario's ``[sensors]``).
    noise
        The crossing noise model (default :class:`CrossingNoise`).
    min_p_value, max_residual
        The fit is rejected (``inconsistent``) when its χ² p-value is below ``min_p_value``
        or one normalised crossing residual exceeds ``max_residual``.

    Returns
    -------
    PoseFix

    Raises
    ------
    PoseFixError
        See the module docstring for the kinds.
    """
    noise = noise or CrossingNoise()
    off = np.asarray(offsets, float)
    if off.shape != (N_SENSORS, 2):
        raise PoseFixError("bad_input", f"offsets: expected shape (5, 2), got {off.shape}")
    data = _Data(crossings, len(target.lines))
    model = _Model(data, target, params, off, noise)
    p0 = _grid_start(model, target)
    model.set_heading(float(p0[2]))
    p0 = model.start(p0[None, 1], p0[None, 2])[0]

    def fun(p: FloatArray) -> FloatArray:
        return model.residuals(p[None])[0]

    def jac(p: FloatArray) -> FloatArray:
        return central_jacobian(model.residuals, p, relative_steps(p, 1e-6), batched=True)

    sol = optimize.least_squares(fun, p0, jac=jac, method="lm", xtol=1e-12, ftol=1e-12)
    p = sol.x
    j = jac(p)
    try:
        cov = np.linalg.inv(j.T @ j)
    except np.linalg.LinAlgError:
        raise PoseFixError("bad_input", "the crossings do not determine the pose") from None
    r = model.crossing_part(p[None])[0]
    chi2 = float(np.sum(sol.fun**2))
    dof = len(r) - (3 if noise.scale_sd is not None else 5)
    if dof <= 0:
        raise PoseFixError("bad_input", f"{len(r)} crossings cannot fix 5 unknowns")
    p_value = float(stats.chi2.sf(chi2, dof))
    _check(model, p, r, target, p_value, min_p_value, max_residual)
    return PoseFix(
        pose=p[:3].copy(),
        covariance=cov[:3, :3].copy(),
        reference_counts=(int(data.counts[0, 0]), int(data.counts[0, 1])),
        wheel_scale=p[3:5].copy(),
        residuals=r,
        chi2=chi2,
        dof=dof,
        p_value=p_value,
        full_covariance=cov[:5, :5].copy(),
    )


def _grid_start(model: _Model, target: PoseTarget) -> FloatArray:
    """The best (x, y, θ) of a grid over |y| ≤ H (20 mm) and |θ| ≤ 0.5 rad (0.05 rad)."""
    h = target.half_span_mm
    yy, tt = np.meshgrid(
        np.arange(-h, h + 1e-9, 20.0), np.arange(-MAX_HEADING_RAD, MAX_HEADING_RAD + 1e-9, 0.05)
    )
    p = model.start(yy.ravel(), tt.ravel())
    cost = np.sum(model.crossing_part(p) ** 2, 1)
    return p[int(np.argmin(cost)), :3]


def _check(
    model: _Model,
    p: FloatArray,
    r: FloatArray,
    target: PoseTarget,
    p_value: float,
    min_p_value: float,
    max_residual: float,
) -> None:
    """Reject a fit outside the target's range or inconsistent with the noise model."""
    if abs(p[2]) > MAX_HEADING_RAD:
        raise PoseFixError(
            "outside_range", f"heading {math.degrees(p[2]):.1f} deg beyond +-28.6 deg"
        )
    q = model.poses(p[None])[0, model.data.sample]
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    y = q[:, 1] + s * model.off[:, 0] + c * model.off[:, 1]
    if np.abs(y).max() > target.half_span_mm:
        raise PoseFixError(
            "outside_range",
            f"a sensor crossed at y = {y[np.argmax(np.abs(y))]:.0f} mm, beyond the lines' "
            f"+-{target.half_span_mm:g} mm",
        )
    worst = int(np.argmax(np.abs(r)))
    if p_value < min_p_value or abs(r[worst]) > max_residual:
        raise PoseFixError(
            "inconsistent",
            f"chi2 p = {p_value:.2g}; worst crossing: {SENSOR_NAMES[model.data.sensor[worst]]} "
            f"line {model.data.line[worst]} at {r[worst]:+.1f} sd",
        )
