"""The live view on its own: a run's samples drawn, kept for the store, bounded; and drawn again
from a real store (recordings saved to .rrd and read back)."""

from __future__ import annotations

import msgspec
import numpy as np
import rerun as rr

from odocal.coordinator.recording import campaign_view as CV
from odocal.coordinator.recording.campaign_view import CampaignRerun
from odocal.coordinator.recording.decimate import FULL_RATE
from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.replay import rebuild
from odocal.coordinator.recording.run_data import RunData, unpack
from odocal.coordinator.recording.sinks import SinkSpec
from odocal.coordinator.store import Store
from odocal.schemas import bus

RESULT = next(m for m in bus.examples() if isinstance(m, bus.RunResult))


def _tel(run_id: str, t0: int, n: int, seq: int = 0) -> bus.TelemetryBatch:
    t = t0 + 100 * np.arange(n)
    return bus.TelemetryBatch(
        robot_id="A", run_id=run_id, batch_seq=seq, t_ms=t.tolist(),
        counts_left=(t // 10).tolist(), counts_right=(t // 9).tolist(),
        x_mm=(t / 100).tolist(), y_mm=[0.0] * n, theta_rad=[0.0] * n, sensors=[[0] * 5] * n,
    )  # fmt: skip


def _strips(path, entity: str) -> list[int]:
    """Points of the odometry (the last strip) of every row logged at ``entity``, in order."""
    store = rr.chunk.RrdReader(path).store()
    chunks = [c for c in store.stream().filter(content=entity).to_chunks() if not c.is_static]
    rows = [row for c in chunks for row in c.to_record_batch().column("LineStrips2D:strips")]
    return [len(row.as_py()[-1]) for row in rows]


def test_each_attempt_is_drawn_with_its_own_samples_and_only_completed_ones_kept(tmp_path):
    kept: dict[str, bytes] = {}
    rec = FleetRecorder(
        "c-view", SinkSpec("save", path=tmp_path / "f.rrd"), strict=True, decimation=FULL_RATE
    )
    view = CampaignRerun(rec, keep=kept.__setitem__)
    first = msgspec.structs.replace(RESULT, status="aborted", serial_run_id=1)
    view.on_telemetry(_tel(RESULT.run_id, 1000, 30))
    view.on_result(first)  # its samples are taken now: the retry's are its own
    view.on_telemetry(_tel(RESULT.run_id, 9000, 80))
    view.on_result(RESULT)
    view.finish({"robots": {}})
    assert view.runs_logged == 2 and set(kept) == {RESULT.run_id}
    data = unpack(kept[RESULT.run_id])
    assert data.n == 80 and data.t_ms[0] == 9000 and data.serial_run_id == RESULT.serial_run_id
    # both attempts drawn in the order they ended, each with its own samples
    assert _strips(tmp_path / "f.rrd", f"/fleet/A/runs/{RESULT.run_id}") == [30, 80]


def test_buffers_are_bounded(tmp_path):
    rec = FleetRecorder("c-view", SinkSpec("save", path=tmp_path / "f.rrd"))
    view = CampaignRerun(rec)
    for k in range(CV.BUFFER_RUNS + 70):  # telemetry of runs whose result never comes
        view.on_telemetry(_tel(f"ghost-{k}", 0, 2))
    assert view.dropped["runs evicted"] == 70
    big = CV.BUFFER_SAMPLES // 1000
    for k in range(1001):
        view.on_telemetry(_tel("flood", 0, big, seq=k))
    assert view.dropped["samples over the per-run cap"] == big
    view.close()


def test_a_recording_rebuilt_from_the_store_draws_what_it_kept(tmp_path):
    cid = "c-1"
    with Store(tmp_path / "odocal.sqlite") as store:
        store.create_campaign(cid, "default", {})
        runs = [f"{cid}.A.baseline.linear.ccw.{k:02d}" for k in range(3)]
        for k, rid in enumerate(runs):
            store.plan_run(rid, cid, "A", "baseline", "linear", "ccw", k)
            result = msgspec.structs.replace(RESULT, run_id=rid, procedure="linear", ticks=[])
            store.start_run(rid, 0)
            store.complete_run(rid, bus.encode(result))
            if k < 2:  # the third run's samples were never written (a kill at its end)
                data = RunData.from_batches(result, [_tel(rid, 100_000 * k, 20 + k)])
                assert store.put_telemetry(rid, data.pack())
        path = tmp_path / "again.rrd"
        rec = FleetRecorder(cid, SinkSpec("save", path=path), strict=True, robots=["A"],
                            decimation=FULL_RATE)  # fmt: skip
        done = rebuild(rec, store, cid, {"robots": {}})
    assert done.logged == runs[:2] and done.missing == runs[2:]
    for k, rid in enumerate(runs[:2]):
        assert _strips(path, f"/fleet/A/runs/{rid}") == [20 + k]
