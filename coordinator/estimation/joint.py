r"""The joint estimator: one weighted nonlinear least-squares problem over (R_l, R_r, L) using
every circuit run (first straight, and the turn to the last tick), every linear test and every
UMBmark end pose.

Residuals (p = (R_l, R_r, L); computed wheel travels :math:`d_i = 2\pi R_i \Delta e_i / C`)
-------------------------------------------------------------------------------------------
Circuit run, three residuals (first straight 0 = T0→T1; span 13 = T1→T3, the ``turn`` plus
``straight1`` counts; κ the path factor):

.. math::

    r_{s,0} = \tfrac12(d_l + d_r)^{(0)} - d\kappa, \quad
    r_{h,0} = \frac{(d_r - d_l)^{(0)}}{2L}, \quad
    r_{h,13} = \frac{(d_r - d_l)^{(13)}}{2L} \mp \alpha .

Under the noise model (:mod:`odocal.coordinator.estimation.records`) these are linear in the noise:
:math:`r_{s,0} = \tau_1 - \tau_0 + \ldots`, :math:`r_{h,0} = \psi_1 - \psi_0 + \ldots`,
:math:`r_{h,13} = \psi_3 - \psi_1 + \ldots`; the shared tick T1 makes the two heading
residuals correlated (cov :math:`-\sigma_\psi^2`, correlation ≈ −½), and quantisation (at
T0, T1, T3) and slip add per-wheel terms. Their 3 × 3 covariance Σ is built exactly from the
noise sources, Σ = G D Gᵀ.

*Why not the seed's three sections.* The tick sensors sit a = 26–40 mm ahead of the axle, so
when they cross the arc-exit tick T2 the robot is still turning: the turn section T1→T2 turns
≈ asin(a/ρ) short of α (8 % at ρ = 150 mm) and the second straight T2→T3 holds the rest of
the turn, with an unknown split that depends on line-following dynamics. The sections' own
travel and heading residuals would bias the radii by ±(1–3) % and L by −8 % or more; T1→T3
as a whole turns by exactly ±α (both ends on straights), so only that sum is used, and
straight1's travel is not.

*The T1→T3 path length is not used.* :math:`\tfrac12(d_l + d_r)^{(13)} = \rho_a\alpha + d +
\ldots` needs the axle-path radius :math:`\rho_a \approx \sqrt{\rho^2 - a^2}` and the axle's
way back onto the second straight to the sub-millimetre, and any lateral line-tracking offset
shifts it: 1 mm of :math:`\rho_a` lengthens the ≈ 965 mm path by π mm, a 0.3 % mean-radius
bias, ≈ 10× its standard error. With it free per direction the sums carry no information on
p, so dropping them loses nothing under that (safer) model, and the Cramér–Rao bound
(:mod:`odocal.coordinator.estimation.bounds`) is computed for the same model.

Linear run, one residual: :math:`r = \tfrac12(d_l + d_r) - D_{strip}\kappa` (or
:math:`\pi(R_l + R_r)N/C - D_{strip}\kappa` from the reported distance), variance
:math:`2\sigma_\tau^2` + quantisation + slip.

UMBmark run, three residuals: measured end-pose error minus the exact forward model
(:func:`odocal.coordinator.estimation.umbmark.end_pose_error`, θ wrapped), with the propagated
process noise plus measurement noise as covariance (:func:`~odocal.coordinator.estimation.umbmark.
end_pose_covariance`); a line-target run's measured error is re-evaluated at p with its partial
legs, its covariance that of the path between its two fixes
(:mod:`odocal.coordinator.estimation.joint_umbmark`; data type ``line_target``).

Solution and uncertainty
------------------------
Each block is whitened by the Cholesky factor of its covariance, Σ = LLᵀ, r_w = L⁻¹r, and
:func:`scipy.optimize.least_squares` minimises Σ r_w². The covariances depend weakly on p;
they are evaluated at the starting point (the seed's estimate), then re-evaluated at the
solution and the problem is solved again (iterated GLS). The covariance of the estimate is
:math:`(J_w^T J_w)^{-1}` at the optimum (central differences); with ``scale="auto"`` it is
multiplied by max(1, χ²/ν) (ν = residuals − 3), so a noise model that is too optimistic
widens the intervals instead of silently over-claiming; ``"model"`` never scales, ``"chi2"``
always does. ``"groups"`` (the default) first multiplies each data type's covariance
(circuit, linear, UMBmark) by max(1, χ²_g/n_g) and solves again, so a data type noisier than
stated loses weight instead of dragging the others, then applies ``"auto"``. Under the stated
model it changes nothing measurable (see ``notes/readme-estimators.md``). Intervals are normal
(model) or t with ν degrees of freedom (scaled).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, stats

from odocal.coordinator.estimation.joint_umbmark import LineTargetBlock, UmbmarkBlock
from odocal.coordinator.estimation.numerics import central_jacobian, relative_steps
from odocal.coordinator.estimation.records import (
    DimensionEstimate,
    NoiseModel,
    RobotRuns,
    default_nominal,
    direction_sign,
    make_estimate,
)
from odocal.coordinator.estimation.seed import seed_estimate

FloatArray = NDArray[np.float64]
Scale = Literal["auto", "model", "chi2", "groups"]


class _Circuits:
    """Vectorised circuit residuals and covariances (n runs × 3).

    Spans per run: 0 = first straight T0→T1, 1 = T1→T3 (turn + second straight counts).
    """

    name = "circuit"

    def __init__(self, campaign: RobotRuns, noise: NoiseModel):
        runs = campaign.circuits
        self.n = len(runs)
        self.e = np.array(
            [[[s.left, s.right] for s in (r.straight0, r.turn_span)] for r in runs],
            dtype=float,
        ).reshape(-1, 2, 2)
        self.c = np.array([r.counts_per_rev for r in runs], dtype=float)
        self.d = np.array([r.straight_mm for r in runs], dtype=float) * noise.path_factor
        self.alpha = np.array([direction_sign(r.direction) * r.turn_rad for r in runs])
        self.noise = noise

    def travels(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Computed wheel travels for parameter rows ``p`` (m, 3): two arrays (m, n, 2)."""
        k = 2 * np.pi / self.c[None, :, None]
        return k * p[:, 0, None, None] * self.e[..., 0], k * p[:, 1, None, None] * self.e[..., 1]

    def residuals(self, p: FloatArray) -> FloatArray:
        """(m, n, 3) for parameter rows ``p`` (m, 3): r_s0, r_h0, r_h13."""
        dl, dr = self.travels(p)
        h = (dr - dl) / (2 * p[:, 2, None, None])
        return np.stack(
            [0.5 * (dl[..., 0] + dr[..., 0]) - self.d, h[..., 0], h[..., 1] - self.alpha],
            axis=-1,
        )

    def covariance(self, p: FloatArray) -> FloatArray:
        """(n, 3, 3) from the noise sources of ticks T0, T1, T3 and the two spans' slip.

        Sources (columns of G): τ0, τ1 | ψ0, ψ1, ψ3 | f_l0, f_l1, f_l3 | f_r0, f_r1, f_r3 |
        w_l0, w_l13, w_r0, w_r13 (slip). T2 does not enter: its τ, ψ and count floor cancel
        in the T1→T3 sums, and τ3 only moves T1→T3's unused path length.
        """
        nz = self.noise
        n = self.n
        kl = 2 * np.pi * p[0] / self.c  # mm per count
        kr = 2 * np.pi * p[1] / self.c
        dl, dr = (t[0] for t in self.travels(p[None]))
        inv2l = 1.0 / (2 * p[2])
        g = np.zeros((n, 3, 15))
        for span, (a, b) in enumerate(((0, 1), (1, 2))):  # tick indices into (T0, T1, T3)
            # per-wheel computed-travel noise: w_i - k_i (f_i,b - f_i,a)
            wl = np.zeros((n, 15))
            wr = np.zeros((n, 15))
            wl[:, 5 + b], wl[:, 5 + a], wl[:, 11 + span] = -kl, kl, 1.0
            wr[:, 8 + b], wr[:, 8 + a], wr[:, 13 + span] = -kr, kr, 1.0
            row = g[:, 1 + span]  # heading residual of the span
            row[:, 2 + b] += 1.0
            row[:, 2 + a] -= 1.0
            row += (wr - wl) * inv2l
            if span == 0:  # the first straight's mean travel
                row = g[:, 0]
                row[:, 1] += 1.0
                row[:, 0] -= 1.0
                row += 0.5 * (wl + wr)
        var = np.concatenate(
            [
                np.full((n, 2), nz.tick_sd_mm**2),
                np.full((n, 3), nz.heading_sd_rad**2),
                np.full((n, 6), nz.quantisation_var),
                nz.line_slip_var_per_mm * np.abs(np.stack([dl[:, 0], dl[:, 1]], axis=-1)),
                nz.line_slip_var_per_mm * np.abs(np.stack([dr[:, 0], dr[:, 1]], axis=-1)),
            ],
            axis=-1,
        )
        return np.einsum("nik,nk,njk->nij", g, var, g)


class _Linears:
    name = "linear"

    def __init__(self, campaign: RobotRuns, noise: NoiseModel):
        runs = campaign.linears
        self.n = len(runs)
        self.noise = noise
        cl, cr = [], []
        for r in runs:
            if r.counts is not None:
                cl.append(r.counts.left)
                cr.append(r.counts.right)
            else:
                cl.append(r.mean_counts)
                cr.append(r.mean_counts)
        self.el, self.er = np.array(cl, dtype=float), np.array(cr, dtype=float)
        self.c = np.array([r.nominal.counts_per_rev for r in runs], dtype=float)
        self.d = np.array([r.strip_mm for r in runs], dtype=float) * noise.path_factor

    def residuals(self, p: FloatArray) -> FloatArray:
        k = np.pi / self.c
        return (k * (p[:, 0, None] * self.el + p[:, 1, None] * self.er) - self.d)[..., None]

    def covariance(self, p: FloatArray) -> FloatArray:
        nz = self.noise
        kl, kr = 2 * np.pi * p[0] / self.c, 2 * np.pi * p[1] / self.c
        q = 2 * nz.quantisation_var
        slip = nz.line_slip_var_per_mm * (np.abs(kl * self.el) + np.abs(kr * self.er))
        v = 2 * nz.tick_sd_mm**2 + 0.25 * (q * (kl**2 + kr**2) + slip)
        return v[:, None, None]


class JointProblem:
    """The whitened least-squares problem of one campaign (also used for the bound).

    ``weights_at(p)`` fixes the block covariances at p; ``residuals(p)`` then returns the
    stacked whitened residuals and ``jacobian(p)`` their central-difference Jacobian.
    """

    def __init__(self, campaign: RobotRuns, noise: NoiseModel | None = None):
        self.noise = noise or NoiseModel()
        self.blocks = [
            b
            for b in (
                _Circuits(campaign, self.noise),
                _Linears(campaign, self.noise),
                UmbmarkBlock(campaign, self.noise),
                LineTargetBlock(campaign, self.noise),
            )
            if b.n
        ]
        if not self.blocks:
            raise ValueError("joint estimator: the campaign has no runs")
        self._w: list[FloatArray] = []
        #: per-block variance factors (``scale="groups"``), 1 = the stated model
        self.block_scale = np.ones(len(self.blocks))

    def weights_at(self, p: ArrayLike) -> None:
        pp = np.asarray(p, dtype=float)
        self._w = [
            np.linalg.inv(np.linalg.cholesky(b.covariance(pp))) / math.sqrt(f)
            for b, f in zip(self.blocks, self.block_scale, strict=True)
        ]

    def block_chi2(self, p: ArrayLike) -> list[tuple[float, int]]:
        """(χ², number of residuals) of each block at p with the current weights."""
        r = self.residuals(p)
        out, k = [], 0
        for w in self._w:
            n = w.shape[0] * w.shape[1]
            out.append((float(r[k : k + n] @ r[k : k + n]), n))
            k += n
        return out

    def batch(self, ps: ArrayLike) -> FloatArray:
        """Whitened residuals (m, N) for parameter rows ``ps`` (m, 3)."""
        pp = np.asarray(ps, dtype=float).reshape(-1, 3)
        out = [
            np.einsum("nij,mnj->mni", w, b.residuals(pp)).reshape(len(pp), -1)
            for w, b in zip(self._w, self.blocks, strict=True)
        ]
        return np.concatenate(out, axis=-1)

    def residuals(self, p: ArrayLike) -> FloatArray:
        return self.batch(p)[0]

    def jacobian(self, p: ArrayLike, h: float = 1e-5) -> FloatArray:
        """(N, 3) Jacobian of :meth:`residuals` by central differences (relative steps h),
        the six perturbed points in one :meth:`batch` call."""
        return central_jacobian(self.batch, p, relative_steps(p, h), batched=True)

    def fisher(self, p: ArrayLike) -> FloatArray:
        """Jᵀ J of the whitened residuals with the weights at p (the information matrix)."""
        self.weights_at(p)
        j = self.jacobian(p)
        return j.T @ j


def _initial(campaign: RobotRuns, noise: NoiseModel) -> FloatArray:
    if campaign.circuits:
        return np.array(
            seed_estimate(campaign.circuits, path_factor=noise.path_factor).estimate.values
        )
    for r in (*campaign.umbmarks, *campaign.linears):
        return np.array(r.nominal.dimensions())
    return np.array(default_nominal().dimensions())


def joint_estimate(
    campaign: RobotRuns,
    *,
    noise: NoiseModel | None = None,
    initial: ArrayLike | None = None,
    scale: Scale = "groups",
    iterations: int = 2,
    block_scale: Mapping[str, float] | None = None,
) -> DimensionEstimate:
    """Weighted nonlinear least squares over (R_l, R_r, L) from a whole campaign.

    Parameters
    ----------
    campaign
        The robot's circuit, linear and UMBmark runs (any subset; the mean radius needs
        circuits or linear runs: UMBmark alone sees only R_r/R_l and L/R̄).
    noise
        The stated noise model (defaults:
        :class:`~odocal.coordinator.estimation.records.NoiseModel`).
    initial
        Starting point; default the seed's estimate (or the nominal parameters).
    scale
        ``auto`` (scale the covariance by max(1, χ²/ν)), ``model``, ``chi2``, or ``groups``
        (first re-weight each data type — circuit, linear, UMBmark — by max(1, its χ²/n),
        re-solve, then ``auto``: for data whose noise is not known to follow the model, e.g.
        the simulator or real robots).
    iterations
        Solves, each with the block covariances re-evaluated at the previous solution.
    block_scale
        Variance factors per data type (``circuit``, ``linear``, ``umbmark``,
        ``line_target``) the stated covariances are multiplied by before anything else, e.g.
        the fleet's pooled ones (:mod:`odocal.coordinator.estimation.fleet_noise`); with
        ``scale="model"`` the covariance is then that model's, not re-scaled by this robot's
        own χ².

    Returns
    -------
    DimensionEstimate
        Estimator ``joint``; ``info`` carries ``chi2``, ``dof``, ``reduced_chi2``,
        ``fit_p_value`` (χ² upper tail: small means the noise model does not fit),
        ``cov_scale``, ``nfev``, per data type ``chi2_<type>``, ``n_<type>``,
        ``scale_<type>`` and the stated model's fit before re-weighting ``chi2_stated_<type>``,
        ``dof_<type>``, ``p_<type>`` (and over all data ``chi2_stated``, ``p_stated``; see
        :func:`_block_info`).
    """
    noise = noise or NoiseModel()
    prob = JointProblem(campaign, noise)
    if block_scale:
        prob.block_scale = np.array([float(block_scale.get(b.name, 1.0)) for b in prob.blocks])
    p = np.asarray(initial, dtype=float) if initial is not None else _initial(campaign, noise)
    p, nfev = _iterated_gls(prob, p, regroup=scale == "groups", iterations=iterations)
    cov, dof, info = _uncertainty(prob, p, "auto" if scale == "groups" else scale)
    runs = (*campaign.circuits, *campaign.linears, *campaign.umbmarks)
    return make_estimate(
        "joint",
        p,
        cov,
        len(runs),
        dof=dof,
        info={**info, "nfev": float(nfev), **_block_info(prob, p)},
        run_ids=tuple(x.run_id for x in runs),
    )


def _uncertainty(
    prob: JointProblem, p: FloatArray, mode: str
) -> tuple[FloatArray, float, dict[str, float]]:
    """Covariance :math:`(J_w^T J_w)^{-1}` at the optimum times the factor of ``mode``, the
    intervals' degrees of freedom (ν when scaled, else inf), and the fit's χ² statistics."""
    prob.weights_at(p)
    r = prob.residuals(p)
    j = prob.jacobian(p)
    chi2, dof = float(r @ r), r.size - 3
    red = chi2 / dof if dof > 0 else math.nan
    factor = _covariance_factor(mode, red, dof)
    info = {
        "chi2": chi2,
        "dof": float(dof),
        "reduced_chi2": red,
        "fit_p_value": float(stats.chi2.sf(chi2, dof)) if dof > 0 else math.nan,
        "cov_scale": factor,
    }
    dof_ci = float(dof) if factor != 1.0 else math.inf
    return np.linalg.inv(j.T @ j) * factor, dof_ci, info


def _iterated_gls(
    prob: JointProblem, p: FloatArray, *, regroup: bool, iterations: int
) -> tuple[FloatArray, int]:
    """Solve, re-evaluate the block covariances at the solution, solve again (``iterations``
    solves); with ``regroup`` one more solve, each before the last followed by multiplying
    every block's variance factor by max(1, χ²_g / (n_g (1 − 3/N))), the block's reduced χ²
    with its share of the 3 fitted parameters. Returns the solution and the function
    evaluations spent."""
    nfev = 0
    n_solves = max(1, iterations) + (1 if regroup and len(prob.blocks) > 1 else 0)
    for k in range(n_solves):
        prob.weights_at(p)
        sol = optimize.least_squares(
            prob.residuals,
            p,
            jac=prob.jacobian,
            x_scale=np.array([0.01, 0.01, 0.1]),
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
            method="lm",
        )
        p, nfev = sol.x, nfev + sol.nfev
        if regroup and k < n_solves - 1:
            prob.weights_at(p)
            n_all = sum(n for _, n in prob.block_chi2(p))
            prob.block_scale = prob.block_scale * np.array(
                [max(1.0, c / (n * (1 - 3 / n_all))) for c, n in prob.block_chi2(p)]
            )
    return p, nfev


def _covariance_factor(mode: str, reduced_chi2: float, dof: int) -> float:
    """The covariance's scale: 1 (``model``), χ²/ν (``chi2``) or max(1, χ²/ν) (``auto``);
    1 without degrees of freedom."""
    if dof <= 0:
        return 1.0
    return {"model": 1.0, "chi2": reduced_chi2, "auto": max(1.0, reduced_chi2)}[mode]


def _block_info(prob: JointProblem, p: FloatArray) -> dict[str, float]:
    r"""Per data type g at p: ``chi2_<g>``, ``n_<g>``, ``scale_<g>`` (after re-weighting), and
    the fit of the *stated* noise model before any re-weighting, ``chi2_stated_<g>``
    :math:`= f_g\chi^2_g` (the re-weighted block's variance is :math:`f_g` times the stated
    one), ``dof_<g>`` :math:`= n_g(1 - 3/N)` (the block's share of the 3 fitted parameters;
    exactly :math:`n - 3` for a single block) and ``p_<g>``, the upper tail of
    :math:`\chi^2_{\nu_g}`: small means that data type is noisier than the model states. The
    whole fit under the stated model: ``chi2_stated``, ``p_stated`` (ν = N − 3)."""
    chi2 = prob.block_chi2(p)
    names = [b.name for b in prob.blocks]
    n_all = sum(n for _, n in chi2)
    out: dict[str, float] = {}
    stated_total = 0.0
    for name, (c, n), f in zip(names, chi2, prob.block_scale, strict=True):
        stated = float(c * f)
        dof = n * (1 - 3 / n_all)
        stated_total += stated
        out |= {
            f"chi2_{name}": c,
            f"n_{name}": float(n),
            f"scale_{name}": float(f),
            f"chi2_stated_{name}": stated,
            f"dof_{name}": dof,
            f"p_{name}": float(stats.chi2.sf(stated, dof)) if dof > 0 else math.nan,
        }
    dof_all = n_all - 3
    out["chi2_stated"] = stated_total
    out["p_stated"] = float(stats.chi2.sf(stated_total, dof_all)) if dof_all > 0 else math.nan
    return out
