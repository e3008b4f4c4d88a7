r"""The seed paper's estimator: radii from a straight (eq. 2), half-wheelbase from a turn of
exactly α (eq. 3), averaged over runs in both directions.

Per run, with C counts per revolution, straight length d, turn angle α and encoder deltas
:math:`\Delta e_i` per wheel:

.. math::

    R_i = \frac{C\,d\kappa}{2\pi\,\Delta e_i^{(0)}} \qquad
    \text{(eq. 2 on the first straight, T0→T1)},

    L = \left|\frac{\pi(\Delta e_l^{(13)} R_l - \Delta e_r^{(13)} R_r)}{\alpha C}\right|
      = \frac{|d_l - d_r|}{2\alpha} \qquad
    \text{(eq. 3 on the turn's entry tick to the last tick, T1→T3, with the new radii)},

where :math:`\Delta e_i^{(13)}` = turn + second-straight counts and :math:`d_i = 2\pi R_i
\Delta e_i^{(13)} / C` the wheels' travels over T1→T3. The units check:
:math:`d_{out} - d_{in} = 2L\alpha` for any path of total heading change α (kinematics:
:math:`\Delta\theta = (d_r - d_l)/(2L)`), so :math:`L = |d_l - d_r|/(2\alpha) =
|2\pi(R_l\Delta e_l - R_r\Delta e_r)/C|/(2\alpha)`, which is eq. 3 exactly. κ is the path
lengthening of line following (``path_factor``; the seed used κ = 1).

Why these spans and not the seed's sections
--------------------------------------------
The seed applies eq. 2 to both straights and eq. 3 to the turn section, which assumes the
heading changes by exactly 0, α, 0 between the ticks. On a 3pi+ the outer line sensors that
see the ticks sit a = 26–40 mm *ahead of the axle*. When they cross the arc-exit tick T2 the
axle is still in the arc, a lag angle ≈ asin(a/ρ) short of the full turn: the heading change
over T1→T2 is ≈ 8 % short of π at arc radius ρ = 150 mm (13 % at 100 mm, 4 % at 300 mm), so
eq. 3 on it underestimates L by as much; and the second straight T2→T3 still contains the
end of the turn (its wheels travel e.g. 496.5 / 523.2 mm instead of 500 / 500), so eq. 2
cannot hold on it physically (±2.7 % per radius). What is clean: T0→T1 (the robot is settled
on the first straight, heading 0 → 0, both wheels travel d) and T1→T3, whose heading change
is exactly α because both T1 and T3 lie on straights (by T3 the robot has followed the second
straight for ~500 mm). Applying eq. 2 to T0→T1 and eq. 3 to T1→T3 is the seed's method
applied faithfully to a robot whose sensors lead its axle: the same equations on the spans
where their assumptions hold. The firmware still reports three sections; only their use
changes.

Aggregation: the per-run triples are treated as i.i.d.; the mean, the sample standard
deviation, the standard error sd/√n, the sample covariance / n, and t intervals with n − 1
degrees of freedom. (The :math:`E[1/x] \ne 1/E[x]` bias of eq. 2 is
:math:`\sigma_s^2/d^2 \approx 4\cdot10^{-6}` relative, negligible.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np

from odocal.coordinator.estimation.records import (
    CircuitRun,
    DimensionEstimate,
    Direction,
    make_estimate,
)


class SeedRunEstimate(msgspec.Struct, frozen=True, kw_only=True):
    """The seed's estimate from one circuit run (mm)."""

    run_id: str
    direction: Direction
    wheel_radius_left_mm: float
    wheel_radius_right_mm: float
    half_wheelbase_mm: float

    def dimensions(self) -> tuple[float, float, float]:
        return (self.wheel_radius_left_mm, self.wheel_radius_right_mm, self.half_wheelbase_mm)


class SeedResult(msgspec.Struct, frozen=True, kw_only=True):
    """Aggregate over runs: ``estimate`` (mean, se, t CI, covariance), ``sd`` per parameter,
    ``n``, the per-run estimates, and per-direction means (nan if a direction is missing)."""

    estimate: DimensionEstimate
    sd: tuple[float, float, float]
    n: int
    per_run: tuple[SeedRunEstimate, ...]
    mean_ccw: tuple[float, float, float]
    mean_cw: tuple[float, float, float]


def seed_run_estimate(run: CircuitRun, *, path_factor: float = 1.0) -> SeedRunEstimate:
    """Eq. 2 on the first straight (T0→T1) and eq. 3 on T1→T3 of one run."""
    c, d = run.counts_per_rev, run.straight_mm * path_factor
    el, er = run.straight0.left, run.straight0.right
    if el <= 0 or er <= 0:
        raise ValueError(f"run {run.run_id!r}: non-positive straight counts")
    rl = c * d / (2 * math.pi * el)
    rr = c * d / (2 * math.pi * er)
    span = run.turn_span
    L = abs(math.pi * (span.left * rl - span.right * rr) / (run.turn_rad * c))
    return SeedRunEstimate(
        run_id=run.run_id,
        direction=run.direction,
        wheel_radius_left_mm=rl,
        wheel_radius_right_mm=rr,
        half_wheelbase_mm=L,
    )


def seed_estimate(runs: Sequence[CircuitRun], *, path_factor: float = 1.0) -> SeedResult:
    """The seed's estimator over runs in both directions.

    Parameters
    ----------
    runs
        Circuit runs of one robot (at least one; intervals need two).
    path_factor
        κ, the true line-followed path over the printed straight (``NoiseModel.path_factor``;
        1 reproduces the seed exactly).
    """
    if not runs:
        raise ValueError("seed_estimate: no runs")
    per = tuple(seed_run_estimate(r, path_factor=path_factor) for r in runs)
    x = np.array([p.dimensions() for p in per])
    n = len(per)
    mean = x.mean(axis=0)
    if n >= 2:
        cov = np.cov(x.T, ddof=1) / n
        sd = x.std(axis=0, ddof=1)
    else:
        cov, sd = np.full((3, 3), np.nan), np.full(3, np.nan)

    def dir_mean(k: str) -> tuple[float, float, float]:
        sel = x[[p.direction == k for p in per]]
        return tuple(float(v) for v in (sel.mean(axis=0) if len(sel) else np.full(3, np.nan)))  # type: ignore[return-value]

    est = make_estimate(
        "seed",
        mean,
        cov,
        n,
        dof=float(n - 1) if n >= 2 else math.nan,
        info={"path_factor": path_factor},
        run_ids=tuple(r.run_id for r in runs),
    )
    return SeedResult(
        estimate=est,
        sd=tuple(float(v) for v in sd),  # type: ignore[arg-type]
        n=n,
        per_run=per,
        mean_ccw=dir_mean("ccw"),
        mean_cw=dir_mean("cw"),
    )
