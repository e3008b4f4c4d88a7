r"""How far apart the CW and CCW UMBmark end points are: the centroid separation, with an interval.

After calibration the CW and CCW clusters should coincide; a non-significant clustering test
says only that the data cannot tell them apart, not that they coincide. The answer a reader
needs is the separation :math:`\lVert\delta\rVert` (mm) with the range the data allow.

Model. End points of direction k are independent draws :math:`x \sim N(\mu_k, \Sigma_k)`
(p = 2: x, y), covariances unequal. With sample means :math:`\bar x_k`, sample covariances
:math:`S_k` and :math:`V_k = S_k / n_k`, the centroid difference
:math:`d = \bar x_1 - \bar x_2` estimates :math:`\delta = \mu_1 - \mu_2` with covariance
:math:`V = V_1 + V_2`.

Interval. :math:`T^2(\delta) = (d - \delta)^T V^{-1} (d - \delta)` is approximately
:math:`\frac{\nu p}{\nu - p + 1} F(p, \nu - p + 1)` with Krishnamoorthy and Yu's (2004)
degrees of freedom (the multivariate Welch–Satterthwaite)

.. math::

    \nu = \frac{p + p^2}{\sum_k \frac{1}{n_k - 1}\left[\operatorname{tr}\big((V_k V^{-1})^2\big)
          + \big(\operatorname{tr}(V_k V^{-1})\big)^2\right]} .

The 95 % confidence region for δ is the ellipse :math:`T^2(\delta) \le q`,
:math:`q = \frac{\nu p}{\nu - p + 1} F_{0.95}(p, \nu - p + 1)`; the interval for the
separation is the nearest and the farthest distance from the origin to that region (0 when the
origin is inside it, exactly when the two-sample test of :math:`\delta = 0` is not significant
at 5 %). Being a projection of a 95 % region it covers at least 95 % for any δ (about 95 % at
δ = 0, more for well-separated clusters; tested). The reported ``se_mm`` is the delta-method
standard error :math:`\sqrt{u^T V u}`, :math:`u = d/\lVert d\rVert` (for reading; the interval
does not use it), and :math:`\lVert d\rVert` is biased up by about
:math:`\operatorname{tr}V/(2\lVert\delta\rVert)` when the separation is small.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import ArrayLike
from scipy import optimize, stats

P = 2  # dimensions of an end point (x, y)


class Separation(msgspec.Struct, frozen=True, kw_only=True):
    """The CW − CCW centroid difference and its length (mm) with a 95 % interval.

    ``value_mm`` = ‖d‖, ``se_mm`` its delta-method standard error, ``ci95_mm`` the interval
    (module doc), ``dof`` Krishnamoorthy–Yu ν, ``p_value`` of the test δ = 0 with unequal
    covariances (< 0.05 exactly when the interval excludes 0), ``difference_mm`` d = (dx, dy),
    ``groups`` (n_cw, n_ccw), ``method`` a sentence.
    """

    value_mm: float
    se_mm: float
    ci95_mm: tuple[float, float]
    dof: float
    p_value: float
    difference_mm: tuple[float, float]
    groups: tuple[int, int]
    method: str = (
        "distance between the CW and CCW centroids; 95 % interval = nearest and farthest "
        "distance from 0 of the 95 % confidence ellipse of the centroid difference (unequal "
        "covariances, Krishnamoorthy–Yu degrees of freedom)"
    )


def _boundary_extremes(d: np.ndarray, chol: np.ndarray, radius: float) -> tuple[float, float]:
    """Smallest and largest ‖d + radius·chol·(cos φ, sin φ)‖ over φ: a grid, then refined."""

    def dist(phi: float | np.ndarray) -> np.ndarray:
        u = np.stack([np.cos(phi), np.sin(phi)])
        return np.linalg.norm(d[:, None] + radius * (chol @ u.reshape(2, -1)), axis=0)

    grid = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    r = dist(grid)
    step = grid[1] - grid[0]

    def refined(k: int, sign: float) -> float:
        res = optimize.minimize_scalar(
            lambda phi: sign * float(dist(phi)[0]),
            bounds=(grid[k] - step, grid[k] + step),
            method="bounded",
            options={"xatol": 1e-10},
        )
        return sign * float(res.fun)

    k_lo, k_hi = int(np.argmin(r)), int(np.argmax(r))
    return min(float(r[k_lo]), refined(k_lo, 1.0)), max(float(r[k_hi]), refined(k_hi, -1.0))


def centroid_separation(a_xy: ArrayLike, b_xy: ArrayLike, *, level: float = 0.95) -> Separation:
    """Separation of the centroids of two sets of 2-D points (rows), with its interval.

    Parameters
    ----------
    a_xy, b_xy
        (n, 2) end points (mm) of the two directions, n ≥ 2 each, together enough to make the
        difference's covariance V positive definite.
    level
        Confidence level of the interval.

    Raises
    ------
    ValueError
        Fewer than two points in a group, or a singular V (all points on one line).
    """
    a = np.asarray(a_xy, dtype=float).reshape(-1, P)
    b = np.asarray(b_xy, dtype=float).reshape(-1, P)
    n = (a.shape[0], b.shape[0])
    if min(n) < 2:
        raise ValueError(f"centroid_separation: needs 2 or more points per group, got {n}")
    d = a.mean(axis=0) - b.mean(axis=0)
    vk = [np.cov(x.T, ddof=1) / x.shape[0] for x in (a, b)]
    v = vk[0] + vk[1]
    eig = np.linalg.eigvalsh(v)
    if not eig[0] > 1e-12 * max(float(eig[-1]), 0.0):
        raise ValueError("centroid_separation: the points do not span two dimensions")
    chol = np.linalg.cholesky(v)
    vinv = np.linalg.inv(v)
    shares = [vk_ @ vinv for vk_ in vk]  # V_k V^-1
    denom = sum(
        (np.trace(m @ m) + np.trace(m) ** 2) / (nk - 1) for m, nk in zip(shares, n, strict=True)
    )
    nu = (P + P**2) / denom
    factor = nu * P / (nu - P + 1)
    q = factor * float(stats.f.ppf(level, P, nu - P + 1))
    t2 = float(d @ vinv @ d)
    lo, hi = _boundary_extremes(d, chol, math.sqrt(q))
    if t2 <= q:
        lo = 0.0
    norm = float(np.linalg.norm(d))
    u = d / norm if norm > 0 else np.linalg.eigh(v)[1][:, -1]
    return Separation(
        value_mm=norm,
        se_mm=float(math.sqrt(u @ v @ u)),
        ci95_mm=(lo, hi),
        dof=float(nu),
        p_value=float(stats.f.sf(t2 / factor, P, nu - P + 1)),
        difference_mm=(float(d[0]), float(d[1])),
        groups=(int(n[0]), int(n[1])),
    )
