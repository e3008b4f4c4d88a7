"""Bad input everywhere it can enter: no crash, no hang, every rejection counted, and the
offending field named.

* the serial :class:`~odocal.schemas.serial_protocol.FrameDecoder` on arbitrary bytes and on
  mutated streams of valid frames of every message type: ``stats.frames + stats.dropped``
  accounts for every delimiter-terminated chunk, untouched frames still decode;
* every bus message type through :class:`~odocal.schemas.bus.BusDecoder` (arbitrary bytes,
  byte-level and field-level mutations of valid payloads) and the coordinator's and the agent's
  receivers on a real Zenoh session (garbage published and queried: counted, never raised);
* scenario files with wrong types or units, measurement files with wrong types: the error names
  the field (and the file, and the line);
* parameter bounds at every hop: the coordinator before publishing (``RobotParams.
  with_dimensions`` and ``CampaignRunner._apply``), the agent before writing (bus and
  in-process; see also ``tests/agent/test_agent_bus.py::
  test_out_of_bounds_parameters_are_refused_with_the_reason``), the simulated firmware before
  storing (``ParamsSet`` over ``sim://`` with pyserial: ``Error(params_out_of_bounds)``, the old
  set kept).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.agent.bridge import Agent, Refused
from odocal.coordinator.campaign.operator import load_measurements
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.runner import CampaignRunner, RobotFailed
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus as B
from odocal.schemas import params as P
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.schemas.serial_vectors import golden_messages
from odocal.simswarm import transport

GOLDEN = [m for _, m in golden_messages()]
FRAMES = [sp.encode(m) for m in GOLDEN]


# --- the serial frame decoder -------------------------------------------------------------------
def _chunks(stream: bytes) -> list[bytes]:
    """The delimiter-terminated chunks of ``stream`` (what the decoder must account for)."""
    return stream.split(b"\x00")[:-1]


def _feed(stream: bytes, cuts: list[int]) -> tuple[sp.FrameDecoder, list[sp.Message]]:
    dec, out, prev = sp.FrameDecoder(), [], 0
    for c in [*sorted(c % (len(stream) + 1) for c in cuts), len(stream)]:
        out += dec.feed(stream[prev:c])
        prev = c
    return dec, out


def _assert_accounted(dec: sp.FrameDecoder, out: list, stream: bytes) -> None:
    chunks = [c for c in _chunks(stream) if c]  # empty frames are ignored, not errors
    assert dec.stats.frames == len(out)
    assert dec.stats.frames + dec.stats.dropped == len(chunks)
    assert dec.stats.oversize == sum(len(c) + 1 > sp.MAX_FRAME_BYTES for c in chunks)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=3000), st.lists(st.integers(0, 3000), max_size=8))
def test_frame_decoder_accounts_for_every_chunk_of_arbitrary_bytes(data: bytes, cuts) -> None:
    dec, out = _feed(data, cuts)
    _assert_accounted(dec, out, data)


MUTATIONS = ("flip", "delete", "insert", "zero", "truncate", "duplicate_byte")


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.lists(st.sampled_from(range(len(FRAMES))), min_size=1, max_size=20),
    st.data(),
)
def test_mutated_streams_of_valid_frames(order: list[int], data: st.DataObject) -> None:
    """Mutate the bodies of some frames (never their delimiters): every rejection is counted,
    every untouched frame still decodes, in order, and no mutated frame yields a message."""
    frames = [bytearray(FRAMES[i]) for i in order]
    touched = set(data.draw(st.sets(st.integers(0, len(frames) - 1), max_size=len(frames))))
    for k in touched:
        body = frames[k][:-1]
        kind = data.draw(st.sampled_from(MUTATIONS))
        pos = data.draw(st.integers(0, len(body) - 1))
        if kind == "flip":
            body[pos] ^= 1 << data.draw(st.integers(0, 7))
        elif kind == "delete":
            del body[pos]
        elif kind == "insert":
            body.insert(pos, data.draw(st.integers(1, 255)))
        elif kind == "zero":
            body[pos] = 0  # splits the frame in two chunks
        elif kind == "truncate":
            body = body[:pos]
        else:
            body.insert(pos, body[pos])
        frames[k] = body + b"\x00"
    stream = b"".join(frames)
    dec, out = _feed(stream, data.draw(st.lists(st.integers(0, len(stream)), max_size=4)))
    _assert_accounted(dec, out, stream)
    assert out == [GOLDEN[order[k]] for k in range(len(frames)) if k not in touched]


def test_delimiter_loss_merges_two_frames_into_one_counted_rejection() -> None:
    for a, b in zip(FRAMES, FRAMES[1:], strict=False):
        stream = a[:-1] + b  # the first frame's delimiter lost
        dec, out = _feed(stream, [])
        _assert_accounted(dec, out, stream)
        assert out == [] and dec.stats.dropped == 1


@pytest.mark.timeout(30)
def test_a_megabyte_of_noise_decodes_in_bounded_time() -> None:
    rng = np.random.default_rng(9)
    noise = rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    stream = noise + b"\x00" + FRAMES[0]
    t = time.perf_counter()
    dec, out = _feed(stream, list(range(0, len(stream), 4096)))
    elapsed = time.perf_counter() - t
    _assert_accounted(dec, out, stream)
    assert out[-1] == GOLDEN[0]  # back in sync after the noise
    assert elapsed < 10.0, elapsed


# --- bus payload decoders -------------------------------------------------------------------------
EXAMPLES = B.examples()
WRONG = [[[]]]  # no field of any bus message accepts a list of lists of lists


def _raw(msg: B.BusMessage) -> dict:
    return msgspec.msgpack.decode(B.encode(msg))


def _required(cls: type[B.BusMessage]) -> list[str]:
    return [f.encode_name for f in msgspec.structs.fields(cls) if f.required]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_every_field_of_every_message_type_wrong_is_refused_naming_it(msg) -> None:
    dec = B.BusDecoder("fuzz")
    raw = _raw(msg)
    calls = 0
    for key in [k for k in raw if k != "schema"]:
        calls += 1
        assert dec.decode(msgspec.msgpack.encode({**raw, key: WRONG})) is None
        assert dec.last_error is not None and dec.last_error.kind == "invalid"
        assert f"$.{key}" in dec.last_error.detail, (key, dec.last_error)
    for key in _required(type(msg)):
        calls += 1
        assert (
            dec.decode(msgspec.msgpack.encode({k: v for k, v in raw.items() if k != key})) is None
        )
        assert f"`{key}`" in dec.last_error.detail, (key, dec.last_error)
    calls += 1
    assert dec.decode(msgspec.msgpack.encode({**raw, "colour": "red"})) is None
    assert "colour" in dec.last_error.detail
    name, version = raw["schema"].split("/")
    for schema, kind in (
        (f"{name}/{int(version) + 1}", "wrong_version"),
        (f"X{name}/{version}", "unknown_schema"),
        (7, "malformed"),
    ):
        calls += 1
        assert dec.decode(msgspec.msgpack.encode({**raw, "schema": schema})) is None
        assert dec.last_error.kind == kind
    calls += 1
    assert dec.decode(B.encode(msg), type(msg), "application/msgpack;schema=Other/1") is None
    assert dec.last_error.kind == "encoding_mismatch"
    calls += 1
    assert dec.decode(B.encode(msg), type(msg), B.encoding_of(msg)) == msg
    assert dec.decoded == 1 and dec.errors == calls - 1
    assert dec.decoded + dec.errors == calls


BOUNDED_FLOATS = [  # (message, path to a float with bounds) : NaN and ±inf must be refused
    (B.SetParamsCmd(params=P.datasheet()), ("params", "half_wheelbase_mm")),
    (B.ApprovedParams(robot_id="A", params=P.datasheet()), ("params", "wheel_radius_left_mm")),
]


@pytest.mark.parametrize(("msg", "path"), BOUNDED_FLOATS, ids=lambda x: str(x)[:30])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_and_infinite_parameters_are_refused(msg, path, bad) -> None:
    raw = _raw(msg)
    raw[path[0]][path[1]] = bad
    dec = B.BusDecoder("fuzz")
    assert dec.decode(msgspec.msgpack.encode(raw)) is None
    assert f"$.{'.'.join(path)}" in dec.last_error.detail


@pytest.mark.parametrize(
    ("field", "bad"),
    [("x_mm", math.nan), ("y_mm", math.inf), ("theta_deg", math.nan), ("theta_deg", 540.0)],
)
def test_measurement_with_nan_or_out_of_range_angle_is_refused(field, bad) -> None:
    ex = next(m for m in EXAMPLES if isinstance(m, B.Measurement))
    raw = {**_raw(ex), field: bad}
    dec = B.BusDecoder("fuzz")
    assert dec.decode(msgspec.msgpack.encode(raw)) is None
    assert f"$.{field}" in dec.last_error.detail


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(EXAMPLES), st.data())
def test_byte_mutations_of_every_message_type_never_raise_and_are_counted(msg, data) -> None:
    raw = bytearray(B.encode(msg))
    n = data.draw(st.integers(1, 4))
    for _ in range(n):
        if not raw:
            break
        pos = data.draw(st.integers(0, len(raw) - 1))
        op = data.draw(st.sampled_from(("flip", "delete", "insert", "truncate")))
        if op == "flip":
            raw[pos] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "delete":
            del raw[pos]
        elif op == "insert":
            raw.insert(pos, data.draw(st.integers(0, 255)))
        else:
            raw = raw[:pos]
    dec = B.BusDecoder("fuzz")
    out = dec.decode(bytes(raw), type(msg), B.encoding_of(msg))
    assert dec.decoded + dec.errors == 1
    assert (out is None) == (dec.errors == 1)
    assert out is None or isinstance(out, type(msg))


# --- the receivers on a real Zenoh session --------------------------------------------------------
SCENARIO_ONE = """
seed = 31
fleet = "fuzz"
[[robot]]
id = "A"
wheel_radius_left_mm = 16.2
wheel_radius_right_mm = 16.3
half_wheelbase_mm = 42.9
"""


class Node:
    """One Zenoh session (loopback, no sockets) with a coordinator's FleetBus + store + runner
    and a real agent for simulated robot ``A`` on a virtual-clock ``sim://`` port."""

    def __init__(self, tmp: Path) -> None:
        scenario = tmp / "one.toml"
        scenario.write_text(SCENARIO_ONE)
        self.url = f"sim://A?scenario={scenario}&clock=virtual"
        self.session = Z.open_session(Z.make_config(listen=[], connect=[]))
        self.store = Store(tmp / "store.sqlite")
        self.fb = FleetBus(
            self.session, "fuzz", params_source=lambda rid: self.store.latest_params("fuzz", rid)
        )
        self.runner = CampaignRunner(self.store, self.fb, "c-fuzz", "fuzz", ["A"], CampaignConfig())
        self.agent = Agent(self.session, self.url, fleet="fuzz", serial_timeout_s=1.0)
        self.agent.start()
        self.agent.wait_ready(30)
        assert self.fb.wait_for_robots(robots=["A"], timeout=10) == {"A"}
        self.client = BC.BusClient(self.session, "fuzz", name="fuzz-client")

    def stored(self) -> tuple:
        """What the simulated robot has in its EEPROM (wire integers)."""
        return tuple(transport.host_for(self.url).fleet.firmware.stored[0])

    def close(self) -> None:
        self.client.close()
        self.agent.close()
        self.fb.close()
        self.store.close()
        Z.close_session(self.session)


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    n = Node(tmp_path_factory.mktemp("fuzz-node"))
    yield n
    n.close()
    transport.forget_hosts()


def _wait(pred, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:  # poll a counter with a deadline
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_coordinator_receivers_count_garbage_and_keep_working(node: Node) -> None:
    fb, keys = node.fb, node.fb.keys
    got: list = []
    fb.on_telemetry.append(got.append)
    fb.on_truth.append(got.append)
    rng = np.random.default_rng(4)
    good = {t: next(m for m in EXAMPLES if isinstance(m, cls)) for t, cls in (
        ("result", B.RunResult), ("event", B.RunEvent), ("measure", B.Measurement),
        ("telemetry", B.TelemetryBatch), ("truth", B.TruthBatch))}  # fmt: skip
    before, sent = fb.decoder.errors, 0
    for topic, msg in good.items():
        payload = bytearray(B.encode(msg))
        for k in range(20):
            bad = bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8))
            if k % 2:
                bad = bytes(payload[: int(rng.integers(0, len(payload)))])  # truncated
            node.session.put(keys.robot("Z", topic), bad)
            sent += 1
        # another schema than the key says, and an encoding naming another schema
        node.session.put(keys.robot("Z", topic), B.encode(B.StopCmd()))
        node.session.put(
            keys.robot("Z", topic), B.encode(msg), encoding="application/msgpack;schema=X/1"
        )
        sent += 2
    assert _wait(lambda: fb.decoder.errors - before == sent), (fb.decoder.errors - before, sent)
    assert got == []
    # the receivers still work: a valid telemetry batch arrives (on its own robot's key)
    own = good["telemetry"].robot_id
    node.session.put(keys.robot(own, "telemetry"), B.encode(good["telemetry"]))
    assert _wait(lambda: got == [good["telemetry"]])
    fb.on_telemetry.remove(got.append)
    fb.on_truth.remove(got.append)


@contextlib.contextmanager
def _agent_warnings_off():
    """The agent logs each rejected command with the exception, whose traceback holds the Zenoh
    query: a log record kept by pytest's capture keeps the query alive, and the querier then
    waits for its timeout (a Timeout reply after the agent's). Nothing kept, no delay."""
    quiet = logging.getLogger("odocal.agent")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        yield
    finally:
        quiet.setLevel(level)


def test_agent_command_queryable_refuses_garbage_and_counts_it(node: Node) -> None:
    with _agent_warnings_off():
        _garbage_commands(node)


def _garbage_commands(node: Node) -> None:
    key = node.fb.keys.cmd("A")
    before = node.agent.info().bus_errors
    rng = np.random.default_rng(5)
    payloads = [bytes(rng.integers(0, 256, n, dtype=np.uint8)) for n in (0, 1, 7, 64, 300)]
    payloads += [B.encode(B.StopCmd())[:-3], B.encode(EXAMPLES[0]), msgspec.msgpack.encode([1])]
    payloads += [msgspec.msgpack.encode({**_raw(B.RunCmd(run_id="x", procedure="linear")),
                                         "laps": 99})]  # fmt: skip
    for data in payloads:
        replies = list(node.session.get(key, payload=data, timeout=5))
        assert len(replies) == 1 and replies[0].err is not None
        reply = B.decode(replies[0].err.payload.to_bytes(), B.CmdReply)
        assert reply.code == "bad_request", reply
    assert node.agent.info().bus_errors - before == len(payloads)
    assert node.agent.info().state == "idle"


# --- the coordinator before publishing ------------------------------------------------------------
FIELDS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")
LOW = {"wheel_radius_left_mm": 10.0, "wheel_radius_right_mm": 10.0, "half_wheelbase_mm": 30.0}
HIGH = {"wheel_radius_left_mm": 25.0, "wheel_radius_right_mm": 25.0, "half_wheelbase_mm": 60.0}


OUT_OF_BOUNDS = {
    "wheel_radius_left_mm": st.floats(max_value=9.999) | st.floats(min_value=25.001),
    "wheel_radius_right_mm": st.floats(max_value=9.999) | st.floats(min_value=25.001),
    "half_wheelbase_mm": st.floats(max_value=29.999) | st.floats(min_value=60.001),
}


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FIELDS), st.data())
def test_with_dimensions_refuses_out_of_bounds_naming_the_field(field: str, data) -> None:
    bad = data.draw(OUT_OF_BOUNDS[field] | st.just(math.nan), label=field)
    base = P.datasheet()
    dims = dict(zip(FIELDS, base.dimensions(), strict=True))
    dims[field] = bad
    with pytest.raises(P.ParamsError) as exc:
        base.with_dimensions(**dims, version=1, provenance=P.Provenance(source="calibration"))
    assert field in str(exc.value)


def _estimates(values: dict[str, float]) -> dict:
    return {
        "joint": {f: {"value": values[f], "se": 0.01, "ci95": [values[f] - 0.02, values[f] + 0.02]}
                  for f in FIELDS}
    }  # fmt: skip


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({**dict(zip(FIELDS, (16.1, 16.2, 70.0), strict=True))}, "half_wheelbase_mm"),
        ({**dict(zip(FIELDS, (9.0, 16.2, 42.0), strict=True))}, "wheel_radius_left_mm"),
        ({**dict(zip(FIELDS, (16.0, 19.5, 42.0), strict=True))}, "wheel_radius_right_mm"),
        ({**dict(zip(FIELDS, (16.0, 16.0, math.nan), strict=True))}, "half_wheelbase_mm"),
    ],
    ids=["L-too-long", "left-too-small", "radii-differ", "nan"],
)
def test_coordinator_refuses_an_out_of_bounds_estimate_before_publishing(
    node: Node, values, field
) -> None:
    before_store = node.store.params_history("fuzz", "A")
    before_robot = node.stored()
    published: list = []
    node.client.subscribe_params(published.append)
    with pytest.raises(RobotFailed, match=f"estimate refused.*{field}"):
        node.runner.apply("A", _estimates(values))
    assert node.store.params_history("fuzz", "A") == before_store  # nothing approved
    assert published == []  # nothing published
    assert node.stored() == before_robot  # nothing written


def test_coordinator_publishes_a_valid_estimate_and_the_robot_reads_it_back(node: Node) -> None:
    approved = node.runner.apply(
        "A", _estimates(dict(zip(FIELDS, (16.1, 16.25, 42.8), strict=True)))
    )
    assert approved.dimensions() == (16.1, 16.25, 42.8)
    assert node.store.latest_params("fuzz", "A") == approved
    assert node.agent.params_in_force is not None
    assert sp.params_to_wire(node.agent.params_in_force) == sp.params_to_wire(approved)
    assert node.stored()[1:4] == (16100, 16250, 42800)


# --- the agent before writing ---------------------------------------------------------------------
AGENT_BAD = {  # field: (a set below, a set above) its bounds, |left - right| <= 3 mm kept
    "wheel_radius_left_mm": ({"wheel_radius_left_mm": 9.99, "wheel_radius_right_mm": 12.0},
                             {"wheel_radius_left_mm": 25.01, "wheel_radius_right_mm": 23.0}),
    "wheel_radius_right_mm": ({"wheel_radius_left_mm": 12.0, "wheel_radius_right_mm": 9.99},
                              {"wheel_radius_left_mm": 23.0, "wheel_radius_right_mm": 25.01}),
    "half_wheelbase_mm": ({"half_wheelbase_mm": 29.99}, {"half_wheelbase_mm": 60.01}),
    "counts_per_rev": ({"counts_per_rev": 99.9}, {"counts_per_rev": 2000.1}),
}  # fmt: skip


def _unvalidated(**changes: float) -> P.RobotParams:
    """Built without the Meta bounds, as a careless client would (``RobotParams(...)`` checks
    only ``|left - right|``, in ``__post_init__``)."""
    base = msgspec.to_builtins(P.datasheet())
    base.update(version=7, **changes)
    return P.RobotParams(**{k: v for k, v in base.items() if k != "provenance"})


@pytest.mark.parametrize("field", list(AGENT_BAD))
@pytest.mark.parametrize("side", [0, 1], ids=["below", "above"])
def test_agent_refuses_out_of_bounds_parameters_in_process_and_on_the_bus(
    node: Node, field: str, side: int
) -> None:
    params = _unvalidated(**AGENT_BAD[field][side])
    before = node.stored()
    with pytest.raises(Refused) as exc:
        node.agent.write_params(params)
    assert exc.value.code == "out_of_bounds" and f"$.{field}" in exc.value.reason, exc.value
    reply = node.client.set_params("A", params)
    assert (reply.status, reply.code) == ("error", "out_of_bounds")
    assert f"$.params.{field}" in reply.reason, reply.reason
    assert node.stored() == before  # nothing written


def test_agent_refuses_radii_more_than_3_mm_apart(node: Node) -> None:
    """Such a set cannot even be constructed here; on the bus it is refused naming the field
    (also
    ``tests/agent/test_agent_bus.py::test_out_of_bounds_parameters_are_refused_with_the_reason``
    for a separate agent process)."""
    with pytest.raises(P.ParamsError, match="differs"):
        _unvalidated(wheel_radius_left_mm=13.0, wheel_radius_right_mm=16.1)
    before = node.stored()
    raw = _raw(B.SetParamsCmd(params=P.datasheet()))
    raw["params"]["wheel_radius_right_mm"] = 19.1
    with _agent_warnings_off():
        (reply,) = node.session.get(node.fb.keys.cmd("A"), payload=msgspec.msgpack.encode(raw))
    msg = B.decode(reply.err.payload.to_bytes(), B.CmdReply)
    assert msg.code == "out_of_bounds" and "wheel_radius_right_mm" in msg.reason
    assert "differs" in msg.reason
    assert node.stored() == before


# --- the firmware before storing ------------------------------------------------------------------
WIRE = ("wheel_radius_left_um", "wheel_radius_right_um", "half_wheelbase_um",
        "counts_per_rev_milli")  # fmt: skip
WIRE_RANGES = {
    "wheel_radius_left_um": (10_000, 25_000),
    "wheel_radius_right_um": (10_000, 25_000),
    "half_wheelbase_um": (30_000, 60_000),
    "counts_per_rev_milli": (100_000, 2_000_000),
}


class Robot:
    """A simulated robot on a ``sim://`` port opened with pyserial (virtual clock)."""

    def __init__(self, path: Path) -> None:
        self.port = serial.serial_for_url(
            f"sim://A?scenario={path}&clock=virtual&seed=77", timeout=2.0
        )
        self.dec = sp.FrameDecoder()
        self.seq = sp.SeqCounter(100)

    def ask(self, build) -> sp.Message:
        seq = self.seq()
        self.port.write(sp.encode(build(seq)))
        for _ in range(200):
            for m in self.dec.feed(self.port.read(1) + self.port.read(self.port.in_waiting)):
                if getattr(m, "ref_seq", None) in (seq, 0) and not isinstance(m, sp.Hello):
                    return m
        raise AssertionError("the robot did not answer")

    def params(self) -> tuple[int, ...]:
        p = self.ask(lambda s: sp.ParamsGet(seq=s))
        assert isinstance(p, sp.Params)
        return (p.version, *(getattr(p, f) for f in WIRE))

    def close(self) -> None:
        self.port.close()


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz-fw") / "one.toml"
    path.write_text(SCENARIO_ONE)
    r = Robot(path)
    yield r
    r.close()


def _set(version: int, wire: dict[str, int]):
    return lambda s: sp.ParamsSet(seq=s, version=version, **wire)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.sampled_from(WIRE),
    st.booleans(),
    st.integers(1, 10**6),
)
def test_firmware_refuses_out_of_bounds_params_set_and_keeps_the_old_set(
    robot: Robot, field: str, above: bool, by: int
) -> None:
    before = robot.params()
    lo, hi = WIRE_RANGES[field]
    wire = dict(zip(WIRE, before[1:], strict=True))
    wire[field] = min(hi + by, 2**31 - 1) if above else max(lo - by, -(2**31))
    if field.startswith("wheel_radius"):  # the other wheel follows, so only the bound is wrong
        other = WIRE[1] if field == WIRE[0] else WIRE[0]
        wire[other] = max(lo, min(hi, wire[field]))
    reply = robot.ask(_set(before[0] + 1, wire))
    assert isinstance(reply, sp.Error) and reply.code == sp.ErrorCode.PARAMS_OUT_OF_BOUNDS, reply
    assert robot.params() == before


def test_firmware_refuses_radii_more_than_3_mm_apart_and_bad_versions(robot: Robot) -> None:
    before = robot.params()
    wire = dict(zip(WIRE, before[1:], strict=True))
    reply = robot.ask(_set(before[0] + 1, {**wire, WIRE[0]: 13_000, WIRE[1]: 16_001}))
    assert isinstance(reply, sp.Error) and reply.code == sp.ErrorCode.PARAMS_OUT_OF_BOUNDS
    # a negative version cannot even be decoded: bad_frame, ref_seq 0 (untrusted)
    reply = robot.ask(_set(-1, wire))
    assert isinstance(reply, sp.Error) and reply.code == sp.ErrorCode.BAD_FRAME
    assert robot.params() == before


def test_firmware_accepts_the_exact_bounds(robot: Robot) -> None:
    before = robot.params()
    for pick in (0, 1):
        wire = {f: WIRE_RANGES[f][pick] for f in WIRE}
        reply = robot.ask(_set(before[0] + 1 + pick, wire))
        assert isinstance(reply, sp.Params), reply
        assert robot.params() == (before[0] + 1 + pick, *wire.values())
    wire = dict(zip(WIRE, before[1:], strict=True))
    assert isinstance(robot.ask(_set(before[0] + 3, wire)), sp.Params)


# --- scenario files -------------------------------------------------------------------------------
def _leaves() -> list[tuple[str, str, object]]:
    """(TOML table, key, msgspec type info) of every scalar scenario field a user can set."""
    out = []
    tables = (("nominal", S.Nominal), ("noise", S.Noise), ("tracks", S.Tracks),
              ("motion", S.Motion), ("sensors", S.Sensors), ("robot", S.RobotSpec))  # fmt: skip
    for table, cls in tables:
        for f in msgspec.inspect.type_info(cls).fields:
            t = f.type
            if isinstance(t, msgspec.inspect.UnionType):
                t = next(x for x in t.types if not isinstance(x, msgspec.inspect.NoneType))
            if isinstance(
                t, msgspec.inspect.FloatType | msgspec.inspect.IntType | msgspec.inspect.BoolType
            ):
                out.append((table, f.encode_name, t))
    return out


LEAVES = _leaves()
ROBOT = (
    'id = "A"\nwheel_radius_left_mm = 16.2\nwheel_radius_right_mm = 16.3\n'
    "half_wheelbase_mm = 42.9\n"
)


def _doc(table: str, key: str, value: str) -> tuple[str, str]:
    if table == "robot":
        body = "\n".join(ln for ln in ROBOT.splitlines() if not ln.startswith(f"{key} "))
        return f"seed = 1\n[[robot]]\n{body}\n{key} = {value}\n", f"$.robot[0].{key}"
    return f"seed = 1\n[{table}]\n{key} = {value}\n", f"$.{table}.{key}"


def test_every_scenario_field_is_covered() -> None:
    assert len(LEAVES) >= 40
    assert {t for t, _, _ in LEAVES} == {"nominal", "noise", "tracks", "motion", "sensors", "robot"}


@pytest.mark.parametrize(("table", "key", "info"), LEAVES, ids=[f"{t}.{k}" for t, k, _ in LEAVES])
def test_scenario_field_of_the_wrong_type_or_unit_is_named(table: str, key: str, info, tmp_path):
    wrong = ['"16.2 mm"', "[1.0, 2.0]", "{ value = 1.0 }", "1979-05-27"]
    if not isinstance(info, msgspec.inspect.BoolType):
        wrong.append("true")
    if isinstance(info, msgspec.inspect.IntType):
        wrong.append("10.5")
    if isinstance(info, msgspec.inspect.BoolType):
        wrong.append("1")
    else:
        low = info.ge if info.ge is not None else info.gt
        if low is not None:
            wrong.append(repr(low - 1))  # below its range
        high = info.le if info.le is not None else info.lt
        if high is not None:
            wrong.append(repr(high * 1000 + 1))  # e.g. metres typed as millimetres x 1000
    for value in wrong:
        text, path = _doc(table, key, value)
        with pytest.raises(S.ScenarioError) as exc:
            S.parse_scenario(text, source="bad.toml")
        msg = str(exc.value)
        assert path in msg and msg.startswith("bad.toml: "), (value, msg)
    # a file: the error names it too
    f = tmp_path / "bad.toml"
    f.write_text(_doc(table, key, wrong[0])[0])
    with pytest.raises(
        S.ScenarioError,
        match=r"bad\.toml: .*"
        + _doc(table, key, "")[1]
        .replace("[", r"\[")
        .replace("$", r"\$")
        .replace("]", r"\]")
        .replace(".", r"\."),
    ):
        S.load_scenario(f)


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=300))
def test_arbitrary_text_as_a_scenario_file_fails_cleanly(text: str, tmp_path_factory) -> None:
    path = tmp_path_factory.mktemp("scn") / "junk.toml"
    path.write_text(text, encoding="utf-8")
    try:
        S.load_scenario(path)
    except S.ScenarioError as exc:
        assert "junk.toml" in str(exc)


def test_a_scenario_file_that_is_not_utf8_is_named(tmp_path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes("seed = 1\ndescription = 'café'\n".encode("latin-1"))
    with pytest.raises(S.ScenarioError, match="latin1.toml"):
        S.load_scenario(path)


# --- measurement files ----------------------------------------------------------------------------
HEADER = "robot,run_id,x_mm,y_mm,theta_deg\n"
GOOD_ROW = "A,c1.A.baseline.umbmark.cw.00,12.5,-3.0,1.5\n"


@pytest.mark.parametrize(
    ("row", "field"),
    [
        ("A,r1,12.5mm,2.0,3.0", "x_mm"),
        ("A,r1,1.0,two,3.0", "y_mm"),
        ("A,r1,1.0,2.0,", "theta_deg"),
        ("A,r1,1.0,2.0", "theta_deg"),
        ("A,r1,1e400,2.0,3.0", "x_mm"),
        ("A,r1,1.0,2.0,3.0°", "theta_deg"),
    ],
)
def test_csv_measurement_of_the_wrong_type_names_line_and_field(tmp_path, row, field) -> None:
    path = tmp_path / "m.csv"
    path.write_text(HEADER + GOOD_ROW + row + "\n")
    with pytest.raises(ValueError, match=rf"m\.csv, line 3: .*\$\.{field}"):
        load_measurements(path)


@pytest.mark.parametrize(
    ("obj", "field"),
    [
        ({"x_mm": "12.5"}, "x_mm"),
        ({"y_mm": True}, "y_mm"),
        ({"theta_deg": [1.5]}, "theta_deg"),
        ({"robot": 3}, "robot"),
        ({"unit": "mm"}, "unit"),
    ],
)
def test_json_measurement_of_the_wrong_type_names_entry_and_field(tmp_path, obj, field) -> None:
    good = {"robot": "A", "run_id": "r1", "x_mm": 1.0, "y_mm": 2.0, "theta_deg": 3.0}
    path = tmp_path / "m.json"
    path.write_text(json.dumps([good, {**good, **obj}]))
    with pytest.raises(
        ValueError,
        match=r"m\.json: .*" + ("\\$\\[1\\]" if field == "unit" else rf"\$\[1\]\.{field}"),
    ):
        load_measurements(path)


def test_csv_with_a_wrong_header_is_refused(tmp_path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("robot,run,x,y,theta\n" + GOOD_ROW)
    with pytest.raises(ValueError, match="header must be robot,run_id,x_mm,y_mm,theta_deg"):
        load_measurements(path)


@pytest.mark.parametrize(
    "row",
    ["A,r1,nan,2.0,3.0", "A,r1,inf,2.0,3.0", "A,r1,1.0,2.0,720", ",r1,1.0,2.0,3.0", "A/b,r1,1,2,3"],
)
def test_csv_measurement_out_of_range_is_refused(tmp_path, row) -> None:
    path = tmp_path / "m.csv"
    path.write_text(HEADER + GOOD_ROW + row + "\n")
    with pytest.raises(ValueError, match=r"m\.csv, line 3"):
        load_measurements(path)


@pytest.mark.parametrize("data", [b'[{"robot": "A",', b"[NaN]", b"\xff["])
def test_malformed_json_measurement_file_names_the_file(tmp_path, data: bytes) -> None:
    path = tmp_path / "m.json"
    path.write_bytes(data)
    with pytest.raises(ValueError, match=r"m\.json"):
        load_measurements(path)
