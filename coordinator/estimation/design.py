r"""Optimal design of a robot's next calibration run: information per second of driving.

Information of a run
--------------------
Under the stated noise model (:mod:`odocal.coordinator.estimation.records`) the joint
estimator's residuals are Gaussian with a covariance that does not depend on the data (to first
order), so one run of kind k at dimensions p carries the Fisher information

.. math::

    \mathcal I_k(p) = J_k^T \Sigma_k^{-1} J_k / f_{g(k)},

:math:`J_k` the Jacobian of its residuals on its *expected* (noise-free) record, exactly as
:mod:`odocal.coordinator.estimation.bounds` computes it for a whole campaign, and
:math:`f_g` the variance factor of its data type g (circuit, linear, UMBmark) that the fleet
has measured (:mod:`odocal.coordinator.estimation.fleet_noise`; 1 = the stated model). Runs are
independent, so information adds: after the robot's runs R and one more of kind k the
covariance of the estimate is :math:`C_k = (\mathcal I_R + \mathcal I_k)^{-1}`. In this model
the information does not depend on the data, only (weakly) on p, so the expected reduction is
the reduction.

The criterion
-------------
The robot stops when every parameter of interest j has :math:`\mathrm{se}_j \le t_j` (the
targets; the radius target applies to both radii). The criterion is the total excess of
variance over target,

.. math::

    \varphi(C) = \sum_j \left(C_{jj} / t_j^2 - 1\right)_+ ,

an A-optimal criterion on the target-scaled parameters, truncated at the target: zero exactly
when the robot may stop. The next run is the kind with the largest reduction per second,

.. math::

    k^* = \arg\max_k \; [\varphi(C) - \varphi(C_k)] / T_k ,

:math:`T_k` its driving time (:class:`DurationModel`). Why this and not D-optimality
(:math:`\max \log\det \mathcal I`): D-optimality is invariant to the parameters' scales, so it
cannot know that the radii are wanted to 3 µm and L to 22 µm; it buys volume in every direction,
including combinations that are already far better than needed (the mean radius, which cheap
linear runs pin). The weighted trace is what the stopping rule measures, in its units; the
truncation stops spending on a parameter once it meets its target. (The minimax form,
:math:`\max_j C_{jj}/t_j^2`, only ever sees the worst parameter, so a run that helps both
counts for one.) The benchmark (``python -m benchmarks --only adaptive``) measures the
driving time to the targets under both criteria.

Speed is not a choice: the noise model is per millimetre and per turn, with no speed term
(it was fitted at 70 mm/s), so under it the fastest run would always win by an amount the model
cannot justify; runs are driven at the campaign's speed. The UMBmark square's side is: the print
is only the start mark (the robot drives by odometry and a ruler measures where it stops), the
model states the noise per side millimetre and per turn, and L is learnt from turns — a 200 mm
square turns 1.8 times as often per second as the printed 500 mm one.

Ties: the design must not read the noise
----------------------------------------
The information is evaluated at the current estimate p̂, so a choice between two kinds whose
rates differ by less than p̂'s own noise moves them is decided by the noise. A circuit's two
directions are such a pair (their rates differ by 0.02–0.2 %, the sign set by where
p̂_R_r − p̂_R_l lies), and that first choice sets the whole design on one of two mirror images
(4 CCW + 7 CW circuits with 9 CCW + 4 CW squares, or the reverse): for a robot with R_r close to
R_l, by its opening's noise. So rates within :data:`RATE_TIE` of the best are a tie, and a
tie goes to the direction this robot has driven less of that procedure and size, then a fixed
order (:func:`untie`): the choice depends on the runs driven so far, not on p̂'s noise, and CW
and CCW stay balanced (Borenstein's rule). A real difference in information (a reduction 1 %
faster) still wins. Measured (400 synthetic robots, stated model, docs/estimators.md): the
coverage did not change measurably with it (R_r 0.93 before and after); it removes a
dependence the intervals do not account for (a tie costs < 1 % of a run's reduction).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.joint import JointProblem
from odocal.coordinator.estimation.records import (
    CircuitTrack,
    Direction,
    NoiseModel,
    RobotRuns,
)
from odocal.schemas.params import RobotParams

FloatArray = NDArray[np.float64]
#: Rates within this fraction of the best are a tie (module docstring: the noise of p̂ moves a
#: circuit's two directions' rates by 0.02–0.2 %; a real difference of information is larger).
RATE_TIE = 0.01
Procedure = Literal["circuit", "linear", "umbmark"]
#: The joint estimator's data type (block) of each procedure.
DATA_TYPE = {"circuit": "circuit", "linear": "linear", "umbmark": "umbmark"}
#: A weak prior (10 mm on each dimension) that keeps the criterion finite before the runs
#: identify all three dimensions; 10⁻⁶ of one circuit's information, it changes no choice.
PRIOR_SD_MM = 10.0


class RunKind(msgspec.Struct, frozen=True, kw_only=True):
    """What can be chosen for one run: procedure, direction, laps and size.

    ``size_mm`` is the circuit's straight, the strip's length or the square's side (the run's
    ``size_mm`` on the bus); ``laps`` is UMBmark's (1 otherwise); a linear run has no
    direction (``ccw``).
    """

    procedure: Procedure
    direction: Direction = "ccw"
    laps: int = 1
    size_mm: float = 500.0

    @property
    def key(self) -> str:
        """``circuit.ccw``, ``linear``, ``umbmark.cw.1x200``: one name per kind."""
        if self.procedure == "linear":
            return "linear"
        if self.procedure == "circuit":
            return f"circuit.{self.direction}"
        return f"umbmark.{self.direction}.{self.laps}x{self.size_mm:g}"

    @property
    def data_type(self) -> str:
        return DATA_TYPE[self.procedure]


class DurationModel(msgspec.Struct, frozen=True, kw_only=True):
    """Driving time of a run (s), from its path at the campaign's speed.

    Defaults measured in the simulator (default scenario, 70 mm/s, robot clock from
    ``run_start`` to ``run_end``): circuit 22.7 s (straights, the arc of radius ρ, and
    ``circuit_extra_mm`` of run-in before T0 and run-out after T3), linear 9.15 s
    (``linear_extra_mm``), UMBmark 39.0 s per lap of the 500 mm square and 22.0 s of a
    200 mm one: :math:`4S/v` for the sides and ``turn_s`` per on-the-spot quarter turn (its
    wheels at 40 mm/s, with the stops).
    """

    speed_mm_s: float = 70.0
    circuit_extra_mm: float = 119.0
    linear_extra_mm: float = 140.0
    turn_s: float = 2.67

    def seconds(self, kind: RunKind, arc_radius_mm: float = 150.0) -> float:
        v = self.speed_mm_s
        if kind.procedure == "circuit":
            return (2 * kind.size_mm + math.pi * arc_radius_mm + self.circuit_extra_mm) / v
        if kind.procedure == "linear":
            return (kind.size_mm + self.linear_extra_mm) / v
        return kind.laps * (4 * kind.size_mm / v + 4 * self.turn_s)


def candidate_kinds(
    *,
    circuit_mm: float = 500.0,
    strip_mm: float | None = 500.0,
    sides_mm: Sequence[float] = (500.0, 200.0),
    laps: Sequence[int] = (1, 2, 4),
) -> list[RunKind]:
    """Every kind the design chooses from: circuits both ways, the strip (``None``: no
    strip), UMBmark both ways at each side and lap count."""
    out = [RunKind(procedure="circuit", direction=d, size_mm=circuit_mm) for d in ("ccw", "cw")]
    if strip_mm is not None:
        out.append(RunKind(procedure="linear", size_mm=strip_mm))
    out += [
        RunKind(procedure="umbmark", direction=d, laps=n, size_mm=s)
        for s in sides_mm
        for n in laps
        for d in ("cw", "ccw")
    ]
    return out


def run_record(
    kind: RunKind,
    p: ArrayLike,
    in_force: RobotParams,
    *,
    rng: np.random.Generator | None = None,
    arc_radius_mm: float = 150.0,
    noise: NoiseModel | None = None,
) -> RobotRuns:
    """One run of ``kind`` by a robot of dimensions ``p`` driving on the parameters
    ``in_force``: the noise-free (expected) record without ``rng``, a synthetic one drawn from
    ``rng`` under ``noise`` with it (:mod:`odocal.coordinator.estimation.synthetic`)."""
    expected = rng is None
    gen = np.random.default_rng(0) if rng is None else rng  # not drawn from when expected
    kw = {"noise": noise or NoiseModel(), "expected": expected}
    if kind.procedure == "circuit":
        track = CircuitTrack(straight_mm=kind.size_mm, arc_radius_mm=arc_radius_mm)
        run = synthetic.circuit_run(
            gen, p, kind.direction, track=track, counts_per_rev=in_force.counts_per_rev, **kw
        )
        return RobotRuns(circuits=(run,))
    if kind.procedure == "linear":
        run = synthetic.linear_run(gen, p, nominal=in_force, strip_mm=kind.size_mm, **kw)
        return RobotRuns(linears=(run,))
    run = synthetic.umbmark_run(
        gen, p, kind.direction, nominal=in_force, laps=kind.laps, side_mm=kind.size_mm, **kw
    )
    return RobotRuns(umbmarks=(run,))


def scaled_problem(
    campaign: RobotRuns, noise: NoiseModel, factors: Mapping[str, float] | None = None
) -> JointProblem:
    """The joint problem of ``campaign`` with each data type's covariance times its factor."""
    prob = JointProblem(campaign, noise)
    if factors:
        prob.block_scale = np.array([float(factors.get(b.name, 1.0)) for b in prob.blocks])
    return prob


def information(
    campaign: RobotRuns,
    p: ArrayLike,
    noise: NoiseModel | None = None,
    factors: Mapping[str, float] | None = None,
) -> FloatArray:
    """Fisher information (1/mm²) of the runs of ``campaign`` at ``p`` (0 without runs)."""
    if not (campaign.circuits or campaign.linears or campaign.umbmarks):
        return np.zeros((3, 3))
    return scaled_problem(campaign, noise or NoiseModel(), factors).fisher(np.asarray(p, float))


def target_vector(radius_mm: float, half_wheelbase_mm: float) -> FloatArray:
    """(t_R, t_R, t_L); NaN: no target for that parameter."""
    return np.array([radius_mm, radius_mm, half_wheelbase_mm], dtype=float)


def covariance(info: ArrayLike) -> FloatArray:
    """:math:`(\\mathcal I + \\mathcal I_0)^{-1}` with the weak prior :data:`PRIOR_SD_MM`."""
    return np.linalg.inv(np.asarray(info, float) + np.eye(3) / PRIOR_SD_MM**2)


def criterion(cov: ArrayLike, targets: ArrayLike) -> float:
    r""":math:`\varphi(C) = \sum_j (C_{jj}/t_j^2 - 1)_+` over the parameters with a target."""
    t = np.asarray(targets, dtype=float)
    ok = np.isfinite(t)
    v = np.diag(np.asarray(cov, dtype=float))[ok] / t[ok] ** 2
    return float(np.sum(np.maximum(v - 1.0, 0.0)))


def met(cov: ArrayLike, targets: ArrayLike) -> bool:
    """Whether every parameter with a target has its standard error at or below it."""
    return criterion(cov, targets) <= 0.0


class Choice(msgspec.Struct, frozen=True, kw_only=True):
    """One candidate run, valued: ``gain`` the criterion's reduction, ``seconds`` its driving
    time, ``rate`` = gain / seconds, ``se_after`` the standard errors it would leave (mm)."""

    kind: RunKind
    gain: float
    seconds: float
    rate: float
    se_after: tuple[float, float, float]
    criterion_after: float


def rank(
    info_now: ArrayLike,
    candidates: Sequence[tuple[RunKind, FloatArray, float]],
    targets: ArrayLike,
) -> list[Choice]:
    """Every candidate (kind, its information, its seconds) valued, best rate first (ties:
    the shorter run, then the order given)."""
    i0 = np.asarray(info_now, dtype=float)
    phi0 = criterion(covariance(i0), targets)
    out = []
    for kind, ik, secs in candidates:
        c = covariance(i0 + ik)
        phi = criterion(c, targets)
        se = tuple(float(x) for x in np.sqrt(np.diag(c)))
        out.append(
            Choice(
                kind=kind,
                gain=phi0 - phi,
                seconds=secs,
                rate=(phi0 - phi) / secs,
                se_after=se,
                criterion_after=phi,
            )  # type: ignore[arg-type]
        )
    order = sorted(range(len(out)), key=lambda j: (-out[j].rate, out[j].seconds, j))
    return [out[j] for j in order]


def d_optimal_rank(
    info_now: ArrayLike, candidates: Sequence[tuple[RunKind, FloatArray, float]]
) -> list[tuple[RunKind, float]]:
    """The D-optimal alternative (the benchmark's comparison): kinds by the increase of
    :math:`\\log\\det(\\mathcal I + \\mathcal I_0)` per second, best first."""
    i0 = np.asarray(info_now, dtype=float) + np.eye(3) / PRIOR_SD_MM**2
    base = np.linalg.slogdet(i0)[1]
    vals = [(k, (np.linalg.slogdet(i0 + ik)[1] - base) / s) for k, ik, s in candidates]
    return sorted(vals, key=lambda kv: -kv[1])


def untie(
    ranked: Sequence[Choice], driven: Mapping[str, int], tie: float = RATE_TIE
) -> list[Choice]:
    r"""``ranked`` (best rate first) with the tie at the top resolved without the data: among
    the choices whose rate is within ``tie`` of the best, the one whose direction this robot has
    driven least of its procedure and size (``driven``: runs per :attr:`RunKind.key`), i.e. the
    smallest :math:`n_{k} - n_{\bar k}` (:math:`\bar k` the same kind the other way), then the
    kind's name (``circuit.ccw`` before ``circuit.cw``: a fixed order, never the rates', which
    carry the noise). The rest keep their order."""
    if not ranked or not ranked[0].rate > 0:
        return list(ranked)
    best = ranked[0].rate
    near = [c for c in ranked if c.rate >= (1.0 - tie) * best]

    def excess(c: Choice) -> int:
        other = msgspec.structs.replace(
            c.kind, direction="cw" if c.kind.direction == "ccw" else "ccw"
        )
        return driven.get(c.kind.key, 0) - driven.get(other.key, 0)

    pick = min(near, key=lambda c: (excess(c), c.kind.key))  # never the rates' order
    return [pick, *(c for c in ranked if c is not pick)]
