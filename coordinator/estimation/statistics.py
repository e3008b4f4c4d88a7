r"""Statistics as the seed reports them, and better.

Every test returns a :class:`TestResult`: its name, statistic, p-value, n (and group sizes), the
assumption it makes (one sentence), the alternative, degrees of freedom and an effect size
where one is defined. Nothing here does I/O.

Before/after (linear error, UMBmark orientation and Euclidean return errors)
    The seed compares *absolute* errors with a paired t-test, one-tailed (H1: the error fell).
    Run k before and run k after are not naturally paired, so Welch's unequal-variance t-test
    (one-tailed) is reported as well; effect sizes Cohen's :math:`d_z = \bar\Delta/s_\Delta`
    (paired) and Cohen's d with the pooled SD (Welch).
CW/CCW clustering
    Hotelling's two-sample T² on the (x, y) end points (equal covariances, bivariate normal),
    :math:`F = \frac{n_1+n_2-p-1}{p(n_1+n_2-2)} T^2 \sim F(p, n_1+n_2-p-1)`; effect size the
    Mahalanobis distance D between the centroids. Welch t-tests per axis (Holm-corrected) are
    given too for readers who prefer them.
Between robots (one dimension)
    One-way ANOVA (equal variances), Welch's ANOVA (unequal variances), and all pairwise
    two-tailed Welch t-tests with Holm's step-down correction (family-wise error 5 %); effect
    size η² for the ANOVAs and Cohen's d per pair. From estimators that report an uncertainty
    (the joint one), :func:`compare_estimates` does pairwise two-tailed z-tests of the
    difference with the reported standard errors, Holm-corrected.
Multiplicity
    :func:`holm` (Holm's step-down, family-wise error) within one robot's family of tests;
    :func:`benjamini_hochberg` (false-discovery rate, q-values) across the fleet's robots for
    one headline test. Fleet defaults and outliers: :mod:`~odocal.coordinator.estimation.fleet`.
The CW/CCW centroid separation with its interval (the answer the clustering test only
hints at) is :mod:`~odocal.coordinator.estimation.separation`'s.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import msgspec
import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from odocal.coordinator.estimation.records import PARAM_NAMES, DimensionEstimate, UmbmarkRun


class TestResult(msgspec.Struct, frozen=True, kw_only=True):
    """One statistical test.

    ``statistic`` (t, F, T², z), ``p_value`` (Holm-adjusted where the name says so; the raw
    value is then in ``detail["p_raw"]``), ``n`` (all observations), ``groups`` (sizes),
    ``assumption`` (a sentence), ``alternative`` (``greater``: first > second, ``two-sided``),
    ``df`` (degrees of freedom, one or two), ``effect_size`` and its ``effect_size_name``;
    ``detail["note"]`` says why a test that could not be computed (NaN) could not.
    """

    __test__ = False  # not a pytest class

    name: str
    statistic: float
    p_value: float
    n: int
    assumption: str
    alternative: str = "two-sided"
    groups: tuple[int, ...] = ()
    df: tuple[float, ...] = ()
    effect_size: float | None = None
    effect_size_name: str = ""
    detail: dict[str, float | str] = {}


def _arr(x: ArrayLike) -> np.ndarray:
    return np.asarray(x, dtype=float).ravel()


def _mean_var(x: np.ndarray) -> tuple[float, float]:
    """Mean and sample variance (ddof 1); the variance of equal values is exactly 0.

    Quantised data (linear errors from whole encoder counts between ticks sampled once per
    control period) often repeat one value; computed the usual way their variance is a few
    ulps, not 0, and scipy's tests warn of catastrophic cancellation and return t = ±inf,
    p = 0. Here a sample without spread has variance 0, and a test whose standard error is 0 is
    reported as undefined (:func:`_undefined`) instead.
    """
    if x.size < 2:
        return float(x.mean()) if x.size else math.nan, math.nan
    return float(x.mean()), 0.0 if np.ptp(x) == 0 else float(x.var(ddof=1))


def _t_p(t: float, df: float, alternative: str) -> float:
    """The p-value of Student's t statistic ``t`` with ``df`` degrees of freedom."""
    if alternative == "greater":
        return float(stats.t.sf(t, df))
    if alternative == "less":
        return float(stats.t.cdf(t, df))
    return float(2 * stats.t.sf(abs(t), df))


_NO_SPREAD = (
    "undefined: the values have no spread (all equal, as quantised data can be), so the "
    "standard error is 0"
)


def paired_t(
    before: ArrayLike, after: ArrayLike, *, name: str, alternative: str = "greater"
) -> TestResult:
    r"""Paired t-test of before − after (default H1: mean difference > 0); effect d_z.

    :math:`t = \bar d / (s_d/\sqrt n)`, ν = n − 1; undefined (NaN, ``detail["note"]``) when the
    n differences are all equal.
    """
    a, b = _arr(before), _arr(after)
    if a.size != b.size:
        raise ValueError("paired_t: before and after need the same length")
    d = a - b
    mean, var = _mean_var(d)
    se = math.sqrt(var / d.size) if var == var else math.nan
    t = mean / se if se > 0 else math.nan
    detail: dict = {"mean_difference": mean}
    if se == 0:
        detail["note"] = _NO_SPREAD
    return TestResult(
        name=name,
        statistic=t,
        p_value=_t_p(t, d.size - 1, alternative) if se > 0 else math.nan,
        n=int(d.size),
        groups=(int(a.size), int(b.size)),
        df=(float(d.size - 1),),
        alternative=alternative,
        assumption="Pairs (run k before, run k after) are independent and their differences "
        "are normally distributed.",
        effect_size=mean / math.sqrt(var) if var > 0 else None,
        effect_size_name="Cohen's d_z",
        detail=detail,
    )


def _pooled_sd(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = a.size, b.size
    if na + nb <= 2:
        return math.nan
    (_, va), (_, vb) = _mean_var(a), _mean_var(b)
    return math.sqrt(((na - 1) * va + (nb - 1) * vb) / (na + nb - 2))


def welch_t(a: ArrayLike, b: ArrayLike, *, name: str, alternative: str = "two-sided") -> TestResult:
    r"""Welch's unequal-variance t-test of mean(a) vs mean(b); effect Cohen's d (pooled SD).

    :math:`t = (\bar a - \bar b)/\sqrt{s_a^2/n_a + s_b^2/n_b}` with the Welch–Satterthwaite
    ν; one sample without spread is fine, both without spread leave the test undefined (NaN,
    ``detail["note"]``).
    """
    x, y = _arr(a), _arr(b)
    (mx, vx), (my, vy) = _mean_var(x), _mean_var(y)
    ex, ey = vx / x.size, vy / y.size
    se2 = ex + ey
    df = se2**2 / (ex**2 / (x.size - 1) + ey**2 / (y.size - 1)) if se2 > 0 else math.nan
    t = (mx - my) / math.sqrt(se2) if se2 > 0 else math.nan
    detail: dict = {"mean_difference": mx - my}
    if se2 == 0:
        detail["note"] = _NO_SPREAD
    sp = _pooled_sd(x, y)
    return TestResult(
        name=name,
        statistic=t,
        p_value=_t_p(t, df, alternative) if se2 > 0 else math.nan,
        n=int(x.size + y.size),
        groups=(int(x.size), int(y.size)),
        df=(float(df),),
        alternative=alternative,
        assumption="Both samples are independent draws from normal distributions; variances "
        "may differ (Welch–Satterthwaite degrees of freedom).",
        effect_size=(mx - my) / sp if sp and sp > 0 else None,
        effect_size_name="Cohen's d",
        detail=detail,
    )


def before_after(
    before: ArrayLike, after: ArrayLike, *, name: str, absolute: bool = True
) -> tuple[TestResult, ...]:
    """The seed's test (paired t, one-tailed: the error fell) and Welch's one-tailed test.

    With ``absolute`` the tests are on |error| (the seed's choice: signed errors of opposite
    sign would cancel). The paired test is skipped when the lengths differ.
    """
    a, b = _arr(before), _arr(after)
    if absolute:
        a, b = np.abs(a), np.abs(b)
    label = f"|{name}|" if absolute else name
    out = []
    if a.size == b.size and a.size > 1:
        out.append(paired_t(a, b, name=f"{label} before vs after: paired t, one-tailed"))
    out.append(
        welch_t(a, b, name=f"{label} before vs after: Welch t, one-tailed", alternative="greater")
    )
    return tuple(out)


def linear_error_tests(before_mm: ArrayLike, after_mm: ArrayLike) -> tuple[TestResult, ...]:
    """Linear-test errors (reported − true distance, mm) before and after calibration."""
    return before_after(before_mm, after_mm, name="linear error")


def umbmark_errors(runs: Sequence[UmbmarkRun]) -> tuple[np.ndarray, np.ndarray]:
    """(orientation errors in degrees, Euclidean return errors in mm) of UMBmark runs
    (measured minus odometry end pose, :attr:`UmbmarkRun.error`)."""
    th = np.array([math.degrees(r.error[2]) for r in runs], dtype=float)
    eu = np.array([math.hypot(r.error[0], r.error[1]) for r in runs], dtype=float)
    return th, eu


def umbmark_tests(
    before: Sequence[UmbmarkRun], after: Sequence[UmbmarkRun]
) -> tuple[TestResult, ...]:
    """Orientation (|θ|) and Euclidean return errors before vs after, seed's and Welch's."""
    tb, eb = umbmark_errors(before)
    ta, ea = umbmark_errors(after)
    return before_after(tb, ta, name="orientation error") + before_after(
        eb, ea, name="return error", absolute=False
    )


def holm(p_values: ArrayLike) -> np.ndarray:
    r"""Holm's step-down adjusted p-values (monotone, capped at 1).

    With the m finite p-values sorted, :math:`p_{(1)} \le \dots \le p_{(m)}`,
    :math:`\tilde p_{(k)} = \max_{j \le k} \min(1, (m - j + 1)\,p_{(j)})`; rejecting every
    :math:`\tilde p \le \alpha` keeps the family-wise error at α under any dependence. A NaN
    p-value (a test that could not be computed) stays NaN and is not counted in m.
    """
    p = _arr(p_values)
    adj = np.full(p.size, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    running = 0.0
    for rank, i in enumerate(ok[np.argsort(p[ok])]):
        running = max(running, (m - rank) * p[i])
        adj[i] = min(1.0, running)
    return adj


def benjamini_hochberg(p_values: ArrayLike) -> np.ndarray:
    r"""Benjamini–Hochberg q-values (step-up, monotone, capped at 1).

    With the m finite p-values sorted, :math:`q_{(k)} = \min_{j \ge k} \min(1, m\,p_{(j)}/j)`;
    declaring every :math:`q \le \alpha` keeps the expected share of false discoveries among
    them at most α (independent or positively dependent tests, as separate robots' tests are).
    NaN stays NaN and is not counted in m.
    """
    p = _arr(p_values)
    q = np.full(p.size, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if ok.size == 0:
        return q
    order = ok[np.argsort(p[ok])]
    m = ok.size
    scaled = p[order] * m / np.arange(1, m + 1)
    q[order] = np.minimum(1.0, np.minimum.accumulate(scaled[::-1])[::-1])
    return q


def hotelling_t2(a: ArrayLike, b: ArrayLike, *, name: str) -> TestResult:
    """Two-sample Hotelling T² on p-dimensional points (rows); effect Mahalanobis D."""
    x, y = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    n1, n2, p = x.shape[0], y.shape[0], x.shape[1]
    d = x.mean(axis=0) - y.mean(axis=0)
    sp = ((n1 - 1) * np.cov(x.T, ddof=1) + (n2 - 1) * np.cov(y.T, ddof=1)) / (n1 + n2 - 2)
    maha2 = float(d @ np.linalg.solve(np.atleast_2d(sp), d))
    t2 = n1 * n2 / (n1 + n2) * maha2
    df2 = n1 + n2 - p - 1
    f = df2 / (p * (n1 + n2 - 2)) * t2
    return TestResult(
        name=name,
        statistic=t2,
        p_value=float(stats.f.sf(f, p, df2)),
        n=n1 + n2,
        groups=(n1, n2),
        df=(float(p), float(df2)),
        assumption="Both clusters are independent samples from multivariate normal "
        "distributions with a common covariance matrix.",
        effect_size=math.sqrt(maha2),
        effect_size_name="Mahalanobis D",
        detail={"F": f},
    )


def cw_ccw_clustering(cw_xy: ArrayLike, ccw_xy: ArrayLike) -> tuple[TestResult, ...]:
    """Are the CW and CCW end points separate clusters? Hotelling T², then Welch per axis
    (Holm-corrected over the two axes)."""
    a, b = np.asarray(cw_xy, float).reshape(-1, 2), np.asarray(ccw_xy, float).reshape(-1, 2)
    ht = hotelling_t2(a, b, name="CW vs CCW end points: Hotelling T²")
    w = [
        welch_t(a[:, k], b[:, k], name=f"CW vs CCW {ax}: Welch t (Holm)")
        for k, ax in enumerate("xy")
    ]
    adj = holm([r.p_value for r in w])
    w = [
        msgspec.structs.replace(r, p_value=float(q), detail={**r.detail, "p_raw": r.p_value})
        for r, q in zip(w, adj, strict=True)
    ]
    return (ht, *w)


def welch_anova(groups: Sequence[ArrayLike], *, name: str) -> TestResult:
    r"""Welch's one-way ANOVA (unequal variances).

    :math:`w_i = n_i/s_i^2`, :math:`F = \frac{\sum w_i(\bar x_i - \bar x_w)^2/(k-1)}
    {1 + \frac{2(k-2)}{k^2-1}\sum\frac{(1-w_i/W)^2}{n_i-1}}`,
    :math:`\nu_2 = (k^2-1)/(3\sum\frac{(1-w_i/W)^2}{n_i-1})`.
    """
    gs = [_arr(g) for g in groups]
    k = len(gs)
    n = np.array([g.size for g in gs], float)
    m = np.array([g.mean() for g in gs])
    v = np.array([g.var(ddof=1) for g in gs])
    base = {
        "name": name,
        "n": int(n.sum()),
        "groups": tuple(int(x) for x in n),
        "assumption": "Groups are independent samples from normal distributions whose "
        "variances may differ.",
    }
    if np.any(v <= 0) or k < 2:
        return TestResult(statistic=math.nan, p_value=math.nan, **base)
    w = n / v
    wsum = w.sum()
    mw = (w * m).sum() / wsum
    tmp = (((1 - w / wsum) ** 2) / (n - 1)).sum()
    f = ((w * (m - mw) ** 2).sum() / (k - 1)) / (1 + 2 * (k - 2) / (k**2 - 1) * tmp)
    df2 = (k**2 - 1) / (3 * tmp)
    return TestResult(
        statistic=float(f),
        p_value=float(stats.f.sf(f, k - 1, df2)),
        df=(float(k - 1), float(df2)),
        effect_size=_eta2(gs),
        effect_size_name="eta²",
        **base,
    )


def _eta2(gs: list[np.ndarray]) -> float:
    allx = np.concatenate(gs)
    ss_t = ((allx - allx.mean()) ** 2).sum()
    ss_b = sum(g.size * (g.mean() - allx.mean()) ** 2 for g in gs)
    return float(ss_b / ss_t) if ss_t > 0 else math.nan


class RobotComparison(msgspec.Struct, frozen=True, kw_only=True):
    """Between-robot tests of one dimension: ANOVA, Welch ANOVA, Holm-corrected pairs."""

    parameter: str
    anova: TestResult
    welch_anova: TestResult
    pairwise: tuple[TestResult, ...]


def compare_robots(
    samples: Mapping[str, ArrayLike], *, parameter: str, pairwise: bool = True
) -> RobotComparison:
    """Do robots differ in ``parameter``? ``samples`` maps robot id → per-run values.

    ``pairwise=False`` skips the N(N−1)/2 Holm-corrected pair tests (large fleets).
    """
    ids = list(samples)
    gs = [_arr(samples[i]) for i in ids]
    spread = any(np.ptp(g) > 0 for g in gs if g.size)
    f = stats.f_oneway(*gs) if spread else None
    anova = TestResult(
        name=f"{parameter}: one-way ANOVA",
        statistic=float(f.statistic) if f else math.nan,
        p_value=float(f.pvalue) if f else math.nan,
        n=int(sum(g.size for g in gs)),
        groups=tuple(g.size for g in gs),
        df=(float(len(gs) - 1), float(sum(g.size for g in gs) - len(gs))),
        assumption="Groups are independent samples from normal distributions with equal variances.",
        effect_size=_eta2(gs),
        effect_size_name="eta²",
        detail={} if f else {"note": _NO_SPREAD},
    )
    pairs = [
        welch_t(samples[a], samples[b], name=f"{parameter}: {a} vs {b}, Welch t two-tailed (Holm)")
        for a, b in (itertools.combinations(ids, 2) if pairwise else ())
    ]
    adj = holm([p.p_value for p in pairs]) if pairs else np.array([])
    pairs = [
        msgspec.structs.replace(p, p_value=float(q), detail={**p.detail, "p_raw": p.p_value})
        for p, q in zip(pairs, adj, strict=True)
    ]
    return RobotComparison(
        parameter=parameter,
        anova=anova,
        welch_anova=welch_anova(gs, name=f"{parameter}: Welch ANOVA"),
        pairwise=tuple(pairs),
    )


def compare_estimates(
    estimates: Mapping[str, DimensionEstimate], *, parameter: str
) -> tuple[TestResult, ...]:
    r"""Pairwise two-tailed z-tests of :math:`(\hat p_a - \hat p_b)/\sqrt{se_a^2 + se_b^2}`
    between robots' estimates (independent campaigns), Holm-corrected."""
    j = PARAM_NAMES.index(parameter)
    out = []
    for a, b in itertools.combinations(list(estimates), 2):
        ea, eb = estimates[a], estimates[b]
        diff = ea.values[j] - eb.values[j]
        se = math.hypot(ea.se[j], eb.se[j])
        z = diff / se if se > 0 else math.nan
        out.append(
            TestResult(
                name=f"{parameter}: {a} vs {b}, z-test on estimates (Holm)",
                statistic=z,
                p_value=float(2 * stats.norm.sf(abs(z))),
                n=ea.n_runs + eb.n_runs,
                groups=(ea.n_runs, eb.n_runs),
                assumption="Both estimates are unbiased, normally distributed with the standard "
                "errors their estimator reports, and independent.",
                effect_size=z,
                effect_size_name="difference / its standard error",
                detail={"difference_mm": diff},
            )
        )
    adj = holm([r.p_value for r in out]) if out else np.array([])
    return tuple(
        msgspec.structs.replace(r, p_value=float(q), detail={**r.detail, "p_raw": r.p_value})
        for r, q in zip(out, adj, strict=True)
    )
