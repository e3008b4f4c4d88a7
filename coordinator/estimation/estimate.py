r"""Every estimator the data allows, with the printed tracks' scale uncertainty added."""

from __future__ import annotations

import math

import numpy as np

from odocal.coordinator.estimation import borenstein
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.records import (
    PARAM_NAMES,
    DimensionEstimate,
    NoiseModel,
    RobotRuns,
    make_estimate,
    satterthwaite_dof,
)
from odocal.coordinator.estimation.seed import seed_estimate


def with_scale_uncertainty(e: DimensionEstimate, scale_sd: float) -> DimensionEstimate:
    r"""Add the printed tracks' scale uncertainty to an estimate's covariance.

    Every length the circuit and the strip give the robot is the print's: if the print is
    :math:`s` times its nominal size, all three estimated dimensions scale by :math:`s` (radii
    from distances, the half-wheelbase from the same wheel travels per radian). With the scale
    known to a relative standard deviation :math:`\sigma_s`, the covariance gains the rank-one
    systematic term :math:`\sigma_s^2\,v v^T`, :math:`v = (R_l, R_r, L)`. It does not shrink
    with more runs: measure the print (``--track-scale``) to reduce it. The statistical part is
    kept in ``info`` as ``se_statistical_*``.
    """
    if scale_sd <= 0:
        return e
    v = np.asarray(e.values)
    cov = np.asarray(e.cov) + scale_sd**2 * np.outer(v, v)
    info = {**e.info, "track_scale_sd": scale_sd}
    info.update({f"se_statistical_{n}": s for n, s in zip(PARAM_NAMES, e.se, strict=True)})
    # the statistical part keeps its degrees of freedom, the scale term is known (ν = ∞):
    # Welch–Satterthwaite per dimension, so a few runs still get t intervals
    nus = tuple(
        satterthwaite_dof([se**2, (scale_sd * vj) ** 2], [e.dof, math.inf])
        for se, vj in zip(e.se, v, strict=True)
    )
    return make_estimate(
        e.estimator, v, cov, e.n_runs, dof=min(nus), info=info, run_ids=e.run_ids, ci_dof=nus
    )


def estimate_all(
    campaign: RobotRuns, noise: NoiseModel | None = None, scale_sd: float = 0.0
) -> dict[str, DimensionEstimate]:
    """Every estimator the data allows: ``seed`` (circuits), ``umbmark`` (CW and CCW runs, with
    the linear runs' mean-radius factor when available), ``joint`` (everything); each with the
    track-scale uncertainty ``scale_sd`` added (:func:`with_scale_uncertainty`)."""
    out: dict[str, DimensionEstimate] = {}
    if len(campaign.circuits) >= 2:
        out["seed"] = seed_estimate(campaign.circuits).estimate
    dirs = {u.direction for u in campaign.umbmarks}
    if dirs == {"cw", "ccw"} and len(campaign.umbmarks) >= 4:
        kw: dict = {"noise": noise}
        if campaign.linears:
            m, se = borenstein.mean_radius_factor_from_linear(campaign.linears)
            kw |= {"mean_radius_factor": m, "mean_radius_factor_se": se}
        out["umbmark"] = borenstein.borenstein_correction(list(campaign.umbmarks), **kw).estimate
    if campaign.circuits or campaign.linears:
        out["joint"] = joint_estimate(campaign, noise=noise)
    return {k: with_scale_uncertainty(e, scale_sd) for k, e in out.items()}
