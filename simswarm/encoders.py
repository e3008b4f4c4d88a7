r"""Encoder glitches: counts missed or doubled, drawn per robot by inverting binomial CDFs.

With ``noise.encoder_glitch_rate`` :math:`p`, each count a wheel passes is missed or doubled
with probability :math:`p`, ±1 equally likely. Per wheel and step that passed :math:`m > 0`
counts, the number of glitches is :math:`h = F^{-1}_{B(m, p)}(u_1)` and the number of doubled
counts among them :math:`F^{-1}_{B(h, 1/2)}(u_2)`, with :math:`u_1, u_2` the next uniforms of
the robot's own glitch block (:class:`odocal.simswarm.streams.DrawBlocks`; :math:`u_2` only
when :math:`h > 0`): a fixed, per-robot number of draws, whatever the other robots do.
"""

from __future__ import annotations

import numba

#: Uniforms one call of :func:`apply_glitches` may take per robot (two per wheel).
GLITCH_RESERVE = 4


@numba.njit(cache=True, inline="always")
def binomial_inverse(u, m, p):
    r"""The smallest :math:`h` with :math:`P(B(m, p) \le h) > u` (inversion of the CDF)."""
    if p >= 1.0:
        return m
    pmf = (1.0 - p) ** m
    cdf = pmf
    h = 0
    ratio = p / (1.0 - p)
    while cdf <= u and h < m:
        pmf *= (m - h) / (h + 1.0) * ratio
        h += 1
        cdf += pmf
    return h


@numba.njit(cache=True)
def apply_glitches(passed, u_values, u_cursor, p, glitch, i0):
    r"""Encoder glitches of robots ``i0 ..`` (``passed`` ``(2, m)``: counts each wheel passed
    this step): per wheel (left first) with :math:`m > 0` counts, :math:`h = F^{-1}_{B(m,p)}(u_1)`
    glitches, :math:`k = F^{-1}_{B(h,1/2)}(u_2)` of them doubled counts (+1), the rest missed
    (−1); :math:`u_1`, :math:`u_2` the robot's next uniforms (:math:`u_2` only when
    :math:`h > 0`). Returns how many robots have fewer than :data:`GLITCH_RESERVE` left."""
    low = 0
    for ci in range(passed.shape[1]):
        i = ci + i0
        for w in range(2):
            m = passed[w, ci]
            if m <= 0:
                continue
            h = binomial_inverse(u_values[i, u_cursor[i], 0], m, p)
            u_cursor[i] += 1
            if h > 0:
                up = binomial_inverse(u_values[i, u_cursor[i], 0], h, 0.5)
                u_cursor[i] += 1
                glitch[w, i] += 2 * up - h
        low += 1 if u_cursor[i] > u_values.shape[1] - GLITCH_RESERVE else 0
    return low
