r"""UMBmark: the firmware's square as a forward model, the end-point statistics, and
Borenstein & Feng's correction (Type A wheelbase, Type B wheel-diameter ratio).

Forward model (exact)
---------------------
The firmware drives a square of side S by its *nominal* odometry :math:`(R^n_l, R^n_r, L^n)`:
a side is driven with heading hold, so the wheels' count ratio is constant and nominal
odometry reads S with no heading change,
:math:`\Delta e_i = S\,C / (2\pi R^n_i)`; an on-the-spot turn ends when nominal odometry reads
±π/2 with no translation, :math:`\Delta e_r = \pm L^n C / (4 R^n_r)`,
:math:`\Delta e_l = \mp L^n C / (4 R^n_l)`. Four sides and four turns per lap (the last turn
optional), ``laps`` laps. The true motion integrates those counts with the TRUE dimensions by
the exact arc update of :mod:`odocal.schemas.kinematics` (exact, because each segment keeps a
constant count ratio). Noise enters as extra wheel travel (slip) per segment and an extra
heading (scrub) after each turn; the end-pose covariance is that noise propagated through the
linearised model plus the measurement noise
(:class:`~odocal.coordinator.estimation.records.NoiseModel`).

Borenstein & Feng's correction, reconciled with odocal's frame
--------------------------------------------------------------
Errors (measured minus odometry end pose, :attr:`UmbmarkRun.error`) are recorded in the
square's track frame (:mod:`odocal.schemas.tracks`: ccw starts heading +x, cw heading +y).
Rotating the cw errors by −90° (:math:`(x, y) \to (y, -x)`) puts both directions in the
*canonical* frame (both start heading +x, cw goes down; the bus ``Measurement``'s run frame),
where a first-order analysis of the forward model gives, per lap, with α the per-corner under-turn
(turn magnitude π/2 − α) and β the CCW heading change of each side (a Type B curvature):

.. math::

    x_{ccw} = 2S(\beta-\alpha),\; y_{ccw} = -2S(\beta-\alpha),\quad
    x_{cw} = -2S(\beta+\alpha),\; y_{cw} = -2S(\beta+\alpha),

and :math:`\theta_{ccw} = 4\beta - 4\alpha`, :math:`\theta_{cw} = 4\beta + 4\alpha`. Later laps
repeat the first to first order, so with n laps everything is n times larger (the seed's two
laps double the errors). Inverting, with the centres of gravity :math:`\bar x, \bar y`:

.. math::

    \alpha = \frac{\bar x_{cw} + \bar x_{ccw}}{-4nS},\quad
    \beta = \frac{\bar x_{cw} - \bar x_{ccw}}{-4nS},\quad
    \alpha_y = \frac{\bar y_{cw} - \bar y_{ccw}}{-4nS},\quad
    \beta_y = \frac{\bar y_{cw} + \bar y_{ccw}}{-4nS},

exactly Borenstein & Feng's formulas (their frame is the canonical one), and Jung & Chung's
heading form :math:`\alpha = (\bar\theta_{cw} - \bar\theta_{ccw})/(2K)`,
:math:`\beta = (\bar\theta_{cw} + \bar\theta_{ccw})/(8n)` with K the number of turns (4n).
Then :math:`R = (S/2)/\sin(\beta/2)`, :math:`E_d = (R + b/2)/(R - b/2)`,
:math:`E_b = (\pi/2)/(\pi/2 - \alpha)`, wheel factors :math:`c_L = 2/(E_d + 1)`,
:math:`c_R = 2/(1/E_d + 1)`, and the corrected dimensions
:math:`R_l = c_L R^n_l m`, :math:`R_r = c_R R^n_r m`, :math:`L = E_b L^n m` with b = 2L the
corrected wheelbase. UMBmark cannot see the mean wheel radius: a common scale m of both radii
turns every on-the-spot turn by m and is indistinguishable from a wheelbase error (turns
measure :math:`\bar R / L`). Borenstein assumes m = 1 (the nominal mean diameter is right);
``mean_radius_factor`` lets a linear test supply it.

The formulas are first order (``info["first_order_valid"]`` is 0 when |α| or |β| exceeds
0.1 rad, e.g. a missing tyre, E_d ≈ 1.16, curves each side by ~0.9 rad: use the joint
estimator then); with two laps the neglected terms are ~10 % of the errors for a
1 % wheelbase error. ``refine=True`` solves the exact forward model for :math:`(E_d, E_b)` by
least squares on the same centroid components, removing that bias.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from odocal.coordinator.estimation.records import (
    DimensionEstimate,
    Direction,
    LinearRun,
    NoiseModel,
    UmbmarkRun,
    direction_sign,
    make_estimate,
)
from odocal.schemas import kinematics
from odocal.schemas.params import RobotParams

FloatArray = NDArray[np.float64]
Method = Literal["x", "xy", "theta"]


def start_heading(direction: Direction) -> float:
    """Start heading of a UMBmark run in the square's frame (tracks: ccw +x, cw +y)."""
    return 0.0 if direction_sign(direction) > 0 else math.pi / 2


# ------------------------------------------------------------------------------ forward model


def firmware_counts(run: UmbmarkRun) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Encoder counts of every segment the firmware drives: ``(left, right, is_turn)``."""
    n, sgn = run.nominal, direction_sign(run.direction)
    c = n.counts_per_rev
    side = (
        run.side_mm * c / (2 * math.pi * n.wheel_radius_left_mm),
        run.side_mm * c / (2 * math.pi * n.wheel_radius_right_mm),
    )
    turn = (
        -sgn * n.half_wheelbase_mm * c / (4 * n.wheel_radius_left_mm),
        sgn * n.half_wheelbase_mm * c / (4 * n.wheel_radius_right_mm),
    )
    segs: list[tuple[float, float, bool]] = []
    for lap in range(run.laps):
        for corner in range(4):
            segs.append((*side, False))
            if run.final_turn or lap < run.laps - 1 or corner < 3:
                segs.append((*turn, True))
    a = np.array(segs, dtype=float)
    return a[:, 0], a[:, 1], a[:, 2].astype(bool)


def n_turns(run: UmbmarkRun) -> int:
    """Turns the firmware makes (4 per lap, minus one without the final turn)."""
    return 4 * run.laps - (0 if run.final_turn else 1)


def end_pose_error(
    dims: ArrayLike, run: UmbmarkRun, noise_inputs: ArrayLike | None = None, steps: int = 1
) -> FloatArray:
    """True end pose minus the firmware's internal end pose, ``(x_mm, y_mm, theta_rad)``.

    Parameters
    ----------
    dims
        True (R_l, R_r, L), shape ``(..., 3)``.
    run
        The run's design (direction, laps, side, final turn, nominal parameters).
    noise_inputs
        Optional ``(..., n_segments, 3)``: extra left/right wheel travel (mm) and extra heading
        (rad, applied after the segment) per segment.
    steps
        Arc steps per segment (1 is exact; more only checks that).
    """
    d = np.asarray(dims, dtype=float)
    el, er, _ = firmware_counts(run)
    c = run.nominal.counts_per_rev
    rl, rr, L = d[..., 0, None], d[..., 1, None], d[..., 2, None]
    dl = 2 * np.pi * rl * el / c  # (..., n)
    dr = 2 * np.pi * rr * er / c
    dl, dr = np.broadcast_arrays(dl, dr)
    eps = np.zeros(dl.shape)
    if noise_inputs is not None:
        z = np.asarray(noise_inputs, dtype=float)
        dl, dr, eps = dl + z[..., 0], dr + z[..., 1], eps + z[..., 2]
        dl, dr, eps = np.broadcast_arrays(dl, dr, eps)
    n = dl.shape[-1]
    # each segment: `steps` equal sub-steps, then a pure rotation by eps (d_l = -L eps, d_r = L eps)
    Lb = np.broadcast_to(L, dl.shape)
    sub_l = np.repeat(dl / steps, steps, axis=-1).reshape(*dl.shape[:-1], n, steps)
    sub_r = np.repeat(dr / steps, steps, axis=-1).reshape(*dr.shape[:-1], n, steps)
    all_l = np.concatenate([sub_l, (-Lb * eps)[..., None]], axis=-1).reshape(*dl.shape[:-1], -1)
    all_r = np.concatenate([sub_r, (Lb * eps)[..., None]], axis=-1).reshape(*dr.shape[:-1], -1)
    th0 = start_heading(run.direction)
    start = np.zeros(dl.shape[:-1] + (3,))
    start[..., 2] = th0
    end = kinematics.integrate_arcs(start, all_l, all_r, d[..., 2])[..., -1, :]
    th_nom = th0 + direction_sign(run.direction) * (np.pi / 2) * n_turns(run)
    return np.stack(
        [end[..., 0], end[..., 1], kinematics.wrap_angle(end[..., 2] - th_nom)], axis=-1
    )


def noise_variances(dims: ArrayLike, run: UmbmarkRun, noise: NoiseModel) -> FloatArray:
    """Variances ``(n_segments, 3)`` of the noise inputs of :func:`end_pose_error`."""
    d = np.asarray(dims, dtype=float)
    el, er, turn = firmware_counts(run)
    c = run.nominal.counts_per_rev
    tl, tr = np.abs(2 * np.pi * d[0] * el / c), np.abs(2 * np.pi * d[1] * er / c)
    q = np.where(turn, noise.spot_turn_slip_var_per_mm, noise.slip_var_per_mm)
    eps = np.where(turn, noise.spot_turn_heading_sd_rad**2, 0.0)
    return np.stack([q * tl, q * tr, eps], axis=-1)


def end_pose_covariance(dims: ArrayLike, run: UmbmarkRun, noise: NoiseModel) -> FloatArray:
    """Covariance (3 × 3; mm, mm, rad) of a measured end-pose error under ``noise``."""
    d = np.asarray(dims, dtype=float)
    var = noise_variances(d, run, noise)
    n = var.shape[0]
    h = np.array([1e-3, 1e-3, 1e-5])
    pert = np.zeros((2, n, 3, n, 3))
    idx = np.arange(n)
    for j in range(3):
        pert[0, idx, j, idx, j] = h[j]
        pert[1, idx, j, idx, j] = -h[j]
    out = end_pose_error(d, run, pert.reshape(2, n * 3, n, 3))  # (2, 3n, 3)
    out[..., 2] = kinematics.wrap_angle(out[..., 2])
    jac = ((out[0] - out[1]) / (2 * np.tile(h, n))[:, None]).T  # (3, 3n)
    cov = (jac * var.reshape(-1)) @ jac.T
    return cov + np.diag([noise.ruler_sd_mm**2, noise.ruler_sd_mm**2, noise.angle_gauge_sd_rad**2])


# ------------------------------------------------------------------------------- statistics


class UmbmarkSummary(msgspec.Struct, frozen=True, kw_only=True):
    """Centres of gravity of the end points (track frame), per direction.

    ``r_cw``/``r_ccw`` are the centroids' distances from the origin and
    ``e_max_syst_mm = max(r_cw, r_ccw)`` (Borenstein's measure of systematic error).
    """

    n_cw: int
    n_ccw: int
    centroid_cw: tuple[float, float]
    centroid_ccw: tuple[float, float]
    theta_mean_cw_deg: float
    theta_mean_ccw_deg: float
    r_cw: float
    r_ccw: float
    e_max_syst_mm: float


def _by_direction(runs: tuple[UmbmarkRun, ...] | list[UmbmarkRun]) -> dict[str, FloatArray]:
    out: dict[str, FloatArray] = {}
    for dirn in ("cw", "ccw"):
        pts = [r.error for r in runs if r.direction == dirn]
        out[dirn] = np.array(pts, dtype=float).reshape(-1, 3)
    return out


def summarize(runs: tuple[UmbmarkRun, ...] | list[UmbmarkRun]) -> UmbmarkSummary:
    """Centroids, r_cw, r_ccw and E_max,syst of UMBmark runs (nan for a missing direction)."""
    g = _by_direction(runs)
    m = {k: (v.mean(axis=0) if len(v) else np.full(3, np.nan)) for k, v in g.items()}
    r = {k: float(math.hypot(v[0], v[1])) for k, v in m.items()}
    return UmbmarkSummary(
        n_cw=len(g["cw"]),
        n_ccw=len(g["ccw"]),
        centroid_cw=(float(m["cw"][0]), float(m["cw"][1])),
        centroid_ccw=(float(m["ccw"][0]), float(m["ccw"][1])),
        theta_mean_cw_deg=math.degrees(m["cw"][2]),
        theta_mean_ccw_deg=math.degrees(m["ccw"][2]),
        r_cw=r["cw"],
        r_ccw=r["ccw"],
        e_max_syst_mm=float(np.nanmax([r["cw"], r["ccw"]])),
    )


# ------------------------------------------------------------------------------- correction


def dims_from_factors(
    nominal: RobotParams, e_d: float, e_b: float, mean_radius_factor: float = 1.0
) -> FloatArray:
    """(R_l, R_r, L) from Borenstein's E_d, E_b and the mean-radius factor m."""
    c_l, c_r = 2.0 / (e_d + 1.0), 2.0 / (1.0 / e_d + 1.0)
    m = mean_radius_factor
    return np.array(
        [
            c_l * nominal.wheel_radius_left_mm * m,
            c_r * nominal.wheel_radius_right_mm * m,
            e_b * nominal.half_wheelbase_mm * m,
        ]
    )


def factors_from_dims(nominal: RobotParams, dims: ArrayLike) -> tuple[float, float, float]:
    r"""Inverse of :func:`dims_from_factors`: :math:`(E_d, E_b, m)` of true dimensions."""
    rl, rr, L = (float(x) for x in np.asarray(dims, dtype=float))
    fl, fr = rl / nominal.wheel_radius_left_mm, rr / nominal.wheel_radius_right_mm
    m = 0.5 * (fl + fr)
    return fr / fl, L / (nominal.half_wheelbase_mm * m), m


def _canonical(obs: FloatArray, direction: str) -> FloatArray:
    """Rotate cw track-frame errors by −90° into the canonical frame (x, y, θ)."""
    if direction == "ccw":
        return obs
    return np.stack([obs[..., 1], -obs[..., 0], obs[..., 2]], axis=-1)


def _first_order(c: FloatArray, method: Method, side: float, laps: int, turns: int):
    """(α, β) from canonical centroids ``c = [x_cw, y_cw, θ_cw, x_ccw, y_ccw, θ_ccw]``."""
    xcw, ycw, tcw, xccw, yccw, tccw = c
    k = -4.0 * laps * side
    if method == "theta":
        return (tcw - tccw) / (2.0 * turns), (tcw + tccw) / (8.0 * laps)
    a, b = (xcw + xccw) / k, (xcw - xccw) / k
    if method == "xy":
        a, b = 0.5 * (a + (ycw - yccw) / k), 0.5 * (b + (ycw + yccw) / k)
    return a, b


def _factors_from_ab(alpha: float, beta: float, side: float, l_new: float) -> tuple[float, float]:
    e_b = (math.pi / 2) / (math.pi / 2 - alpha)
    s = l_new * math.sin(beta / 2)
    return (side / 2 + s) / (side / 2 - s), e_b


_COMPONENTS: dict[str, list[int]] = {"x": [0, 3], "xy": [0, 1, 3, 4], "theta": [2, 5]}


class BorensteinResult(msgspec.Struct, frozen=True, kw_only=True):
    """Borenstein & Feng's correction of one robot.

    ``alpha_rad`` (per-corner under-turn), ``beta_rad`` (per-side CCW curvature),
    ``radius_mm`` (R of the curved side; inf when β = 0), ``e_d`` (:math:`D_R/D_L` relative to
    the nominal ratio), ``e_b`` (:math:`b_{actual}/b_{nominal}` at the assumed mean radius),
    ``c_left``/``c_right`` (wheel factors keeping the mean diameter), the corrected dimensions
    in ``estimate`` (estimator ``umbmark``; covariance from the centroids' scatter by the delta
    method, t intervals with Welch–Satterthwaite degrees of freedom).
    """

    alpha_rad: float
    beta_rad: float
    radius_mm: float
    e_d: float
    e_b: float
    c_left: float
    c_right: float
    method: str
    refined: bool
    summary: UmbmarkSummary
    estimate: DimensionEstimate


def borenstein_correction(
    runs: tuple[UmbmarkRun, ...] | list[UmbmarkRun],
    *,
    method: Method = "xy",
    refine: bool = True,
    mean_radius_factor: float = 1.0,
    mean_radius_factor_se: float = 0.0,
) -> BorensteinResult:
    """Borenstein & Feng's UMBmark correction (see the module docstring).

    Parameters
    ----------
    runs
        CW and CCW runs of one robot, all with the same nominal parameters, laps, side and
        final-turn setting.
    method
        ``x`` (Borenstein's original x-forms), ``xy`` (x- and y-forms averaged) or ``theta``
        (Jung & Chung's end-heading forms).
    refine
        Solve the exact forward model on the same components instead of the first-order
        formulas (removes their second-order bias; the uncertainty is propagated the same way).
    mean_radius_factor, mean_radius_factor_se
        m = true mean radius / nominal mean radius (Borenstein: 1) and its standard error.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("borenstein_correction: no runs")
    ref = runs[0]
    for r in runs:
        if (r.nominal.dimensions(), r.laps, r.side_mm, r.final_turn) != (
            ref.nominal.dimensions(),
            ref.laps,
            ref.side_mm,
            ref.final_turn,
        ):
            raise ValueError("borenstein_correction: runs differ in nominal params/laps/side")
    g = {k: _canonical(v, k) for k, v in _by_direction(runs).items()}
    if len(g["cw"]) == 0 or len(g["ccw"]) == 0:
        raise ValueError("borenstein_correction: needs CW and CCW runs")
    c = np.concatenate([g["cw"].mean(axis=0), g["ccw"].mean(axis=0)])
    nom, side, laps, turns = ref.nominal, ref.side_mm, ref.laps, n_turns(ref)
    m = mean_radius_factor
    comp = _COMPONENTS[method]
    runs_cw = msgspec.structs.replace(ref, direction="cw")
    runs_ccw = msgspec.structs.replace(ref, direction="ccw")

    def predicted(f: FloatArray) -> FloatArray:
        dims = dims_from_factors(nom, 1.0 + f[0], 1.0 + f[1], m)
        out = [_canonical(end_pose_error(dims, rr), rr.direction) for rr in (runs_cw, runs_ccw)]
        return np.concatenate(out)

    def first_order_factors(cc: FloatArray) -> FloatArray:
        a, b = _first_order(cc, method, side, laps, turns)
        e_b = (math.pi / 2) / (math.pi / 2 - a)
        e_d, e_b = _factors_from_ab(a, b, side, e_b * nom.half_wheelbase_mm * m)
        return np.array([e_d - 1.0, e_b - 1.0])

    f0 = first_order_factors(c)
    if refine:
        sol = optimize.least_squares(
            lambda f: (predicted(f) - c)[comp], f0, x_scale=1e-3, xtol=1e-12, ftol=1e-12
        )
        f = sol.x
        jac = _num_jac(lambda ff: predicted(ff)[comp], f, 1e-6)  # d obs / d factors
        dfdc = np.zeros((2, 6))
        dfdc[:, comp] = np.linalg.pinv(jac)
    else:
        f = f0
        dfdc = _num_jac(first_order_factors, c, np.array([1e-3, 1e-3, 1e-6] * 2))
    e_d, e_b = 1.0 + f[0], 1.0 + f[1]
    dims = dims_from_factors(nom, e_d, e_b, m)
    dpdf = _num_jac(lambda ff: dims_from_factors(nom, 1 + ff[0], 1 + ff[1], m), f, 1e-7)
    gmat = dpdf @ dfdc  # (3, 6): d params / d centroids
    covs, nus = _delta_cov(gmat, g)
    cov = covs + np.outer(dims / m, dims / m) * mean_radius_factor_se**2
    # α, β implied by the (possibly refined) factors
    l_new = dims[2]
    alpha = math.pi / 2 - (math.pi / 2) / e_b
    s = (side / 2) * (e_d - 1) / (e_d + 1) / l_new
    beta = 2 * math.asin(max(-1.0, min(1.0, s)))
    radius = (side / 2) / math.sin(beta / 2) if beta != 0 else math.inf
    est = make_estimate(
        "umbmark",
        dims,
        cov,
        len(runs),
        dof=float(np.nanmin(nus)),
        ci_dof=tuple(nus),
        info={
            "e_d": e_d,
            "e_b": e_b,
            "alpha_rad": alpha,
            "beta_rad": beta,
            "mean_radius_factor": m,
            "refined": float(refine),
            "first_order_valid": float(abs(alpha) < 0.1 and abs(beta) < 0.1),
        },
        run_ids=tuple(r.run_id for r in runs),
    )
    return BorensteinResult(
        alpha_rad=alpha,
        beta_rad=beta,
        radius_mm=radius,
        e_d=e_d,
        e_b=e_b,
        c_left=2.0 / (e_d + 1.0),
        c_right=2.0 / (1.0 / e_d + 1.0),
        method=method,
        refined=refine,
        summary=summarize(runs),
        estimate=est,
    )


def mean_radius_factor_from_linear(
    runs: Sequence[LinearRun], *, path_factor: float = 1.0
) -> tuple[float, float]:
    r"""m = true mean radius / nominal mean radius from linear tests, and its standard error.

    The firmware's reported distance is :math:`D = \pi(R^n_l\Delta e_l + R^n_r\Delta e_r)/C`
    while the true one is :math:`\kappa D_{strip} \approx m D`, so :math:`m_k = \kappa
    D_{strip}/D_k`; the mean over runs and its sd/√n. Feeds ``mean_radius_factor`` of
    :func:`borenstein_correction` for an estimate independent of the circuit.
    """
    m = np.array([path_factor * r.strip_mm / (r.error_mm + r.strip_mm) for r in runs])
    if m.size == 0:
        raise ValueError("mean_radius_factor_from_linear: no runs")
    se = float(m.std(ddof=1) / math.sqrt(m.size)) if m.size > 1 else math.nan
    return float(m.mean()), se


def _num_jac(fun, x: FloatArray, h) -> FloatArray:
    x = np.asarray(x, dtype=float)
    hh = np.broadcast_to(np.asarray(h, dtype=float), x.shape)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = hh[j]
        cols.append((np.asarray(fun(x + e)) - np.asarray(fun(x - e))) / (2 * hh[j]))
    return np.stack(cols, axis=-1)


def _delta_cov(gmat: FloatArray, g: dict[str, FloatArray]) -> tuple[FloatArray, list[float]]:
    """Covariance of params = G V Gᵀ with V the centroids' covariance (per direction), and the
    Welch–Satterthwaite degrees of freedom of each parameter."""
    cov = np.zeros((3, 3))
    parts = []
    for k, sl in (("cw", slice(0, 3)), ("ccw", slice(3, 6))):
        pts = g[k]
        n = len(pts)
        s = np.cov(pts.T, ddof=1) if n >= 2 else np.full((3, 3), np.nan)
        gk = gmat[:, sl]
        ck = gk @ s @ gk.T / n
        cov += ck
        parts.append((np.diag(ck), n))
    nus = []
    for j in range(3):
        num = sum(v[j] for v, _ in parts) ** 2
        den = sum(v[j] ** 2 / (n - 1) for v, n in parts if n > 1)
        nus.append(float(num / den) if den > 0 else math.inf)
    return cov, nus
