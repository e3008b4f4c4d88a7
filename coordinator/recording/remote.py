"""The campaign's recording in a process of its own, out of the coordinator's GIL.

:class:`RemoteRerun` is what ``run-fleet`` records with (:func:`recording_from_args`): it has
:class:`~odocal.coordinator.recording.campaign_view.CampaignRerun`'s interface (``attach``,
``replay``, ``finish``, ``close``) and runs the real one in ``python -m
odocal.coordinator.recording.child``. On the bus side it only hands payloads on: the
coordinator's :class:`~odocal.coordinator.fleet_bus.FleetBus` gives it every telemetry and
truth sample undecoded (``on_bulk``: nothing in the coordinator decodes them any more) and every
result, on the bus's own ordered thread, so the child sees a run's samples before its result.
They are queued here and written to the child's stdin by a writer thread, which takes what
has gathered every :data:`COALESCE_S` in one write (one wake-up per interval instead of one per
payload: at 300 robots the per-payload hand-off was 12 % of the coordinator's GIL; a slow
recording never stalls the bus; beyond :data:`QUEUE_BYTES` of bulk payloads waiting, new ones
are dropped and counted in :attr:`RemoteRerun.dropped`: the coordinator's memory stays
bounded). The child sends back each completed run's packed samples, which :attr:`keep` (the
store) receives on a reader thread.

With ``--rerun off`` there is no process: :func:`recording_from_args` returns a
:class:`CampaignRerun` on a recorder that records nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import subprocess
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from pathlib import Path

from odocal.coordinator.recording.campaign_view import CampaignRerun
from odocal.coordinator.recording.pipe import FrameReader, frame
from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.replay import Replayed, StoredRuns, stored_runs_to_draw
from odocal.coordinator.recording.sinks import SinkSpec

log = logging.getLogger(__name__)

#: Bytes of bulk payloads (telemetry, truth) waiting for the child beyond which new ones are
#: dropped.
QUEUE_BYTES = 128 << 20
#: How long the writer lets payloads gather before one write (s): the recording lags by this.
COALESCE_S = 0.02
#: How long closing waits for the child to finish its file (s).
CLOSE_TIMEOUT_S = 600.0
_OPTIONS = (("rerun_path", "--rerun-path"), ("rerun_url", "--rerun-url"),
            ("rerun_bind", "--rerun-bind"), ("rerun_port", "--rerun-port"),
            ("rerun_web_port", "--rerun-web-port"))  # fmt: skip


def child_command(args: argparse.Namespace, campaign_id: str, out_dir: Path, robots) -> list:
    """The child's command line for the parsed ``--rerun*`` options (without ``--reply-fd``)."""
    cmd = [sys.executable, "-m", "odocal.coordinator.recording.child", "--campaign", campaign_id,
           "--out", str(out_dir), "--robots", ",".join(robots), "--rerun", args.rerun]  # fmt: skip
    for attr, flag in _OPTIONS:
        value = getattr(args, attr, None)
        if value is not None:
            cmd += [flag, str(value)]
    if getattr(args, "rerun_full_rate", False):
        cmd.append("--rerun-full-rate")
    return cmd


class RemoteRerun:
    """The recording process's proxy (module docstring). ``keep(run_id, body)``: where each
    completed run's packed samples go (from the reader thread)."""

    def __init__(self, command: list, *, keep: Callable[[str, bytes], object] | None = None):
        self.keep = keep
        self.dropped: Counter[str] = Counter()
        self.runs_logged = 0
        read_fd, write_fd = os.pipe()
        self.proc = subprocess.Popen(
            [*command, "--reply-fd", str(write_fd)], stdin=subprocess.PIPE, pass_fds=(write_fd,)
        )
        os.close(write_fd)
        self._replies = FrameReader(read_fd)
        self._read_fd = read_fd
        ready = self._replies.next()
        if ready is None or ready[0] != "ready":
            self.proc.kill()
            self.proc.wait()
            raise RuntimeError("the recording process did not start (see its messages above)")
        _, path, self.grpc_url, self.viewer_url = ready
        self.path = Path(path) if path else None
        self._done = threading.Event()
        self._queue: deque[tuple[bool, bytes] | None] = deque()  # None: the end
        self._wake = threading.Event()
        self._bulk = 0  # bytes of bulk frames queued, not yet written
        self._lock = threading.Lock()
        self._closed = False
        self._writer = threading.Thread(target=self._write, name="rerun-out", daemon=True)
        self._reader = threading.Thread(target=self._read, name="rerun-in", daemon=True)
        self._writer.start()
        self._reader.start()

    @property
    def enabled(self) -> bool:
        return True

    # --- to the child -------------------------------------------------------------------------
    def _put(self, data: bytes, bulk: bool = False) -> None:
        with self._lock:
            if self._closed:
                return
            if bulk:
                if self._bulk + len(data) > QUEUE_BYTES:
                    self.dropped["bulk payloads over the queue limit"] += 1
                    return
                self._bulk += len(data)
        self._queue.append((bulk, data))
        self._wake.set()

    def _write(self) -> None:
        out = self.proc.stdin
        try:
            while self._write_gathered(out):
                pass
        except (BrokenPipeError, ValueError, OSError):
            log.warning("the recording process is gone: nothing more is recorded")
        finally:
            with contextlib.suppress(BrokenPipeError, OSError):
                out.close()

    def _write_gathered(self, out) -> bool:
        """Wait for payloads, let more gather for :data:`COALESCE_S`, write them all in order
        (deque appends and pops are atomic); False once the end marker is written."""
        self._wake.wait()
        self._wake.clear()
        time.sleep(COALESCE_S)  # coalescing, not synchronisation: the next set() is not lost
        chunks, freed = [], 0
        while self._queue:
            item = self._queue.popleft()
            if item is None:
                out.write(b"".join(chunks))
                out.flush()
                return False
            bulk, data = item
            chunks.append(data)
            freed += len(data) if bulk else 0
        with self._lock:
            self._bulk -= freed
        out.write(b"".join(chunks))
        out.flush()
        return True

    def attach(self, fleet_bus) -> None:
        """Hand on every telemetry, truth and result payload of ``fleet_bus``."""
        fleet_bus.on_bulk.append(
            lambda topic, key, data, enc: self._put(frame("bulk", topic, key, enc, data), True)
        )
        fleet_bus.on_result.append(lambda _msg, raw: self._put(frame("result", raw)))

    def replay(self, store: StoredRuns, campaign_id: str) -> Replayed:
        """Have the runs the store holds completed drawn (a resumed campaign's earlier runs)."""
        logged, missing = [], []
        for row, _result, body in stored_runs_to_draw(store, campaign_id):
            if body is None:
                missing.append(row.run_id)
            else:
                self._put(frame("replay", row.result, body))
                logged.append(row.run_id)
        return Replayed(logged, missing)

    # --- from the child -----------------------------------------------------------------------
    def _read(self) -> None:
        try:
            while (msg := self._replies.next()) is not None:
                if msg[0] == "keep" and self.keep is not None:
                    try:
                        self.keep(msg[1], msg[2])
                    except Exception:  # noqa: BLE001 - one run's samples must not stop the rest
                        log.exception("recording: keeping the samples of %s failed", msg[1])
                elif msg[0] == "done":
                    self.runs_logged = int(msg[1])
                    self.dropped.update(msg[2])
        finally:
            os.close(self._read_fd)
            self._done.set()

    # --- the end ------------------------------------------------------------------------------
    def _end(self, last: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._queue.append((False, last))
        self._queue.append(None)
        self._wake.set()
        if not self._done.wait(CLOSE_TIMEOUT_S):
            log.warning("recording: the recording process did not finish in time; stopped")
            self.proc.kill()
        self._writer.join(10)
        self._reader.join(10)
        self.proc.wait()

    def finish(self, results: dict) -> None:
        """Draw every run still queued and the results view; close the recording."""
        self._end(frame("finish", json.dumps(results)))

    def close(self) -> None:
        """Close the recording (a stopped campaign keeps what has finished). Idempotent."""
        self._end(frame("close"))


def recording_from_args(
    args: argparse.Namespace,
    campaign_id: str,
    out_dir: str | Path,
    *,
    robots: Sequence[str] = (),
    keep: Callable[[str, bytes], object] | None = None,
) -> RemoteRerun | CampaignRerun:
    """``run-fleet``'s recording for the parsed ``--rerun*`` options: a :class:`RemoteRerun`
    unless ``--rerun off``."""
    if getattr(args, "rerun", "save") == "off":
        return CampaignRerun(FleetRecorder(campaign_id, SinkSpec(kind="off")), keep=keep)
    return RemoteRerun(child_command(args, campaign_id, Path(out_dir), list(robots)), keep=keep)
