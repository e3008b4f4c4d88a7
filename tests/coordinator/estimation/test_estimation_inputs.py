"""Analysis helpers: frames of UMBmark measurements, the print-scale systematic term."""

from __future__ import annotations

import numpy as np
import pytest

from odocal.coordinator.estimation.estimate import with_scale_uncertainty
from odocal.coordinator.estimation.inputs import measurement_to_track_frame
from odocal.coordinator.estimation.records import make_estimate


def test_measurement_frame_rotation():
    assert measurement_to_track_frame("ccw", 3.0, -2.0) == (3.0, -2.0)
    # CW starts heading +y: "along the start heading" is +y, "to its left" is -x
    assert measurement_to_track_frame("cw", 3.0, -2.0) == (2.0, 3.0)


def test_scale_uncertainty_is_a_rank_one_systematic_term():
    e = make_estimate("joint", (16.2, 16.3, 42.9), np.diag([1e-5, 1e-5, 4e-4]), 30)
    s = with_scale_uncertainty(e, 0.001)
    cov = np.asarray(s.cov)
    v = np.array(e.values)
    np.testing.assert_allclose(cov - np.asarray(e.cov), 1e-6 * np.outer(v, v))
    assert s.se[0] == pytest.approx(np.hypot(np.sqrt(1e-5), 0.0162))
    assert s.info["se_statistical_wheel_radius_left_mm"] == pytest.approx(e.se[0])
    lo, hi = s.ci95[2]
    assert hi - lo == pytest.approx(2 * 1.959964 * s.se[2], rel=1e-6)
    assert with_scale_uncertainty(e, 0.0) is e


def test_scale_term_keeps_the_statistical_parts_degrees_of_freedom():
    """Ten seed runs (ν = 9) on L: 76 µm statistical and 43 µm from the print give
    ν = (s² + c²)² / (s⁴/9) by Welch–Satterthwaite, and the interval uses that t quantile."""
    from scipy import stats

    e = make_estimate("seed", (16.2, 16.3, 42.9), np.diag([1e-5, 1e-5, 0.076**2]), 10, dof=9)
    s = with_scale_uncertainty(e, 0.001)
    stat, scale = 0.076**2, (0.001 * 42.9) ** 2
    nu = (stat + scale) ** 2 / (stat**2 / 9)
    lo, hi = s.ci95[2]
    assert hi - lo == pytest.approx(2 * stats.t.ppf(0.975, nu) * s.se[2], rel=1e-6)
    assert 9 < nu < 40 and stats.t.ppf(0.975, nu) > 1.96 * 1.05
