"""The station and pose-target geometry (:mod:`odocal.schemas.station`): the layout's promises."""

from __future__ import annotations

import itertools
import math

import msgspec
import numpy as np
import pytest
from cobs import cobs

from odocal.schemas.scenario_tables import Sensors
from odocal.schemas.serial_protocol import MAX_FRAME_BYTES, crc16
from odocal.schemas.station import (
    Crossing,
    PoseTarget,
    Station,
    TargetLine,
    sensor_crossings,
    sensor_offsets,
)
from odocal.schemas.tracks import Circuit

#: the scenario's sensors and the simulator's other estimate (26/40 mm forward, ±33/±11 lateral)
GEOMETRIES = {
    "scenario": sensor_offsets(Sensors()),
    "board": np.array([[26, 33], [40, 11], [40, 0], [40, -11], [26, -33]], float),
}
RADIUS_MM = 4.0  # the larger footprint of the two


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_every_sensor_crosses_every_line_in_order_over_the_range(name: str) -> None:
    target, off = PoseTarget(), GEOMETRIES[name]
    lo, hi = target.ink_extent()
    for x, y, deg in itertools.product((-200, 0, 200), np.linspace(-200, 200, 9), (-15, 0, 15)):
        th = math.radians(deg)
        travel, ys = sensor_crossings(target, (x, y, th), off)
        # still short of the target when the search starts: the sensors' reach is off the ink
        reach = x + off[:, 0] * math.cos(th) + np.abs(off[:, 1]) * math.sin(abs(th)) + RADIUS_MM
        assert reach.max() < lo[0]
        # line k is the k-th rising edge: every sensor meets the lines in order, well apart
        assert (np.diff(travel, axis=1) > 30.0).all()
        # ... and meets each on its ink, the footprint at least 10 mm inside the line's end
        # (up to the trailing edge: travel + w / cos)
        assert (np.abs(ys) + target.line_width_mm * abs(math.tan(th)) + RADIUS_MM + 10
                < target.half_span_mm).all()  # fmt: skip


def test_target_fits_in_leg_one_past_the_200_mm_margin() -> None:
    target = PoseTarget()
    lo, hi = target.ink_extent()
    assert lo[0] >= 200 + 46 and hi[-1] <= 500
    assert (lo[1:] - hi[:-1] >= 15.0).all()  # paper between lines: the detector re-arms
    np.testing.assert_allclose(
        target.leading_edges(), [270.5, 380 * math.cos(math.radians(8.5)) - 9.5, 470.5]
    )
    np.testing.assert_allclose(np.hypot(*target.normals().T), 1.0)


def test_sensor_crossings_meet_the_leading_edges() -> None:
    target, off = PoseTarget(), GEOMETRIES["scenario"]
    start = np.array([-50.0, 120.0, math.radians(-9)])
    travel, ys = sensor_crossings(target, start, off)
    c, s = math.cos(start[2]), math.sin(start[2])
    for j, k in itertools.product(range(5), range(3)):
        p = start[:2] + np.array([c * off[j, 0] - s * off[j, 1], s * off[j, 0] + c * off[j, 1]])
        p = p + travel[j, k] * np.array([c, s])
        assert target.normals()[k] @ p == pytest.approx(target.leading_edges()[k])
        assert ys[j, k] == pytest.approx(p[1])


def test_target_rejects_overlapping_or_too_few_lines() -> None:
    with pytest.raises(ValueError, match="separated"):
        PoseTarget(lines=(TargetLine(280.0), TargetLine(300.0, 8.5), TargetLine(480.0)))
    with pytest.raises(ValueError, match="at least two"):
        PoseTarget(lines=(TargetLine(280.0),))
    with pytest.raises(msgspec.ValidationError, match="angle_deg"):
        msgspec.convert({"lines": [{"centre_mm": 280, "angle_deg": 60}]}, PoseTarget)


def test_station_frame_places_s_the_target_and_the_squares() -> None:
    st = Station()
    np.testing.assert_allclose(st.umbmark_start(), [-300.0, 0.0, math.pi])
    # the target frame: origin S, x along -x of the station
    np.testing.assert_allclose(st.target_to_station([280.0, 0.0, 0.0]), [-580.0, 0.0, math.pi],
                               atol=1e-9)  # fmt: skip
    ink = st.pieces()
    circuit = Circuit().pieces()
    assert len(ink.centre) == len(circuit.centre) + 1 + 3 and len(ink.arc_centre) == 1
    approach = ink.centre[len(circuit.centre)]
    assert approach[1] == 0 and approach[0] == pytest.approx(-250.0)  # from -lead to S
    lines_x = sorted(ink.centre[-3:, 0])
    np.testing.assert_allclose(lines_x, [-780.0, -680.0, -580.0])
    ccw, cw = st.squares()
    assert ccw[:, 1].min() == -500 and cw[:, 1].max() == 500 and ccw[:, 0].min() == -800
    x0, y0, x1, y1 = st.bbox()
    assert x0 <= -800 and y0 <= -500 and y1 >= 500 and x1 >= 650


def test_station_rejects_an_inconsistent_layout() -> None:
    with pytest.raises(ValueError, match="lead_mm"):
        Station(approach_mm=150.0)
    with pytest.raises(ValueError, match="first leg"):
        Station(square_side_mm=400.0)


def test_the_simulator_sees_the_station_ink() -> None:
    from odocal.simswarm.sensors import LineSensors, SensorGeometry

    st = Station()
    sensors = LineSensors([st], SensorGeometry(forward_mm=(38.0,) * 5))
    # every sensor over line 0 of the target (station x = -580), robot heading -x
    on = sensors.coverage(np.array([[-580.0 + 38.0, 100.0, math.pi]]), 0)
    off = sensors.coverage(np.array([[-520.0 + 38.0, 100.0, math.pi]]), 0)
    assert (on > 0.99).all() and (off < 1e-6).all()


def test_a_crossing_fits_a_serial_frame_with_room_to_spare() -> None:
    worst = Crossing(line=15, sensor=4, counts_left=-(2**31), counts_right=2**31 - 1)
    fields = [30, 65535, 2**32 - 1, *msgspec.to_builtins(worst)]  # [type, seq, run_id, ...]
    payload = msgspec.msgpack.encode(fields)
    frame = cobs.encode(payload + crc16(payload).to_bytes(2, "big")) + b"\x00"
    assert len(payload) == 22 and len(frame) <= 27 < MAX_FRAME_BYTES // 2
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(worst), type=Crossing) == worst
    with pytest.raises(msgspec.ValidationError, match=r"<= 4 - at `\$\[1\]`"):
        msgspec.convert([0, 5, 0, 0], Crossing)
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert([0, 1, 2**31, 0], Crossing)
