r"""The fleet as a whole: which robots are outliers, the recommended defaults, the spread.

Model
-----
Robot :math:`i`'s estimate of a dimension is :math:`x_i = \mu + b_i + e_i` with the
between-robot manufacturing spread :math:`b_i \sim N(0, \tau^2)` and the estimate's own error
:math:`e_i \sim N(0, s_i^2)`, :math:`s_i` its *statistical* standard error. The print-scale
term of an estimate's covariance is left out of :math:`s_i`: every robot calibrated on one
print shares it, so it moves the whole fleet and not one robot against the others.

Outliers
--------
For each dimension, the centre is the fleet's median :math:`c` (robust: one broken robot in
three does not move it) and robot :math:`i`'s value is standardised by what it should scatter by,

.. math::  z_i = \frac{x_i - c}{\sqrt{s_i^2 + \tau^2}}.

A value is flagged when :math:`|z_i| > z^*`, with :math:`z^*` set so that the chance that *any*
of a normal fleet's :math:`3N` values is flagged is :math:`\alpha` (5 % by default). From
:data:`MC_CALIBRATION_BELOW` robots on, :math:`z^* = \Phi^{-1}(1 - \alpha / (2 \cdot 3N))`
(Bonferroni; :math:`x_i - c` is then nearly normal with variance
:math:`\sigma_i^2 (1 - (2 - \pi/2)/N)`, so this is slightly conservative). In smaller fleets
:math:`x_i - c` is far from normal (with three robots one of them *is* the median), so
:math:`z^*` is the :math:`1 - \alpha` quantile of :math:`\max_{i,k} |z_{ik}|` over
:data:`CALIBRATION_DRAWS` simulated normal fleets with the same standard errors and spread:
exact under the model whatever N, and deterministic (a fixed seed). Exclusion is per
dimension: a robot with a missing tyre leaves the left-radius default and keeps its say on the
half-wheelbase.

:math:`\tau` is a prior (the manufacturing spread: 0.06 mm for radii, 0.15 mm for the
half-wheelbase, the seed's robots' spread) until the fleet is large enough to measure it (from
15 robots): then :math:`\tau = \max(\tau_{prior}, \hat\tau)` with the robust
:math:`\hat\tau^2 = Q_n^2 - \operatorname{med} s_i^2` (:func:`qn_scale`: Rousseeuw and Croux's
:math:`Q_n`, 50 % breakdown like the MAD but 82 % efficient at the normal instead of 37 %: at
100 robots its relative sampling sd is ≈ 8 % against the MAD's ≈ 12 %, and since the rule takes
the larger of prior and estimate, a noisier estimate inflates τ and costs detection).
With fewer than three robots nothing is judged: with two, either could be the odd one. If a
fleet's real spread is wider than the prior and the fleet has fewer than 15 robots, normal
robots are flagged more often than :math:`\alpha`; set the prior (``--fleet-spread``) from the
lab's records.

Defaults and spread
-------------------
A dimension's default is the mean of the robots not flagged on it, with a Student-t 95 %
interval (:math:`n - 1` degrees of freedom; for one robot, :math:`\pm 1.96
\sqrt{s^2 + \tau^2}`); the mean radius is the mean of :math:`(R_l + R_r)/2` over robots flagged
on neither wheel. The measured spread is :math:`\hat\tau^2 = S^2 - \overline{s^2}` of those
robots, with the :math:`\chi^2_{n-1}` interval of :math:`S^2` carried through (clipped at 0).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence

import msgspec
import numpy as np
from scipy import stats

from odocal.coordinator.estimation.records import PARAM_NAMES

LABELS = {
    "wheel_radius_left_mm": "R_l",
    "wheel_radius_right_mm": "R_r",
    "half_wheelbase_mm": "L",
    "mean_radius_mm": "R (mean of both wheels)",
}
#: Robots needed before anything is judged an outlier.
MIN_ROBOTS = 3
#: Robots from which the spread is measured rather than taken from the prior.
DATA_SPREAD_FROM = 15
#: Below this many robots the critical value is calibrated by simulation (see the module doc).
MC_CALIBRATION_BELOW = 15
CALIBRATION_DRAWS = 100_000
CALIBRATION_SEED = 20261217
#: Rousseeuw and Croux's consistency factor of :math:`Q_n` at the normal.
QN_CONSISTENCY = 2.2219


class FleetPrior(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What is assumed before the fleet is measured: the between-robot spread (mm, 1 sd) and
    the family-wise false-flag rate over the fleet."""

    tau_radius_mm: float = 0.06
    tau_half_wheelbase_mm: float = 0.15
    family_alpha: float = 0.05

    def tau(self, parameter: str) -> float:
        return (
            self.tau_half_wheelbase_mm if parameter == "half_wheelbase_mm" else self.tau_radius_mm
        )


class RobotDimensions(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's estimate: values (R_l, R_r, L) and their statistical standard errors (mm)."""

    values: tuple[float, float, float]
    se: tuple[float, float, float]


class Verdict(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's value of one dimension against the others."""

    robot: str
    parameter: str
    label: str
    value: float
    centre: float
    z: float
    flagged: bool


class FleetDefault(msgspec.Struct, frozen=True, kw_only=True):
    """A recommended default: the mean of the robots kept, its interval, who was left out."""

    parameter: str
    label: str
    value: float
    se: float
    ci95: tuple[float, float]
    n_robots: int
    excluded: tuple[str, ...] = ()


class Spread(msgspec.Struct, frozen=True, kw_only=True):
    """The between-robot spread of one dimension: what the outlier rule used, what was seen."""

    parameter: str
    label: str
    tau_used_mm: float
    source: str  # "prior" or "data"
    tau_measured_mm: float | None = None
    ci95: tuple[float, float] | None = None


class FleetAssessment(msgspec.Struct, frozen=True, kw_only=True):
    """Outliers, defaults and spread of a fleet; ``judged`` is False below :data:`MIN_ROBOTS`."""

    n_robots: int
    judged: bool
    note: str
    z_critical: float | None
    family_alpha: float
    verdicts: tuple[Verdict, ...]
    defaults: tuple[FleetDefault, ...]
    spread: tuple[Spread, ...]

    @property
    def outliers(self) -> tuple[Verdict, ...]:
        return tuple(v for v in self.verdicts if v.flagged)


def bonferroni_z(n_robots: int, family_alpha: float = 0.05) -> float:
    """Two-sided Bonferroni critical value over the fleet's ``3 n_robots`` values."""
    return float(stats.norm.isf(family_alpha / (2 * len(PARAM_NAMES) * n_robots)))


def standardised(x: np.ndarray, se: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(median, z) over the last axis of ``x``: ``z = (x - median) / sqrt(se² + tau²)``."""
    centre = np.median(x, axis=-1, keepdims=True)
    return centre, (x - centre) / np.sqrt(se**2 + tau**2)


def calibrated_z(
    se: np.ndarray,
    taus: Sequence[float],
    family_alpha: float = 0.05,
    rng: np.random.Generator | None = None,
) -> float:
    """The ``1 - family_alpha`` quantile of the largest |z| of simulated normal fleets.

    ``se`` is (n, 3), the robots' standard errors; ``taus`` the three spreads. Each of
    :data:`CALIBRATION_DRAWS` fleets draws every value from N(0, se² + τ²) and keeps its largest
    |z| over all 3n values.
    """
    rng = rng if rng is not None else np.random.default_rng(CALIBRATION_SEED)
    n = se.shape[0]
    largest = np.zeros(CALIBRATION_DRAWS)
    for k, tau in enumerate(taus):
        sd = np.sqrt(se[:, k] ** 2 + tau**2)
        x = sd * rng.standard_normal((CALIBRATION_DRAWS, n))
        largest = np.maximum(largest, np.abs(standardised(x, se[:, k], tau)[1]).max(axis=1))
    return float(np.quantile(largest, 1.0 - family_alpha))


def critical_z(se: np.ndarray, taus: Sequence[float], family_alpha: float = 0.05) -> float:
    """z* for a fleet with standard errors ``se`` (n, 3): calibrated below
    :data:`MC_CALIBRATION_BELOW` robots, Bonferroni from there (see the module docstring)."""
    n = se.shape[0]
    if n < MC_CALIBRATION_BELOW:
        key = tuple(map(tuple, np.round(se, 9).tolist()))
        return _calibrated_cached(key, tuple(taus), family_alpha)
    return bonferroni_z(n, family_alpha)


@functools.lru_cache(maxsize=256)
def _calibrated_cached(se: tuple, taus: tuple, family_alpha: float) -> float:
    return calibrated_z(np.array(se, dtype=float), taus, family_alpha)


def qn_scale(x: np.ndarray) -> float:
    r"""Rousseeuw and Croux's :math:`Q_n` scale: a normal sample's sd, robust to half of it.

    .. math::

        Q_n = d_n \cdot 2.2219 \cdot \{|x_i - x_j|;\ i < j\}_{(k)},
        \qquad k = \binom{h}{2},\ h = \lfloor n/2 \rfloor + 1,

    the k-th smallest pairwise distance, with the small-sample factor
    :math:`d_n = n / (n + 1.4)` for odd, :math:`n / (n + 3.8)` for even :math:`n` (Croux and
    Rousseeuw 1992, for :math:`n > 9`; exact enough from the 15 robots it is used at). All
    :math:`n(n-1)/2` distances are formed: 0.5 M for 1,000 robots, a few milliseconds.
    """
    x = np.sort(np.asarray(x, float))
    n = len(x)
    if n < 2:
        return 0.0
    h = n // 2 + 1
    k = h * (h - 1) // 2
    i, j = np.triu_indices(n, 1)
    kth = float(np.partition(x[j] - x[i], k - 1)[k - 1])
    d_n = n / (n + 1.4) if n % 2 else n / (n + 3.8)
    return d_n * QN_CONSISTENCY * kth


def spread_used(x: np.ndarray, se: np.ndarray, prior_tau: float) -> tuple[float, str]:
    """τ for the outlier rule: the prior, or from :data:`DATA_SPREAD_FROM` robots the larger of
    the prior and the robust estimate with the measurement variance taken out."""
    if len(x) < DATA_SPREAD_FROM:
        return prior_tau, "prior"
    measured = math.sqrt(max(0.0, qn_scale(x) ** 2 - float(np.median(se**2))))
    return (measured, "data") if measured > prior_tau else (prior_tau, "prior")


def mean_with_interval(
    x: np.ndarray, se: np.ndarray, tau: float
) -> tuple[float, float, tuple[float, float]]:
    """(mean, its se, 95 % interval): Student t on the sample, or the prior for one value."""
    n = len(x)
    mean = float(np.mean(x))
    if n == 1:
        half = 1.96 * math.sqrt(float(se[0]) ** 2 + tau**2)
        return mean, half / 1.96, (mean - half, mean + half)
    sem = float(np.std(x, ddof=1)) / math.sqrt(n)
    half = float(stats.t.ppf(0.975, n - 1)) * sem
    return mean, sem, (mean - half, mean + half)


def measured_spread(
    x: np.ndarray, se: np.ndarray
) -> tuple[float | None, tuple[float, float] | None]:
    """τ̂ = √(S² − mean s²) of the kept robots and its χ² 95 % interval (None below 3)."""
    n = len(x)
    if n < MIN_ROBOTS:
        return None, None
    s2, noise = float(np.var(x, ddof=1)), float(np.mean(se**2))
    lo = (n - 1) * s2 / float(stats.chi2.ppf(0.975, n - 1))
    hi = (n - 1) * s2 / float(stats.chi2.ppf(0.025, n - 1))

    def root(v: float) -> float:
        return math.sqrt(max(0.0, v - noise))

    return root(s2), (root(lo), root(hi))


def assess_fleet(
    robots: Mapping[str, RobotDimensions], prior: FleetPrior | None = None
) -> FleetAssessment:
    """Outliers per dimension, the defaults and the spread of ``robots`` (see the module doc)."""
    prior = prior or FleetPrior()
    ids = sorted(robots)
    n = len(ids)
    values = np.array([robots[r].values for r in ids], dtype=float).reshape(n, 3)
    se = np.array([robots[r].se for r in ids], dtype=float).reshape(n, 3)
    used = [spread_used(values[:, k], se[:, k], prior.tau(p)) for k, p in enumerate(PARAM_NAMES)]
    judged = n >= MIN_ROBOTS
    z_star = critical_z(se, [t for t, _ in used], prior.family_alpha) if judged else None
    verdicts: list[Verdict] = []
    spreads: list[Spread] = []
    kept: dict[str, list[str]] = {}
    for k, p in enumerate(PARAM_NAMES):
        (tau, source), x = used[k], values[:, k]
        flags = np.zeros(n, dtype=bool)
        if judged:
            centre, z = standardised(x, se[:, k], tau)
            flags = np.abs(z) > z_star
            verdicts += [
                Verdict(robot=r, parameter=p, label=LABELS[p], value=float(x[i]),
                        centre=float(centre[0]), z=float(z[i]), flagged=bool(flags[i]))
                for i, r in enumerate(ids)
            ]  # fmt: skip
        kept[p] = [r for r, f in zip(ids, flags, strict=True) if not f]
        tau_hat, ci = measured_spread(x[~flags], se[~flags, k])
        spreads.append(Spread(parameter=p, label=LABELS[p], tau_used_mm=tau, source=source,
                              tau_measured_mm=tau_hat, ci95=ci))  # fmt: skip
    return FleetAssessment(
        n_robots=n,
        judged=judged,
        note=_note(n, judged),
        z_critical=z_star,
        family_alpha=prior.family_alpha,
        verdicts=tuple(verdicts),
        defaults=_defaults(robots, ids, kept, prior),
        spread=tuple(spreads),
    )


def _defaults(
    robots: Mapping[str, RobotDimensions],
    ids: Sequence[str],
    kept: Mapping[str, Sequence[str]],
    prior: FleetPrior,
) -> tuple[FleetDefault, ...]:
    """R_l, R_r, L and the mean radius, in that order, each over the robots kept for it."""
    out = []
    columns = {p: k for k, p in enumerate(PARAM_NAMES)}
    for p, k in columns.items():
        keep = list(kept[p])
        x = np.array([robots[r].values[k] for r in keep], dtype=float)
        se = np.array([robots[r].se[k] for r in keep], dtype=float)
        out.append(_default(p, x, se, prior.tau(p), keep, ids))
    both = [r for r in kept["wheel_radius_left_mm"] if r in set(kept["wheel_radius_right_mm"])]
    x = np.array([(robots[r].values[0] + robots[r].values[1]) / 2 for r in both], dtype=float)
    se = np.array([math.hypot(robots[r].se[0], robots[r].se[1]) / 2 for r in both], dtype=float)
    out.append(_default("mean_radius_mm", x, se, prior.tau_radius_mm, both, ids))
    return tuple(out)


def _default(
    parameter: str, x: np.ndarray, se: np.ndarray, tau: float, kept: Sequence[str], ids
) -> FleetDefault:
    excluded = tuple(r for r in ids if r not in set(kept))
    if len(x) == 0:
        nan = math.nan
        return FleetDefault(parameter=parameter, label=LABELS[parameter], value=nan, se=nan,
                            ci95=(nan, nan), n_robots=0, excluded=excluded)  # fmt: skip
    value, sem, ci = mean_with_interval(x, se, tau)
    return FleetDefault(parameter=parameter, label=LABELS[parameter], value=value, se=sem,
                        ci95=ci, n_robots=len(x), excluded=excluded)  # fmt: skip


def _note(n: int, judged: bool) -> str:
    if not judged:
        return (
            f"{n} robot(s): too few to judge outliers (needs {MIN_ROBOTS}); defaults are "
            "the plain means and the spread is the prior's"
        )
    if n < DATA_SPREAD_FROM:
        return (
            f"{n} robots: outliers judged against the prior manufacturing spread (the fleet's "
            f"own spread is used from {DATA_SPREAD_FROM} robots)"
        )
    return f"{n} robots: outliers judged against the larger of the prior and the measured spread"
