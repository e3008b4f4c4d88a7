r"""The 3pi+ line sensors: geometry, reading model and the coverage raster they read.

Geometry (robot frame: x forward from the axle midpoint, y to the robot's left)
-------------------------------------------------------------------------------
Five downward RC reflectance sensors DN1 (leftmost) .. DN5. Pololu publishes no drawing; the
defaults are **estimates** for the 97 mm board, to be replaced by measurement:

======  ============  ===========  ==========================================================
sensor  forward (mm)  lateral (mm)  basis
======  ============  ===========  ==========================================================
DN1     26            +33          Pololu forum: outer sensors ≈ 26 mm ahead of the axle,
                                   "as wide as possible" inside the 97 mm skirt
DN2     40            +11          inner three "as far forward as possible"; spacing chosen
DN3     40            0            so a 19 mm (3/4") line is never lost between them
DN4     40            −11
DN5     26            −33
======  ============  ===========  ==========================================================

Each sensor sees a disc of ``footprint_radius_mm`` (default 4 mm, estimate). The inner three
follow the line; the outer two see the ticks (120 mm long by default).

Reading model (calibrated units, like Pololu ``readCalibrated``)
----------------------------------------------------------------
.. math::

    v_{ij} = \mathrm{round}\,\mathrm{clip}(a_{ij} + g_{ij}\,c_{ij} + \sigma\,\varepsilon_{ij},
    0, 1000),

with :math:`c_{ij}` the ink coverage of sensor j of robot i
(:func:`odocal.simswarm.ink.coverage`), a per-run ambient offset
:math:`a_{ij} = \bar a + \sigma_{run} z_i + \sigma_{sensor} z_{ij}`, a per-run gain
:math:`g_{ij} = g(1 + \sigma_g z'_{ij})` (:meth:`LineSensors.draw_lighting`) and per-sample
noise :math:`\varepsilon \sim N(0, 1)`. Every draw comes from the Generator passed in, a fixed
number of draws per call (:meth:`LineSensors.read`), or from each robot's own block of draws
for the robots that are reading (:meth:`LineSensors.read_from`, what the fleet uses).

What the firmware makes of the readings (tick edges, line position) is
:mod:`odocal.simswarm.detection`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Annotated, NamedTuple

import msgspec
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas.tracks import Track
from odocal.simswarm import ink as INK
from odocal.simswarm.streams import DrawBlocks

FloatArray = NDArray[np.float64]
N_SENSORS = 5
OUTER = (0, 4)  # DN1, DN5: the tick sensors (Event tick arg bit 1 = DN1, bit 2 = DN5)
INNER = (1, 2, 3)  # DN2..DN4: the line sensors

Five = tuple[float, float, float, float, float]
Radius = Annotated[float, msgspec.Meta(gt=0.5, le=15.0)]


class SensorGeometry(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Sensor positions (robot frame, mm) and footprint radii, DN1..DN5 (estimates)."""

    forward_mm: Five = (26.0, 40.0, 40.0, 40.0, 26.0)
    lateral_mm: Five = (33.0, 11.0, 0.0, -11.0, -33.0)
    footprint_radius_mm: tuple[Radius, Radius, Radius, Radius, Radius] = (4.0,) * 5

    def offsets(self) -> FloatArray:
        """(5, 2) sensor positions in the robot frame."""
        return np.array([self.forward_mm, self.lateral_mm], float).T


class SensorResponse(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Reading model parameters (calibrated units 0..1000; see the module docstring)."""

    gain: Annotated[float, msgspec.Meta(gt=0.0, le=2000.0)] = 940.0
    gain_sd_run: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)] = 0.03
    ambient_mean: Annotated[float, msgspec.Meta(ge=-500.0, le=500.0)] = 30.0
    ambient_sd_run: Annotated[float, msgspec.Meta(ge=0.0, le=300.0)] = 40.0
    ambient_sd_sensor: Annotated[float, msgspec.Meta(ge=0.0, le=300.0)] = 10.0
    noise_sd: Annotated[float, msgspec.Meta(ge=0.0, le=300.0)] = 12.0


class Lighting(NamedTuple):
    """Per-run conditions, arrays of shape (n_robots, 5): ambient ``offset`` and ``gain``."""

    offset: FloatArray
    gain: FloatArray


def sensor_points(poses: ArrayLike, geometry: SensorGeometry | FloatArray) -> FloatArray:
    """Sensor centres (n, 5, 2) for axle poses (n, 3); both in the same (track) frame."""
    q = np.asarray(poses, float)
    off = geometry.offsets() if isinstance(geometry, SensorGeometry) else geometry
    c, s = np.cos(q[..., 2, None]), np.sin(q[..., 2, None])
    x = q[..., 0, None] + c * off[:, 0] - s * off[:, 1]
    y = q[..., 1, None] + s * off[:, 0] + c * off[:, 1]
    return np.stack([x, y], -1)


# --------------------------------------------------------------------------- coverage raster


TILE = 32  # cells per raster tile side (a power of two: indices split by shift and mask)
_TN = TILE + 1  # nodes per tile side: neighbouring tiles share their edge nodes
_TSIZE = _TN * _TN
_SHIFT = TILE.bit_length() - 1


class Raster(NamedTuple):
    """A track's coverage for one footprint radius on a tiled grid (:func:`coverage_raster`)."""

    x0: float  # position of node (0, 0), mm
    y0: float
    ntx: int  # tiles along x and y
    nty: int
    slots: NDArray[np.intp]  # (nty, ntx) index into ``tiles``; 0 = the all-zero tile
    tiles: NDArray[np.float32]  # (k, TILE + 1, TILE + 1) node values


@functools.lru_cache(maxsize=32)
def coverage_raster(track: Track, radius_mm: float, resolution_mm: float = 0.5) -> Raster:
    """:func:`odocal.simswarm.ink.coverage` on nodes ``resolution_mm`` apart, stored sparsely.

    The grid is cut into tiles of ``TILE`` × ``TILE`` cells; only tiles that a piece's bounding
    box (grown by the footprint radius) reaches are evaluated and stored, each against just
    those pieces, so memory and build time scale with the ink, not with the track's extent.
    The border is at least two nodes of zeros, so points outside read exactly 0.
    """
    ink, h, r = track.pieces(), float(resolution_mm), float(radius_mm)
    bounds = INK.piece_bounds(ink, r + h)
    lo = bounds[:, :2].min(0) - 2 * h
    span = bounds[:, 2:].max(0) + 2 * h - lo
    ntx, nty = (np.ceil(span / (h * TILE)).astype(int)).tolist()
    w = h * TILE  # tile width, mm
    first = np.floor((bounds[:, :2] - lo) / w).astype(int)
    last = np.minimum(np.floor((bounds[:, 2:] - lo) / w).astype(int), [ntx - 1, nty - 1])
    hit = np.zeros((nty, ntx), bool)
    for (i0, j0), (i1, j1) in zip(first, last, strict=True):
        hit[j0 : j1 + 1, i0 : i1 + 1] = True
    ty, tx = np.nonzero(hit)
    tx0, ty0 = lo[0] + tx * w, lo[1] + ty * w  # (k,) tile origins
    near = (  # (k, pieces): which pieces reach which tile
        (bounds[:, 0] <= tx0[:, None] + w)
        & (bounds[:, 2] >= tx0[:, None])
        & (bounds[:, 1] <= ty0[:, None] + w)
        & (bounds[:, 3] >= ty0[:, None])
    )
    slots = np.zeros((nty, ntx), np.intp)
    slots[ty, tx] = np.arange(1, len(ty) + 1)
    tiles = np.zeros((len(ty) + 1, _TN, _TN), np.float32)
    node = h * np.arange(_TN)
    n_straight = len(ink.centre)
    masks, group = np.unique(near, axis=0, return_inverse=True)
    for g, mask in enumerate(masks):  # tiles reached by the same pieces: one evaluation
        k = np.nonzero(group.ravel() == g)[0]
        sub = INK.subset(ink, mask[:n_straight], mask[n_straight:])
        gx = tx0[k, None, None] + node[None, None, :]
        gy = ty0[k, None, None] + node[None, :, None]
        grid = np.stack(np.broadcast_arrays(gx, gy), -1)
        tiles[k + 1] = INK.coverage(sub, grid, r)
    return Raster(float(lo[0]), float(lo[1]), ntx, nty, slots, tiles)


class LineSensors:
    """The sensor model of a fleet: geometry, response and precomputed coverage rasters.

    Parameters
    ----------
    tracks
        The tracks robots may stand on; a robot's ``track_index`` indexes this sequence, and
        ``-1`` means "no track" (blank floor, coverage 0).
    geometry, response
        See :class:`SensorGeometry`, :class:`SensorResponse`.
    resolution_mm
        Raster node spacing; the lookup is a bilinear interpolation of the exact coverage
        (at 0.5 mm and r = 4 mm: max error 6e-3 at the rim of the edge transition, < 3e-3
        around the detection threshold; see ``tests/simswarm/test_sensors.py``).

    Notes
    -----
    The hot path (:meth:`coverage`, :meth:`read`) is one compiled loop over the 5n samples
    (:func:`_coverage_of_poses`): the pose transform, a tile-map gather and four value gathers
    from one float32 array holding every track's tiles. ``track_index`` is an int (all robots
    on one track) or an (n,) int array; the per-sample constants are cached per (n, value).
    """

    def __init__(
        self,
        tracks: Sequence[Track],
        geometry: SensorGeometry | None = None,
        response: SensorResponse | None = None,
        resolution_mm: float = 0.5,
    ) -> None:
        self.tracks = tuple(tracks)
        self.geometry = geometry or SensorGeometry()
        self.response = response or SensorResponse()
        self.resolution_mm = float(resolution_mm)
        self._off = self.geometry.offsets()
        inv_h = 1.0 / self.resolution_mm
        self._zoff = (self._off[:, 0] + 1j * self._off[:, 1]) * inv_h  # grid units
        self._inv_h = inv_h
        self._zoff_re, self._zoff_im = self._zoff.real.copy(), self._zoff.imag.copy()
        radii = sorted(set(self.geometry.footprint_radius_mm))
        blank = Raster(
            0.0, 0.0, 1, 1, np.zeros((1, 1), np.intp), np.zeros((1, _TN, _TN), np.float32)
        )
        rasters = [blank]  # entry 0: no track
        table = np.zeros((len(self.tracks) + 1, N_SENSORS), np.intp)
        for t, track in enumerate(self.tracks):
            for r in radii:
                rasters.append(coverage_raster(track, r, self.resolution_mm))
                cols = [j for j, rj in enumerate(self.geometry.footprint_radius_mm) if rj == r]
                table[t + 1, cols] = len(rasters) - 1
        self._table = table  # [track_index + 1, sensor] -> raster entry
        tile_base = np.cumsum([0] + [len(ra.tiles) for ra in rasters])[:-1]
        map_base = np.cumsum([0] + [ra.slots.size for ra in rasters])[:-1]
        self._slots = np.concatenate(
            [(ra.slots + tb).ravel() for ra, tb in zip(rasters, tile_base, strict=True)]
        )
        self._flat = np.concatenate([ra.tiles.ravel() for ra in rasters])
        self._entries = (
            np.array([ra.x0 * inv_h for ra in rasters]),
            np.array([ra.y0 * inv_h for ra in rasters]),
            np.array([ra.ntx * TILE - 1e-6 for ra in rasters]),
            np.array([ra.nty * TILE - 1e-6 for ra in rasters]),
            np.array([ra.ntx for ra in rasters], np.intp),
            map_base.astype(np.intp),
        )
        self._cache: dict[tuple, tuple] = {}
        self._ztile: dict[int, NDArray[np.complex128]] = {}

    @property
    def raster_nbytes(self) -> int:
        """Memory held by the coverage rasters of every track, bytes."""
        return self._flat.nbytes

    def points(self, poses: ArrayLike) -> FloatArray:
        """Sensor centres (n, 5, 2) for axle poses (n, 3) in the track frame."""
        return sensor_points(poses, self._off)

    def _consts(self, n: int, track_index: int | ArrayLike) -> tuple:
        """Per-sample raster constants: interleaved origin and upper bounds (2·5n,), tiles per
        row and tile-map offset (5n,); cached per (n, track index value(s))."""
        if np.ndim(track_index) == 0:
            key: tuple = (n, int(track_index))  # type: ignore[arg-type]
            got = self._cache.get(key)
            if got is not None:
                return got
            e = np.tile(self._table[key[1] + 1], n)
        else:
            ti = np.asarray(track_index, np.intp)
            key = (n, ti.tobytes())
            got = self._cache.get(key)
            if got is not None:
                return got
            e = self._table[ti + 1].ravel()
        x0, y0, gxmax, gymax, ntx, map_base = self._entries
        got = (
            np.stack([x0[e], y0[e]], -1).ravel(),
            np.stack([gxmax[e], gymax[e]], -1).ravel(),
            ntx[e],
            map_base[e],
        )
        if len(self._cache) > 64:
            self._cache.clear()
        self._cache[key] = got
        return got

    def coverage_at(self, points: ArrayLike, track_index: int | ArrayLike) -> FloatArray:
        """Ink coverage (n, 5) of the footprints at ``points`` (n, 5, 2), track frame."""
        p = np.asarray(points, float)
        g = np.ascontiguousarray(p.reshape(-1, 2)) * self._inv_h
        out = np.empty(p.shape[:-1])
        _coverage_at_points(g, *self._consts(p.shape[0], track_index), self._slots, self._flat,
                            out.reshape(-1))  # fmt: skip
        return out

    def coverage(self, poses: ArrayLike, track_index: int | ArrayLike) -> FloatArray:
        """Ink coverage (n, 5) for axle poses (n, 3) in the track frame."""
        q = np.asarray(poses, float)
        n = q.shape[0]
        out = np.empty((n, N_SENSORS))
        _coverage_of_poses(q, self._zoff_re, self._zoff_im, self._inv_h,
                           *self._consts(n, track_index), self._slots, self._flat, out)  # fmt: skip
        return out

    def draw_lighting(self, rng: np.random.Generator, n: int) -> Lighting:
        """Per-run ambient offsets and gains (n, 5) for ``n`` robots (draw when a run starts)."""
        p = self.response
        z = rng.standard_normal((n, 1 + 2 * N_SENSORS))
        offset = p.ambient_mean + p.ambient_sd_run * z[:, :1] + p.ambient_sd_sensor * z[:, 1:6]
        gain = p.gain * (1.0 + p.gain_sd_run * z[:, 6:])
        return Lighting(offset, gain)

    def read(
        self,
        poses: ArrayLike,
        track_index: int | ArrayLike,
        lighting: Lighting,
        rng: np.random.Generator,
    ) -> FloatArray:
        """Calibrated readings (n, 5), integer-valued floats in 0..1000 (see module docstring).

        Draws exactly ``n * 5`` standard normals from ``rng`` per call.
        """
        v = self.coverage(poses, track_index)
        noise = rng.standard_normal(v.shape)
        offset, gain = (a if a.shape == v.shape else np.broadcast_to(a, v.shape) for a in lighting)
        return _respond(v, gain, offset, noise, self.response.noise_sd)

    def read_from(
        self,
        poses: ArrayLike,
        track_index: int | ArrayLike,
        lighting: Lighting,
        noise: DrawBlocks,
        active: NDArray[np.integer],
    ) -> FloatArray:
        """:meth:`read` with each robot's noise from its own stream: robot ``i`` with
        ``active[i] != 0`` takes the next row of its block in ``noise`` (width 5), the others
        read without noise and draw nothing. Robots whose block ran out are refilled."""
        v = self.coverage(poses, track_index)
        offset, gain = (a if a.shape == v.shape else np.broadcast_to(a, v.shape) for a in lighting)
        if _respond_rows(v, gain, offset, noise.values, noise.cursor, active,
                         self.response.noise_sd):  # fmt: skip
            noise.refill_low(1)
        return v


# --------------------------------------------------------------------------- compiled loops
# One pass over the samples in machine code (numba): on arrays of 5n samples for 10-1,000
# robots, the per-call overhead of numpy, not the arithmetic, is the cost.
@numba.njit(cache=True, inline="always")
def _bilinear(gx, gy, m, origin, upper, ntx, map_base, slots, flat):
    """Bilinear interpolation of sample ``m``'s raster at grid coordinates (gx, gy): clamp to
    the raster, split the cell index into tile (``>> _SHIFT``) and cell (``& (TILE - 1)``),
    look the tile up in the tile map, interpolate its four float32 nodes in float64."""
    gx = min(max(gx - origin[2 * m], 0.0), upper[2 * m])
    gy = min(max(gy - origin[2 * m + 1], 0.0), upper[2 * m + 1])
    ix, iy = int(gx), int(gy)
    fx, fy = gx - ix, gy - iy
    t = (iy >> _SHIFT) * ntx[m] + (ix >> _SHIFT) + map_base[m]
    i = slots[t] * _TSIZE + (iy & (TILE - 1)) * _TN + (ix & (TILE - 1))
    a = np.float64(flat[i])
    v0 = (np.float64(flat[i + 1]) - a) * fx + a
    a = np.float64(flat[i + _TN])
    v1 = (np.float64(flat[i + _TN + 1]) - a) * fx + a
    return (v1 - v0) * fy + v0


@numba.njit(cache=True)
def _coverage_at_points(g, origin, upper, ntx, map_base, slots, flat, out):
    """Coverage at sample points ``g`` (m, 2), grid units, into ``out`` (m,)."""
    for m in range(out.size):
        out[m] = _bilinear(g[m, 0], g[m, 1], m, origin, upper, ntx, map_base, slots, flat)


@numba.njit(cache=True)
def _coverage_of_poses(q, zoff_re, zoff_im, inv_h, origin, upper, ntx, map_base, slots, flat, out):
    r"""Coverage (n, 5) for axle poses ``q`` (n, 3): sensor ``j`` of robot ``i`` at
    :math:`(x, y)/h + e^{i\theta} z_j` (``z_j`` its offset in grid units), into ``out``."""
    for i in range(q.shape[0]):
        c, s = math.cos(q[i, 2]), math.sin(q[i, 2])
        ax, ay = q[i, 0] * inv_h, q[i, 1] * inv_h
        for j in range(out.shape[1]):
            gx = (c * zoff_re[j] - s * zoff_im[j]) + ax
            gy = (c * zoff_im[j] + s * zoff_re[j]) + ay
            m = i * out.shape[1] + j
            out[i, j] = _bilinear(gx, gy, m, origin, upper, ntx, map_base, slots, flat)


@numba.njit(cache=True)
def _respond(v, gain, offset, noise, noise_sd):
    """Readings from coverage ``v`` in place: ``rint(clip(gain·v + offset + σ·noise, 0, 1000))``."""
    for i in range(v.shape[0]):
        for j in range(v.shape[1]):
            x = v[i, j] * gain[i, j] + offset[i, j] + noise[i, j] * noise_sd
            v[i, j] = np.rint(min(max(x, 0.0), 1000.0))
    return v


@numba.njit(cache=True)
def _respond_rows(v, gain, offset, values, cursor, active, noise_sd):
    """:func:`_respond` with robot ``i``'s noise the next row of its block (``values[i,
    cursor[i]]``) where ``active[i]``, none elsewhere. Returns how many blocks ran out."""
    empty = 0
    for i in range(v.shape[0]):
        on = active[i] != 0
        c = cursor[i]
        for j in range(v.shape[1]):
            x = v[i, j] * gain[i, j] + offset[i, j]
            if on:
                x += values[i, c, j] * noise_sd
            v[i, j] = np.rint(min(max(x, 0.0), 1000.0))
        if on:
            cursor[i] = c + 1
            empty += cursor[i] >= values.shape[1]
    return empty
