r"""The fleet's noise: run-to-run variance factors pooled over the robots calibrated so far.

Every robot's joint fit says how well the stated noise model fits each data type g (circuit,
linear, UMBmark): :math:`\chi^2_g` at the stated model with :math:`\nu_g = n_g(1 - 3/N)`
degrees of freedom (``chi2_stated_<g>``, ``dof_<g>`` in the estimate's ``info``,
:func:`odocal.coordinator.estimation.joint.joint_estimate`). The robots share the noise (the
same tracks, the same motors and tyres, the same ruler), so the variance factor of g is pooled:

.. math::

    \hat f_g = \frac{\nu_0 + \sum_r \chi^2_{g,r}}{\nu_0 + \sum_r \nu_{g,r}},

the stated model counting as :math:`\nu_0` degrees of freedom of prior evidence (the mean of a
scaled inverse-χ² posterior; with no robot yet :math:`\hat f_g = 1`). Each robot keeps its own
dimensions: only the noise is shared. A later robot's design and intervals use
:math:`\hat f_g` with its :math:`\nu_0 + \sum \nu` degrees of freedom instead of its own few
residuals' χ² — the ``scale="groups"`` rule's :math:`\max(1, \chi^2_g/n_g)` from a handful of
runs is noisy, floored at 1 (conservative) and, used to decide when to stop, would stop a
robot preferentially when its χ² happened to be small (an interval too short exactly then).
A robot whose own data do not fit the pooled factor (:func:`robot_misfit`) is flagged and
falls back to its own re-weighting.

The print-scale term (``--track-scale-sd``) is shared by construction: one print serves the
fleet, so its scale error is one draw for every robot — a bias common to the fleet, not noise
each robot could average away. It is carried as a known term of every robot's covariance
(:func:`odocal.coordinator.estimation.estimate.with_scale_uncertainty`) and the targets apply
to the statistical part.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import msgspec
from scipy import stats

#: Data types whose variance factor is pooled (the joint estimator's blocks).
DATA_TYPES = ("circuit", "linear", "umbmark")
#: Degrees of freedom the stated model counts as (prior evidence): about two robots' openings.
PRIOR_DOF = 20.0


class BlockFit(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's fit of one data type: χ² at the stated model and its degrees of freedom."""

    robot: str
    data_type: str
    chi2: float
    dof: float


class Factor(msgspec.Struct, frozen=True, kw_only=True):
    """A pooled variance factor, its degrees of freedom and the robots behind it."""

    value: float
    dof: float
    robots: int


def block_fits(robot: str, info: Mapping[str, float]) -> list[BlockFit]:
    """The data types a robot's joint estimate ``info`` has, as :class:`BlockFit` s."""
    out = []
    for g in DATA_TYPES:
        chi2, dof = info.get(f"chi2_stated_{g}"), info.get(f"dof_{g}")
        if chi2 is not None and dof is not None and dof > 0 and math.isfinite(chi2):
            out.append(BlockFit(robot=robot, data_type=g, chi2=float(chi2), dof=float(dof)))
    return out


def pooled(fits: Iterable[BlockFit], prior_dof: float = PRIOR_DOF) -> dict[str, Factor]:
    """:math:`\\hat f_g` for every data type (module docstring); 1 with no robot."""
    fits = list(fits)
    out = {}
    for g in DATA_TYPES:
        mine = [f for f in fits if f.data_type == g]
        chi2 = sum(f.chi2 for f in mine)
        dof = sum(f.dof for f in mine)
        out[g] = Factor(
            value=(prior_dof + chi2) / (prior_dof + dof),
            dof=prior_dof + dof,
            robots=len({f.robot for f in mine}),
        )
    return out


def values(factors: Mapping[str, Factor]) -> dict[str, float]:
    """``{data type: factor}``, what the estimators take."""
    return {g: f.value for g, f in factors.items()}


def robot_misfit(fits: Iterable[BlockFit], factors: Mapping[str, Factor]) -> dict[str, float]:
    r"""Per data type, the p-value of the robot's own χ² under the pooled factor,
    :math:`P(\chi^2_\nu > \chi^2_g / \hat f_g)` (two-sided: twice the smaller tail); small
    means this robot's noise is not the fleet's."""
    out = {}
    for f in fits:
        fac = factors.get(f.data_type)
        if fac is None or f.dof <= 0:
            continue
        x = f.chi2 / fac.value
        out[f.data_type] = float(
            min(1.0, 2 * min(stats.chi2.sf(x, f.dof), stats.chi2.cdf(x, f.dof)))
        )
    return out
