"""Ground truth of a simulated fleet: true poses during runs, and the truth at firmware messages.

True poses
----------
:class:`TruthRecorder` samples the true pose of every robot with a run in progress (accepted,
waiting for its button or driving) every :attr:`~TruthRecorder.every` control steps and hands
them to :attr:`~TruthRecorder.on_batch` as :class:`SerialRunTruth` s: one per robot and run
per block of :attr:`~TruthRecorder.batch` samples (a run's last samples go out with the next
block, or at once with :meth:`~TruthRecorder.flush`). Robots without a run produce none; with
no :attr:`~TruthRecorder.on_batch` nothing is sampled.

Event truth
-----------
With :attr:`~TruthRecorder.record_events`, every ``Event``, ``Segment``, ``Result`` and
``Crossing`` a robot sends is kept with the true wheel paths and pose at the instant the
firmware sampled (:class:`EventTruth`, for tests and the demo).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import msgspec
import numpy as np

from odocal.schemas import serial_protocol as sp
from odocal.simswarm.physics import Physics

#: ``track`` names of :class:`SerialRunTruth`, by the fleet's track index.
TRACK_NAMES = ("circuit", "linear", "umbmark", "station")


class SerialRunTruth(msgspec.Struct, frozen=True, kw_only=True):
    """True poses of one robot during one run, in the frame of the run's track.

    Keyed by the **serial** run id the robot was given (the simulator knows no bus run ids;
    :mod:`odocal.simswarm.busfleet` publishes it as a bus :class:`~odocal.schemas.bus.TruthBatch`
    under the bus run id and a batch sequence number).
    """

    robot_id: str
    run_id: int
    track: str
    t_ms: list[int]
    x_mm: list[float]
    y_mm: list[float]
    theta_rad: list[float]


class EventTruth(msgspec.Struct, frozen=True):
    """Ground truth at a firmware message (for tests and the demo): wheel paths and pose."""

    robot: int
    message: sp.RobotMessage
    path_mm: tuple[float, float]
    pose: tuple[float, float, float]


class TruthRecorder:
    """The ground truth of ``n`` robots.

    Parameters
    ----------
    n
        Number of robots.
    robot_id
        The id a robot's firmware reports, by index (read when a batch is made).
    every
        Sampling period in control steps.
    batch
        Samples per block.
    record_events
        Keep an :class:`EventTruth` for every Event/Segment/Result message.

    Attributes
    ----------
    on_batch
        Optional callback receiving every :class:`SerialRunTruth`.
    run
        (n,) serial run id in progress per robot, -1 for none.
    events
        The :class:`EventTruth` s recorded.
    """

    def __init__(
        self,
        n: int,
        robot_id: Callable[[int], str],
        *,
        every: int,
        batch: int,
        record_events: bool = False,
    ) -> None:
        self.robot_id = robot_id
        self.every = every
        self.batch = batch
        self.record_events = record_events
        self.events: list[EventTruth] = []
        self.on_batch: Callable[[SerialRunTruth], None] | None = None
        self.run = np.full(n, -1, dtype=np.int64)
        # the current block of samples: (t_ms, poses (n, 3), run ids (n,), tracks (n,))
        self._buf: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._from = np.zeros(n, dtype=np.intp)  # per robot: first sample not yet emitted

    def run_started(self, i: int, run_id: int) -> None:
        """Robot ``i`` has serial run ``run_id`` in progress."""
        self.run[i] = run_id

    def run_ended(self, i: int) -> None:
        """Robot ``i`` has no run in progress."""
        self.run[i] = -1

    def due(self, step: int) -> bool:
        """A sample is wanted after ``step`` control steps: someone listens, it is a sampling
        step, and a run is in progress or the block holds samples."""
        return (
            self.on_batch is not None
            and step % self.every == 0
            and (bool(self._buf) or bool((self.run >= 0).any()))
        )

    def note(
        self, robots: Iterable[int], outboxes: list[list[sp.RobotMessage]], ph: Physics
    ) -> None:
        """Record the truth of the Event/Segment/Result messages in the robots' outboxes."""
        for i in robots:
            for msg in outboxes[i]:
                if isinstance(msg, sp.Event | sp.Segment | sp.Result | sp.Crossing):
                    self.events.append(
                        EventTruth(
                            i,
                            msg,
                            (float(ph.path_mm[0, i]), float(ph.path_mm[1, i])),
                            (float(ph.x[i]), float(ph.y[i]), float(ph.theta[i])),
                        )
                    )

    def sample(self, t_ms: int, poses: np.ndarray, track_index: np.ndarray) -> None:
        """One sample: the true ``poses`` (n, 3) (kept as given) on tracks ``track_index``."""
        self._buf.append((t_ms, poses, self.run.copy(), track_index.copy()))
        if len(self._buf) >= self.batch:
            self._emit(np.nonzero(self._from < len(self._buf))[0])
            self._buf = []
            self._from[:] = 0

    def flush(self, i: int) -> None:
        """Emit robot ``i``'s samples of the current block now (its run ended: do not wait)."""
        if self.on_batch is not None and self._buf:
            self._emit([i])

    def _emit(self, robots: Sequence[int] | np.ndarray) -> None:
        """One :class:`SerialRunTruth` per robot and run from the block's not yet emitted
        samples."""
        buf = self._buf
        if self.on_batch is None or not buf:
            return
        k = len(buf)
        t_ms = np.array([b[0] for b in buf])
        poses = np.stack([b[1] for b in buf])  # (k, n, 3)
        runs = np.stack([b[2] for b in buf])  # (k, n)
        tracks = np.stack([b[3] for b in buf])
        for i in robots:
            j0 = int(self._from[i])
            self._from[i] = k
            r = runs[j0:, i]
            if not (r >= 0).any():
                continue
            cut = np.flatnonzero(np.diff(r)) + 1  # where the run id changes
            for a, b in zip([0, *cut.tolist()], [*cut.tolist(), len(r)], strict=True):
                if r[a] < 0:
                    continue
                p = poses[j0 + a : j0 + b, i]
                tk = int(tracks[j0 + a, i])
                self.on_batch(
                    SerialRunTruth(
                        robot_id=self.robot_id(i),
                        run_id=int(r[a]),
                        track=TRACK_NAMES[tk] if tk >= 0 else "",
                        t_ms=t_ms[j0 + a : j0 + b].tolist(),
                        x_mm=p[:, 0].tolist(),
                        y_mm=p[:, 1].tolist(),
                        theta_rad=p[:, 2].tolist(),
                    )
                )
