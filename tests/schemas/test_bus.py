"""Bus messages: MessagePack maps carrying their schema; rejecting decoder that never raises."""

from __future__ import annotations

import logging

import msgspec
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from odocal.schemas import bus as B
from odocal.schemas import params as P


def test_examples_cover_every_message_type() -> None:
    assert {type(m) for m in B.examples()} == set(B.MESSAGE_TYPES)


@pytest.mark.parametrize("msg", B.examples(), ids=lambda m: B.schema_of(m))
def test_round_trip_is_a_map_with_schema(msg: B.BusMessage) -> None:
    data = B.encode(msg)
    raw = msgspec.msgpack.decode(data)
    assert isinstance(raw, dict)
    assert raw["schema"] == B.schema_of(msg) == f"{type(msg).__name__}/1"
    assert B.decode(data) == msg
    assert B.decode(data, type(msg), B.encoding_of(msg)) == msg


def test_encoding_string_round_trips_through_zenoh() -> None:
    enc = B.encoding_of(B.RunResult)
    assert enc == "application/msgpack;schema=RunResult/1"
    assert str(zenoh.Encoding(enc)) == enc


def _raw(msg: B.BusMessage) -> dict:
    return msgspec.msgpack.decode(B.encode(msg))


def _kind(data: bytes, expected=None, encoding=None) -> str:
    with pytest.raises(B.BusDecodeError) as info:
        B.decode(data, expected, encoding)
    return info.value.kind


def test_rejections_are_classified() -> None:
    stop = B.StopCmd()
    assert _kind(b"\xc1") == "malformed"  # reserved byte: not MessagePack
    assert _kind(msgspec.msgpack.encode([1, 2])) == "malformed"
    assert _kind(msgspec.msgpack.encode({"reason": "x"})) == "malformed"
    assert _kind(msgspec.msgpack.encode({"schema": "Nope/1"})) == "unknown_schema"
    wrong = {**_raw(stop), "schema": "StopCmd/2"}
    assert _kind(msgspec.msgpack.encode(wrong)) == "wrong_version"
    extra = {**_raw(stop), "surprise": 1}
    assert _kind(msgspec.msgpack.encode(extra)) == "invalid"
    assert _kind(B.encode(stop), B.RunCmd) == "unexpected"
    assert _kind(B.encode(stop), None, B.encoding_of(B.RunCmd)) == "encoding_mismatch"
    # an encoding without a schema is accepted
    assert B.decode(B.encode(stop), None, "application/msgpack") == stop


def test_missing_field_and_bad_ranges_name_the_path() -> None:
    run = _raw(B.RunCmd(run_id="r1", procedure="linear"))
    del run["procedure"]
    with pytest.raises(B.BusDecodeError, match="procedure") as info:
        B.decode(msgspec.msgpack.encode(run))
    assert info.value.kind == "invalid" and info.value.schema == "RunCmd/1"
    for field, value in [("laps", 0), ("speed_mm_s", 5000), ("procedure", "zigzag")]:
        bad = {**_raw(B.RunCmd(run_id="r1", procedure="linear")), field: value}
        with pytest.raises(B.BusDecodeError, match=field):
            B.decode(msgspec.msgpack.encode(bad))
    for run_id in ["", "a/b", "x" * 65, "a b"]:
        bad = {**_raw(B.RunCmd(run_id="r1", procedure="linear")), "run_id": run_id}
        assert _kind(msgspec.msgpack.encode(bad)) == "invalid"


def test_out_of_bounds_params_are_rejected_naming_the_field() -> None:
    # constructing RobotParams directly skips the Meta bounds: a careless sender can encode this
    bad = P.RobotParams(
        wheel_radius_left_mm=16.0,
        wheel_radius_right_mm=16.0,
        half_wheelbase_mm=70.0,
        counts_per_rev=358.3,
    )
    with pytest.raises(B.BusDecodeError, match=r"\$\.params\.half_wheelbase_mm"):
        B.decode(B.encode(B.SetParamsCmd(params=bad)))
    lopsided = _raw(B.SetParamsCmd(params=P.datasheet()))
    lopsided["params"]["wheel_radius_right_mm"] = 19.5
    with pytest.raises(B.BusDecodeError, match="differs"):
        B.decode(msgspec.msgpack.encode(lopsided))


def test_bus_decoder_counts_logs_and_never_raises(caplog: pytest.LogCaptureFixture) -> None:
    dec = B.BusDecoder("test")
    good = B.encode(B.StopCmd())
    with caplog.at_level(logging.WARNING):
        assert dec.decode(good) == B.StopCmd()
        assert dec.decode(b"garbage") is None
        assert dec.decode(msgspec.msgpack.encode({"schema": "StopCmd/9"}), source="k") is None
        assert dec.decode(good, B.RunResult) is None
        assert dec.decode(None) is None  # type: ignore[arg-type]  # not even bytes
    assert dec.decoded == 1
    assert dec.stats == {"malformed": 2, "wrong_version": 1, "unexpected": 1}
    assert dec.errors == 4
    assert dec.last_error is not None and dec.last_error.kind == "unexpected"
    assert sum("rejected payload" in r.message for r in caplog.records) == 4


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise(data: bytes) -> None:
    dec = B.BusDecoder("fuzz")
    msg = dec.decode(data)
    assert (msg is None) == (dec.errors == 1)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(B.examples()), st.data())
def test_truncated_or_flipped_payloads_never_raise(msg: B.BusMessage, data: st.DataObject) -> None:
    raw = bytearray(B.encode(msg))
    i = data.draw(st.integers(0, len(raw) - 1))
    if data.draw(st.booleans()):
        raw = raw[:i]
    else:
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    dec = B.BusDecoder("fuzz")
    out = dec.decode(bytes(raw))
    assert out is None or isinstance(out, B.MESSAGE_TYPES)


def test_schema_versions_table() -> None:
    assert B.SCHEMA_VERSIONS["RunResult"] == 1
    assert set(B.SCHEMA_VERSIONS) == {c.__name__ for c in B.MESSAGE_TYPES}


def test_run_cmd_of_the_transitions_and_their_bounds() -> None:
    move = B.RunCmd(run_id="m1", procedure="move", turn_deg=-90.0, distance_mm=250)
    assert B.decode(B.encode(move)) == move
    assert (move.final_turn_deg, move.direction) == (0.0, "ccw")
    turn = B.decode(B.encode(B.RunCmd(run_id="t1", procedure="turn_around", direction="cw")))
    assert (turn.turn_deg, turn.final_turn_deg, turn.distance_mm) == (0.0, 0.0, 0)
    for field, value in [("turn_deg", 180.0), ("turn_deg", -180.0), ("final_turn_deg", 180.0),
                         ("distance_mm", 5000), ("distance_mm", 0)]:  # fmt: skip
        ok = {**_raw(move), field: value}
        assert getattr(B.decode(msgspec.msgpack.encode(ok)), field) == value
    for field, value in [("turn_deg", 180.01), ("turn_deg", -181.0), ("final_turn_deg", 200.0),
                         ("final_turn_deg", float("nan")), ("distance_mm", 5001),
                         ("distance_mm", -1), ("distance_mm", 2.5)]:  # fmt: skip
        bad = {**_raw(move), field: value}
        with pytest.raises(B.BusDecodeError, match=field):
            B.decode(msgspec.msgpack.encode(bad))
