r"""What a line sensor sees of a printed track: the ink coverage of a disc footprint.

A track's ink is its :class:`~odocal.schemas.tracks.Pieces` (straight stripes and annulus
sectors in the track frame). A sensor sees a disc of radius r. For a straight ink edge at signed
distance δ from the disc's centre (δ > 0: centre on the ink side) the covered fraction is the
circular-segment area

.. math::

    F(u) = \tfrac12 + \frac{u\sqrt{1-u^2} + \arcsin u}{\pi}, \qquad u = \mathrm{clip}(\delta/r,
    -1, 1),

and a stripe of half-width h at lateral offset t is the difference of two edges,
:math:`B(t; h) = F((h-t)/r) + F((h+t)/r) - 1` (exact for an infinite stripe). A finite piece is
the separable product :math:`B(t; h)\,B(s; \ell/2)` of its across (t) and along (s) coordinates:
exact away from the piece's ends, exact at a corner point, within about 1.5 % of the disc near a
corner. Arcs use the radial coordinate ``t = ρ − R`` and the along coordinate ``s = ρ φ``
(edge curvature neglected: an error of order r/R). Pieces of one layer are disjoint and are
summed (clipped to 1); the line layer ``a`` and the tick layer ``b`` overlap and combine as
``a + b − ab``, which under the separable model is exactly the area of the union where a tick
crosses a line at right angles.

:func:`coverage` evaluates every piece against every point in one broadcast (cost ∝ points ×
pieces); the sensors read a precomputed raster of it (:mod:`odocal.simswarm.sensors`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas.tracks import Pieces, Track

FloatArray = NDArray[np.float64]


def _segment_fraction(u: FloatArray) -> FloatArray:
    u = np.clip(u, -1.0, 1.0)
    return 0.5 + (u * np.sqrt(1.0 - u * u) + np.arcsin(u)) / np.pi


def disc_edge_fraction(delta_mm: ArrayLike, radius_mm: ArrayLike) -> FloatArray:
    """Fraction of a disc of radius r on the ink side of a straight edge at signed distance δ."""
    return _segment_fraction(np.asarray(delta_mm, float) / np.asarray(radius_mm, float))


def disc_band_fraction(
    t_mm: ArrayLike, half_width_mm: ArrayLike, radius_mm: ArrayLike
) -> FloatArray:
    """Fraction of a disc centred at lateral offset t covered by an infinite stripe |t| <= h."""
    t = np.asarray(t_mm, float)
    h = np.asarray(half_width_mm, float)
    r = np.asarray(radius_mm, float)
    return _segment_fraction((h - t) / r) + _segment_fraction((h + t) / r) - 1.0


def coverage(pieces: Pieces, points: ArrayLike, radius_mm: float) -> FloatArray:
    """Covered fraction (0..1) of discs of radius ``radius_mm`` centred at ``points``.

    ``points`` has shape (..., 2) in the track frame; the result has shape (...).
    """
    p = np.asarray(points, float)
    r = float(radius_mm)
    d = p[..., None, :] - pieces.centre  # (..., K, 2)
    along = pieces.along
    s = d[..., 0] * along[:, 0] + d[..., 1] * along[:, 1]
    t = d[..., 1] * along[:, 0] - d[..., 0] * along[:, 1]
    f = disc_band_fraction(t, pieces.half_width, r) * disc_band_fraction(s, pieces.half_length, r)
    da = p[..., None, :] - pieces.arc_centre  # (..., M, 2)
    rho = np.hypot(da[..., 0], da[..., 1])
    phi = np.remainder(np.arctan2(da[..., 1], da[..., 0]) - pieces.arc_mid + np.pi, 2 * np.pi)
    phi -= np.pi
    fa = disc_band_fraction(rho - pieces.arc_radius, pieces.arc_half_width, r)
    fa = fa * disc_band_fraction(rho * phi, rho * pieces.arc_half_sweep, r)
    ink = np.zeros(p.shape[:-1] + (2,))
    for lay in (0, 1):
        ink[..., lay] = f[..., pieces.layer == lay].sum(-1) + fa[..., pieces.arc_layer == lay].sum(
            -1
        )
    a, b = np.clip(ink[..., 0], 0, 1), np.clip(ink[..., 1], 0, 1)
    return a + b - a * b


def track_coverage(track: Track, points: ArrayLike, radius_mm: float) -> FloatArray:
    """:func:`coverage` of a track's printed pieces."""
    return coverage(track.pieces(), points, radius_mm)


def piece_bounds(pieces: Pieces, pad_mm: float) -> FloatArray:
    """Axis-aligned boxes (P, 4) ``xmin, ymin, xmax, ymax`` of every piece (straights then
    arcs), grown by ``pad_mm``; coverage is 0 outside them."""
    out = []
    for c, u, hl, hw in zip(
        pieces.centre, pieces.along, pieces.half_length, pieces.half_width, strict=True
    ):
        ext = np.abs(u) * hl + np.abs(u[::-1]) * hw
        out.append([*(c - ext - pad_mm), *(c + ext + pad_mm)])
    for c, r, m, hs, hw in pieces.arcs():
        ang = np.linspace(m - hs, m + hs, 181)
        rad = np.array([r - hw, r + hw])[:, None]
        xy = c + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1).reshape(-1, 2)
        out.append([*(xy.min(0) - pad_mm), *(xy.max(0) + pad_mm)])
    return np.array(out, float).reshape(-1, 4)


def subset(pieces: Pieces, straight: NDArray[np.bool_], arc: NDArray[np.bool_]) -> Pieces:
    """The pieces selected by the masks ``straight`` (K,) and ``arc`` (M,)."""
    return replace(
        pieces,
        centre=pieces.centre[straight],
        along=pieces.along[straight],
        half_length=pieces.half_length[straight],
        half_width=pieces.half_width[straight],
        layer=pieces.layer[straight],
        arc_centre=pieces.arc_centre[arc],
        arc_radius=pieces.arc_radius[arc],
        arc_mid=pieces.arc_mid[arc],
        arc_half_sweep=pieces.arc_half_sweep[arc],
        arc_half_width=pieces.arc_half_width[arc],
        arc_layer=pieces.arc_layer[arc],
    )
