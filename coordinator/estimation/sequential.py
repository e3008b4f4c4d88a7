r"""The before/after comparison as a sequential test: stop as soon as the improvement is shown
or shown absent, with the error rate controlled however the runs are chosen and stopped.

A run's odometry error
----------------------
On the parameters q in force a run's odometry error is its joint residual at p = q
(:mod:`odocal.coordinator.estimation.joint`: the first straight's length and heading and the
turn to the last tick of a circuit, a linear test's length, a UMBmark run's end pose against
the odometry's). Whitened with the run's covariance at the robot's estimate
(:math:`y = L^{-1} r(q)`, :math:`\Sigma = LL^T` times the fleet's factor of its data type),
:math:`y \sim N(m(q), I_d)` with :math:`m(q) \approx L^{-1} J (q - p^*)` the systematic error.
The components split into two **families**: *distance* (a circuit's first component — Cholesky
whitening keeps it the first straight's length alone — and a linear test) and *heading* (a
circuit's other two, a UMBmark run's three). For family F of a run of kind k,
:math:`z = \lVert y_F\rVert^2 \sim \chi^2_{d}(\lambda_k)`, non-central with
:math:`\lambda_k = \lVert m_F \rVert^2`.

Hypotheses and reference
------------------------
Per family: :math:`H_0`: for every kind k of the family :math:`\lambda_k(q_{post}) \ge
\lambda_k(q_{base})` (the new parameters reduced no systematic error), against the design
alternative :math:`\lambda_k = \lambda_{1}` (the error left by the estimate's own uncertainty,
:math:`\lambda_1 = \operatorname{tr}(J_F C J_F^T)`). The baseline's m runs of kind k give
:math:`T = m\lVert\bar y\rVert^2 \sim \chi^2_d(m\lambda_k)` and the reference
:math:`\lambda_{low,k}`, its lower :math:`(1 - \alpha/(2K))` confidence bound per run
(Bonferroni over the family's K kinds with baseline runs, fixed when the parameters change).

The test martingale
-------------------
.. math::

    M_n = \prod_{j \le n} \frac{f_{d,\lambda_{1,j}}(z_j)}{f_{d,\lambda_{low,k_j}}(z_j)}

with :math:`\lambda_{1,j} < \lambda_{low,k_j}` fixed before run j. The non-central χ² family
has a monotone likelihood ratio in z, so for every :math:`\lambda \ge \lambda_{low}` the
factor's expectation is at most 1: under :math:`H_0` (given the reference) M is a non-negative
supermartingale whatever kind is driven next and whenever one stops, and Ville's inequality
gives :math:`P(\sup_n M_n \ge 2/\alpha) \le \alpha/2`; with the reference's α/2 the family's
false claim has probability ≤ α. **Improvement shown** when :math:`M \ge 2/\alpha`; **shown
absent** when :math:`M' \le \beta`, M' the same product with every z, λ and reference taken at
k times the model's covariance, k ≥ 1 what this robot's own residuals say of its noise
(1/M' is a martingale under the alternative at that noise, so that happens with probability
≤ β when the calibration did work). Each boundary uses the noise assumption that keeps it
conservative: noise larger than assumed inflates z, which only delays "improved" and would
hasten "shown absent". A robot's improvement is shown when
every family whose baseline was off (some :math:`\lambda_{low} > 0`) shows it: an
intersection–union test, level α without a multiplicity correction. A fixed-n test peeked at
after every run has no such bound; this one is built for it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, stats

from odocal.coordinator.estimation.design import RunKind, scaled_problem
from odocal.coordinator.estimation.records import NoiseModel, RobotRuns

FloatArray = NDArray[np.float64]
Family = Literal["distance", "heading"]
FAMILIES: tuple[Family, ...] = ("distance", "heading")
Decision = Literal["undecided", "improved", "not_improved", "not_off"]
#: log-likelihood ratios are clipped here (one run can carry e^hundreds; JSON wants numbers)
LOG_LR_CLIP = 1000.0
#: quantile points of the expected log-likelihood ratio (deterministic quadrature)
KL_POINTS = 256


def components(kind: RunKind) -> dict[str, list[int]]:
    """Which whitened residual components of a run of ``kind`` belong to which family."""
    if kind.procedure == "circuit":
        return {"distance": [0], "heading": [1, 2]}
    if kind.procedure == "linear":
        return {"distance": [0]}
    return {"heading": [0, 1, 2]}


def whitened_error(
    run: RobotRuns,
    in_force: ArrayLike,
    p_ref: ArrayLike,
    noise: NoiseModel | None = None,
    factors: Mapping[str, float] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """One run's whitened odometry error y at the parameters ``in_force`` (covariance at
    ``p_ref``) and its Jacobian ∂y/∂q there (d × 3)."""
    prob = scaled_problem(run, noise or NoiseModel(), factors)
    prob.weights_at(np.asarray(p_ref, dtype=float))
    q = np.asarray(in_force, dtype=float)
    return prob.residuals(q), prob.jacobian(q)


def ncp_lower_bound(statistic: float, df: int, alpha: float) -> float:
    r"""The lower :math:`1-\alpha` confidence bound of λ from one :math:`T \sim \chi^2_d(\lambda)`:
    the λ with :math:`P_\lambda(T \ge t) = \alpha` (0 when even λ = 0 makes t that likely)."""
    t = float(statistic)
    if stats.chi2.sf(t, df) >= alpha:
        return 0.0
    hi = max(t, 1.0)
    while stats.ncx2.sf(t, df, hi) < alpha:
        hi *= 2.0
    return float(optimize.brentq(lambda lam: stats.ncx2.sf(t, df, lam) - alpha, 0.0, hi))


def log_density(z: ArrayLike, df: int, lam: float) -> FloatArray:
    """log of the χ²_df(λ) density (central at λ = 0)."""
    z = np.asarray(z, dtype=float)
    return stats.chi2.logpdf(z, df) if lam <= 0 else stats.ncx2.logpdf(z, df, lam)


def expected_log_lr(df: int, lam1: float, lam_low: float, spread: float = 1.0) -> float:
    r""":math:`E[\log f_{\lambda_1}(z)/f_{\lambda_{low}}(z)]` for z from the alternative — the
    Kullback–Leibler divergence one run adds — or, with ``spread`` k > 1, for z from
    :math:`k\chi^2_d(\lambda_1/k)` (the run noisier than the model by k, as this robot's own
    residuals say); quantile quadrature, deterministic."""
    if lam1 >= lam_low:
        return 0.0
    u = (np.arange(KL_POINTS) + 0.5) / KL_POINTS
    z = spread * (stats.chi2.ppf(u, df) if lam1 <= 0 else stats.ncx2.ppf(u, df, lam1 / spread))
    llr = np.clip(log_density(z, df, lam1) - log_density(z, df, lam_low), -LOG_LR_CLIP, LOG_LR_CLIP)
    return float(np.mean(llr))


def _llr(z: float, df: int, lam1: float, lam_low: float) -> float:
    llr = float(log_density(z, df, lam1) - log_density(z, df, lam_low))
    return float(np.clip(llr, -LOG_LR_CLIP, LOG_LR_CLIP))


class Reference(msgspec.Struct, frozen=True, kw_only=True):
    """The baseline of one (kind, family): its runs, T = m‖ȳ‖², the per-run estimate
    λ̂ = max(0, (T − d)/m) and the lower bound ``lam_low`` at level ``alpha``."""

    kind: str
    family: str
    df: int
    runs: int
    statistic: float
    lam_hat: float
    lam_low: float
    alpha: float


def reference(kind: str, family: str, ys: Sequence[ArrayLike], alpha: float) -> Reference:
    """The reference of the baseline runs ``ys`` (whitened family components, one per run)."""
    y = np.asarray(ys, dtype=float).reshape(len(ys), -1)
    m, d = y.shape
    t = float(m * np.sum(y.mean(axis=0) ** 2))
    return Reference(
        kind=kind,
        family=family,
        df=d,
        runs=m,
        statistic=t,
        lam_hat=max(0.0, (t - d) / m),
        lam_low=ncp_lower_bound(t, d, alpha) / m,
        alpha=alpha,
    )


class Step(msgspec.Struct, frozen=True, kw_only=True):
    """One post run's contribution to one family's test."""

    kind: str
    family: str
    z: float
    lam1: float
    lam_low: float
    log_lr: float
    log_e: float
    decision: str


class ImprovementTest:
    """The sequential before/after test of one robot (module docstring).

    Parameters
    ----------
    baseline
        ``(kind key, family) -> whitened family components of each baseline run``.
    alpha, beta
        The false-claim rate of "improved" and of "shown absent".
    inflation
        Per kind key, k ≥ 1: how much noisier than the model this robot's own residuals say
        its runs of that kind are (1: as the model). "Improved" is judged at the model's
        covariance, "shown absent" at k times it: each boundary under the noise assumption
        that keeps it conservative (noise larger than assumed inflates z, which delays
        "improved" and hastens "shown absent"; so the latter is judged with the larger noise).
    """

    def __init__(
        self,
        baseline: Mapping[tuple[str, str], Sequence[ArrayLike]],
        *,
        alpha: float = 0.01,
        beta: float = 0.05,
        inflation: Mapping[str, float] | None = None,
    ) -> None:
        if not 0 < alpha < 1 or not 0 < beta < 1:
            raise ValueError(f"alpha and beta must be in (0, 1), got {alpha}, {beta}")
        self.alpha, self.beta = alpha, beta
        self.upper, self.lower = math.log(2.0 / alpha), math.log(beta)
        self.inflation = {k: max(1.0, float(v)) for k, v in (inflation or {}).items()}
        self.references: dict[tuple[str, str], Reference] = {}
        self.references_down: dict[tuple[str, str], Reference] = {}
        for fam in FAMILIES:
            keys = [k for k in baseline if k[1] == fam and len(baseline[k])]
            for k in keys:
                a = alpha / (2 * len(keys))
                self.references[k] = reference(k[0], fam, baseline[k], a)
                shrink = 1.0 / math.sqrt(self.spread(k[0]))
                ys = [np.asarray(y, dtype=float) * shrink for y in baseline[k]]
                self.references_down[k] = reference(k[0], fam, ys, a)
        self.log_e: dict[str, float] = dict.fromkeys(FAMILIES, 0.0)
        self.log_e_down: dict[str, float] = dict.fromkeys(FAMILIES, 0.0)
        self.state: dict[str, Decision] = {}
        for fam in FAMILIES:
            refs = [r for (_, f), r in self.references.items() if f == fam]
            off = any(r.lam_low > 0 for r in refs)
            self.state[fam] = "undecided" if off else "not_off"
        self.steps: list[Step] = []

    def spread(self, kind: str) -> float:
        return self.inflation.get(kind, 1.0)

    def lam_low(self, kind: str, family: str, down: bool = False) -> float:
        ref = (self.references_down if down else self.references).get((kind, family))
        return ref.lam_low if ref is not None else 0.0

    def open(self, family: str) -> bool:
        """Whether the family's test still takes runs."""
        return self.state[family] == "undecided"

    def update(self, kind: str, family: str, y: ArrayLike, lam1: float) -> Step | None:
        """Add one post run's family components ``y`` (kind ``kind``); ``lam1`` the alternative
        fixed before the run. ``None`` when the family is decided or the kind has no reference
        above ``lam1`` (the run says nothing about the family then)."""
        low = self.lam_low(kind, family)
        if not self.open(family) or not lam1 < low:
            return None
        v = np.asarray(y, dtype=float).ravel()
        z = float(v @ v)
        llr = _llr(z, v.size, lam1, low)
        self.log_e[family] += llr
        k, low_down = self.spread(kind), self.lam_low(kind, family, down=True)
        if lam1 / k < low_down:
            self.log_e_down[family] += _llr(z / k, v.size, lam1 / k, low_down)
        if self.log_e[family] >= self.upper:
            self.state[family] = "improved"  # type: ignore[assignment]
        elif self.log_e_down[family] <= self.lower:
            self.state[family] = "not_improved"  # type: ignore[assignment]
        step = Step(
            kind=kind,
            family=family,
            z=z,
            lam1=lam1,
            lam_low=low,
            log_lr=llr,
            log_e=self.log_e[family],
            decision=self.state[family],
        )
        self.steps.append(step)
        return step

    def value(self, kind: str, family: str, df: int, lam1: float) -> float:
        """The expected log-likelihood ratio a run would add to an open family, capped at what
        the family still needs to reach its upper boundary (the post design's gain)."""
        if not self.open(family):
            return 0.0
        need = self.upper - self.log_e[family]
        gain = expected_log_lr(df, lam1, self.lam_low(kind, family), self.spread(kind))
        return min(gain, max(need, 0.0))

    @property
    def decision(self) -> Decision:
        """``improved`` when every family that was off shows it, ``not_improved`` when one
        shows it absent, ``not_off`` when no family was off, else ``undecided``."""
        off = [s for s in self.state.values() if s != "not_off"]
        if not off:
            return "not_off"
        if "not_improved" in off:
            return "not_improved"
        return "improved" if all(s == "improved" for s in off) else "undecided"

    def summary(self) -> dict[str, object]:
        """What results.json records of the test."""
        return {
            "decision": self.decision,
            "alpha": self.alpha,
            "beta": self.beta,
            "boundaries_log_e": [self.lower, self.upper],
            "inflation": self.inflation,
            "families": {
                f: {
                    "decision": self.state[f],
                    "log_e": self.log_e[f],
                    "log_e_absent": self.log_e_down[f],
                }
                for f in FAMILIES
            },
            "references": [msgspec.to_builtins(r) for r in self.references.values()],
            "steps": [msgspec.to_builtins(s) for s in self.steps],
        }
