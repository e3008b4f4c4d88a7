r"""The ``sim://`` URL of a simulated robot's serial port, and the serial faults it can carry.

``sim://<robot-id>?scenario=PATH&...`` (:class:`SimUrl`); the port itself is
:mod:`odocal.simswarm.protocol_sim`, the fleet behind it :mod:`odocal.simswarm.transport`.

URL query parameters
--------------------
``scenario``
    A scenario file path, or the name of a shipped example (``default``, ``seed-fleet``,
    ``large``, ...; :func:`odocal.simswarm.scenario_files.example_scenarios`). Default ``default``.
``seed``
    Override the scenario's seed.
``clock``
    ``realtime`` (default): a background thread advances simulated time paced to the wall
    clock times ``speed``; read timeouts are wall-clock seconds, as with hardware.
    ``virtual``: simulated time advances only while **every** open port of the fleet is blocked
    in ``read()`` (or polls ``in_waiting`` twice in a row and finds nothing); read timeouts are
    *simulated* seconds. Given the same host behaviour this is fully deterministic and runs as
    fast as the machine allows. A port that is open but never read stalls the fleet.
``quantum_ms``
    Virtual clock only: the time quantum (a multiple of the control period; default one
    control period). Bytes a robot sends of its own accord (telemetry, events, results) reach
    the host, and read timeouts expire, at the end of the quantum they fall in: up to one
    quantum late in simulated time, never early. The reply to a host write is delivered at the
    control period it is sent in, so request → reply latency is the firmware's, as on a wire.
    A bigger quantum means fewer hand-offs between the clock and the host threads (temporal
    decoupling, as in SystemC's quantum keeper); the simulated fleet behind ``odocal-sim
    run`` uses 1 s.
``speed``
    Real-time factor of the realtime clock; ``max`` = as fast as possible while a robot is
    busy (an idle fleet rests at real-time pace until the host writes, so it does not burn a
    core). Default: 1 when the scenario's ``motion.realtime`` is true, else ``max``.
``loss``, ``flip``
    Per-byte probability that a byte is lost / has one bit flipped, both directions.
``unplug_at``, ``replug_at``
    Simulated times (s) at which the USB cable is pulled and plugged back. While unplugged,
    I/O on an open port raises :class:`serial.SerialException` (as a vanished
    ``/dev/ttyACM0`` does) and ``open()`` fails; the robot keeps running on its battery and
    what it sends meanwhile is lost. The port's ``unplug()`` / ``replug()``
    (:class:`odocal.simswarm.protocol_sim.Serial`) do the same on demand.
``hands_off``
    ``1``: the fleet's hands-off station mode (:class:`~odocal.simswarm.fleet.Fleet`: every run
    on the station, a robot placed only for a run with ``start_on_button`` or when never
    placed). Default ``0``.
``fault_seed``
    Seed of the fault generator (default: the scenario seed); each robot draws from its own
    stream ``SeedSequence(fault_seed, spawn_key=(4, index))``.
``shard``
    ``K/N``: this process simulates only the K-th of N shards of the scenario's robots (every
    N-th robot from the K-th, :func:`shard_ids`), each robot with its true dimensions from the
    whole scenario; several ``odocal-sim run --shard K/N`` share one fleet on one bus. The
    noise a robot draws depends on its place in its shard: a sharded fleet is reproducible
    for the same N, not run for run the same as the unsharded one.

"""

from __future__ import annotations

import urllib.parse
from pathlib import Path

import msgspec
import numpy as np
from serial.serialutil import SerialException

from odocal.schemas import scenario as S
from odocal.simswarm.scenario_files import example_scenarios

FAULT_STREAM = 4
_PARAMS = {"scenario", "seed", "clock", "speed", "loss", "flip", "unplug_at", "replug_at"}
_PARAMS |= {"fault_seed", "quantum_ms", "hands_off", "shard"}


def corrupt(data: bytes, rng: np.random.Generator, loss: float, flip: float) -> bytes:
    """Apply byte loss and single-bit flips (one uniform draw per byte per fault kind)."""
    if not data or (loss <= 0 and flip <= 0):
        return data
    a = np.frombuffer(data, np.uint8).copy()
    if flip > 0:
        hit = rng.random(a.size) < flip
        if hit.any():
            bits = rng.integers(0, 8, int(hit.sum()))
            a[hit] ^= (np.uint8(1) << bits.astype(np.uint8)).astype(np.uint8)
    if loss > 0:
        a = a[rng.random(a.size) >= loss]
    return a.tobytes()


def fault_rng(seed: int, index: int) -> np.random.Generator:
    """The fault stream of robot ``index``: ``SeedSequence(seed, spawn_key=(4, index))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(FAULT_STREAM, index)))


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` → ``(K, N)`` with ``1 <= K <= N``; ``""`` → ``(1, 1)``."""
    if not text:
        return 1, 1
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise SerialException(f"shard: expected K/N, got {text!r}") from None
    if not 1 <= k <= n:
        raise SerialException(f"shard: expected 1 <= K <= N, got {text!r}")
    return k, n


def shard_ids(ids: list[str], shard: str) -> list[str]:
    """The robots of shard ``"K/N"`` of ``ids``: every N-th from the K-th (all for ``""``)."""
    k, n = parse_shard(shard)
    return ids[k - 1 :: n]


def default_speed(scenario: S.Scenario) -> float:
    """1 (real time) if the scenario's ``motion.realtime`` is set, else 0 (as fast as possible)."""
    return 1.0 if scenario.motion.realtime else 0.0


def resolve_scenario(name: str) -> Path:
    """A scenario path from a path or the name of a shipped example."""
    p = Path(name)
    if p.suffix == ".toml" or "/" in name or p.exists():
        if not p.exists():
            raise SerialException(f"scenario file {name!r} not found")
        return p.resolve()
    examples = example_scenarios()
    if name not in examples:
        raise SerialException(
            f"unknown scenario {name!r}: neither a file nor a packaged scenario "
            f"({', '.join(examples)})"
        )
    return examples[name]


class SimUrl(msgspec.Struct, frozen=True, kw_only=True):
    """A parsed ``sim://`` URL."""

    robot_id: str
    scenario: str = "default"
    seed: int | None = None
    clock: str = "realtime"
    speed: float | None = None  # 0 = as fast as possible; None: the scenario's choice
    loss: float = 0.0
    flip: float = 0.0
    unplug_at: float | None = None
    replug_at: float | None = None
    fault_seed: int | None = None
    quantum_ms: int | None = None
    hands_off: bool = False
    shard: str = ""

    @classmethod
    def parse(cls, url: str) -> SimUrl:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme.lower() != "sim" or not parts.netloc:
            raise SerialException(f"expected sim://<robot-id>?scenario=...: got {url!r}")
        q = {k: v[-1] for k, v in urllib.parse.parse_qs(parts.query, True).items()}
        unknown = set(q) - _PARAMS
        if unknown:
            raise SerialException(f"sim://: unknown option {sorted(unknown)[0]!r}")
        try:
            if q.get("speed") in ("max", "inf"):
                q["speed"] = "0"
            return msgspec.convert({"robot_id": parts.netloc, **q}, cls, strict=False)
        except msgspec.ValidationError as exc:
            raise SerialException(f"sim://: {exc}") from None
