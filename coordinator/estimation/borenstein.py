r"""Borenstein & Feng's UMBmark correction (Type A wheelbase, Type B wheel-diameter ratio).

J. Borenstein and L. Feng, "Measurement and correction of systematic odometry errors in mobile
robots", *IEEE Trans. Robotics and Automation* 12(6), 1996; the heading form from C. Jung and
W. Chung, "Accurate calibration of two wheel differential mobile robots by using experimental
heading errors", *ICRA* 2012. The forward model and the end-point statistics are
:mod:`odocal.coordinator.estimation.umbmark`.

Correction, in odocal's frame
-----------------------------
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

Uncertainty by the delta method
-------------------------------
The estimate is a smooth function of the six canonical centroids
:math:`c = (\bar x, \bar y, \bar\theta)_{cw,ccw}`: :math:`p = P(f(c))` with f the factor
offsets :math:`(E_d - 1, E_b - 1)`. Its sensitivity :math:`G = \partial P/\partial f\,
\partial f/\partial c` (3 × 6) is taken by central differences
(:func:`~odocal.coordinator.estimation.numerics.central_jacobian`); for the refined solution
:math:`\partial f/\partial c` on the fitted components is the pseudo-inverse of the forward
model's Jacobian :math:`\partial c/\partial f` (zero elsewhere). The two directions' centroids
are independent with covariances :math:`S_k / n_k` (:math:`S_k` the sample covariance of the
end points), so :math:`\operatorname{Cov}(\hat p) = \sum_k G_k S_k G_k^T / n_k`, plus
:math:`\sigma_m^2\,(p/m)(p/m)^T` for the mean-radius factor's standard error. Each
parameter's degrees of freedom are Welch–Satterthwaite's,
:math:`\nu_j = (\sum_k v_{kj})^2 / \sum_k v_{kj}^2/(n_k - 1)`, :math:`v_{kj}` the j-th
diagonal element of direction k's term.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from odocal.coordinator.estimation.numerics import central_jacobian
from odocal.coordinator.estimation.records import (
    DimensionEstimate,
    LinearRun,
    NoiseModel,
    UmbmarkRun,
    make_estimate,
)
from odocal.coordinator.estimation.umbmark import (
    UmbmarkSummary,
    centroid_weights,
    end_points_by_direction,
    end_pose_error,
    n_turns,
    summarize,
)
from odocal.schemas.params import RobotParams

FloatArray = NDArray[np.float64]
Method = Literal["x", "xy", "theta"]

#: Which canonical centroid components (x, y, θ of cw, then of ccw) each method fits.
COMPONENTS: dict[str, list[int]] = {"x": [0, 3], "xy": [0, 1, 3, 4], "theta": [2, 5]}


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


def canonical(errors: FloatArray, direction: str) -> FloatArray:
    r"""End-pose errors ``(..., 3)`` in the canonical frame: cw track-frame errors rotated by
    −90°, :math:`(x, y, \theta) \to (y, -x, \theta)`; ccw ones unchanged."""
    if direction == "ccw":
        return errors
    return np.stack([errors[..., 1], -errors[..., 0], errors[..., 2]], axis=-1)


def first_order_angles(
    c: FloatArray, method: Method, side: float, laps: int, turns: int
) -> tuple[float, float]:
    """(α, β) from canonical centroids ``c = [x_cw, y_cw, θ_cw, x_ccw, y_ccw, θ_ccw]`` by the
    first-order formulas (``xy``: the x- and y-forms averaged)."""
    xcw, ycw, tcw, xccw, yccw, tccw = c
    k = -4.0 * laps * side
    if method == "theta":
        return (tcw - tccw) / (2.0 * turns), (tcw + tccw) / (8.0 * laps)
    a, b = (xcw + xccw) / k, (xcw - xccw) / k
    if method == "xy":
        a, b = 0.5 * (a + (ycw - yccw) / k), 0.5 * (b + (ycw + yccw) / k)
    return a, b


def factors_from_angles(
    alpha: float,
    beta: float,
    side: float,
    nominal_half_wheelbase_mm: float,
    mean_radius_factor: float = 1.0,
) -> tuple[float, float]:
    r""":math:`(E_d, E_b)` from (α, β) on a square of side S.

    :math:`E_b = (\pi/2)/(\pi/2 - \alpha)`; the corrected half-wheelbase is
    :math:`L = E_b L^n m` (b = 2L), the side's radius of curvature
    :math:`R = (S/2)/\sin(\beta/2)`, and
    :math:`E_d = (R + b/2)/(R - b/2) = (S/2 + L\sin(\beta/2))/(S/2 - L\sin(\beta/2))`.
    """
    e_b = (math.pi / 2) / (math.pi / 2 - alpha)
    s = e_b * nominal_half_wheelbase_mm * mean_radius_factor * math.sin(beta / 2)
    return (side / 2 + s) / (side / 2 - s), e_b


def angles_from_factors(
    e_d: float,
    e_b: float,
    side: float,
    nominal_half_wheelbase_mm: float,
    mean_radius_factor: float = 1.0,
) -> tuple[float, float]:
    """(α, β) implied by :math:`(E_d, E_b)`, the inverse of :func:`factors_from_angles`."""
    half_wheelbase = e_b * nominal_half_wheelbase_mm * mean_radius_factor
    alpha = math.pi / 2 - (math.pi / 2) / e_b
    s = (side / 2) * (e_d - 1) / (e_d + 1) / half_wheelbase
    return alpha, 2 * math.asin(max(-1.0, min(1.0, s)))


class _SquareCorrection:
    """The correction of one UMBmark design as functions of the factor offsets
    f = (E_d − 1, E_b − 1) and of the canonical centroids c (six components)."""

    def __init__(self, design: UmbmarkRun, method: Method, mean_radius_factor: float):
        self.nominal, self.side, self.laps = design.nominal, design.side_mm, design.laps
        self.turns = n_turns(design)
        self.method, self.m = method, mean_radius_factor
        self.components = COMPONENTS[method]
        self.designs = [msgspec.structs.replace(design, direction=d) for d in ("cw", "ccw")]

    def dimensions(self, f: FloatArray) -> FloatArray:
        """(R_l, R_r, L) of factor offsets f."""
        return dims_from_factors(self.nominal, 1 + f[0], 1 + f[1], self.m)

    def predicted(self, f: FloatArray) -> FloatArray:
        """Canonical centroids the exact forward model predicts for factor offsets f."""
        dims = self.dimensions(f)
        return np.concatenate(
            [canonical(end_pose_error(dims, d), d.direction) for d in self.designs]
        )

    def first_order(self, c: FloatArray) -> FloatArray:
        """Factor offsets from the first-order formulas."""
        a, b = first_order_angles(c, self.method, self.side, self.laps, self.turns)
        e_d, e_b = factors_from_angles(a, b, self.side, self.nominal.half_wheelbase_mm, self.m)
        return np.array([e_d - 1.0, e_b - 1.0])

    def solve_first_order(self, c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """f and ∂f/∂c (2 × 6) of the first-order formulas (steps 1 µm and 1 µrad)."""
        return self.first_order(c), central_jacobian(self.first_order, c, [1e-3, 1e-3, 1e-6] * 2)

    def solve_refined(self, c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """f minimising the fitted components' misfit to the exact forward model (from the
        first-order solution), and ∂f/∂c = (∂c/∂f)⁺ on those components."""
        comp = self.components
        sol = optimize.least_squares(
            lambda f: (self.predicted(f) - c)[comp],
            self.first_order(c),
            x_scale=1e-3,
            xtol=1e-12,
            ftol=1e-12,
        )
        jac = central_jacobian(lambda f: self.predicted(f)[comp], sol.x, 1e-6)  # ∂c/∂f
        dfdc = np.zeros((2, 6))
        dfdc[:, comp] = np.linalg.pinv(jac)
        return sol.x, dfdc

    def dimensions_jacobian(self, f: FloatArray) -> FloatArray:
        """∂(R_l, R_r, L)/∂f (3 × 2)."""
        return central_jacobian(self.dimensions, f, 1e-7)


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
    runs: Sequence[UmbmarkRun],
    *,
    method: Method = "xy",
    refine: bool = True,
    mean_radius_factor: float = 1.0,
    mean_radius_factor_se: float = 0.0,
    noise: NoiseModel | None = None,
) -> BorensteinResult:
    """Borenstein & Feng's UMBmark correction (see the module docstring).

    Canonical centroids → factors E_d, E_b (first order, or refined on the exact forward
    model) → dimensions → covariance by the delta method.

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
    noise
        The stated noise model of the centroids' weights (:func:`~odocal.coordinator.
        estimation.umbmark.centroid_weights`: each run weighted by its process and measurement
        covariance, equal weights unless a run states its own, e.g. a line-target run).
    """
    runs = list(runs)
    design = _common_design(runs)
    points = {k: canonical(v, k) for k, v in end_points_by_direction(runs).items()}
    if len(points["cw"]) == 0 or len(points["ccw"]) == 0:
        raise ValueError("borenstein_correction: needs CW and CCW runs")
    weights = {
        k: _canonical_weights(centroid_weights([r for r in runs if r.direction == k], noise), k)
        for k in ("cw", "ccw")
    }
    centroids = np.concatenate(
        [np.einsum("nij,nj->i", weights[k], points[k]) for k in ("cw", "ccw")]
    )
    model = _SquareCorrection(design, method, mean_radius_factor)
    f, dfdc = model.solve_refined(centroids) if refine else model.solve_first_order(centroids)
    dims = model.dimensions(f)
    gmat = model.dimensions_jacobian(f) @ dfdc
    cov, nus = _delta_method_covariance(gmat, points, weights, centroids)
    scale = dims / mean_radius_factor
    cov = cov + np.outer(scale, scale) * mean_radius_factor_se**2
    est = _umbmark_estimate(model, f, cov, nus, runs, refine)
    e_d, beta = est.info["e_d"], est.info["beta_rad"]
    return BorensteinResult(
        alpha_rad=est.info["alpha_rad"],
        beta_rad=beta,
        radius_mm=(design.side_mm / 2) / math.sin(beta / 2) if beta != 0 else math.inf,
        e_d=e_d,
        e_b=est.info["e_b"],
        c_left=2.0 / (e_d + 1.0),
        c_right=2.0 / (1.0 / e_d + 1.0),
        method=method,
        refined=refine,
        summary=summarize(runs),
        estimate=est,
    )


def _umbmark_estimate(
    model: _SquareCorrection,
    f: FloatArray,
    cov: FloatArray,
    nus: tuple[float, float, float],
    runs: list[UmbmarkRun],
    refine: bool,
) -> DimensionEstimate:
    """The ``umbmark`` estimate of factor offsets f; ``info`` carries E_d, E_b, the implied
    α and β, m, and whether the first-order formulas hold (|α|, |β| < 0.1 rad)."""
    e_d, e_b = 1.0 + f[0], 1.0 + f[1]
    alpha, beta = angles_from_factors(
        e_d, e_b, model.side, model.nominal.half_wheelbase_mm, model.m
    )
    info = {
        "e_d": e_d,
        "e_b": e_b,
        "alpha_rad": alpha,
        "beta_rad": beta,
        "mean_radius_factor": model.m,
        "refined": float(refine),
        "first_order_valid": float(abs(alpha) < 0.1 and abs(beta) < 0.1),
    }
    return make_estimate(
        "umbmark",
        model.dimensions(f),
        cov,
        len(runs),
        dof=float(np.nanmin(nus)),
        ci_dof=nus,
        info=info,
        run_ids=tuple(r.run_id for r in runs),
    )


def _common_design(runs: list[UmbmarkRun]) -> UmbmarkRun:
    """The first run, after checking every run shares its nominal parameters, laps, side and
    final-turn setting (the correction inverts one design's forward model)."""
    if not runs:
        raise ValueError("borenstein_correction: no runs")
    ref = runs[0]
    key = (ref.nominal.dimensions(), ref.laps, ref.side_mm, ref.final_turn)
    for r in runs:
        if (r.nominal.dimensions(), r.laps, r.side_mm, r.final_turn) != key:
            raise ValueError("borenstein_correction: runs differ in nominal params/laps/side")
    return ref


def _canonical_weights(weights: FloatArray, direction: str) -> FloatArray:
    """Track-frame centroid weights in the canonical frame (cw: rotated by −90°)."""
    if direction == "ccw":
        return weights
    rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return rot @ weights @ rot.T


def _delta_method_covariance(
    gmat: FloatArray,
    points: dict[str, FloatArray],
    weights: dict[str, FloatArray],
    centroids: FloatArray,
) -> tuple[FloatArray, tuple[float, float, float]]:
    r"""Covariance of the parameters, :math:`\sum_k \sum_i (G_k A_{ki}) S_k (G_k A_{ki})^T`
    over the two directions (``gmat`` = G, 3 × 6, cw columns first; :math:`A_{ki}` the
    centroid weights, :math:`S_k` the scatter about the centroid, n − 1 in the denominator;
    :math:`G_k S_k G_k^T / n_k` for equal weights), and each parameter's Welch–Satterthwaite
    degrees of freedom."""
    cov = np.zeros((3, 3))
    parts = []
    for k, sl in (("cw", slice(0, 3)), ("ccw", slice(3, 6))):
        pts = points[k]
        n = len(pts)
        dev = pts - centroids[sl]
        s = dev.T @ dev / (n - 1) if n >= 2 else np.full((3, 3), np.nan)
        ga = np.einsum("pj,njk->npk", gmat[:, sl], weights[k])
        ck = np.einsum("npj,jk,nqk->pq", ga, s, ga)
        cov += ck
        parts.append((np.diag(ck), n))
    nus = []
    for j in range(3):
        num = sum(v[j] for v, _ in parts) ** 2
        den = sum(v[j] ** 2 / (n - 1) for v, n in parts if n > 1)
        nus.append(float(num / den) if den > 0 else math.inf)
    return cov, (nus[0], nus[1], nus[2])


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
