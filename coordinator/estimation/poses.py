r"""Planar rigid motions (SE(2)) on pose arrays: composition, inverse, relative pose, arcs.

A pose :math:`a = (x, y, \theta)` (mm, mm, rad) is the motion taking a frame to the frame at
``(x, y)`` with heading θ; arrays of poses have shape ``(..., 3)`` and broadcast. With
:math:`R(\theta)` the rotation and :math:`p` the position,

.. math::

    a \oplus b = (p_a + R(\theta_a)\,p_b,\ \theta_a + \theta_b), \qquad
    a^{-1} = (-R(-\theta_a)\,p_a,\ -\theta_a), \qquad
    a^{-1} \oplus b = (R(-\theta_a)(p_b - p_a),\ \theta_b - \theta_a),

so :func:`between` ``(a, b)`` is b expressed in a's frame (x along a's heading, y to its left):
the frame of a UMBmark error relative to the true start pose. Headings are not wrapped.

:func:`arc` is the motion of a differential drive whose wheels travel :math:`d_l, d_r` at a
constant ratio (heading hold, a turn on the spot): the exact arc update of
:mod:`odocal.schemas.kinematics` from the origin.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas import kinematics

FloatArray = NDArray[np.float64]


def _rotate(c: FloatArray, s: FloatArray, x: FloatArray, y: FloatArray) -> FloatArray:
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    r""":math:`a \oplus b`: b's motion applied in a's frame (shape ``(..., 3)``)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    xy = a[..., :2] + _rotate(np.cos(a[..., 2]), np.sin(a[..., 2]), b[..., 0], b[..., 1])
    return np.concatenate([xy, (a[..., 2] + b[..., 2])[..., None]], axis=-1)


def inverse(a: ArrayLike) -> FloatArray:
    r""":math:`a^{-1}`, so that :math:`a \oplus a^{-1}` is the identity."""
    a = np.asarray(a, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    xy = -_rotate(c, -s, a[..., 0], a[..., 1])
    return np.concatenate([xy, -a[..., 2:3]], axis=-1)


def between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    r""":math:`a^{-1} \oplus b`: pose b in the frame of pose a."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    xy = _rotate(c, -s, b[..., 0] - a[..., 0], b[..., 1] - a[..., 1])
    return np.concatenate([xy, (b[..., 2] - a[..., 2])[..., None]], axis=-1)


def arc(d_left_mm: ArrayLike, d_right_mm: ArrayLike, half_wheelbase_mm: ArrayLike) -> FloatArray:
    r"""The motion ``(..., 3)`` of wheel travels :math:`d_l, d_r` at a constant ratio:
    :math:`s = (d_l + d_r)/2`, :math:`\Delta\theta = (d_r - d_l)/(2L)`, the chord
    :math:`s\,\mathrm{sinc}(\Delta\theta/2)` along :math:`\Delta\theta/2`."""
    dl, dr = np.broadcast_arrays(np.asarray(d_left_mm, float), np.asarray(d_right_mm, float))
    zero = np.zeros(dl.shape + (3,))
    return kinematics.integrate_arcs(zero, dl[..., None], dr[..., None], half_wheelbase_mm)[
        ..., 0, :
    ]
