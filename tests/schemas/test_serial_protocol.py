"""The serial codec: golden vectors, round trips of every message, robustness to bad input."""

from __future__ import annotations

import msgspec
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp
from odocal.schemas import serial_vectors as sv

VECTORS = sv.load_vectors()


def test_crc_variant_check_value():
    assert sp.crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE


def test_vectors_file_is_current():
    assert sv.build_vectors() == VECTORS, "run python -m odocal.schemas.serial_vectors --write"


def test_golden_messages_are_the_valid_vectors():
    pairs = sv.golden_messages()
    assert [n for n, _ in pairs] == [v["name"] for v in VECTORS["valid"]]
    assert [sp.encode(m).hex() for _, m in pairs] == [v["frame"] for v in VECTORS["valid"]]


def test_vectors_cover_every_message_type():
    assert {v["type"] for v in VECTORS["valid"]} == {t.__name__ for t in sp.MESSAGE_TYPES}


@pytest.mark.parametrize("vec", VECTORS["valid"], ids=lambda v: v["name"])
def test_golden_encode_and_decode(vec):
    cls = getattr(sp, vec["type"])
    msg = cls(**vec["fields"])
    frame = bytes.fromhex(vec["frame"])
    assert sp.encode(msg) == frame
    assert len(frame) <= sp.MAX_FRAME_BYTES
    assert frame.count(0) == 1 and frame[-1] == 0
    dec = sp.FrameDecoder()
    assert dec.feed(frame) == [msg]
    assert dec.stats.frames == 1 and dec.stats.dropped == 0


@pytest.mark.parametrize("vec", VECTORS["invalid"], ids=lambda v: v["name"])
def test_golden_invalid_frames_are_counted(vec):
    dec = sp.FrameDecoder()
    good = sp.encode(sp.Ack(seq=1, ref_seq=2))
    # the bad frame is dropped and the decoder resynchronises on the next frame
    assert dec.feed(bytes.fromhex(vec["frame"]) + good) == [sp.Ack(seq=1, ref_seq=2)]
    assert getattr(dec.stats, vec["reject"]) == 1
    assert dec.stats.dropped == 1


# --- hypothesis strategies for every message type -----------------------------------------
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
i32 = st.integers(-(2**31), 2**31 - 1)
ver = st.integers(0, P.VERSION_MAX)
rid = st.text("abcXYZ019_-", min_size=1, max_size=8)
params_fields = {
    "wheel_radius_left_um": i32,
    "wheel_radius_right_um": i32,
    "half_wheelbase_um": i32,
    "counts_per_rev_milli": i32,
}

MESSAGES = st.one_of(
    st.builds(sp.HelloReq, seq=u16, protocol_version=st.integers(0, 255)),
    st.builds(sp.ParamsGet, seq=u16),
    st.builds(sp.ParamsSet, seq=u16, version=ver, **params_fields),
    st.builds(
        sp.Run,
        seq=u16,
        run_id=u32,
        procedure=st.integers(0, 5),
        direction=st.integers(0, 1),
        laps=st.integers(1, 10),
        speed_mm_s=st.integers(10, 1000),
        size_mm=st.integers(100, 5000),
        telemetry_period_ms=st.integers(0, 60000),
        start_on_button=st.integers(0, 1),
    ),
    st.builds(sp.Stop, seq=u16),
    st.builds(sp.SetId, seq=u16, robot_id=rid),
    st.builds(
        sp.Move,
        seq=u16,
        run_id=u32,
        turn_cdeg=st.integers(-18000, 18000),
        distance_mm=st.integers(0, 5000),
        final_turn_cdeg=st.integers(-18000, 18000),
        speed_mm_s=st.integers(10, 1000),
        telemetry_period_ms=st.integers(0, 60000),
        start_on_button=st.integers(0, 1),
    ),
    st.builds(
        sp.Hello,
        seq=u16,
        protocol_version=st.integers(0, 255),
        firmware_version=st.text("0123456789.-abc", max_size=12),
        robot_id=rid,
        edition=st.integers(0, 2),
        state=st.integers(0, 2),
        params_version=ver,
        **params_fields,
    ),
    st.builds(sp.Params, seq=u16, ref_seq=u16, version=ver, **params_fields),
    st.builds(sp.Accept, seq=u16, ref_seq=u16, run_id=u32),
    st.builds(sp.Reject, seq=u16, ref_seq=u16, reason=st.integers(0, 255)),
    st.builds(
        sp.Telemetry,
        seq=u16,
        t_ms=u32,
        counts_left=i32,
        counts_right=i32,
        x_um=i32,
        y_um=i32,
        theta_urad=i32,
        sensors=st.lists(st.integers(0, 1000), min_size=5, max_size=5),
    ),
    st.builds(
        sp.Event,
        seq=u16,
        run_id=u32,
        kind=st.integers(0, 5),
        t_ms=u32,
        counts_left=i32,
        counts_right=i32,
        arg=i32,
    ),
    st.builds(
        sp.Segment,
        seq=u16,
        run_id=u32,
        index=st.integers(0, 255),
        kind=st.integers(0, 1),
        delta_left=i32,
        delta_right=i32,
        duration_ms=u32,
    ),
    st.builds(
        sp.Result,
        seq=u16,
        run_id=u32,
        procedure=st.integers(0, 5),
        status=st.integers(0, 1),
        n_segments=st.integers(0, 255),
        x_um=i32,
        y_um=i32,
        theta_urad=i32,
        distance_um=i32,
    ),
    st.builds(sp.Error, seq=u16, ref_seq=u16, code=st.integers(0, 255)),
    st.builds(sp.Ack, seq=u16, ref_seq=u16),
    st.builds(
        sp.Crossing,
        seq=u16,
        run_id=u32,
        fix=st.integers(0, 1),
        line=st.integers(0, 15),
        sensor=st.integers(0, 4),
        counts_left=i32,
        counts_right=i32,
    ),
)


@given(MESSAGES)
@settings(max_examples=400, deadline=None)
def test_every_message_round_trips_within_64_bytes(msg):
    frame = sp.encode(msg)
    assert len(frame) <= sp.MAX_FRAME_BYTES
    assert sp.FrameDecoder().feed(frame) == [msg]


@given(st.lists(MESSAGES, min_size=1, max_size=8), st.data())
@settings(max_examples=150, deadline=None)
def test_stream_split_anywhere_decodes_the_same(msgs, data):
    stream = b"".join(sp.encode(m) for m in msgs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    dec, out, prev = sp.FrameDecoder(), [], 0
    for c in [*cuts, len(stream)]:
        out += dec.feed(stream[prev:c])
        prev = c
    assert out == msgs


@given(st.binary(max_size=300))
@settings(max_examples=500, deadline=None)
def test_garbage_never_raises_and_is_counted(junk):
    dec = sp.FrameDecoder()
    msgs = dec.feed(junk)
    assert dec.stats.frames == len(msgs)
    # whatever the garbage was, the decoder is back in sync after a delimiter
    good = sp.Ack(seq=9, ref_seq=9)
    assert dec.feed(b"\x00" + sp.encode(good)) == [good]


@given(MESSAGES, st.integers(0, 63), st.integers(0, 7))
@settings(max_examples=300, deadline=None)
def test_single_bit_flip_is_detected(msg, pos, bit):
    frame = bytearray(sp.encode(msg))
    pos = pos % (len(frame) - 1)  # flip inside the body, not the delimiter
    frame[pos] ^= 1 << bit
    dec = sp.FrameDecoder()
    out = dec.feed(bytes(frame))
    # a flip may split the frame (creating a 0x00) but never yields a wrong message
    assert out == []
    assert dec.stats.dropped >= 1


def test_oversize_message_is_refused_by_the_encoder():
    class Huge(sp.SerialMessage, tag=99):
        text: str

    with pytest.raises(ValueError, match="> 64"):
        sp.encode(Huge(seq=0, text="x" * 70))


@pytest.mark.parametrize("bad", ["no spaces", "ab\n", "", "123456789"])
def test_robot_id_rules_enforced_on_decode(bad):
    payload = msgspec.msgpack.encode([6, 1, bad])
    frame = cobs.encode(payload + sp.crc16(payload).to_bytes(2, "big")) + b"\x00"
    dec = sp.FrameDecoder()
    assert dec.feed(frame) == []
    assert dec.stats.bad_payload == 1


def test_seq_counter_wraps():
    c = sp.SeqCounter(65534)
    assert [c(), c(), c()] == [65534, 65535, 0]


def test_params_wire_round_trip_and_bounds():
    p = P.datasheet()
    w = sp.params_to_wire(p)
    assert w == {
        "version": 0,
        "wheel_radius_left_um": 16000,
        "wheel_radius_right_um": 16000,
        "half_wheelbase_um": 42700,
        "counts_per_rev_milli": 358331,
    }
    back = sp.params_from_wire(sp.Params(seq=0, ref_seq=0, **w))
    assert back.dimensions() == p.dimensions()
    assert back.counts_per_rev == pytest.approx(p.counts_per_rev, abs=5e-4)
    bad = sp.Params(seq=0, ref_seq=0, **{**w, "half_wheelbase_um": 70000})
    with pytest.raises(P.ParamsError, match="half_wheelbase_mm"):
        sp.params_from_wire(bad)


@pytest.mark.parametrize(
    ("field", "value"),
    [("fix", 2), ("line", 16), ("sensor", 5), ("sensor", -1), ("run_id", -1)],
)
def test_crossing_fields_out_of_range_are_bad_payload(field, value):
    fields = {"fix": 0, "line": 0, "sensor": 0, "run_id": 1}
    fields[field] = value
    row = [26, 1, fields["run_id"], fields["fix"], fields["line"], fields["sensor"], 10, 20]
    payload = msgspec.msgpack.encode(row)
    frame = cobs.encode(payload + sp.crc16(payload).to_bytes(2, "big")) + b"\x00"
    dec = sp.FrameDecoder()
    assert dec.feed(frame) == []
    assert dec.stats.bad_payload == 1


def test_procedure_and_abort_codes_of_the_pose_target_procedure():
    assert sp.Procedure.UMBMARK_TARGET == 3 and sp.AbortReason.TARGET_NOT_FOUND == 5
    assert (sp.Fix.START, sp.Fix.END) == (0, 1)
    assert sp.Crossing.__struct_config__.tag == 26
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert([4, 0, 1, 6, 0], sp.Message)  # no procedure 6


def test_codes_of_the_transitions():
    assert (sp.Procedure.TURN_AROUND, sp.Procedure.MOVE) == (4, 5)
    assert sp.AbortReason.LINE_END_NOT_FOUND == 6
    assert sp.Move.__struct_config__.tag == 7
    assert msgspec.convert([4, 0, 1, 4, 1], sp.Message) == sp.Run(
        seq=0, run_id=1, procedure=4, direction=1
    )
    # a Run asking for a move decodes (the robot refuses it with bad_argument, not bad_frame)
    assert msgspec.convert([4, 0, 1, 5, 0], sp.Message).procedure == sp.Procedure.MOVE
    result = [23, 0, 1, 5, 0, 0, 1, 2, 3]  # a Move's Result has procedure 5
    assert msgspec.convert(result, sp.Message).procedure == sp.Procedure.MOVE
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert([23, 0, 1, 6, 0, 0, 1, 2, 3], sp.Message)


def _frame(row: list) -> bytes:
    payload = msgspec.msgpack.encode(row)
    return cobs.encode(payload + sp.crc16(payload).to_bytes(2, "big")) + b"\x00"


MOVE_OK = {"run_id": 1, "turn_cdeg": 0, "distance_mm": 0, "final_turn_cdeg": 0,
           "speed_mm_s": 70, "telemetry_period_ms": 100, "start_on_button": 0}  # fmt: skip


@pytest.mark.parametrize(
    ("field", "value"),
    [("turn_cdeg", 18000), ("turn_cdeg", -18000), ("distance_mm", 5000), ("distance_mm", 0),
     ("final_turn_cdeg", -18000), ("final_turn_cdeg", 18000), ("speed_mm_s", 10),
     ("speed_mm_s", 1000), ("telemetry_period_ms", 60000), ("start_on_button", 1),
     ("run_id", 2**32 - 1)],
)  # fmt: skip
def test_move_bounds_are_inclusive(field, value):
    fields = {**MOVE_OK, field: value}
    dec = sp.FrameDecoder()
    assert dec.feed(_frame([7, 3, *fields.values()])) == [sp.Move(seq=3, **fields)]


@pytest.mark.parametrize(
    ("field", "value"),
    [("turn_cdeg", 18001), ("turn_cdeg", -18001), ("distance_mm", 5001), ("distance_mm", -1),
     ("final_turn_cdeg", 18001), ("final_turn_cdeg", -18001), ("speed_mm_s", 9),
     ("speed_mm_s", 1001), ("telemetry_period_ms", 60001), ("start_on_button", 2),
     ("run_id", -1), ("run_id", 2**32)],
)  # fmt: skip
def test_move_fields_out_of_range_are_bad_payload(field, value):
    fields = {**MOVE_OK, field: value}
    dec = sp.FrameDecoder()
    assert dec.feed(_frame([7, 3, *fields.values()])) == []
    assert dec.stats.bad_payload == 1


def test_the_move_vector_is_the_docstring_example():
    vec = next(v for v in VECTORS["valid"] if v["name"] == "move_turn_leg_turn")
    doc = "05 99 07 14 ce 0e 01 11 74 d1 dc d8 cc fa cd 11 c6 46 64 03 5d 0c 00"
    assert vec["frame"] == doc.replace(" ", "") and " ".join(doc.split()) in " ".join(
        sp.Move.__doc__.split()
    )


@pytest.mark.parametrize("offsets", [[[38.0, y] for y in (24, 9.5, 0, -9.5, -24)],
                                     [[26, 33], [40, 11], [40, 0], [40, -11], [26, -33]]],
                         ids=["scenario", "board"])  # fmt: skip
def test_target_constants_fit_the_default_station(offsets):
    """The firmware's fixed constants against the printed geometry (schemas.station): the start
    fix is crossed at the target speed, within leg 1; the search reaches the last line."""
    import itertools
    import math

    from odocal.schemas.station import Station, sensor_crossings

    station = Station()
    target = station.target
    decel_mm = (70.0**2 - sp.TARGET_SPEED_MM_S**2) / (2 * 200.0)  # from 70 mm/s at 200 mm/s²
    assert station.square_side_mm >= sp.TARGET_MIN_SIDE_MM
    assert target.ink_extent()[1].max() <= sp.TARGET_MIN_SIDE_MM
    # leaving S (placed or arrived within 10 mm and 3°): slow well before the first edge, every
    # edge before the end of the shortest leg 1 allowed
    for x, y, deg in itertools.product((-10, 10), (-10, 10), (-3, 3)):
        travel, _ = sensor_crossings(target, (x, y, math.radians(deg)), offsets)
        assert travel.min() + x >= sp.TARGET_SLOW_FROM_MM + decel_mm + 25
        assert travel.max() + x <= sp.TARGET_MIN_SIDE_MM - 40
    # the search from anywhere the target serves reaches every sensor's last line in range
    worst = 0.0
    for x, y, deg in itertools.product((-200, 200), (-200, 200), (-15, 15)):
        travel, _ = sensor_crossings(target, (x, y, math.radians(deg)), offsets)
        worst = max(worst, travel.max())
    assert worst + 20 <= sp.SEARCH_MAX_MM
