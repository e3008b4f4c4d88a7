r"""What of a run the recording keeps: thinned where nobody can see the difference.

A 100-robot default campaign is about 2 million telemetry samples (10 Hz) and 4 million true
poses (20 Hz); at full rate its recording was 500 MB, more than a laptop's viewer loads
comfortably. :class:`Decimation` says what is kept by default; :data:`FULL_RATE` keeps every
sample (``--rerun-full-rate``).

* **Trajectories** (odometry and truth strips on the floor): :func:`simplify_paths` keeps a
  subset of the points such that every dropped point lies within ``path_tol_mm`` of the chord
  between the kept points around it (0.25 mm by default: on a floor view of a few metres a
  pixel is several millimetres). Straight legs shrink to their ends, arcs keep what their
  curvature needs, and the end points are always kept.
* **Line sensors**: every ``sensor_stride``-th sample, and every sample within
  ``edge_window_s`` of a rising edge the firmware used (the tick crossings, where the readings
  matter) or where an outer sensor (DN1, DN5) reads at or above the threshold (:func:`series_rows`).
* **Wheel speeds and encoder counts** (smooth): every ``wheel_stride``-th sample.
* **The current pose marker**: every ``pose_every``-th sample (the trajectories keep the path).

Every series keeps each run's first and last sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class Decimation:
    """How much of a run the recording keeps (see the module docstring); 0 or 1 keeps all."""

    path_tol_mm: float = 0.25
    sensor_stride: int = 5
    edge_window_s: float = 1.0
    wheel_stride: int = 10
    pose_every: int = 10

    @property
    def full(self) -> bool:
        """Whether every sample is kept."""
        return (
            self.path_tol_mm <= 0
            and self.sensor_stride <= 1
            and self.wheel_stride <= 1
            and self.pose_every <= 1
        )


DEFAULT = Decimation()
FULL_RATE = Decimation(path_tol_mm=0.0, sensor_stride=1, wheel_stride=1, pose_every=1)

#: The longest window :func:`simplify_paths` tries (each pass halves the windows that fail).
_LONGEST = 64


def _deviation(xy: np.ndarray, a: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Largest distance of the points strictly inside each window ``[a, a + k]`` (``k >= 2``)
    from the window's chord (from its start, for a window whose ends coincide)."""
    j = np.arange(1, int(k.max()))[None, :]
    inside = j < k[:, None]
    idx = np.where(inside, a[:, None] + j, a[:, None])
    p0, d = xy[a], xy[a + k] - xy[a]
    length = np.hypot(d[:, 0], d[:, 1])
    rel = xy[idx] - p0[:, None, :]
    cross = np.abs(rel[..., 0] * d[:, None, 1] - rel[..., 1] * d[:, None, 0])
    dev = np.where(
        (length > 0)[:, None],
        cross / np.where(length > 0, length, 1.0)[:, None],
        np.hypot(rel[..., 0], rel[..., 1]),
    )
    return np.where(inside, dev, 0.0).max(axis=1)


def simplify_paths(paths: list[np.ndarray], tol_mm: float) -> list[np.ndarray]:
    r"""For each polyline (``(n, 2)`` points), the indices of its points to keep so that no
    dropped point is farther than ``tol_mm`` from the chord between the kept points around it.

    Windows of :data:`_LONGEST` points are tried first: a window whose inner points all lie
    within ``tol_mm`` of its chord keeps only its ends, the others are split in halves and
    tried again. Vectorised over every window of every polyline at once (a few numpy passes
    per call, no per-point Python). ``tol_mm <= 0`` keeps every point.
    """
    sizes = [len(p) for p in paths]
    if tol_mm <= 0 or not paths:
        return [np.arange(n) for n in sizes]
    xy = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in paths])
    offsets = np.r_[0, np.cumsum(sizes)]
    keep = np.zeros(len(xy), bool)
    starts, spans = [], []
    for o, n in zip(offsets[:-1], sizes, strict=True):
        if n:
            keep[[o, o + n - 1]] = True
        s = np.arange(o, o + n - 1, _LONGEST)
        starts.append(s)
        spans.append(np.minimum(s + _LONGEST, o + n - 1) - s)
    a, k = np.concatenate(starts).astype(int), np.concatenate(spans).astype(int)
    while len(a):
        keep[a] = keep[a + k] = True
        long = k >= 2
        a, k = a[long], k[long]
        if not len(a):
            break
        bad = _deviation(xy, a, k) > tol_mm
        a, k = a[bad], k[bad]
        h = k // 2
        a, k = np.concatenate([a, a + h]), np.concatenate([h, k - h])
    return [np.flatnonzero(keep[o : o + n]) for o, n in zip(offsets[:-1], sizes, strict=True)]


def simplify_path(xy: ArrayLike, tol_mm: float) -> np.ndarray:
    """:func:`simplify_paths` of one polyline."""
    return simplify_paths([np.asarray(xy, dtype=float)[:, :2]], tol_mm)[0]


def series_rows(
    t_s: np.ndarray,
    stride: int,
    *,
    events_s: ArrayLike | None = None,
    window_s: float = 0.0,
    hot: np.ndarray | None = None,
) -> np.ndarray:
    """Indices of a run's samples a series keeps: every ``stride``-th, the first and last,
    those within ``window_s`` of any of ``events_s`` and those where ``hot`` is true (with
    their neighbours, so a short crossing is drawn with its flanks)."""
    n = len(t_s)
    if stride <= 1 or n <= 2:
        return np.arange(n)
    keep = np.zeros(n, bool)
    keep[::stride] = True
    keep[[0, n - 1]] = True
    ev = np.asarray(events_s if events_s is not None else [], float)
    if len(ev) and window_s > 0:
        lo = np.searchsorted(t_s, ev - window_s, side="left")
        hi = np.searchsorted(t_s, ev + window_s, side="right")
        mark = np.zeros(n + 1, int)
        np.add.at(mark, lo, 1)
        np.add.at(mark, hi, -1)
        keep |= np.cumsum(mark[:n]) > 0
    if hot is not None and hot.any():
        h = hot.copy()
        h[1:] |= hot[:-1]
        h[:-1] |= hot[1:]
        keep |= h
    return np.flatnonzero(keep)
