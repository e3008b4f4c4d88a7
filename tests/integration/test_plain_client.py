"""A client that knows only the README's bus protocol section: plain zenoh-python and a
schema-less MessagePack codec. It must NOT import odocal.

It connects (as a Zenoh client) to a simulated fleet started with
``odocal-sim run default --listen tcp/127.0.0.1:0`` in another process, drives it with
hand-built command maps, and decodes every message type odocal publishes or replies, checking
each payload's ``schema`` against its encoding and its fields against the README's tables.
"""

from __future__ import annotations

import ast
import json
import queue
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import zenoh

try:  # any MessagePack library will do; msgspec's is used schema-less when msgpack is absent
    import msgpack

    def pack(obj) -> bytes:
        return msgpack.packb(obj)

    def unpack(data: bytes):
        return msgpack.unpackb(data)
except ImportError:
    import msgspec

    pack = msgspec.msgpack.encode
    unpack = msgspec.msgpack.decode

FLEET = "plain"
PREFIX = f"odocal/{FLEET}"

# --- the README's tables ---------------------------------------------------------------------
PARAMS = {"wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm",
          "counts_per_rev", "version", "provenance"}  # fmt: skip
PROVENANCE = {"source", "estimator", "campaign", "run_ids"}
LINK = {"port", "state", "frames_rx", "frames_tx", "dropped", "reconnects", "last_error"}
SEGMENT = {"index", "kind", "delta_left", "delta_right", "duration_ms"}
TICK = {"t_ms", "counts_left", "counts_right", "mask"}
CROSSING = {"fix", "line", "sensor", "counts_left", "counts_right"}
FIELDS = {
    "RobotInfo/1": {"robot_id", "fleet", "agent_version", "firmware_version",
                    "protocol_version", "edition", "state", "params", "link", "current_run_id",
                    "runs_completed", "runs_aborted", "bus_errors", "t_unix_s"},
    "CmdReply/1": {"status", "command", "robot_id", "code", "reason", "run_id", "serial_run_id",
                   "params", "t_unix_s"},
    "TelemetryBatch/1": {"robot_id", "run_id", "batch_seq", "t_ms", "counts_left",
                         "counts_right", "x_mm", "y_mm", "theta_rad", "sensors", "t_unix_s"},
    "RunEvent/1": {"robot_id", "run_id", "kind", "event_seq", "t_ms", "counts_left",
                   "counts_right", "tick_mask", "segment_index", "abort_reason", "params",
                   "detail", "t_unix_s"},
    "RunResult/1": {"robot_id", "fleet", "run_id", "serial_run_id", "procedure", "direction",
                    "laps", "speed_mm_s", "size_mm", "status", "abort_reason", "detail",
                    "segments", "ticks", "crossings", "n_segments_reported", "x_mm", "y_mm",
                    "theta_rad", "distance_mm", "counts_start_left", "counts_start_right",
                    "counts_end_left", "counts_end_right", "params", "params_version",
                    "t_start_ms", "t_end_ms", "frames_dropped", "requested_unix_s",
                    "started_unix_s", "ended_unix_s"},
    "Measurement/1": {"robot_id", "run_id", "x_mm", "y_mm", "theta_deg", "source", "sd_xy_mm",
                      "sd_theta_deg", "note", "t_unix_s"},
    "MeasurementAck/1": {"robot_id", "run_id", "status", "code", "reason", "campaign_id",
                         "measured_unix_s", "t_unix_s"},
    "TruthBatch/1": {"robot_id", "run_id", "batch_seq", "track", "t_ms", "x_mm", "y_mm",
                     "theta_rad", "t_unix_s"},
    "ApprovedParams/1": {"robot_id", "params", "campaign_id", "note", "approved_unix_s"},
    "CampaignProgress/1": {"campaign_id", "fleet", "phase", "state", "runs_done", "runs_total",
                           "robots", "message", "t_unix_s"},
}  # fmt: skip

# the coordinator's publications, made here by a small odocal program (not by this module)
COORDINATOR = textwrap.dedent(
    """
    import sys
    from odocal.agent import busclient as BC, zsession as Z
    from odocal.schemas import bus as B
    s = Z.open_session(Z.make_config(mode="client", connect=[sys.argv[1]]))
    bus = BC.BusClient(s, "plain")
    for m in B.examples():
        if isinstance(m, B.CampaignProgress):
            pub = bus.publisher(bus.keys.progress(m.campaign_id), B.CampaignProgress)
        elif isinstance(m, B.ApprovedParams):
            pub = bus.publisher(bus.keys.params("nobody"), B.ApprovedParams)
            m = B.ApprovedParams(robot_id="nobody", params=m.params, campaign_id="c1")
        elif isinstance(m, B.MeasurementAck):
            pub = bus.publisher(bus.keys.measure_ack(m.robot_id), B.MeasurementAck)
        else:
            continue
        assert pub.wait_matching(10)
        pub.put(m)
    Z.close_session(s)
    """
)


def test_this_client_does_not_import_odocal() -> None:
    tree = ast.parse(Path(__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not {m for m in imported if m.split(".")[0] == "odocal"}
    assert {"zenoh"} <= imported


def check(payload: bytes, encoding: str) -> dict:
    """Decode as the README says; assert schema, encoding and the field set."""
    msg = unpack(payload)
    assert isinstance(msg, dict), msg
    schema = msg.pop("schema")
    assert encoding == f"application/msgpack;schema={schema}"
    assert set(msg) == FIELDS[schema], (schema, set(msg) ^ FIELDS[schema])
    params = msg.get("params")
    if params is not None:
        assert set(params) == PARAMS and set(params["provenance"]) == PROVENANCE
    if schema == "RobotInfo/1":
        assert set(msg["link"]) == LINK
    if schema == "RunResult/1":
        assert all(set(s) == SEGMENT for s in msg["segments"])
        assert all(set(t) == TICK for t in msg["ticks"])
        assert all(set(c) == CROSSING for c in msg["crossings"])
    msg["schema"] = schema
    return msg


def plain_config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def start_fleet() -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "odocal.simswarm.cli", "run", "default", "--fleet", FLEET,
         "--listen", "tcp/127.0.0.1:0", "--log-level", "warning"],
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("odocal-sim: listening on tcp/127.0.0.1:"), line
    return proc, line.split()[-1]


def test_a_plain_client_decodes_every_message_type() -> None:
    proc, endpoint = start_fleet()
    seen: dict[str, dict] = {}
    samples: queue.Queue = queue.Queue()
    alive: queue.Queue = queue.Queue()
    session = zenoh.open(plain_config(endpoint))
    keep: list = []
    try:
        keep += [
            session.liveliness().declare_subscriber(
                f"{PREFIX}/robot/*/alive", lambda s: alive.put(str(s.key_expr)), history=True
            ),
            session.declare_subscriber(f"{PREFIX}/**", lambda s: samples.put(
                (str(s.key_expr), s.payload.to_bytes(), str(s.encoding)))),
        ]  # fmt: skip
        robots = set()
        while len(robots) < 3:
            robots.add(alive.get(timeout=30).split("/")[3])
        assert robots == {"r00", "r01", "r02"}

        def query(key: str, payload=None) -> tuple[bool, dict]:
            replies = list(session.get(key, payload=payload, timeout=10))
            assert len(replies) == 1
            r = replies[0]
            sample = r.ok if r.ok is not None else r.err
            return r.ok is not None, check(sample.payload.to_bytes(), str(sample.encoding))

        ok, info = query(f"{PREFIX}/robot/r00/info")
        assert ok and info["robot_id"] == "r00" and info["state"] == "idle"
        seen["RobotInfo/1"] = info

        cmd = {"schema": "RunCmd/1", "run_id": "plain-u1", "procedure": "umbmark",
               "direction": "cw", "laps": 1, "speed_mm_s": 120}  # fmt: skip
        ok, reply = query(f"{PREFIX}/robot/r00/cmd", pack(cmd))
        assert ok and reply["status"] == "accepted" and reply["run_id"] == "plain-u1", reply
        seen["CmdReply/1"] = reply

        wide = {"wheel_radius_left_mm": 16.0, "wheel_radius_right_mm": 16.0,
                "half_wheelbase_mm": 75.0, "counts_per_rev": 358.3}  # fmt: skip
        ok, refused = query(f"{PREFIX}/robot/r01/cmd", pack({"schema": "SetParamsCmd/1",
                                                               "params": wide}))  # fmt: skip
        assert not ok and refused["code"] == "out_of_bounds"
        assert "half_wheelbase_mm" in refused["reason"]

        # a parameter push, written by this client from the README alone
        approved = {"schema": "ApprovedParams/1", "robot_id": "r02", "campaign_id": "plain",
                    "params": {**wide, "half_wheelbase_mm": 42.93, "version": 7}}  # fmt: skip
        own = f"{PREFIX}/params/r02"
        enc = zenoh.Encoding("application/msgpack;schema=ApprovedParams/1")
        pub = session.declare_publisher(own, encoding=enc)
        matched = queue.Queue()
        listener = pub.declare_matching_listener(lambda st: matched.put(st.matching))
        if not pub.matching_status.matching:
            assert matched.get(timeout=10)
        pub.put(pack(approved))
        keep += [pub, listener]

        subprocess.run([sys.executable, "-c", COORDINATOR, endpoint], check=True, timeout=60)

        in_force = None
        end = time.monotonic() + 60
        wanted = {"TelemetryBatch/1", "RunEvent/1", "RunResult/1", "Measurement/1",
                  "MeasurementAck/1", "TruthBatch/1", "ApprovedParams/1",
                  "CampaignProgress/1"}  # fmt: skip
        while (not wanted <= set(seen) or in_force is None) and time.monotonic() < end:
            key, payload, enc = samples.get(timeout=max(0.1, end - time.monotonic()))
            if key == own:
                continue  # our own push, delivered locally too
            msg = check(payload, enc)
            seen.setdefault(msg["schema"], msg)
            if msg["schema"] == "RunResult/1" and msg["run_id"] == "plain-u1":
                seen["RunResult/1"] = msg
            if (msg["schema"], msg.get("kind"), msg.get("robot_id")) == (
                "RunEvent/1",
                "params_in_force",
                "r02",
            ) and msg["params"]["version"] == 7:
                in_force = msg
        assert wanted <= set(seen), wanted - set(seen)
        assert set(seen) == set(FIELDS)
        result = seen["RunResult/1"]
        assert result["status"] == "completed" and result["direction"] == "cw"
        assert in_force is not None and in_force["params"]["half_wheelbase_mm"] == 42.93
        tele = seen["TelemetryBatch/1"]
        assert len(tele["t_ms"]) == len(tele["sensors"]) and len(tele["sensors"][0]) == 5
        meas = seen["Measurement/1"]
        assert meas["source"] == "simulator" and isinstance(meas["theta_deg"], float)
    finally:
        keep.clear()
        close(session)
        proc.terminate()
        assert proc.wait(20) == 0


def close(session: zenoh.Session) -> None:
    """Close, then let zenoh-python's callback threads finish before the interpreter exits."""
    session.close()
    for thread in threading.enumerate():
        if "pyo3-closure" in thread.name:
            thread.join(2.0)
