r"""Baseline for the before/after test: a block of runs driven before the change when the
calibration's own runs would leave the sequential test unable to decide within its budget.

Why
---
The calibration design (:mod:`~odocal.coordinator.estimation.design`) chooses runs for the
parameters, not for the test: a robot whose heading error is small drives small squares, where
that error is a fraction of the noise, and each kind only once or twice. The test's reference
for a kind is the lower confidence bound of its baseline's systematic error
(:func:`~odocal.coordinator.estimation.sequential.reference`), so such a family's only usable
reference can be a few circuits' (issue 21's one undecided robot of 200: seven CW circuits of
λ ≈ 5 gave λ_low = 1.2, each post circuit adds ≈ 0.03 to log e against the 5.3 needed, and
2,400 s of post circuits still left it undecided).

What
----
When calibration stops, :func:`plan` asks the test the policy would build now (every run before
the change, as :meth:`RobotPolicy.start_post` builds it) how long each family that is off
would take: per kind with a reference, the post runs its log-likelihood ratio needs to reach
the boundary (:func:`runs_needed`), the family the fastest kind's. If on average the families
together need no more than :data:`BLOCK_AFTER_S`, nothing is added. Otherwise, for each kind
the robot has *not* driven that carries the slow family, and m = 1 … :data:`MAX_RUNS`, the
model predicts its baseline λ at the estimate (the expected record on the parameters in force),
the reference m runs would give (T = mλ + d, at the test's Bonferroni level with that kind
counted) and the post runs it would need to decide with probability 0.95; the block with the
least top-up plus post time, if it is less than the calibration's runs would need at the same
probability and fits the post budget (which the block's runs are charged to), is driven.

Why it keeps the test's level: the block is a kind with no baseline runs before, its number of
runs fixed before any of them is driven, so its reference is a confidence bound from runs
whose number did not depend on their own values; the other kinds' references are unchanged
(the decision depends on them only through a small T, which makes their bound, if anything,
more conservative). The block's runs are also calibration data (the estimate uses them).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import msgspec
import numpy as np
from scipy import stats

from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import sequential as SQ

if TYPE_CHECKING:
    from odocal.coordinator.campaign.adaptive_policy import RobotPolicy

#: the longest block considered (runs of one kind)
MAX_RUNS = 4
#: the block is planned so that its post runs decide with probability ≈ Φ(1.645) = 0.95
Z_POWER = 1.645
#: a block is considered only when the post design expects to need longer than this on the
#: calibration's runs (the post budget that decided 199 of 200 simulated robots)
BLOCK_AFTER_S = 360.0


class TopUp(msgspec.Struct, frozen=True, kw_only=True):
    """The block decided when calibration stopped: ``runs`` of ``kind`` (``None``: none
    needed or none would fit), after the ``after``-th run, and why."""

    kind: D.RunKind | None = None
    runs: int = 0
    after: int = 0
    predicted_s: float = math.nan
    why: str = ""


def baseline(policy: RobotPolicy, p, noise, fac) -> dict[tuple[str, str], list[np.ndarray]]:
    """``(kind key, family) -> whitened family components`` of every run before the change."""
    out: dict[tuple[str, str], list[np.ndarray]] = {}
    for r in policy.runs:
        if r.post:
            continue
        y, _ = SQ.whitened_error(r.record, r.in_force.dimensions(), p, noise, fac)
        for fam, idx in SQ.components(r.kind).items():
            out.setdefault((r.kind.key, fam), []).append(y[idx])
    return out


def alternative(policy: RobotPolicy, kind: D.RunKind, applied, model) -> dict[str, float]:
    r"""λ₁ per family of a post run of ``kind`` on ``applied``: :math:`\operatorname{tr}(J_F C
    J_F^T)`, the systematic error the estimate's own covariance C leaves (expected record)."""
    s, p = policy.settings, np.asarray(policy.estimate.values)
    noise, fac = model
    rec = D.run_record(kind, p, applied, arc_radius_mm=s.arc_radius_mm, noise=noise)
    _, jac = SQ.whitened_error(rec, applied.dimensions(), p, noise, fac)
    c = np.asarray(policy.estimate.cov)
    return {f: float(np.trace(jac[i] @ c @ jac[i].T)) for f, i in SQ.components(kind).items()}


def _family_seconds(policy, test, fam, kinds, applied, model, z_q: float = Z_POWER) -> float:
    """The post time the fastest kind with a reference would take to decide ``fam`` (with
    probability Φ(``z_q``); 0: on average)."""
    s, need, best = policy.settings, test.upper - test.log_e[fam], math.inf
    for kind in kinds:
        if fam not in SQ.components(kind):
            continue
        d = len(SQ.components(kind)[fam])
        lam1 = alternative(policy, kind, applied, model)[fam]
        n = runs_needed(d, lam1, test.lam_low(kind.key, fam), need, test.spread(kind.key), z_q)
        best = min(best, s.durations.seconds(kind, s.arc_radius_mm) * n)
    return best


def runs_needed(
    df: int, lam1: float, lam_low: float, need: float, spread: float = 1.0, z_q: float = Z_POWER
) -> float:
    r"""Post runs for log e to reach ``need`` with probability ≈ Φ(``z_q``) when each run is
    the alternative's (``spread``: k times noisier, as :func:`SQ.expected_log_lr`): the smallest
    n with :math:`n\mu - z_q\sqrt{n v} \ge` need, μ and v the log-likelihood ratio's mean and
    variance (quantile quadrature; 0 when nothing is needed, ∞ when μ ≤ 0)."""
    if need <= 0:
        return 0.0
    if lam1 >= lam_low:
        return math.inf
    u = (np.arange(SQ.KL_POINTS) + 0.5) / SQ.KL_POINTS
    k = spread
    z = k * (stats.chi2.ppf(u, df) if lam1 <= 0 else stats.ncx2.ppf(u, df, lam1 / k))
    llr = SQ.log_density(z, df, lam1) - SQ.log_density(z, df, lam_low)
    mu, v = float(np.mean(llr)), float(np.var(llr))
    if mu <= 0:
        return math.inf
    root = (z_q * math.sqrt(v) + math.sqrt(z_q**2 * v + 4 * mu * need)) / (2 * mu)
    return float(math.ceil(root**2))


def plan(policy: RobotPolicy) -> TopUp:
    """The block to drive before the change, if the test needs one (module docstring)."""
    s, est = policy.settings, policy.estimate
    p, model = np.asarray(est.values), policy.current_model()
    nom = policy.nominal
    applied = nom.with_dimensions(*est.values, version=nom.version + 1, provenance=nom.provenance)
    test = SQ.ImprovementTest(baseline(policy, p, *model), alpha=s.alpha, beta=s.beta,
                              inflation=policy.inflation())  # fmt: skip
    driven = {r.kind.key: r.kind for r in policy.runs if not r.post}
    after = sum(1 for r in policy.runs if not r.post)
    secs = {f: _family_seconds(policy, test, f, driven.values(), applied, model)
            for f in SQ.FAMILIES if test.open(f)}  # fmt: skip
    now = sum(secs.values())
    mean = sum(_family_seconds(policy, test, f, driven.values(), applied, model, 0.0)
               for f in secs)  # fmt: skip
    if mean <= BLOCK_AFTER_S:
        return TopUp(after=after, predicted_s=mean, why="no block needed")
    slow = max(secs, key=lambda f: secs[f])
    rest = sum(v for f, v in secs.items() if f != slow)
    n_kinds = sum(1 for k, f in test.references if f == slow)
    best: tuple[float, D.RunKind, int] | None = None
    cands = D.candidate_kinds(circuit_mm=s.circuit_mm, strip_mm=s.strip_mm, sides_mm=s.sides_mm,
                              laps=s.laps)  # fmt: skip
    for kind in cands:
        if kind.key in driven or slow not in SQ.components(kind):
            continue
        idx, t_run = SQ.components(kind)[slow], s.durations.seconds(kind, s.arc_radius_mm)
        rec = D.run_record(kind, p, policy.nominal, arc_radius_mm=s.arc_radius_mm, noise=model[0])
        y, _ = SQ.whitened_error(rec, policy.nominal.dimensions(), p, *model)
        lam_b, d = float(y[idx] @ y[idx]), len(idx)
        lam1 = alternative(policy, kind, applied, model)[slow]
        for m in range(1, MAX_RUNS + 1):
            if m * t_run >= min(now, s.post_budget_s):
                break
            a = s.alpha / (2 * (n_kinds + 1))
            low = SQ.ncp_lower_bound(m * lam_b + d, d, a) / m
            total = m * t_run + t_run * runs_needed(d, lam1, low, test.upper) + rest
            if total < min(now, s.post_budget_s + 1e-9) and (best is None or total < best[0]):
                best = (total, kind, m)
    if best is None:
        why = f"{slow}: ≈ {secs[slow]:.0f} s on the calibration's runs; no block is faster"
        return TopUp(after=after, predicted_s=sum(secs.values()), why=why)
    total, kind, m = best
    why = f"{slow}: ≈ {secs[slow]:.0f} s on the calibration's runs"
    return TopUp(kind=kind, runs=m, after=after, predicted_s=total, why=why)


def from_note(note: dict | None) -> TopUp | None:
    """The block a robot's record says was decided (``None``: not yet), for a resume."""
    return msgspec.convert(note, TopUp) if note else None


def next_runs(policy: RobotPolicy) -> list[D.Choice]:
    """The block's next run ([] when it is driven or none is needed); decides it once."""
    if policy.top_up is None:
        policy.top_up = plan(policy)
    t = policy.top_up
    if t.kind is None:
        return []
    note = f"; test baseline: {t.runs} × {t.kind.key} ({t.why})"
    if note not in policy.stop_reason:
        policy.stop_reason += note
    if policy.top_up_driven() >= t.runs:
        return []
    secs = policy.settings.durations.seconds(t.kind, policy.settings.arc_radius_mm)
    return [D.Choice(kind=t.kind, gain=math.nan, seconds=secs, rate=math.nan,
                     se_after=(math.nan,) * 3, criterion_after=math.nan)]  # fmt: skip
