r"""The fleet's noise: run-to-run variances pooled over the robots calibrated so far.

The robots share their noise (the same tracks, motors and tyres, the same ruler and the same
person placing them), so what each robot's fit says of it is pooled, and a later robot starts
from what the earlier ones measured. Each robot keeps its own dimensions: only the noise is
shared.

Circuit and linear runs: a variance factor
------------------------------------------
Every robot's joint fit gives, per data type g, :math:`\chi^2_g` at the model it was fitted
with and :math:`\nu_g = n_g(1 - 3/N)` degrees of freedom (``chi2_stated_<g>``, ``dof_<g>`` in
the estimate's ``info``). The factor is

.. math::

    \hat f_g = \frac{\nu_0 + \sum_r \chi^2_{g,r}}{\nu_0 + \sum_r \nu_{g,r}},

the stated model counting as :math:`\nu_0` degrees of freedom of prior evidence (the mean of a
scaled inverse-χ² posterior; with no robot yet :math:`\hat f_g = 1`).

UMBmark runs: the variance components
-------------------------------------
A factor cannot describe UMBmark noise: part of it grows with the path (slip on the sides and
turns, scrub at every turn: the propagated process covariance :math:`P_i`), part does not (the
ruler, the gauge, and where the person put the robot down: a start 2 mm and 1° off the mark is
a per-run error of the measured end pose, which the stated model does not have). So each run's
residual at its robot's estimate, :math:`r_i`, is modelled as

.. math::

    r_i \sim N(0,\; s P_i + \operatorname{diag}(\rho^2, \rho^2, \gamma^2) - H_i),

:math:`H_i = J_i C J_i^T` the part of the run's scatter its robot's own fit took up (its
leverage: the estimate's covariance C seen through the run's Jacobian; a residual at a fitted
estimate scatters less than the noise),

and (s, ρ, γ) — the process scale, the per-run position and heading error — are fitted by
maximum likelihood over the fleet's runs, with the stated values (1, ruler, gauge) as an
inverse-χ² prior of :math:`\nu_0` runs' weight each. Runs of different sides and laps separate
the two parts: with only one design they trade off, and the prior holds them.

What it changes
---------------
A later robot's design and intervals use the fleet's model instead of its own few residuals'
χ² — the ``scale="groups"`` rule's :math:`\max(1, \chi^2_g/n_g)` from a handful of runs is
noisy, floored at 1 (conservative) and, used to decide when to stop, would stop a robot
preferentially when its χ² happened to be small (an interval too short exactly then). A robot
whose own data do not fit the fleet's model (:func:`robot_misfit`) is flagged and falls back to
its own re-weighting.

The prints
----------
The strip and the circuit are printed separately; their scales differ by a print's error (the
simulator: sd 0.1 % each), which the joint estimator, fitting both, turns into a mean-radius
bias of up to that much (16 µm). Each robot measures the difference (:func:`strip_offset`: a
linear run and a circuit's first straight are the same line-followed 500 mm), the fleet pools
it (:func:`print_ratio`, inverse-variance), and once :data:`MIN_RATIO_ROBOTS` robots have, a
robot's strip lengths are taken at the fleet's ratio (:meth:`FleetNoise.strip_scale`): the
strip then measures in the circuit's units. The circuit's own scale against the truth cannot be
measured by any robot (it scales every dimension together): it stays the known term
``--track-scale-sd`` of every covariance
(:func:`odocal.coordinator.estimation.estimate.with_scale_uncertainty`), a bias common to the
fleet, and the targets apply to the statistical part.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import msgspec
import numpy as np
from numpy.typing import ArrayLike
from scipy import optimize, stats

from odocal.coordinator.estimation import umbmark
from odocal.coordinator.estimation.joint import JointProblem
from odocal.coordinator.estimation.joint_umbmark import UmbmarkBlock
from odocal.coordinator.estimation.numerics import central_jacobian, relative_steps
from odocal.coordinator.estimation.records import NoiseModel, RobotRuns

#: Data types whose variance factor is pooled (the joint estimator's blocks).
FACTOR_TYPES = ("circuit", "linear")
#: Robots that must have measured the strip-over-circuit ratio before it is used.
MIN_RATIO_ROBOTS = 3
#: Degrees of freedom (factors) and runs (UMBmark components) the stated model counts as.
PRIOR_DOF = 20.0
PRIOR_RUNS = 3.0


class BlockFit(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's fit of one data type: χ² at the model it was fitted with, its dof."""

    robot: str
    data_type: str
    chi2: float
    dof: float


class Factor(msgspec.Struct, frozen=True, kw_only=True):
    """A pooled variance factor, its degrees of freedom and the robots behind it."""

    value: float
    dof: float
    robots: int


class UmbmarkResidual(msgspec.Struct, frozen=True, kw_only=True):
    """One UMBmark run's residual at its robot's estimate (mm, mm, rad), its process
    covariance there and its leverage :math:`H_i = J_i C J_i^T` (3 × 3 each, row-major)."""

    robot: str
    residual: tuple[float, float, float]
    process: tuple[float, ...]
    leverage: tuple[float, ...] = (0.0,) * 9


class UmbmarkNoise(msgspec.Struct, frozen=True, kw_only=True):
    """The fleet's UMBmark noise: process scale s, per-run position sd ρ (mm) and heading sd γ
    (rad), from ``runs`` runs of ``robots`` robots."""

    process_scale: float = 1.0
    position_sd_mm: float = NoiseModel().ruler_sd_mm
    heading_sd_rad: float = NoiseModel().angle_gauge_sd_rad
    runs: int = 0
    robots: int = 0


class StripOffset(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's :math:`\\bar r_{lin}/D - \\bar r_{s0}/d` (the strip's print scale over
    the circuit's, minus 1) and its variance."""

    robot: str
    value: float
    var: float


class PrintRatio(msgspec.Struct, frozen=True, kw_only=True):
    """The fleet's strip-over-circuit print scale and its standard error (1, NaN: none)."""

    value: float = 1.0
    se: float = math.nan
    robots: int = 0


class Contribution(msgspec.Struct, frozen=True, kw_only=True):
    """What one robot's fit teaches the pool."""

    robot: str
    fits: list[BlockFit] = []
    umbmark: list[UmbmarkResidual] = []
    strip: StripOffset | None = None


class FleetNoise(msgspec.Struct, frozen=True, kw_only=True):
    """Everything a robot takes from the fleet: the factors, the UMBmark components and the
    strip's print scale against the circuit's."""

    factors: dict[str, Factor] = {}
    umbmark: UmbmarkNoise = UmbmarkNoise()
    strip_ratio: PrintRatio = PrintRatio()

    def strip_scale(self) -> float:
        """The factor a strip's printed length is corrected by: the fleet's ratio once
        :data:`MIN_RATIO_ROBOTS` robots measured it, else 1."""
        r = self.strip_ratio
        return r.value if r.robots >= MIN_RATIO_ROBOTS else 1.0

    def model(self, stated: NoiseModel | None = None) -> NoiseModel:
        """The stated model with the fleet's UMBmark components in it."""
        nz, u = stated or NoiseModel(), self.umbmark
        s = u.process_scale
        return msgspec.structs.replace(
            nz,
            slip_var_per_mm=nz.slip_var_per_mm * s,
            spot_turn_slip_var_per_mm=nz.spot_turn_slip_var_per_mm * s,
            spot_turn_heading_sd_rad=nz.spot_turn_heading_sd_rad * math.sqrt(s),
            ruler_sd_mm=u.position_sd_mm,
            angle_gauge_sd_rad=u.heading_sd_rad,
        )

    def block_scale(self) -> dict[str, float]:
        """The joint estimator's ``block_scale``: circuit and linear factors (UMBmark 1: its
        components are in :meth:`model`)."""
        return {g: f.value for g, f in self.factors.items()}


def block_fits(robot: str, info: Mapping[str, float]) -> list[BlockFit]:
    """The circuit and linear fits a robot's joint estimate ``info`` has."""
    out = []
    for g in (*FACTOR_TYPES, "umbmark"):
        chi2, dof = info.get(f"chi2_stated_{g}"), info.get(f"dof_{g}")
        if chi2 is not None and dof is not None and dof > 0 and math.isfinite(chi2):
            out.append(BlockFit(robot=robot, data_type=g, chi2=float(chi2), dof=float(dof)))
    return out


def pooled_factors(fits: Iterable[BlockFit], prior_dof: float = PRIOR_DOF) -> dict[str, Factor]:
    r""":math:`\hat f_g` for the circuit and linear data types; 1 with no robot."""
    fits = list(fits)
    out = {}
    for g in FACTOR_TYPES:
        mine = [f for f in fits if f.data_type == g]
        chi2, dof = sum(f.chi2 for f in mine), sum(f.dof for f in mine)
        out[g] = Factor(
            value=(prior_dof + chi2) / (prior_dof + dof),
            dof=prior_dof + dof,
            robots=len({f.robot for f in mine}),
        )
    return out


def umbmark_residuals(
    robot: str, campaign: RobotRuns, p: ArrayLike, cov: ArrayLike, noise: NoiseModel
) -> list[UmbmarkResidual]:
    """The ruler UMBmark runs of ``campaign`` at the robot's estimate ``p`` (covariance
    ``cov``): residual, process covariance and leverage of each."""
    block = UmbmarkBlock(RobotRuns(umbmarks=campaign.umbmarks), noise)
    if not block.n:
        return []
    pp = np.asarray(p, dtype=float)
    res = block.residuals(pp[None])[0]
    jac = central_jacobian(block.residuals, pp, relative_steps(pp, 1e-6), batched=True)
    lev = np.einsum("nij,jk,nlk->nil", jac, np.asarray(cov, dtype=float), jac)
    runs = [r for r in campaign.umbmarks if r.legs is None]
    return [
        UmbmarkResidual(
            robot=robot,
            residual=tuple(float(v) for v in r),  # type: ignore[arg-type]
            process=_flat(umbmark.end_pose_covariance(pp, run, block.process)),
            leverage=_flat(h),
        )
        for r, run, h in zip(res, runs, lev, strict=True)
    ]


def _flat(a: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(a).ravel())


def fit_umbmark(
    residuals: Sequence[UmbmarkResidual],
    stated: NoiseModel | None = None,
    prior_runs: float = PRIOR_RUNS,
    start: UmbmarkNoise | None = None,
) -> UmbmarkNoise:
    """(s, ρ, γ) by maximum likelihood with the stated values' inverse-χ² prior (module
    docstring); the stated values without runs. ``start``: where the search starts (the
    previous fit: the pool grows a few runs at a time)."""
    nz = stated or NoiseModel()
    prior = np.array([1.0, nz.ruler_sd_mm**2, nz.angle_gauge_sd_rad**2])
    if not residuals:
        return UmbmarkNoise(position_sd_mm=nz.ruler_sd_mm, heading_sd_rad=nz.angle_gauge_sd_rad)
    r = np.array([x.residual for x in residuals])
    proc = np.array([x.process for x in residuals]).reshape(-1, 3, 3)
    lev = np.array([x.leverage for x in residuals]).reshape(-1, 3, 3)

    def nll(theta: np.ndarray) -> float:
        v = np.exp(theta)
        cov = v[0] * proc + np.diag([v[1], v[1], v[2]]) - lev
        sign, logdet = np.linalg.slogdet(cov)
        quad = np.einsum("ni,ni->n", r, np.linalg.solve(cov, r[..., None])[..., 0])
        pen = 0.5 * prior_runs * np.sum(theta + prior / v)  # inverse-χ² prior per component
        return float(0.5 * np.sum(logdet + quad) + pen) if np.all(sign > 0) else math.inf

    x0 = prior
    if start is not None:
        x0 = np.array([start.process_scale, start.position_sd_mm**2, start.heading_sd_rad**2])
    simplex = np.log(x0) + np.vstack([np.zeros(3), 0.7 * np.eye(3)])  # steps of 2× in each
    sol = optimize.minimize(nll, np.log(x0), method="Nelder-Mead",
                            options={"initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-7,
                                     "maxiter": 2000})  # fmt: skip
    v = np.exp(sol.x)
    return UmbmarkNoise(process_scale=float(v[0]), position_sd_mm=float(math.sqrt(v[1])),
                        heading_sd_rad=float(math.sqrt(v[2])), runs=len(r),
                        robots=len({x.robot for x in residuals}))  # fmt: skip


def strip_offset(
    robot: str, campaign: RobotRuns, p: ArrayLike, noise: NoiseModel
) -> StripOffset | None:
    r"""One robot's strip-over-circuit offset at its estimate p: the mean linear residual per
    mm of strip less the mean first-straight residual per mm of circuit (both are the same
    line-followed 500 mm between two ticks, so their difference is the prints' scales' —
    whatever p is, to first order), with its variance from the stated per-run variances."""
    if not (campaign.linears and campaign.circuits):
        return None
    prob = JointProblem(RobotRuns(circuits=campaign.circuits, linears=campaign.linears), noise)
    pp = np.asarray(p, dtype=float)
    out = {}
    for b in prob.blocks:
        r, cov = b.residuals(pp[None])[0][:, 0], b.covariance(pp)[:, 0, 0]
        length = np.array(
            [x.straight_mm for x in campaign.circuits]
            if b.name == "circuit"
            else [x.strip_mm for x in campaign.linears]
        )
        out[b.name] = (float(np.mean(r / length)), float(np.sum(cov / length**2)) / len(r) ** 2)
    (lin, v_lin), (circ, v_circ) = out["linear"], out["circuit"]
    return StripOffset(robot=robot, value=lin - circ, var=v_lin + v_circ)


def print_ratio(offsets: Iterable[StripOffset]) -> PrintRatio:
    """The inverse-variance mean of the robots' offsets, as a ratio (the prints are the
    fleet's: one value for every robot)."""
    offs = [o for o in offsets if o.var > 0]
    if not offs:
        return PrintRatio()
    w = np.array([1 / o.var for o in offs])
    v = np.array([o.value for o in offs])
    return PrintRatio(value=float(1 + w @ v / w.sum()), se=float(1 / math.sqrt(w.sum())),
                      robots=len(offs))  # fmt: skip


def pooled(
    contributions: Iterable[Contribution],
    stated: NoiseModel | None = None,
    start: FleetNoise | None = None,
) -> FleetNoise:
    """The fleet's noise from its robots' contributions (``start``: the previous pool, where
    the UMBmark fit starts)."""
    cs = list(contributions)
    fits = [f for c in cs for f in c.fits]
    res = [x for c in cs for x in c.umbmark]
    um = fit_umbmark(res, stated, start=start.umbmark if start is not None else None)
    ratio = print_ratio(c.strip for c in cs if c.strip is not None)
    return FleetNoise(factors=pooled_factors(fits), umbmark=um, strip_ratio=ratio)


def robot_misfit(fits: Iterable[BlockFit], fleet: FleetNoise) -> dict[str, float]:
    r"""Per data type, the p-value of the robot's own χ² (fitted at the fleet's model) under
    that model, :math:`P(\chi^2_\nu > \chi^2_g/\hat f_g)`; small means this robot is noisier
    than the fleet (one-sided: a robot quieter than the fleet keeps the fleet's, conservative,
    noise)."""
    scale = fleet.block_scale()
    out = {}
    for f in fits:
        if f.dof <= 0:
            continue
        x = f.chi2 / scale.get(f.data_type, 1.0)
        out[f.data_type] = float(stats.chi2.sf(x, f.dof))
    return out


class NoisePool:
    """The fleet's pool as a campaign keeps it: each robot's latest contribution, refitted
    when asked once ``refit_every`` contributions changed since the last fit, or a robot's
    final one arrived (the fit is cheap but the contributions arrive after every run). Not
    thread-safe: a campaign's walk holds its own lock around it."""

    def __init__(self, stated: NoiseModel | None = None, refit_every: int = 10) -> None:
        self.stated = stated
        self.refit_every = refit_every
        self.taught: dict[str, Contribution] = {}
        self._fit: FleetNoise | None = None
        self._pending = 0

    def teach(self, contribution: Contribution, final: bool = False) -> None:
        self.taught[contribution.robot] = contribution
        self._pending = self.refit_every if final else self._pending + 1

    def noise(self) -> FleetNoise:
        if self._fit is None or self._pending >= self.refit_every:
            self._fit = pooled(self.taught.values(), self.stated, start=self._fit)
            self._pending = 0
        return self._fit
