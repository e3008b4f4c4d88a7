"""RobotParams: bounds enforced with the field named, provenance, validation paths."""

from __future__ import annotations

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from odocal.schemas import params as P

GOOD = {
    "wheel_radius_left_mm": 16.21,
    "wheel_radius_right_mm": 16.27,
    "half_wheelbase_mm": 42.95,
    "counts_per_rev": 358.3,
}


def test_datasheet_set():
    p = P.datasheet()
    assert p.dimensions() == (16.0, 16.0, 42.7)
    assert p.counts_per_rev == pytest.approx(358.331, abs=1e-3)
    assert p.version == 0 and p.provenance.source == "datasheet"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("wheel_radius_left_mm", 9.99),
        ("wheel_radius_right_mm", 25.01),
        ("half_wheelbase_mm", 29.0),
        ("half_wheelbase_mm", 61.0),
        ("counts_per_rev", 99.0),
        ("counts_per_rev", 2001.0),
        ("version", -1),
    ],
)
def test_out_of_bounds_names_the_field(field, value):
    with pytest.raises(P.ParamsError, match=field):
        P.validate({**GOOD, field: value})


def test_radius_difference_bound():
    P.validate({**GOOD, "wheel_radius_left_mm": 14.03, "wheel_radius_right_mm": 16.23})
    with pytest.raises(P.ParamsError, match="wheel_radius_right_mm.*differs"):
        P.validate({**GOOD, "wheel_radius_left_mm": 13.0, "wheel_radius_right_mm": 16.1})


def test_wrong_type_and_unknown_field_rejected():
    with pytest.raises(P.ParamsError, match="half_wheelbase_mm"):
        P.validate({**GOOD, "half_wheelbase_mm": "42.7"})
    with pytest.raises(P.ParamsError, match="wheelbase_mm"):
        P.validate({**GOOD, "wheelbase_mm": 42.7})


def test_with_dimensions_keeps_counts_and_validates():
    p = P.datasheet().with_dimensions(
        16.2,
        16.3,
        42.9,
        version=2,
        provenance=P.Provenance(source="calibration", estimator="joint"),
    )
    assert p.version == 2 and p.counts_per_rev == P.datasheet().counts_per_rev
    with pytest.raises(P.ParamsError):
        P.datasheet().with_dimensions(16.2, 16.3, 80.0, version=3, provenance=P.Provenance())


@given(
    st.floats(10, 25),
    st.floats(-3, 3),
    st.floats(30, 60),
    st.floats(100, 2000),
    st.integers(0, P.VERSION_MAX),
)
def test_msgpack_round_trip(r, dr, L, c, v):
    r2 = min(max(r + dr, 10.0), 25.0)
    p = P.RobotParams.build(
        wheel_radius_left_mm=r,
        wheel_radius_right_mm=r2,
        half_wheelbase_mm=L,
        counts_per_rev=c,
        version=v,
        provenance=P.Provenance(source="calibration", run_ids=("a", "b")),
    )
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(p), type=P.RobotParams) == p


def test_radius_difference_bound_is_exact_in_micrometres():
    for left_um in range(13000, 16001, 7):
        right_um = left_um + 3000
        P.validate(
            {
                **GOOD,
                "wheel_radius_left_mm": left_um / 1000,
                "wheel_radius_right_mm": right_um / 1000,
            }
        )
        with pytest.raises(P.ParamsError):
            P.validate(
                {
                    **GOOD,
                    "wheel_radius_left_mm": left_um / 1000,
                    "wheel_radius_right_mm": (right_um + 1) / 1000,
                }
            )
