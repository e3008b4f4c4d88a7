r"""The limit: Cramér–Rao bounds for (R_l, R_r, L), design predictions, Monte-Carlo efficiency.

Fisher information
------------------
Under the stated noise model (:mod:`odocal.coordinator.estimation.records`) the residuals of the
joint estimator (:mod:`odocal.coordinator.estimation.joint`) are, to first order, Gaussian with a
covariance that does not depend on the data, so the Fisher information of a campaign is

.. math::

    \mathcal I(p) = \sum_{\text{runs}} J_r^T \Sigma_r^{-1} J_r = J_w^T J_w,

:math:`J_r = \partial r / \partial p` at the truth evaluated on the *expected* (noise-free)
records (:func:`odocal.coordinator.estimation.synthetic.campaign` with ``expected=True``), and the
bound is :math:`\mathrm{Cov}(\hat p) \succeq \mathcal I^{-1}` for any unbiased estimator. The
information carried by the covariance's weak dependence on p (of relative order
:math:`(\sigma/d)^2 \approx 10^{-5}`) is left out. Per circuit run the data are the first
straight's two wheel travels and the heading change from T1 to T3 (the joint estimator's
three residuals): the split of T1→T3 at the arc-exit tick T2 (the tick sensors lead the axle,
so the robot is still turning there) and the T1→T3 path length (its axle radius is an unknown
nuisance) are treated as carrying none. Runs are independent, so information adds: n
repetitions of a design divide the bound by n, which is what :func:`runs_needed` uses.

Constrained bound
-----------------
Borenstein's correction assumes the mean radius is known (m = 1); its bound is the CRLB under
the linear constraint :math:`g^T p = \text{const}`:
:math:`U (U^T \mathcal I U)^{-1} U^T` with U an orthonormal basis of :math:`g^\perp`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.borenstein import (
    borenstein_correction,
    mean_radius_factor_from_linear,
)
from odocal.coordinator.estimation.joint import JointProblem, joint_estimate
from odocal.coordinator.estimation.records import (
    CampaignDesign,
    DimensionEstimate,
    NoiseModel,
    RobotRuns,
    default_nominal,
)
from odocal.coordinator.estimation.seed import seed_estimate
from odocal.schemas.params import RobotParams

FloatArray = NDArray[np.float64]
#: A typical robot: the seed's fleet medians with a small left/right difference.
TYPICAL_TRUTH = (16.22, 16.28, 42.87)
PARTS = ("circuit", "linear", "umbmark")


class Bound(msgspec.Struct, frozen=True, kw_only=True):
    """A Cramér–Rao bound: covariance (mm²), standard errors (mm), and the Fisher matrix."""

    se: tuple[float, float, float]
    cov: tuple[tuple[float, ...], ...]
    fisher: tuple[tuple[float, ...], ...]
    parts: tuple[str, ...]
    constrained_mean_radius: bool = False


def _select(camp: RobotRuns, parts: Sequence[str]) -> RobotRuns:
    return RobotRuns(
        circuits=camp.circuits if "circuit" in parts else (),
        linears=camp.linears if "linear" in parts else (),
        umbmarks=camp.umbmarks if "umbmark" in parts else (),
    )


def fisher_information(
    design: CampaignDesign | None = None,
    truth: ArrayLike = TYPICAL_TRUTH,
    *,
    noise: NoiseModel | None = None,
    nominal: RobotParams | None = None,
    parts: Sequence[str] = PARTS,
) -> FloatArray:
    """The 3 × 3 Fisher information (1/mm²) of a campaign design for a robot ``truth``."""
    noise = noise or NoiseModel()
    camp = synthetic.campaign(
        np.random.default_rng(0),
        truth,
        design=design,
        noise=noise,
        nominal=nominal,
        expected=True,
    )
    camp = _select(camp, parts)
    return JointProblem(camp, noise).fisher(np.asarray(truth, dtype=float))


def constrained_inverse(fisher: ArrayLike, constraint: ArrayLike) -> FloatArray:
    """:math:`U (U^T I U)^{-1} U^T`, the CRLB under :math:`g^T p` known (g = ``constraint``)."""
    i = np.asarray(fisher, dtype=float)
    g = np.asarray(constraint, dtype=float).reshape(3, 1)
    q, _ = np.linalg.qr(np.hstack([g, np.eye(3)]))
    u = q[:, 1:3]
    return u @ np.linalg.inv(u.T @ i @ u) @ u.T


def crlb(
    design: CampaignDesign | None = None,
    truth: ArrayLike = TYPICAL_TRUTH,
    *,
    noise: NoiseModel | None = None,
    nominal: RobotParams | None = None,
    parts: Sequence[str] = PARTS,
    known_mean_radius: bool = False,
) -> Bound:
    """The Cramér–Rao bound of a design (all of a campaign's runs, or only ``parts``).

    ``known_mean_radius`` gives the bound when R_l/R_l^n + R_r/R_r^n is known (Borenstein's
    assumption; needed for a UMBmark-only bound, whose information is nearly singular).
    """
    nominal = nominal or default_nominal()
    fi = fisher_information(design, truth, noise=noise, nominal=nominal, parts=parts)
    if known_mean_radius:
        g = [1 / nominal.wheel_radius_left_mm, 1 / nominal.wheel_radius_right_mm, 0.0]
        cov = constrained_inverse(fi, g)
    else:
        cov = np.linalg.inv(fi)
    return Bound(
        se=tuple(float(x) for x in np.sqrt(np.clip(np.diag(cov), 0, None))),  # type: ignore[arg-type]
        cov=tuple(tuple(float(x) for x in row) for row in cov),
        fisher=tuple(tuple(float(x) for x in row) for row in fi),
        parts=tuple(parts),
        constrained_mean_radius=known_mean_radius,
    )


def predict_standard_errors(
    design: CampaignDesign | None = None,
    truth: ArrayLike = TYPICAL_TRUTH,
    *,
    noise: NoiseModel | None = None,
    nominal: RobotParams | None = None,
) -> dict[str, tuple[float, float, float]]:
    """Achievable standard errors (mm) of a design: everything, and each part alone.

    Keys ``all``, ``circuit``, ``circuit+linear``, ``umbmark (mean radius known)``; parts the
    design has no runs for are left out. An efficient estimator (the joint one) reaches
    ``all`` to within its Monte-Carlo efficiency.
    """
    design = design or CampaignDesign()
    has = {
        "circuit": design.circuit_ccw + design.circuit_cw > 0,
        "linear": design.linear_runs > 0,
        "umbmark": design.umbmark_cw > 0 and design.umbmark_ccw > 0,
    }
    kw = {"noise": noise, "nominal": nominal}
    out: dict[str, tuple[float, float, float]] = {}
    all_parts = [p for p in PARTS if has[p]]
    if has["circuit"] or has["linear"]:
        out["all"] = crlb(design, truth, parts=all_parts, **kw).se
    if has["circuit"]:
        out["circuit"] = crlb(design, truth, parts=["circuit"], **kw).se
        if has["linear"]:
            out["circuit+linear"] = crlb(design, truth, parts=["circuit", "linear"], **kw).se
    if has["umbmark"]:
        out["umbmark (mean radius known)"] = crlb(
            design, truth, parts=["umbmark"], known_mean_radius=True, **kw
        ).se
    return out


def runs_needed(
    target_se_mm: ArrayLike,
    design: CampaignDesign | None = None,
    truth: ArrayLike = TYPICAL_TRUTH,
    *,
    noise: NoiseModel | None = None,
    nominal: RobotParams | None = None,
    max_repeats: int = 1000,
) -> tuple[int, CampaignDesign]:
    """How many repetitions of ``design`` reach ``target_se_mm`` (per parameter; nan = any).

    Information adds over independent runs, so k repetitions give the bound / k. Returns the
    smallest k and the scaled design (every run count times k).
    """
    design = design or CampaignDesign()
    se1 = np.array(crlb(design, truth, noise=noise, nominal=nominal).se)
    tgt = np.asarray(target_se_mm, dtype=float).reshape(3)
    ok = ~np.isnan(tgt)
    k = int(math.ceil(np.max((se1[ok] / tgt[ok]) ** 2))) if ok.any() else 1
    k = max(1, k)
    if k > max_repeats:
        raise ValueError(f"runs_needed: more than {max_repeats} repetitions of the design")
    scaled = msgspec.structs.replace(
        design,
        circuit_ccw=design.circuit_ccw * k,
        circuit_cw=design.circuit_cw * k,
        linear_runs=design.linear_runs * k,
        umbmark_ccw=design.umbmark_ccw * k,
        umbmark_cw=design.umbmark_cw * k,
    )
    return k, scaled


# ---------------------------------------------------------------------------------- Monte Carlo


class EstimatorStats(msgspec.Struct, frozen=True, kw_only=True):
    """Monte-Carlo summary of one estimator (per parameter, mm).

    ``bias``, ``sd`` (empirical), ``rmse``, ``mean_se`` (its own claimed standard error),
    ``coverage`` (fraction of 95 % intervals containing the truth), ``efficiency`` (empirical
    variance / the bound for the data it uses, ``bound_se``) and ``efficiency_all`` (variance /
    the bound of the whole campaign).
    """

    bias: tuple[float, float, float]
    sd: tuple[float, float, float]
    rmse: tuple[float, float, float]
    mean_se: tuple[float, float, float]
    coverage: tuple[float, float, float]
    bound_se: tuple[float, float, float]
    efficiency: tuple[float, float, float]
    efficiency_all: tuple[float, float, float]
    n: int


class MonteCarlo(msgspec.Struct, frozen=True, kw_only=True):
    """Per-estimator statistics over ``n_seeds`` synthetic campaigns of one robot."""

    truth: tuple[float, float, float]
    n_seeds: int
    bound_all_se: tuple[float, float, float]
    estimators: dict[str, EstimatorStats]


Estimator = Callable[[RobotRuns, NoiseModel], DimensionEstimate]

DEFAULT_ESTIMATORS: dict[str, tuple[Estimator, tuple[str, ...], bool]] = {
    "seed": (
        lambda c, n: seed_estimate(c.circuits, path_factor=n.path_factor).estimate,
        ("circuit",),
        False,
    ),
    "umbmark": (lambda c, n: borenstein_correction(c.umbmarks).estimate, ("umbmark",), True),
    "joint": (lambda c, n: joint_estimate(c, noise=n), PARTS, False),
}


def _umbmark_linear(c: RobotRuns, n: NoiseModel) -> DimensionEstimate:
    m, se = mean_radius_factor_from_linear(c.linears, path_factor=n.path_factor)
    return borenstein_correction(
        c.umbmarks, mean_radius_factor=m, mean_radius_factor_se=se
    ).estimate


#: Every estimator and variant the notes' table compares.
TABLE_ESTIMATORS: dict[str, tuple[Estimator, tuple[str, ...], bool]] = {
    "seed": DEFAULT_ESTIMATORS["seed"],
    "umbmark+linear": (_umbmark_linear, ("umbmark", "linear"), False),
    "joint (circuit)": (
        lambda c, n: joint_estimate(RobotRuns(circuits=c.circuits), noise=n),
        ("circuit",),
        False,
    ),
    "joint (circuit+linear)": (
        lambda c, n: joint_estimate(RobotRuns(circuits=c.circuits, linears=c.linears), noise=n),
        ("circuit", "linear"),
        False,
    ),
    "joint": DEFAULT_ESTIMATORS["joint"],
}


def monte_carlo(
    truth: ArrayLike = TYPICAL_TRUTH,
    *,
    n_seeds: int = 200,
    seed: int = 0,
    design: CampaignDesign | None = None,
    noise: NoiseModel | None = None,
    nominal: RobotParams | None = None,
    estimators: dict[str, tuple[Estimator, tuple[str, ...], bool]] | None = None,
) -> MonteCarlo:
    """Run every estimator on ``n_seeds`` synthetic campaigns (seeds ``seed`` + i).

    ``estimators`` maps a name to (function, the parts of the campaign it uses, whether its
    bound is the mean-radius-known one). For the ``umbmark`` estimator choose a truth whose
    mean radius equals the nominal one, or its bias is Borenstein's assumption.
    """
    noise = noise or NoiseModel()
    nominal = nominal or default_nominal()
    estimators = estimators or DEFAULT_ESTIMATORS
    t = np.asarray(truth, dtype=float)
    vals: dict[str, list] = {k: [] for k in estimators}
    ses: dict[str, list] = {k: [] for k in estimators}
    cov: dict[str, list] = {k: [] for k in estimators}
    for i in range(n_seeds):
        camp = synthetic.campaign(
            np.random.default_rng(seed + i), t, design=design, noise=noise, nominal=nominal
        )
        for name, (fn, _, _) in estimators.items():
            est = fn(camp, noise)
            vals[name].append(est.values)
            ses[name].append(est.se)
            cov[name].append(est.covers(tuple(t)))  # type: ignore[arg-type]
    kw = {"noise": noise, "nominal": nominal}
    b_all = np.array(crlb(design, t, **kw).se)
    out = {}
    for name, (_, parts, known) in estimators.items():
        v = np.array(vals[name])
        b = np.array(crlb(design, t, parts=parts, known_mean_radius=known, **kw).se)
        sd = v.std(axis=0, ddof=1)
        out[name] = EstimatorStats(
            bias=_t3(v.mean(axis=0) - t),
            sd=_t3(sd),
            rmse=_t3(np.sqrt(((v - t) ** 2).mean(axis=0))),
            mean_se=_t3(np.mean(ses[name], axis=0)),
            coverage=_t3(np.mean(cov[name], axis=0)),
            bound_se=_t3(b),
            efficiency=_t3(sd**2 / b**2),
            efficiency_all=_t3(sd**2 / b_all**2),
            n=n_seeds,
        )
    return MonteCarlo(truth=_t3(t), n_seeds=n_seeds, bound_all_se=_t3(b_all), estimators=out)


def _t3(x: ArrayLike) -> tuple[float, float, float]:
    return tuple(float(v) for v in np.asarray(x, dtype=float).reshape(3))  # type: ignore[return-value]
