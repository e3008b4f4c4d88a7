r"""UMBmark: the firmware's square as a forward model, and the end-point statistics.

Forward model (exact)
---------------------
The firmware drives a square of side S by its *nominal* odometry :math:`(R^n_l, R^n_r, L^n)`:
a side is driven with heading hold, so the wheels' count ratio is constant and nominal
odometry reads S with no heading change,
:math:`\Delta e_i = S\,C / (2\pi R^n_i)`; an on-the-spot turn ends when nominal odometry reads
±π/2 with no translation, :math:`\Delta e_r = \pm L^n C / (4 R^n_r)`,
:math:`\Delta e_l = \mp L^n C / (4 R^n_l)`. Four sides and four turns per lap (the last turn
optional), ``laps`` laps. The true motion integrates those counts with the TRUE dimensions by
the exact arc update of :mod:`odocal.schemas.kinematics` (exact, because each segment keeps a
constant count ratio). Noise enters as extra wheel travel (slip) per segment and an extra
heading (scrub) after each turn; the end-pose covariance is that noise propagated through the
linearised model plus the measurement noise
(:class:`~odocal.coordinator.estimation.records.NoiseModel`).

End-point statistics
--------------------
:func:`summarize` gives Borenstein & Feng's centres of gravity of the end points per direction
and their measure of systematic error, :math:`E_{max,syst} = \max(r_{cw}, r_{ccw})` with r the
centroids' distances from the origin. Their correction is
:mod:`odocal.coordinator.estimation.borenstein`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.coordinator.estimation.numerics import central_jacobian
from odocal.coordinator.estimation.records import (
    Direction,
    NoiseModel,
    UmbmarkRun,
    direction_sign,
)
from odocal.schemas import kinematics

FloatArray = NDArray[np.float64]


def start_heading(direction: Direction) -> float:
    """Start heading of a UMBmark run in the square's frame (tracks: ccw +x, cw +y)."""
    return 0.0 if direction_sign(direction) > 0 else math.pi / 2


# ------------------------------------------------------------------------------ forward model


def firmware_counts(run: UmbmarkRun) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Encoder counts of every segment the firmware drives: ``(left, right, is_turn)``."""
    n, sgn = run.nominal, direction_sign(run.direction)
    c = n.counts_per_rev
    side = (
        run.side_mm * c / (2 * math.pi * n.wheel_radius_left_mm),
        run.side_mm * c / (2 * math.pi * n.wheel_radius_right_mm),
    )
    turn = (
        -sgn * n.half_wheelbase_mm * c / (4 * n.wheel_radius_left_mm),
        sgn * n.half_wheelbase_mm * c / (4 * n.wheel_radius_right_mm),
    )
    segs: list[tuple[float, float, bool]] = []
    for lap in range(run.laps):
        for corner in range(4):
            segs.append((*side, False))
            if run.final_turn or lap < run.laps - 1 or corner < 3:
                segs.append((*turn, True))
    a = np.array(segs, dtype=float)
    return a[:, 0], a[:, 1], a[:, 2].astype(bool)


def n_turns(run: UmbmarkRun) -> int:
    """Turns the firmware makes (4 per lap, minus one without the final turn)."""
    return 4 * run.laps - (0 if run.final_turn else 1)


def path_end_pose(
    dims: ArrayLike,
    counts_left: ArrayLike,
    counts_right: ArrayLike,
    counts_per_rev: float,
    start_heading_rad: float,
    noise_inputs: ArrayLike | None = None,
    steps: int = 1,
) -> FloatArray:
    """True end pose ``(..., 3)`` (from the origin at ``start_heading_rad``) of segments driven
    with the given encoder counts at constant ratio each, for true ``dims`` ``(..., 3)``.

    ``noise_inputs`` ``(..., n_segments, 3)``: extra left/right wheel travel (mm) and extra
    heading (rad, a rotation on the spot after the segment). ``steps``: arc steps per segment
    (1 is exact; more only checks that).
    """
    d = np.asarray(dims, dtype=float)
    el, er = np.asarray(counts_left, dtype=float), np.asarray(counts_right, dtype=float)
    rl, rr, L = d[..., 0, None], d[..., 1, None], d[..., 2, None]
    dl = 2 * np.pi * rl * el / counts_per_rev  # (..., n)
    dr = 2 * np.pi * rr * er / counts_per_rev
    dl, dr = np.broadcast_arrays(dl, dr)
    eps = np.zeros(dl.shape)
    if noise_inputs is not None:
        z = np.asarray(noise_inputs, dtype=float)
        dl, dr, eps = dl + z[..., 0], dr + z[..., 1], eps + z[..., 2]
        dl, dr, eps = np.broadcast_arrays(dl, dr, eps)
    n = dl.shape[-1]
    # each segment: `steps` equal sub-steps, then a pure rotation by eps (d_l = -L eps, d_r = L eps)
    Lb = np.broadcast_to(L, dl.shape)
    sub_l = np.repeat(dl / steps, steps, axis=-1).reshape(*dl.shape[:-1], n, steps)
    sub_r = np.repeat(dr / steps, steps, axis=-1).reshape(*dr.shape[:-1], n, steps)
    all_l = np.concatenate([sub_l, (-Lb * eps)[..., None]], axis=-1).reshape(*dl.shape[:-1], -1)
    all_r = np.concatenate([sub_r, (Lb * eps)[..., None]], axis=-1).reshape(*dr.shape[:-1], -1)
    start = np.zeros(dl.shape[:-1] + (3,))
    start[..., 2] = start_heading_rad
    return kinematics.integrate_arcs(start, all_l, all_r, d[..., 2])[..., -1, :]


def end_pose_error(
    dims: ArrayLike, run: UmbmarkRun, noise_inputs: ArrayLike | None = None, steps: int = 1
) -> FloatArray:
    """True end pose minus the firmware's internal end pose, ``(x_mm, y_mm, theta_rad)``.

    Parameters
    ----------
    dims
        True (R_l, R_r, L), shape ``(..., 3)``.
    run
        The run's design (direction, laps, side, final turn, nominal parameters).
    noise_inputs
        Optional ``(..., n_segments, 3)``: extra left/right wheel travel (mm) and extra heading
        (rad, applied after the segment) per segment.
    steps
        Arc steps per segment (1 is exact; more only checks that).
    """
    el, er, _ = firmware_counts(run)
    th0 = start_heading(run.direction)
    c = run.nominal.counts_per_rev
    end = path_end_pose(dims, el, er, c, th0, noise_inputs, steps)
    th_nom = th0 + direction_sign(run.direction) * (np.pi / 2) * n_turns(run)
    return np.stack(
        [end[..., 0], end[..., 1], kinematics.wrap_angle(end[..., 2] - th_nom)], axis=-1
    )


def noise_variances(dims: ArrayLike, run: UmbmarkRun, noise: NoiseModel) -> FloatArray:
    """Variances ``(n_segments, 3)`` of the noise inputs of :func:`end_pose_error`."""
    d = np.asarray(dims, dtype=float)
    el, er, turn = firmware_counts(run)
    c = run.nominal.counts_per_rev
    tl, tr = np.abs(2 * np.pi * d[0] * el / c), np.abs(2 * np.pi * d[1] * er / c)
    q = np.where(turn, noise.spot_turn_slip_var_per_mm, noise.slip_var_per_mm)
    eps = np.where(turn, noise.spot_turn_heading_sd_rad**2, 0.0)
    return np.stack([q * tl, q * tr, eps], axis=-1)


def end_pose_covariance(dims: ArrayLike, run: UmbmarkRun, noise: NoiseModel) -> FloatArray:
    r"""Covariance (3 × 3; mm, mm, rad) of a measured end-pose error under ``noise``.

    The per-segment noise inputs z (:func:`noise_variances`, independent, variances
    :math:`V = \operatorname{diag}(v)`) enter through the linearised forward model,
    :math:`G = \partial e / \partial z` at z = 0 (central differences, steps 1 µm of wheel
    travel and 10 µrad of heading), so :math:`\Sigma = G V G^T` plus the ruler and angle-gauge
    variances of the measurement.
    """
    d = np.asarray(dims, dtype=float)
    var = noise_variances(d, run, noise)
    n = var.shape[0]

    def error(z: FloatArray) -> FloatArray:
        return end_pose_error(d, run, z.reshape(-1, n, 3))

    steps = np.tile([1e-3, 1e-3, 1e-5], n)
    jac = central_jacobian(error, np.zeros(3 * n), steps, batched=True)  # (3, 3n)
    cov = (jac * var.reshape(-1)) @ jac.T
    return cov + np.diag([noise.ruler_sd_mm**2, noise.ruler_sd_mm**2, noise.angle_gauge_sd_rad**2])


# ------------------------------------------------------------------------------- statistics


class UmbmarkSummary(msgspec.Struct, frozen=True, kw_only=True):
    """Centres of gravity of the end points (track frame), per direction.

    ``r_cw``/``r_ccw`` are the centroids' distances from the origin and
    ``e_max_syst_mm = max(r_cw, r_ccw)`` (Borenstein's measure of systematic error).
    """

    n_cw: int
    n_ccw: int
    centroid_cw: tuple[float, float]
    centroid_ccw: tuple[float, float]
    theta_mean_cw_deg: float
    theta_mean_ccw_deg: float
    r_cw: float
    r_ccw: float
    e_max_syst_mm: float


def end_points_by_direction(runs: Sequence[UmbmarkRun]) -> dict[str, FloatArray]:
    """Measured end-pose errors (track frame) per direction: ``{"cw": (n, 3), "ccw": (n, 3)}``."""
    out: dict[str, FloatArray] = {}
    for dirn in ("cw", "ccw"):
        pts = [r.error for r in runs if r.direction == dirn]
        out[dirn] = np.array(pts, dtype=float).reshape(-1, 3)
    return out


def measurement_covariance(run: UmbmarkRun, noise: NoiseModel) -> FloatArray:
    """The covariance (3 × 3; mm, rad; track frame) of a run's measured end pose: its own
    (a line-target run's) or the ruler and angle gauge of ``noise``."""
    if run.error_covariance is not None:
        return run.error_covariance
    return np.diag([noise.ruler_sd_mm**2, noise.ruler_sd_mm**2, noise.angle_gauge_sd_rad**2])


def centroid_weights(runs: Sequence[UmbmarkRun], noise: NoiseModel | None = None) -> FloatArray:
    r"""Weights ``(n, 3, 3)`` of the generalised least-squares mean of the end points of runs
    of one direction, :math:`ar e = \sum_i A_i e_i`: :math:`A_i = (\sum_j V_j^{-1})^{-1}
    V_i^{-1}` with :math:`V_i = P + C_i`, P the process noise of the run's design at its
    nominal dimensions (:func:`end_pose_covariance` without the measurement) and
    :math:`C_i` its measurement's (:func:`measurement_covariance`). Equal weights
    :math:`I/n` when no run states its own covariance (every :math:`V_i` alike)."""
    n = len(runs)
    if all(r.covariance is None for r in runs):
        return np.broadcast_to(np.eye(3) / max(n, 1), (n, 3, 3)).copy()
    noise = noise or NoiseModel()
    process = msgspec.structs.replace(noise, ruler_sd_mm=0.0, angle_gauge_sd_rad=0.0)
    cache: dict[tuple, FloatArray] = {}
    info = []
    for r in runs:
        key = (r.direction, r.nominal.dimensions(), r.laps, r.side_mm, r.final_turn)
        if key not in cache:
            cache[key] = end_pose_covariance(r.nominal.dimensions(), r, process)
        info.append(np.linalg.inv(cache[key] + measurement_covariance(r, noise)))
    total = np.linalg.inv(np.sum(info, axis=0))
    return np.array([total @ w for w in info])


def summarize(runs: Sequence[UmbmarkRun]) -> UmbmarkSummary:
    """Centroids, r_cw, r_ccw and E_max,syst of UMBmark runs (nan for a missing direction)."""
    g = end_points_by_direction(runs)
    m = {k: (v.mean(axis=0) if len(v) else np.full(3, np.nan)) for k, v in g.items()}
    r = {k: float(math.hypot(v[0], v[1])) for k, v in m.items()}
    return UmbmarkSummary(
        n_cw=len(g["cw"]),
        n_ccw=len(g["ccw"]),
        centroid_cw=(float(m["cw"][0]), float(m["cw"][1])),
        centroid_ccw=(float(m["ccw"][0]), float(m["ccw"][1])),
        theta_mean_cw_deg=math.degrees(m["cw"][2]),
        theta_mean_ccw_deg=math.degrees(m["ccw"][2]),
        r_cw=r["cw"],
        r_ccw=r["ccw"],
        e_max_syst_mm=float(np.nanmax([r["cw"], r["ccw"]])),
    )
