"""The ink coverage model: disc footprints over the printed pieces (:mod:`odocal.simswarm.ink`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas.tracks import Circuit
from odocal.simswarm.ink import disc_edge_fraction, track_coverage


def test_circuit_ticks_are_ink_across_the_line() -> None:
    c = Circuit()
    r = 4.0
    for x, y in c.ticks().centre:
        for across in (-45.0, 45.0):  # where DN1/DN5 pass (±33 mm) plus margin
            assert track_coverage(c, [x, y + across], r) == pytest.approx(1.0)
        assert track_coverage(c, [x, y + 60 + r + 0.01], r) == 0.0  # 120 mm long
        assert track_coverage(c, [x + 9.5 + r + 0.01, y + 40], r) == 0.0  # 19 mm wide
        assert track_coverage(c, [x, y + 40 + 0], r) == pytest.approx(1.0)


def _mc_inside_circuit(p: np.ndarray) -> np.ndarray:
    """Exact point membership of the default circuit's ink."""
    x, y = p[..., 0], p[..., 1]
    line = ((np.abs(y) <= 9.5) | (np.abs(y - 300) <= 9.5)) & (x >= -200) & (x <= 500)
    arc = (np.abs(np.hypot(x - 500, y - 150) - 150) <= 9.5) & (x >= 500)
    tick = np.zeros_like(line)
    for tx, ty in [(0, 0), (500, 0), (500, 300), (0, 300)]:
        tick |= (np.abs(x - tx) <= 9.5) & (np.abs(y - ty) <= 60)
    return line | arc | tick


@pytest.fixture(scope="module")
def disc_samples() -> np.ndarray:
    rng = np.random.default_rng(11)
    u = rng.uniform(-1, 1, (600_000, 2))
    return u[(u * u).sum(1) <= 1][:400_000]


def test_coverage_limits_edge_and_smoothness() -> None:
    c, r = Circuit(), 4.0
    assert track_coverage(c, [100, 0], r) == pytest.approx(1.0)
    assert track_coverage(c, [100, 100], r) == 0.0
    assert track_coverage(c, [100, 9.5], r) == pytest.approx(0.5)  # centred on the edge
    assert track_coverage(c, [100, -9.5], r) == pytest.approx(0.5)
    assert track_coverage(c, [-200, 0], r) == pytest.approx(0.5)  # end of the lead-in
    d = np.linspace(-6, 6, 1201)  # signed distance outside the line edge, 0.01 mm steps
    f = track_coverage(c, np.c_[np.full_like(d, 100), 9.5 + d], r)
    assert (np.diff(f) <= 0).all() and f[0] == pytest.approx(1) and f[-1] == 0
    slope = np.abs(np.diff(f)) / 0.01
    assert slope.max() == pytest.approx(2 / (math.pi * r), rel=1e-3)  # F'(0) = 2/(π r)
    assert np.abs(np.diff(slope)).max() < 0.01  # no step anywhere
    np.testing.assert_allclose(f, disc_edge_fraction(-d, r), atol=1e-12)


@pytest.mark.parametrize(
    ("point", "tol"),
    [
        ((100.0, 8.0), 0.01),  # straight edge
        ((100.0, -11.0), 0.01),
        ((0.0, 58.0), 0.01),  # tick end, where DN1/DN5 never are
        ((-202.0, 3.0), 0.01),  # corner of the lead-in
        ((500 + 158 * math.cos(0.5), 150 + 158 * math.sin(0.5)), 0.01),  # arc outer edge
        ((500 + 139 * math.cos(-1.0), 150 + 139 * math.sin(-1.0)), 0.01),  # arc inner edge
        ((505.0, -9.0), 0.01),  # arc/straight joint under the tick
        ((12.0, 8.0), 0.02),  # tick-line concave corner: separable model, documented ~1.3 %
        ((11.0, 11.0), 0.02),
    ],
)
def test_coverage_matches_monte_carlo(disc_samples, point, tol) -> None:
    r = 4.0
    p = np.array(point)
    mc = _mc_inside_circuit(p + r * disc_samples).mean()
    assert track_coverage(Circuit(), p, r) == pytest.approx(mc, abs=tol)


def test_arc_coverage_profile_matches_monte_carlo(disc_samples) -> None:
    c, r = Circuit(arc_radius_mm=100.0, line_width_mm=10.0, tick_width_mm=10.0), 5.0
    worst = 0.0
    for phi in (-1.2, 0.3, 1.0):
        for rho in (92.0, 95.0, 98.0, 100.0, 103.0, 106.0):
            p = np.array([500 + rho * math.cos(phi), 100 + rho * math.sin(phi)])
            q = p + r * disc_samples
            mc = (np.abs(np.hypot(q[:, 0] - 500, q[:, 1] - 100) - 100) <= 5).mean()
            worst = max(worst, abs(float(track_coverage(c, p, r)) - mc))
    assert worst < 0.01
