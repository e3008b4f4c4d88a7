"""The recording in its own process: frames on a pipe, a real child process drawing real runs
into a real ``.rrd``, the packed samples sent back for the store."""

from __future__ import annotations

import argparse
import os
import threading

import msgspec
import numpy as np
import rerun as rr

from odocal.coordinator.recording.pipe import FrameReader, frame
from odocal.coordinator.recording.remote import RemoteRerun, child_command, recording_from_args
from odocal.coordinator.recording.run_data import unpack
from odocal.schemas import bus

RESULT = next(m for m in bus.examples() if isinstance(m, bus.RunResult))


def test_frames_survive_a_pipe_in_pieces() -> None:
    r, w = os.pipe()
    frames = [frame("bulk", "telemetry", "k", "e", bytes(range(256)) * 300), frame("close")]
    blob = b"".join(frames)

    def trickle() -> None:  # the reader must reassemble frames split anywhere
        for i in range(0, len(blob), 997):
            os.write(w, blob[i : i + 997])
        os.close(w)

    threading.Thread(target=trickle).start()
    reader = FrameReader(r)
    first = reader.next()
    assert first[:4] == ["bulk", "telemetry", "k", "e"] and first[4] == bytes(range(256)) * 300
    assert reader.next() == ["close"] and reader.next() is None
    os.close(r)


class _Bus:
    """What :meth:`RemoteRerun.attach` uses of a FleetBus: its hook lists."""

    def __init__(self) -> None:
        self.on_bulk: list = []
        self.on_result: list = []


def _telemetry(run_id: str, n: int) -> bus.TelemetryBatch:
    t = 1000 + 100 * np.arange(n)
    return bus.TelemetryBatch(
        robot_id="A", run_id=run_id, batch_seq=0, t_ms=t.tolist(),
        counts_left=(t // 10).tolist(), counts_right=(t // 9).tolist(),
        x_mm=(t / 100.0).tolist(), y_mm=[0.0] * n, theta_rad=[0.0] * n, sensors=[[0] * 5] * n,
    )  # fmt: skip


def _args(tmp_path, **extra) -> argparse.Namespace:
    return argparse.Namespace(rerun="save", rerun_path=tmp_path / "f.rrd", **extra)


def test_a_run_handed_on_raw_is_drawn_by_the_child_and_kept(tmp_path) -> None:
    kept: dict[str, bytes] = {}
    cmd = child_command(_args(tmp_path, rerun_full_rate=True), "c-remote", tmp_path, ["A"])
    view = RemoteRerun(cmd, keep=kept.__setitem__)
    fb = _Bus()
    view.attach(fb)
    key = "odocal/default/robot/A/telemetry"
    enc = bus.encoding_of(bus.TelemetryBatch)
    for hook in fb.on_bulk:  # what the bus hands on: the payload as it came
        hook("telemetry", key, bus.encode(_telemetry(RESULT.run_id, 40)), enc)
        forged = msgspec.structs.replace(_telemetry(RESULT.run_id, 5), robot_id="B")
        hook("telemetry", key, bus.encode(forged), enc)  # another robot's: refused in the child
    for hook in fb.on_result:
        hook(RESULT, bus.encode(RESULT))
    view.finish({"robots": {}})
    assert view.runs_logged == 1 and view.path == tmp_path / "f.rrd"
    data = unpack(kept[RESULT.run_id])
    assert data.n == 40 and data.t_ms[0] == 1000
    store = rr.chunk.RrdReader(tmp_path / "f.rrd").store()
    run = f"/fleet/A/runs/{RESULT.run_id}"
    chunks = [c for c in store.stream().filter(content=run).to_chunks() if not c.is_static]
    strips = chunks[0].to_record_batch().column("LineStrips2D:strips")[0].as_py()
    assert len(strips[-1]) == 40  # full rate: every sample drawn
    view.close()  # idempotent after finish


def test_off_records_in_no_process(tmp_path) -> None:
    view = recording_from_args(argparse.Namespace(rerun="off"), "c-off", tmp_path)
    assert not view.recorder.enabled
    view.close()
