r"""The numerical Jacobian every estimator uses: central differences, per-coordinate steps.

For :math:`f: \mathbb R^n \to \mathbb R^{\ldots}` and steps :math:`h_j > 0`,

.. math::

    J_{\cdot j}(x) = \frac{f(x + h_j e_j) - f(x - h_j e_j)}{2 h_j}
    = \partial_j f(x) + \frac{h_j^2}{6}\,\partial_j^3 f(\xi) ,

so the truncation error is :math:`O(h_j^2)` (second order); the rounding error is about
:math:`\epsilon\,|f| / h_j` (ε the machine epsilon), which makes :math:`h_j \approx
\epsilon^{1/3}` times the coordinate's scale the step that balances the two (Nocedal &
Wright, *Numerical Optimization*, 2nd ed., §8.1). :func:`relative_steps` gives steps of that
form for coordinates of any magnitude.

The 2n perturbed points are evaluated in one call when ``f`` accepts a leading batch axis
(``batched=True``: rows of an ``(2n, n)`` array in, a ``(2n, ...)`` array out), which is what
the joint estimator's residuals and the UMBmark forward model do; otherwise point by point.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def relative_steps(x: ArrayLike, rel: float) -> FloatArray:
    r"""Steps :math:`h_j = \mathrm{rel}\cdot\max(1, |x_j|)`: relative for large coordinates,
    absolute (``rel``) for those below 1 in magnitude."""
    return rel * np.maximum(1.0, np.abs(np.asarray(x, dtype=float)))


def central_jacobian(
    fun: Callable[[FloatArray], ArrayLike],
    x: ArrayLike,
    step: ArrayLike,
    *,
    batched: bool = False,
) -> FloatArray:
    r"""Central-difference Jacobian of ``fun`` at ``x`` (truncation error :math:`O(h^2)`).

    Parameters
    ----------
    fun
        The function. With ``batched=False`` it maps a point of shape ``(n,)`` to an array of
        any shape ``S``; with ``batched=True`` it maps ``(m, n)`` to ``(m, *S)`` (row by row).
    x
        The point, shape ``(n,)``.
    step
        The steps :math:`h_j` (positive): a scalar for every coordinate or one per coordinate,
        shape ``(n,)``; see :func:`relative_steps`.
    batched
        Evaluate all 2n perturbed points :math:`x \pm h_j e_j` in one call.

    Returns
    -------
    numpy.ndarray
        Shape ``(*S, n)``: ``J[..., j]`` = ∂fun/∂x_j, so a vector function gives the usual
        (outputs × inputs) matrix.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"central_jacobian: x must be one-dimensional, got shape {x.shape}")
    n = x.size
    h = np.broadcast_to(np.asarray(step, dtype=float), (n,))
    if not np.all(h > 0):
        raise ValueError("central_jacobian: steps must be positive")
    shift = np.diag(h)
    points = np.concatenate([x + shift, x - shift])  # (2n, n): all +h_j, then all −h_j
    if batched:
        values = np.asarray(fun(points), dtype=float)
        if values.shape[:1] != (2 * n,):
            raise ValueError(
                f"central_jacobian: batched fun returned shape {values.shape} for {2 * n} points"
            )
    else:
        values = np.stack([np.asarray(fun(p), dtype=float) for p in points])
    denom = (2 * h).reshape((n,) + (1,) * (values.ndim - 1))
    return np.moveaxis((values[:n] - values[n:]) / denom, 0, -1)
