"""The agent's run bookkeeping on its own: open run, serial run ids, telemetry tagging."""

from __future__ import annotations

import contextlib
import threading

import pytest

from odocal.agent.refusals import Refused
from odocal.agent.runs import SERIAL_MAP_SIZE, RunTracker
from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp


def _open(tracker: RunTracker, run_id: str = "r1", now: float = 1.0):
    cmd = B.RunCmd(run_id=run_id, procedure="linear")
    return tracker.open(cmd, robot_id="A", fleet="f", params=None, dropped_at_start=3, now=now)


def _tel(t: int) -> sp.Telemetry:
    return sp.Telemetry(seq=0, t_ms=t, counts_left=t, counts_right=t, x_um=t, y_um=0,
                        theta_urad=0, sensors=[0, 0, 0, 0, 0])  # fmt: skip


def test_one_open_run_at_a_time_and_its_serial_id_maps_back() -> None:
    tracker = RunTracker()
    assert tracker.current is None and tracker.run_id == ""
    run = _open(tracker)
    assert tracker.current is run and tracker.run_id == "r1"
    assert (run.robot_id, run.fleet, run.requested_unix_s) == ("A", "f", 1.0)
    assert run.dropped_at_start == 3
    assert 0 < run.serial_run_id <= 0xFFFFFFFF
    assert tracker.for_serial(run.serial_run_id) is run
    assert tracker.for_serial(run.serial_run_id + 1) is None
    with pytest.raises(Refused) as busy:
        _open(tracker, "r2")
    assert busy.value.code == "busy" and "r1" in busy.value.reason
    closed, batch = tracker.close(2.0)
    assert closed is run and batch is None and tracker.current is None
    assert tracker.close(3.0) == (None, None)
    # the map outlives the run: late frames still find their bus run id
    assert tracker.run_id_for_serial(run.serial_run_id) == "r1"
    assert tracker.for_serial(run.serial_run_id) is None


def test_discard_forgets_only_the_run_it_names() -> None:
    tracker = RunTracker()
    first = _open(tracker, "r1")
    tracker.discard(first)
    assert tracker.current is None
    second = _open(tracker, "r2")
    assert second.serial_run_id == first.serial_run_id + 1
    tracker.discard(first)  # no longer the open run: nothing happens
    assert tracker.current is second


def test_the_serial_map_keeps_the_most_recent_runs() -> None:
    tracker = RunTracker()
    serials = []
    for i in range(SERIAL_MAP_SIZE + 2):
        serials.append(_open(tracker, f"r{i}").serial_run_id)
        tracker.close(0.0)
    assert tracker.run_id_for_serial(serials[0]) is None
    assert tracker.run_id_for_serial(serials[1]) is None
    assert tracker.run_id_for_serial(serials[2]) == "r2"
    assert tracker.run_id_for_serial(serials[-1]) == f"r{SERIAL_MAP_SIZE + 1}"


def test_counts_finished_runs() -> None:
    tracker = RunTracker()
    for ok in (True, False, True):
        run = _open(tracker)
        if ok:
            run.on_result(sp.Result(seq=0, run_id=run.serial_run_id, procedure=1, status=0,
                                    n_segments=0, x_um=0, y_um=0, theta_urad=0,
                                    distance_um=0), 1.0)  # fmt: skip
        tracker.close(1.0)
        tracker.count(run.finish(1.0))
    assert (tracker.completed, tracker.aborted) == (2, 1)


def test_telemetry_is_dropped_before_the_robot_id_and_tagged_with_the_open_run() -> None:
    tracker = RunTracker(telemetry_max_samples=3, telemetry_max_age_s=0.5)
    assert tracker.add_telemetry(_tel(0), 0.0) == [] and tracker.flush_telemetry(0.0) is None
    tracker.start_telemetry("A")
    tracker.add_telemetry(_tel(1), 0.0)
    assert not tracker.telemetry_due(0.4) and tracker.telemetry_due(0.5)
    _open(tracker, "r1")
    (idle,) = tracker.add_telemetry(_tel(2), 0.6)  # the run changed: the idle batch goes
    assert idle.run_id == "" and idle.t_ms == [1] and idle.robot_id == "A"
    tracker.add_telemetry(_tel(3), 0.7)
    run, batch = tracker.close(0.8)  # closing a run flushes its telemetry with it
    assert run is not None and batch is not None
    assert batch.run_id == "r1" and batch.t_ms == [2, 3] and batch.batch_seq == 1


def test_any_thread_may_open_and_close() -> None:
    tracker = RunTracker()
    opened = []

    def opener(i: int) -> None:
        with contextlib.suppress(Refused):
            opened.append(_open(tracker, f"r{i}"))

    threads = [threading.Thread(target=opener, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(opened) == 1 and tracker.current is opened[0]
