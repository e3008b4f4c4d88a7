r"""The fleet outlier rule's error rates, by Monte Carlo over synthetic fleets.

Each repeat draws a fleet of N robots from the default manufacturing tolerances (radii
N(16.25, 0.06²) mm each wheel, half-wheelbase N(42.87, 0.15²) mm, the simulator's
``[tolerance]`` defaults), adds each robot's estimation error at its standard error (the
Cramér–Rao bound of the seed's default campaign at the typical robot, which the joint estimator
reaches: :func:`odocal.coordinator.estimation.bounds.crlb`), and runs
:func:`odocal.coordinator.estimation.fleet.assess_fleet` with the default prior.

Figures (fractions of repeats):

``false_flag_rate``    at least one value of a normal fleet flagged (target ≤ 0.05 at every N)
``missing_tyre``       a robot with the seed's Table I missing tyre (R_l 14.03 mm) flagged on R_l
                       (target 1.0)
``levered_wheels``     a robot with Table I's levered wheels (L 43.56 mm) flagged on L (target
                       ≥ 0.85 at N = 3, ≥ 0.95 from N = 5)
``other_flags``        with one of those robots in the fleet, any *other* value flagged
"""

from __future__ import annotations

import numpy as np

from benchmarks import Figure, benchmark
from odocal.coordinator.estimation.bounds import crlb
from odocal.coordinator.estimation.fleet import RobotDimensions, assess_fleet

MEAN = np.array([16.25, 16.25, 42.87])
SPREAD = np.array([0.06, 0.06, 0.15])
FLEETS = (3, 5, 10, 100, 1000)
CASES = {"missing_tyre": (0, 14.03), "levered_wheels": (2, 43.56)}


def _repeats(n: int, quick: bool) -> int:
    if quick:
        return 40 if n <= 100 else 4
    return {3: 10000, 5: 10000, 10: 5000, 100: 1000, 1000: 200}[n]


def draw_fleet(n: int, se: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) estimates of a normal fleet: truth from the tolerances plus estimation error."""
    truth = MEAN + SPREAD * rng.standard_normal((n, 3))
    return truth + se * rng.standard_normal((n, 3))


def assess(values: np.ndarray, se: np.ndarray):
    robots = {
        f"r{i:04d}": RobotDimensions(values=tuple(map(float, v)), se=tuple(map(float, se)))
        for i, v in enumerate(values)
    }
    return assess_fleet(robots)


def rates(n: int, reps: int, se: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
    """Fractions of ``reps`` fleets of ``n``: false flags, each case's detection, other flags."""
    false_flags = 0
    found = dict.fromkeys(CASES, 0)
    others = dict.fromkeys(CASES, 0)
    for _ in range(reps):
        values = draw_fleet(n, se, rng)
        false_flags += bool(assess(values, se).outliers)
        for case, (column, bad) in CASES.items():
            odd = values.copy()
            odd[0, column] = bad + se[column] * rng.standard_normal()
            flagged = {(v.robot, v.parameter) for v in assess(odd, se).outliers}
            target = ("r0000", ("wheel_radius_left_mm", "", "half_wheelbase_mm")[column])
            found[case] += target in flagged
            others[case] += bool(flagged - {target})
    out = {"false_flag_rate": false_flags / reps}
    out |= {case: found[case] / reps for case in CASES}
    out |= {f"other_flags_{case}": others[case] / reps for case in CASES}
    return out


@benchmark("outliers", "fleet outlier rule: false-flag and detection rates (Monte Carlo)")
def run(quick: bool) -> list[Figure]:
    se = np.asarray(crlb().se, dtype=float)
    figures = []
    for n in FLEETS:
        reps = _repeats(n, quick)
        rng = np.random.default_rng([2026, n])
        for name, value in rates(n, reps, se, rng).items():
            figures.append(
                Figure(
                    name, "fraction", [value], params={"robots": n, "repeats": reps},
                    higher_is_better=not (name.startswith(("false", "other"))),
                )
            )  # fmt: skip
    return figures
