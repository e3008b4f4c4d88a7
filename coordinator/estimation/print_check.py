r"""The fleet checks its prints: the strip's print scale relative to the circuit's.

Why it is visible. Every length the estimators use is the printed one: a circuit printed at
scale :math:`s_c` (printed / nominal length) makes a robot's circuit-based radii
:math:`\hat R = R/(\kappa s_c)` (eq. 2 with the nominal straight; κ the line-following path
factor), and a linear test on a strip printed at :math:`s_s` reports
:math:`D = \kappa s_s D_{strip} \bar R_a/\bar R` with the mean radius :math:`\bar R_a` in force
(:math:`D_{strip}` nominal). A robot calibrated on the circuit alone therefore measures
:math:`D_{strip}\,s_s/s_c` on the strip after calibration, and *every* robot does: a common
post-calibration linear error is the prints' disagreement, not the robots'.

Per robot. The applied estimate need not be circuit-only (the joint estimator also fits the
baseline linear tests, which pulls its mean radius towards the strip's scale: in the default
campaign the post-calibration error alone shows ≈ 82 % of :math:`s_s/s_c - 1`). So each
robot's ratio refers the post-calibration distance to its circuit-only (seed) mean radius
:math:`\bar R_{seed} = \bar R/(\kappa s_c)`:

.. math::

    y_i = \frac{1 + \bar e_i / D_{strip}}{t}\,\frac{\bar R_{seed,i}}{\bar R_{a,i}}
        = \frac{s_s}{s_c}\,(1 + \varepsilon_i),

with :math:`\bar e_i` the robot's mean post-calibration linear error (mm) and t the
``--track-scale`` the campaign applied to every track's nominal length (it multiplies
:math:`\bar R_{seed}`, so it is divided out). The robot's true radius and κ cancel;
:math:`\varepsilon_i` is the robot's residual error — its circuit estimate's mean-radius error
and its post-calibration tests' noise (≈ 2·10⁻⁴ in the default campaign), plus anything
robot-specific that differs between the two tracks.

Fleet. The robots are the units: :math:`y_i` are taken as independent draws with a common
mean :math:`\rho = s_s/s_c` and an unknown between-robot variance, the whole of each robot's
residual error (a random-effects model whose within-robot part need not be modelled, because
one value per robot carries all of it). :math:`\hat\rho = \bar y`,
:math:`\mathrm{se} = s_y/\sqrt N`, 95 % interval :math:`\hat\rho \pm t_{0.975, N-1}\,\mathrm{se}`.
Runs are not treated as independent: ten runs of one robot share that robot's calibration
error, so they count once. From N = 3 robots (t = 4.30 at N = 3, 2.26 at 10).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import msgspec
import numpy as np
from scipy import stats

MIN_ROBOTS = 3
MODEL = (
    "one ratio per robot (post-calibration linear distance, referred to the robot's "
    "circuit-only mean radius), robots as independent units with a common mean; t interval "
    "with N - 1 degrees of freedom"
)


class PrintCheckInput(msgspec.Struct, frozen=True, kw_only=True):
    """What one calibrated robot contributes: its post-calibration linear errors (mm), its
    circuit-only (seed) mean radius and the mean radius in force for those tests (mm)."""

    linear_errors_mm: tuple[float, ...]
    seed_mean_radius_mm: float
    applied_mean_radius_mm: float


class PrintCheck(msgspec.Struct, frozen=True, kw_only=True):
    """``strip_over_circuit`` = :math:`s_s/s_c` with its se and 95 % interval.

    ``judged`` is false below :data:`MIN_ROBOTS` robots (then the numbers are None);
    ``consistent`` says whether 1 is inside the interval, ``advice`` what to do when it is not.
    """

    judged: bool
    n_robots: int
    value: float | None = None
    se: float | None = None
    ci95: tuple[float, float] | None = None
    dof: float | None = None
    consistent: bool | None = None
    advice: str | None = None
    per_robot: dict[str, float] = {}
    model: str = MODEL
    note: str = ""


def robot_ratio(
    data: PrintCheckInput, *, strip_mm: float = 500.0, track_scale: float = 1.0
) -> float:
    r"""One robot's :math:`y_i` (module doc)."""
    if not data.linear_errors_mm:
        raise ValueError("print check: a robot without post-calibration linear tests")
    if data.applied_mean_radius_mm <= 0 or data.seed_mean_radius_mm <= 0:
        raise ValueError("print check: mean radii must be positive")
    if strip_mm <= 0 or track_scale <= 0:
        raise ValueError("print check: strip length and track scale must be positive")
    rel = 1.0 + float(np.mean(data.linear_errors_mm)) / strip_mm
    return float(rel / track_scale * data.seed_mean_radius_mm / data.applied_mean_radius_mm)


def _advice(value: float, ci: tuple[float, float], strip_mm: float) -> str:
    pct = 100 * (value - 1)
    return (
        f"The strip and the circuit are not printed at the same scale: strip/circuit = "
        f"{value:.4f} (95 % interval {ci[0]:.4f}–{ci[1]:.4f}, {pct:+.2f} %), seen alike by "
        f"every robot after calibration. Measure both prints with a ruler (the circuit's "
        f"straight and the strip, nominally {strip_mm:g} mm); reprint the one that is off, or "
        f"pass their measured scale with --track-scale (one scale for every track) and rerun."
    )


def strip_over_circuit(
    robots: Mapping[str, PrintCheckInput],
    *,
    strip_mm: float = 500.0,
    track_scale: float = 1.0,
    level: float = 0.95,
) -> PrintCheck:
    """The fleet's estimate of the strip's print scale over the circuit's (module doc).

    Parameters
    ----------
    robots
        Calibrated robots by id (those with post-calibration linear tests and a seed estimate).
    strip_mm
        The strip's nominal length (the linear errors are reported against it).
    track_scale
        The ``--track-scale`` applied to every track's nominal length in the estimation.
    level
        Confidence level of the interval (the result's field is named for 0.95).
    """
    per = {
        rid: robot_ratio(d, strip_mm=strip_mm, track_scale=track_scale) for rid, d in robots.items()
    }
    n = len(per)
    if n < MIN_ROBOTS:
        return PrintCheck(
            judged=False,
            n_robots=n,
            per_robot=per,
            note=f"needs {MIN_ROBOTS} or more calibrated robots with post-calibration linear "
            f"tests (has {n})",
        )
    y = np.array(list(per.values()))
    value = float(y.mean())
    se = float(y.std(ddof=1) / math.sqrt(n))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * se
    ci = (value - half, value + half)
    consistent = ci[0] <= 1.0 <= ci[1]
    advice = None if consistent else _advice(value, ci, strip_mm)
    return PrintCheck(
        judged=True,
        n_robots=n,
        value=value,
        se=se,
        ci95=ci,
        dof=float(n - 1),
        consistent=consistent,
        advice=advice,
        per_robot=per,
    )
