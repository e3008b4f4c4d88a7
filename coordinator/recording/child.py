"""The recording process: ``python -m odocal.coordinator.recording.child`` (started by
:class:`~odocal.coordinator.recording.remote.RemoteRerun`).

It owns the Rerun recording of one campaign: the sinks of the ``--rerun*`` options, a
:class:`~odocal.coordinator.recording.campaign_view.CampaignRerun` fed with the frames on its
stdin (:mod:`.pipe`): the bus payloads the coordinator hands on undecoded are decoded here, with
the same identity check and schema validation as on the coordinator's bus. Completed runs'
packed samples go back on ``--reply-fd`` for the coordinator's store.

SIGINT is ignored (a Ctrl-C in the terminal is the coordinator's to handle: it stops the
campaign in order and then closes the recording); end of file on stdin closes the recording
too, so a coordinator that dies leaves a complete ``.rrd``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading

from odocal import commandline
from odocal.agent import busclient as BC
from odocal.coordinator.recording.campaign_view import CampaignRerun
from odocal.coordinator.recording.pipe import FrameReader, frame
from odocal.coordinator.recording.recorder import recorder_from_args
from odocal.coordinator.recording.replay import log_run_data
from odocal.coordinator.recording.run_data import RunDataError, unpack
from odocal.coordinator.recording.sinks import add_rerun_arguments
from odocal.schemas import bus

log = logging.getLogger(__name__)
_CLASSES = {"telemetry": bus.TelemetryBatch, "truth": bus.TruthBatch}


class Replies:
    """Frames to the coordinator (several threads write: one at a time)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._lock = threading.Lock()

    def send(self, *fields: object) -> None:
        data = frame(*fields)
        with self._lock:
            view = memoryview(data)
            while view:
                view = view[os.write(self.fd, view) :]


def serve(view: CampaignRerun, reader: FrameReader, decoder: bus.BusDecoder) -> dict | None:
    """Feed ``view`` until ``finish`` (its results) or ``close``/end of file (``None``)."""
    while (msg := reader.next()) is not None:
        kind = msg[0]
        if kind == "bulk":
            _, topic, key, enc, data = msg
            got = BC.decode_payload(decoder, key, data, enc, _CLASSES[topic])
            if got is not None:
                (view.on_telemetry if topic == "telemetry" else view.on_truth)(got)
        elif kind == "result":
            got = decoder.decode(msg[1], bus.RunResult)
            if got is not None:
                view.on_result(got)
        elif kind == "replay":
            _replay(view, msg[1], msg[2])
        elif kind == "finish":
            return json.loads(msg[1])
        elif kind == "close":
            return None
    return None


def _replay(view: CampaignRerun, result: bytes, body: bytes) -> None:
    """A stored run drawn again (the coordinator chose it: completed, its samples kept)."""
    try:
        r, data = bus.decode(result, bus.RunResult), unpack(body)
    except (bus.BusDecodeError, RunDataError) as exc:
        log.warning("recording: a stored run could not be drawn again (%s)", exc)
        return
    log_run_data(view.recorder, view.tracks, r, data)
    view.runs_logged += 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="odocal-recording", description=__doc__.split("\n")[0])
    p.add_argument("--campaign", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--robots", default="")
    p.add_argument("--reply-fd", type=int, required=True)
    p.add_argument("--log-level", default="WARNING")
    add_rerun_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    replies = Replies(args.reply_fd)
    robots = [r for r in args.robots.split(",") if r]
    recorder = recorder_from_args(args, args.campaign, args.out, robots=robots)
    path = str(recorder.path) if recorder.path is not None else ""
    replies.send("ready", path, recorder.grpc_url or "", recorder.viewer_url or "")
    view = CampaignRerun(recorder, keep=lambda run_id, body: replies.send("keep", run_id, body))
    decoder = bus.BusDecoder("recording")
    commandline.settle_gc()  # rerun, pyarrow, numpy: ~65,000 objects set up
    results = None
    try:
        results = serve(view, FrameReader(sys.stdin.fileno()), decoder)
    finally:
        if results is not None:
            view.finish(results)
        else:
            view.close()
        replies.send("done", view.runs_logged, dict(view.dropped))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
