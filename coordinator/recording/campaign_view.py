"""What the campaign shows in Rerun: each finished run, built from what crossed the bus.

The :class:`~odocal.coordinator.fleet_bus.FleetBus` hooks feed this adapter telemetry and
(simulation) truth batches as they arrive; they are buffered per run and, when the run's
result comes in, taken as that attempt's samples (the bus delivers one agent's telemetry
before its result: one ordered subscriber) and handed, off the bus thread and in the order the
results came, to :func:`~odocal.coordinator.recording.replay.log_run_data` (whole strips and
``send_columns``; never per-sample logging). With ``keep`` set, each completed run's samples
are also packed (:meth:`~odocal.coordinator.recording.run_data.RunData.pack`) and handed to it
— the coordinator's store keeps them, and a resumed campaign (:meth:`CampaignRerun.replay`) or
``report --rerun save`` draws those runs again.

Bounded: at most :data:`BUFFER_SAMPLES` samples per run and :data:`BUFFER_RUNS` runs are
buffered (a flood of telemetry, or telemetry of runs that never finish, is dropped and counted
in :attr:`CampaignRerun.dropped`).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import Counter, defaultdict
from collections.abc import Callable

from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.replay import (
    Replayed,
    StoredRuns,
    default_tracks,
    log_run_data,
    replay_store,
)
from odocal.coordinator.recording.run_data import MAX_SAMPLES, RunData
from odocal.schemas import bus

log = logging.getLogger(__name__)

#: Samples buffered per run (the packed run keeps at most MAX_SAMPLES of them).
BUFFER_SAMPLES = 4 * MAX_SAMPLES
#: Runs with buffered samples at any time; beyond, the oldest run's samples are dropped.
BUFFER_RUNS = 4096


class CampaignRerun:
    """Buffers bus data per run and logs each run once its result arrives.

    Parameters
    ----------
    recorder
        Where runs are drawn (``off``: nothing is buffered, nothing kept).
    keep
        ``keep(run_id, body)`` for every completed run's packed samples (the store's
        ``put_telemetry``), from the logging thread.
    """

    def __init__(
        self,
        recorder: FleetRecorder,
        tracks: dict[str, object] | None = None,
        *,
        keep: Callable[[str, bytes], object] | None = None,
    ) -> None:
        self.recorder = recorder
        self.tracks = tracks or default_tracks()
        self.keep = keep
        recorder.log_tracks(self.tracks)
        self._lock = threading.Lock()
        self._telemetry: dict[str, list[bus.TelemetryBatch]] = defaultdict(list)
        self._truth: dict[str, list[bus.TruthBatch]] = defaultdict(list)
        self._samples: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.runs_logged = 0
        self._queue: queue.Queue = queue.Queue()
        self._worker: threading.Thread | None = None

    def attach(self, fleet_bus) -> None:
        """Hook the bus (nothing when the recorder is off: telemetry and truth then go
        undecoded, :meth:`FleetBus._unwanted`)."""
        if not self.recorder.enabled:
            return
        fleet_bus.on_telemetry.append(self.on_telemetry)
        fleet_bus.on_truth.append(self.on_truth)
        fleet_bus.on_result.append(lambda msg, _raw: self.on_result(msg))

    def _room(self, run_id: str, n: int) -> bool:
        """Whether ``n`` more samples of ``run_id`` may be buffered (lock held)."""
        if run_id not in self._telemetry and run_id not in self._truth:
            while len(self._samples) >= BUFFER_RUNS:
                oldest = next(iter(self._samples))
                self._telemetry.pop(oldest, None)
                self._truth.pop(oldest, None)
                self.dropped["runs evicted"] += 1
                del self._samples[oldest]
        if self._samples[run_id] + n > BUFFER_SAMPLES:
            self.dropped["samples over the per-run cap"] += n
            return False
        self._samples[run_id] += n
        return True

    def on_telemetry(self, b: bus.TelemetryBatch) -> None:
        if b.run_id:
            with self._lock:
                if self._room(b.run_id, len(b.t_ms)):
                    self._telemetry[b.run_id].append(b)

    def on_truth(self, b: bus.TruthBatch) -> None:
        if b.run_id:
            with self._lock:
                if self._room(b.run_id, len(b.t_ms)):
                    self._truth[b.run_id].append(b)

    def on_result(self, r: bus.RunResult) -> None:
        """Take the attempt's samples now; draw them on the logging thread."""
        with self._lock:
            tel = self._telemetry.pop(r.run_id, [])
            truth = self._truth.pop(r.run_id, [])
            self._samples.pop(r.run_id, None)
            if self._worker is None:
                self._worker = threading.Thread(target=self._work, name="rerun", daemon=True)
                self._worker.start()
        self._queue.put((r, tel, truth))

    def _work(self) -> None:
        while (job := self._queue.get()) is not None:
            try:
                self._log_run(*job)
            except Exception:  # noqa: BLE001 - one run's drawing must not stop the others
                log.exception("rerun: logging run %s failed", job[0].run_id)

    def _log_run(self, r: bus.RunResult, tel: list, truth: list) -> None:
        data = RunData.from_batches(r, tel, truth)
        if data is None:
            return
        log_run_data(self.recorder, self.tracks, r, data)
        self.runs_logged += 1
        if self.keep is not None and r.status == "completed":
            self.keep(r.run_id, data.pack())

    def replay(self, store: StoredRuns, campaign_id: str) -> Replayed:
        """Draw the runs the store holds completed (a resumed campaign's earlier runs)."""
        if not self.recorder.enabled:
            return Replayed([], [])
        done = replay_store(self.recorder, store, campaign_id, self.tracks)
        self.runs_logged += len(done.logged)
        return done

    def drain(self) -> None:
        """Draw (and keep) every run whose result has come; wait until done."""
        with self._lock:
            worker, self._worker = self._worker, None
        if worker is not None:
            self._queue.put(None)
            worker.join()

    def finish(self, results: dict) -> None:
        """Draw every run still queued, then the results view; close the recording."""
        self.drain()
        self.recorder.log_results(results)
        self.recorder.close()

    def close(self) -> None:
        """Draw every run still queued and close the recording (a stopped campaign: its
        finished runs are kept for the resume). Idempotent."""
        self.drain()
        self.recorder.close()
