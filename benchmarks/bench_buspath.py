"""The agent → coordinator path against bare zenoh-python on the same payloads.

Two processes, as in a campaign: this one is the coordinator's side (a peer listening on a
free loopback port), the other publishes. For each message kind the same bytes travel both
ways:

* **odocal**: the publisher is the agent's own :class:`~odocal.agent.busclient.TypedPublisher`
  (the message's QoS, as :class:`~odocal.agent.endpoints.RobotEndpoints` declares it; every
  message built as a ``msgspec`` struct and encoded on the way out, as the agent does; a
  telemetry batch from the 50-sample columns an agent's buffer holds when it flushes, built
  once, since filling them is the serial side's work), the
  receiver the coordinator's
  :class:`~odocal.coordinator.fleet_bus.FleetBus` (one ordered subscriber on ``robot/*/*``,
  the key's robot checked against the payload's, the payload decoded and validated against
  its schema, handed to the hooks: here a counter);
* **bare**: a zenoh-python publisher putting the same bytes, pre-encoded, with the same QoS,
  and a zenoh-python subscriber reading each payload's bytes and counting: subscribed as the
  coordinator subscribes (``bare/*/*``, one subscriber over every robot's keys) and, for
  comparison, to the one robot's exact key (``bare_exact``), which Zenoh delivers with about
  3 µs less work per sample.

Messages: ``TelemetryBatch`` of 50 samples (what an agent sends at 10 Hz telemetry every 5 s of
robot time; DROP) and ``RunEvent`` (a tick; BLOCK). Figures per kind: **throughput** (messages
delivered per second while the publisher puts as fast as it can for a window; samples per
second for telemetry), **latency** (publisher's ``time.time()`` at the put to the receiver's
at the callback, same host clock, at a paced 200 messages per second: the median and the 99th
percentile) and the **overhead** ratios odocal / bare (throughput: bare / odocal; latency:
odocal / bare). Target: at most 2.

``--quick``: 1 s windows, 200 latency samples. ``python -m benchmarks.bench_buspath
[--quick]`` prints the figures as JSON.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import subprocess
import sys
import textwrap
import threading
import time

import msgspec

from benchmarks import Figure, benchmark
from odocal.agent import zsession as Z
from odocal.coordinator.fleet_bus import FleetBus

FLEET = "buspath"
ROBOT = "p00"

# The publisher process: argv = endpoint, path (odocal|bare), kind, mode (flood|paced), seconds,
# count, fleet, robot. It prints "ready" once a subscriber matches, waits for a line, publishes,
# prints "done N", waits for a line and exits.
_PUBLISHER = textwrap.dedent(
    """
    import struct, sys, time, zenoh
    from odocal.agent import zsession as Z
    from odocal.agent.busclient import TypedPublisher
    from odocal.schemas import bus as B, keys as K
    endpoint, path, kind, mode, seconds, count, fleet, robot = sys.argv[1:9]
    seconds, count = float(seconds), int(count)
    s = Z.open_session(Z.make_config(connect=[endpoint], listen=[]))
    keys = K.Keys(fleet)
    if kind == "telemetry":  # the agent's own publishers, with its QoS (RobotEndpoints')
        pub = TypedPublisher(s, keys.telemetry(robot), B.TelemetryBatch)
    else:
        pub = TypedPublisher(s, keys.event(robot), B.RunEvent)
    RUN = f"c.{robot}.baseline.linear.ccw.00"
    n = 50  # the columns an agent's TelemetryBuffer holds when it flushes (built once here:
    # filling them is the serial side's work, not the bus's)
    COLUMNS = dict(t_ms=list(range(0, 100 * n, 100)), counts_left=list(range(n)),
                   counts_right=list(range(n)), x_mm=[0.001 * k for k in range(n)],
                   y_mm=[0.002 * k for k in range(n)], theta_rad=[1e-4 * k for k in range(n)],
                   sensors=[[12, 480, 990, 470, 15] for _ in range(n)])
    def message(i, stamp):
        if kind == "telemetry":  # what TelemetryBuffer.flush builds, then encoded by put()
            return B.TelemetryBatch(robot_id=robot, run_id=RUN, batch_seq=i, t_unix_s=stamp,
                                    **COLUMNS)
        return B.RunEvent(robot_id=robot, run_id=RUN, kind="tick", event_seq=i,
                          t_ms=1000 + i, counts_left=i, counts_right=i, tick_mask=1,
                          t_unix_s=stamp)
    if path == "bare":
        cc = zenoh.CongestionControl.DROP if kind == "telemetry" else zenoh.CongestionControl.BLOCK
        raw = s.declare_publisher(f"bare/{robot}/{kind}", congestion_control=cc,
                                  priority=zenoh.Priority.DATA)
        blob = bytearray(B.encode(message(0, 0.0)))
        def put(i):  # the same bytes; the send time in the first 8
            blob[:8] = struct.pack("<d", time.time())
            raw.put(bytes(blob))
        while not raw.matching_status.matching:
            time.sleep(0.01)
    else:
        def put(i):
            pub.put(message(i, time.time()))
        pub.wait_matching(30)
    print("ready", flush=True)
    sys.stdin.readline()  # go
    i, end = 0, time.monotonic() + seconds
    period = 1.0 / 200
    next_t = time.monotonic()
    while (time.monotonic() < end) if mode == "flood" else (i < count):
        put(i)
        i += 1
        if mode == "paced":
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
    print("done", i, flush=True)
    sys.stdin.readline()
    pub.undeclare()
    Z.close_session(s)
    """
)


class _Stamp(msgspec.Struct):
    """The one field the ``bulk`` path's counter reads of a batch (msgspec skips the rest)."""

    t_unix_s: float = 0.0


_STAMP = msgspec.msgpack.Decoder(_Stamp)


class _Receiver:
    """Counts what arrives and, with ``stamps``, the one-way delays (ms)."""

    def __init__(self) -> None:
        self.count = 0
        self.samples = 0
        self.delays: list[float] = []
        self.lock = threading.Lock()

    def got(self, stamp: float | None, samples: int) -> None:
        """One message of ``samples`` samples; ``stamp`` its send time (``None``: count only)."""
        now = time.time()
        with self.lock:
            self.count += 1
            self.samples += samples
            if stamp is not None:
                self.delays.append(1000.0 * (now - stamp))


def _publisher(endpoint: str, path: str, kind: str, mode: str, seconds: float, count: int):
    proc = subprocess.Popen(
        [sys.executable, "-c", _PUBLISHER, endpoint, path, kind, mode, str(seconds), str(count),
         FLEET, ROBOT],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline().strip()
    if line != "ready":
        proc.kill()
        raise RuntimeError(f"publisher did not start: {line!r}")
    return proc


def _one(session, fb: FleetBus, path: str, kind: str, mode: str, seconds: float, count: int):
    """One publisher run; (messages, samples, elapsed s, delays ms, sent)."""
    import struct

    rx = _Receiver()
    sub = None
    timed = mode == "paced"  # read the send stamps (flood: count only, on every path)
    if path == "bulk":  # what the coordinator does with telemetry now: hand it on undecoded

        def hook(_topic, _key, data, _encoding) -> None:
            rx.got(_STAMP.decode(data).t_unix_s if timed else None, 50)

        fb.on_bulk.append(hook)
    elif path == "odocal":
        if kind == "telemetry":
            hook = lambda b: rx.got(b.t_unix_s, len(b.t_ms))  # noqa: E731
            fb.on_telemetry.append(hook)
        else:
            hook = lambda e, _raw: rx.got(e.t_unix_s, 1)  # noqa: E731
            fb.on_event.append(hook)
    else:

        def on_sample(sample) -> None:
            data = sample.payload.to_bytes()
            stamp = struct.unpack_from("<d", data)[0] if timed else None
            rx.got(stamp, 50 if kind == "telemetry" else 1)

        # the coordinator's shape (one subscriber over every robot's keys) or one robot's key
        key = f"bare/{ROBOT}/{kind}" if path == "bare_exact" else "bare/*/*"
        sub = session.declare_subscriber(key, on_sample)
    publisher = "bare" if path in BARE else "odocal"
    proc = _publisher(fb_endpoint(session), publisher, kind, mode, seconds, count)
    try:
        t0 = time.perf_counter()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        sent = int(proc.stdout.readline().split()[1])
        elapsed = time.perf_counter() - t0
        deadline = time.monotonic() + 10
        while rx.count < sent and time.monotonic() < deadline and mode == "paced":
            time.sleep(0.01)
        time.sleep(0.2)  # what is still in flight
        proc.stdin.write("bye\n")
        proc.stdin.flush()
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
        if sub is not None:
            sub.undeclare()
        elif path == "bulk":
            fb.on_bulk.remove(hook)
        elif kind == "telemetry":
            fb.on_telemetry.remove(hook)
        else:
            fb.on_event.remove(hook)
    with rx.lock:
        return rx.count, rx.samples, elapsed, list(rx.delays), sent


#: Receiving paths per message kind, bare zenoh-python last. Telemetry: ``odocal`` decodes and
#: validates each batch in the receiver (a typed hook); ``bulk`` is what ``run-fleet`` does now,
#: handing the payload on undecoded to the recording process (``FleetBus.on_bulk``), which
#: decodes it there. ``bare`` subscribes as the coordinator does, one subscriber over every
#: robot's keys (``bare/*/*``); ``bare_exact`` to the one robot's key, which Zenoh delivers
#: cheaper (no per-sample key resolution): the target is set against ``bare``, the ratio to
#: ``bare_exact`` is reported beside it.
BARE = ("bare", "bare_exact")
PATHS = {
    "telemetry": ("odocal", "bulk", *BARE),
    "event": ("odocal", *BARE),
}


def fb_endpoint(session) -> str:
    return Z.listen_locators(session)[0]


def _p(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))] if v else float("nan")


def measure(quick: bool = False) -> dict:
    """Every figure as a plain dict (also what ``main`` prints)."""
    window = 1.0 if quick else 3.0
    n_lat = 200 if quick else 1000
    repeats = 1 if quick else 3
    session = Z.open_session(Z.loopback_config())
    fb = FleetBus(session, FLEET)
    out: dict = {}
    try:
        for kind, paths in PATHS.items():
            for path in paths:
                rates, samples, drops = [], [], []
                for _ in range(repeats):
                    n, s, dt, _, sent = _one(session, fb, path, kind, "flood", window, 0)
                    rates.append(n / dt)
                    samples.append(s / dt)
                    drops.append(1 - n / max(1, sent))
                _, _, _, delays, _ = _one(session, fb, path, kind, "paced", 0, n_lat)
                out[f"{kind}.{path}"] = {
                    "msgs_per_s": rates, "samples_per_s": samples, "dropped": drops,
                    "latency_median_ms": statistics.median(delays) if delays else None,
                    "latency_p99_ms": _p(delays, 0.99), "latency_n": len(delays),
                }  # fmt: skip
    finally:
        fb.close()
        Z.close_session(session)
    for kind, paths in PATHS.items():
        for path, bare in itertools.product(paths[: -len(BARE)], BARE):
            o, b = out[f"{kind}.{path}"], out[f"{kind}.{bare}"]
            out[f"{kind}.{_overhead_name(path, bare)}"] = {
                "throughput": statistics.median(b["msgs_per_s"])
                / statistics.median(o["msgs_per_s"]),
                "latency_median": o["latency_median_ms"] / b["latency_median_ms"],
                "latency_p99": o["latency_p99_ms"] / b["latency_p99_ms"],
            }
    return out


def _overhead_name(path: str, bare: str) -> str:
    """``overhead`` (odocal against bare), ``overhead_bulk``, ``..._vs_exact``."""
    name = "overhead" if path == "odocal" else f"overhead_{path}"
    return name if bare == "bare" else f"{name}_vs_exact"


@benchmark("buspath", "agent -> coordinator through odocal's bus code against bare zenoh-python")
def run(quick: bool) -> list[Figure]:
    out = measure(quick)
    figs: list[Figure] = []
    for kind, paths in PATHS.items():
        qos = "DROP" if kind == "telemetry" else "BLOCK"
        for path in paths:
            d = out[f"{kind}.{path}"]
            prm = {"message": kind, "path": path, "qos": qos}
            figs.append(Figure("msgs_per_s", "msg/s", d["msgs_per_s"], prm))
            if kind == "telemetry":
                figs.append(Figure("samples_per_s", "samples/s", d["samples_per_s"], prm))
            figs.append(Figure("dropped_fraction", "fraction", d["dropped"], prm, False))
            lat = {**prm, "rate_per_s": 200, "n": d["latency_n"]}
            figs.append(Figure("latency_median", "ms", [d["latency_median_ms"]], lat, False))
            figs.append(Figure("latency_p99", "ms", [d["latency_p99_ms"]], lat, False))
        for path, bare in itertools.product(paths[: -len(BARE)], BARE):
            note = (
                "odocal's cost over bare zenoh-python on the same bytes and key shape; target <= 2"
                if bare == "bare"
                else "against a bare subscriber on the one robot's key (no target)"
            )
            for name, value in out[f"{kind}.{_overhead_name(path, bare)}"].items():
                figs.append(Figure(f"overhead_{name}", "ratio", [value],
                                   {"message": kind, "path": path, "against": bare}, False,
                                   note=note))  # fmt: skip
    return figs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    a = p.parse_args(argv)
    print(json.dumps(measure(a.quick), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
