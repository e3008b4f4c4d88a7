r"""A run's samples as the recording draws them, and packed for the store.

:class:`RunData` holds one run's telemetry (robot time, cumulative encoder counts, the robot's
own odometry, the five line-sensor readings) and, in simulation, its ground truth. The live
view builds it from the bus batches (:meth:`RunData.from_batches`) and draws it
(:mod:`.replay`); :meth:`RunData.pack` turns it into the bounded body the store keeps per run
(``telemetry`` table), from which :mod:`.replay` draws the same run again after a resume or
for ``report --rerun save``.

Packing
-------
Every column is an integer in the wire's fixed point — ms, counts, µm and µrad (the robot's
odometry is exact: the agent's ``x_mm`` is ``x_um / 1000``; ground truth is rounded to 1 µm /
1 µrad), sensor readings 0–1000 — stored as little-endian int64 **differences** from the
previous sample (small numbers), as byte planes (every value's lowest byte, then every second
byte, ...: runs of zeros), compressed with zlib (level 3: as small as level 6 on these data,
and faster: ≈ 0.5 ms for a 300-sample run), behind the 4-byte magic :data:`MAGIC` and a
MessagePack header. A simulated run with its 20 Hz ground truth takes 26–28 bytes per
telemetry sample (docs/faults.md). Bounded: at most :data:`MAX_SAMPLES` samples of each kind
are kept (every k-th sample of a longer run, ``stride`` k), so a body is at most ≈ 3.6 MB
before compression and always under the store's ``MAX_TELEMETRY_BYTES``.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgspec
import numpy as np

from odocal.schemas import bus

#: Samples of each kind (telemetry, truth) a packed run keeps at most.
MAX_SAMPLES = 30_000
MAGIC = b"ORD1"
_TEL = ("t_ms", "counts_left", "counts_right", "x_um", "y_um", "theta_urad",
        "dn1", "dn2", "dn3", "dn4", "dn5")  # fmt: skip
_TRUTH = ("truth_t_ms", "truth_x_um", "truth_y_um", "truth_theta_urad")
_MAX_BODY = 8 * (len(_TEL) + len(_TRUTH)) * MAX_SAMPLES + 4096  # decompressed, at most


class _Header(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    robot_id: str
    run_id: str
    serial_run_id: int
    n: int
    m: int
    stride: int
    truth_stride: int
    truth_track: str


class RunDataError(ValueError):
    """A packed body that is not one (wrong magic, truncated, inconsistent)."""


def _ints(a: np.ndarray, scale: float = 1.0) -> np.ndarray:
    return np.rint(np.asarray(a, float) * scale).astype(np.int64)


@dataclass(frozen=True)
class RunData:
    """One run's samples (see the module docstring). Arrays are read-only by convention.

    ``t_ms`` (n,) robot time; ``counts`` (n, 2) left/right; ``odom`` (n, 3) ``(x_mm, y_mm,
    θ_rad)`` relative to the run's start; ``sensors`` (n, 5) 0–1000; ``truth_t_ms`` (m,) and
    ``truth_xyth`` (m, 3) in the frame of ``truth_track``; ``stride``/``truth_stride``: every
    how-many-th sample was kept.
    """

    robot_id: str
    run_id: str
    serial_run_id: int
    t_ms: np.ndarray
    counts: np.ndarray
    odom: np.ndarray
    sensors: np.ndarray
    truth_t_ms: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    truth_xyth: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    truth_track: str = ""
    stride: int = 1
    truth_stride: int = 1

    @property
    def n(self) -> int:
        return len(self.t_ms)

    @classmethod
    def from_batches(
        cls,
        result: bus.RunResult,
        telemetry: Sequence[bus.TelemetryBatch],
        truth: Sequence[bus.TruthBatch] = (),
    ) -> RunData | None:
        """The run's samples in time order (``None`` without telemetry), thinned to
        :data:`MAX_SAMPLES`."""
        if not telemetry:
            return None
        t = np.concatenate([np.asarray(b.t_ms, np.int64) for b in telemetry])
        order = np.argsort(t, kind="stable")

        def col(name: str) -> np.ndarray:
            return np.concatenate([np.asarray(getattr(b, name), float) for b in telemetry])

        sensors = np.concatenate([np.asarray(b.sensors, float).reshape(-1, 5) for b in telemetry])
        k = max(1, math.ceil(len(t) / MAX_SAMPLES))
        keep = order[::k]
        counts = np.c_[col("counts_left"), col("counts_right")].astype(np.int64)
        odom = np.c_[col("x_mm"), col("y_mm"), col("theta_rad")]
        tt, txyth, kt = np.zeros(0, np.int64), np.zeros((0, 3)), 1
        if truth:
            tt = np.concatenate([np.asarray(b.t_ms, np.int64) for b in truth])
            txyth = np.concatenate(
                [np.c_[np.asarray(b.x_mm), np.asarray(b.y_mm), np.asarray(b.theta_rad)]
                 for b in truth]
            )  # fmt: skip
            kt = max(1, math.ceil(len(tt) / MAX_SAMPLES))
            tt, txyth = tt[::kt], txyth[::kt]
        return cls(
            robot_id=result.robot_id, run_id=result.run_id, serial_run_id=result.serial_run_id,
            t_ms=t[keep], counts=counts[keep], odom=odom[keep], sensors=sensors[keep],
            truth_t_ms=tt, truth_xyth=txyth, truth_track=truth[-1].track if truth else "",
            stride=k, truth_stride=kt,
        )  # fmt: skip

    def pack(self) -> bytes:
        """The bounded, compressed body the store keeps (:func:`unpack` reads it)."""
        tel = [self.t_ms, self.counts[:, 0], self.counts[:, 1], _ints(self.odom[:, 0], 1e3),
               _ints(self.odom[:, 1], 1e3), _ints(self.odom[:, 2], 1e6),
               *(_ints(self.sensors[:, j]) for j in range(5))]  # fmt: skip
        truth = [self.truth_t_ms, _ints(self.truth_xyth[:, 0], 1e3),
                 _ints(self.truth_xyth[:, 1], 1e3), _ints(self.truth_xyth[:, 2], 1e6)]  # fmt: skip
        deltas = np.concatenate(
            [np.diff(np.asarray(c, np.int64), prepend=np.int64(0)) for c in (*tel, *truth)]
        ).astype("<i8")
        columns = deltas.view(np.uint8).reshape(-1, 8).T.tobytes()  # byte planes: zlib likes
        header = _Header(
            robot_id=self.robot_id, run_id=self.run_id, serial_run_id=int(self.serial_run_id),
            n=self.n, m=len(self.truth_t_ms), stride=self.stride,
            truth_stride=self.truth_stride, truth_track=self.truth_track,
        )  # fmt: skip
        head = msgspec.msgpack.encode(header)
        return MAGIC + zlib.compress(len(head).to_bytes(4, "little") + head + columns, 3)


def unpack(body: bytes) -> RunData:
    """A :class:`RunData` from :meth:`RunData.pack`'s bytes.

    Raises
    ------
    RunDataError
        If ``body`` is not such a body (its decompressed size is bounded: no zip bomb).
    """
    if not body.startswith(MAGIC):
        raise RunDataError("not a packed run (wrong magic)")
    try:
        inflate = zlib.decompressobj()
        raw = inflate.decompress(body[len(MAGIC) :], _MAX_BODY)
        if inflate.unconsumed_tail:
            raise RunDataError("packed run too large")
        size = int.from_bytes(raw[:4], "little")
        h = msgspec.msgpack.decode(raw[4 : 4 + size], type=_Header)
        planes = np.frombuffer(raw[4 + size :], np.uint8)
        if planes.size % 8:
            raise RunDataError("packed run truncated")
        cols = np.ascontiguousarray(planes.reshape(8, -1).T).view("<i8").ravel()
    except (zlib.error, msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
        raise RunDataError(f"not a packed run ({exc})") from None
    n, m = h.n, h.m
    if n < 0 or m < 0 or cols.size != n * len(_TEL) + m * len(_TRUTH):
        raise RunDataError("packed run inconsistent with its header")
    tel = np.cumsum(cols[: n * len(_TEL)].reshape(len(_TEL), n), axis=1)
    tru = np.cumsum(cols[n * len(_TEL) :].reshape(len(_TRUTH), m), axis=1)
    return RunData(
        robot_id=h.robot_id, run_id=h.run_id, serial_run_id=h.serial_run_id,
        t_ms=tel[0], counts=tel[1:3].T.copy(),
        odom=np.c_[tel[3] / 1000, tel[4] / 1000, tel[5] / 1e6],
        sensors=tel[6:11].T.astype(float), truth_t_ms=tru[0],
        truth_xyth=np.c_[tru[1] / 1000, tru[2] / 1000, tru[3] / 1e6],
        truth_track=h.truth_track, stride=h.stride, truth_stride=h.truth_stride,
    )  # fmt: skip
