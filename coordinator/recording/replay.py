"""Draw a run from its samples: live, as its result arrives, or again from the store.

:func:`log_run_data` is the one way a finished run reaches the recording
(:class:`~odocal.coordinator.recording.recorder.FleetRecorder.log_run`): the live view
(:mod:`.campaign_view`) calls it with the samples that crossed the bus, :func:`replay_store`
with those the store kept (``telemetry`` table, :mod:`.run_data`). So a recording rebuilt from
the store draws every completed run as the live one did: ``run-fleet --resume`` replays the
runs completed before it into the new ``fleet.rrd``, and ``report CAMPAIGN --rerun save``
(:func:`rebuild`) writes a whole campaign's recording from the store alone.

Frames: a robot's odometry is relative to its start pose; it is drawn on the printed track by
composing it with the track's nominal start pose for the run's direction
(:meth:`odocal.schemas.tracks.Circuit.start_pose` and friends). The simulator's truth is
already in the track frame. The timeline ``sim_time`` is each robot's own clock (seconds, the
agent's unwrapped robot time): monotonic per robot, so a robot's runs follow each other.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from odocal.coordinator.recording.blueprint import TICK_FALL, TICK_RISE
from odocal.coordinator.recording.recorder import FleetRecorder, recorder_from_args
from odocal.coordinator.recording.run_data import RunData, RunDataError, unpack
from odocal.schemas import bus
from odocal.schemas.tracks import Circuit, LinearStrip, UMBmarkSquare, pose_track_to_world

log = logging.getLogger(__name__)

TRACK_NAME = {"circuit": "circuit/0", "linear": "linear/0", "umbmark": "umbmark/0"}


def default_tracks(arc_radius_mm: float = 150.0) -> dict[str, object]:
    """The three printed tracks of a campaign, as drawn on the floor view."""
    return {
        "circuit/0": Circuit(arc_radius_mm=arc_radius_mm),
        "linear/0": LinearStrip(),
        "umbmark/0": UMBmarkSquare(),
    }


def log_run_data(
    recorder: FleetRecorder, tracks: Mapping[str, Any], r: bus.RunResult, data: RunData
) -> None:
    """Log one finished run (its result ``r`` and samples ``data``) on its track."""
    track_name = TRACK_NAME.get(r.procedure, f"{r.procedure}/0")
    track = tracks.get(track_name)
    odom = data.odom
    if track is not None:
        odom = pose_track_to_world(odom, track.start_pose(r.direction))
    counts = data.counts.astype(float)
    t_s = data.t_ms / 1000.0  # the robot's own clock: monotonic per robot
    speeds = None
    if len(t_s) > 1 and r.params is not None and np.all(np.diff(t_s) > 0):
        rate = np.gradient(counts, t_s, axis=0)
        radii = np.array([r.params.wheel_radius_left_mm, r.params.wheel_radius_right_mm])
        speeds = rate * 2.0 * np.pi * radii / r.params.counts_per_rev
    edge_times = np.array([k.t_ms for k in r.ticks], float) / 1000.0 if r.ticks else None
    phase = r.run_id.split(".")[2] if r.run_id.count(".") >= 5 else ""
    recorder.log_run(
        r.robot_id,
        r.run_id,
        phase=phase,
        procedure=r.procedure,
        direction=r.direction,
        t_s=t_s,
        odom_xyth=odom,
        truth_xyth=data.truth_xyth if len(data.truth_xyth) else None,
        sensors=data.sensors,
        threshold=TICK_RISE,
        rearm=TICK_FALL,
        edge_times=edge_times,
        wheel_speeds=speeds,
        counts=counts,
        track=track_name,
        status="ok" if r.status == "completed" else "aborted",
    )


class StoredRuns(Protocol):
    """What :func:`replay_store` reads of a :class:`~odocal.coordinator.store.Store`."""

    def runs(self, campaign_id: str, robot_id=None, phase=None, status=None) -> list: ...

    def telemetry(self, run_id: str) -> bytes | None: ...


@dataclass(frozen=True)
class Replayed:
    """Completed runs drawn from the store, and those it kept no samples of (``missing``:
    the coordinator stopped between the run's result and its samples being written, or the
    campaign ran with ``--rerun off``)."""

    logged: list[str]
    missing: list[str]


def stored_runs_to_draw(store: StoredRuns, campaign_id: str) -> Iterator[tuple[Any, Any, Any]]:
    """``(row, result, body)`` of every completed run of ``campaign_id``, in the order the runs
    completed (so the ``run`` timeline counts them as the live recording did); ``body`` the
    packed samples the store kept of that very attempt, or ``None`` (none kept, unreadable,
    or another attempt's)."""
    rows = [r for r in store.runs(campaign_id, status="completed") if r.result]
    rows.sort(key=lambda r: (r.ended_at or 0.0, r.run_id))
    for row in rows:
        result = bus.decode(row.result, bus.RunResult)
        body = store.telemetry(row.run_id)
        try:
            data = unpack(body) if body else None
        except RunDataError as exc:
            log.warning("%s: stored samples unreadable (%s): not drawn", row.run_id, exc)
            data = None
        if data is None or data.serial_run_id != result.serial_run_id:
            yield row, result, None
        else:
            yield row, result, body


def replay_store(
    recorder: FleetRecorder, store: StoredRuns, campaign_id: str, tracks: Mapping[str, Any]
) -> Replayed:
    """Log every completed run of ``campaign_id`` the store kept samples of
    (:func:`stored_runs_to_draw`)."""
    logged, missing = [], []
    for row, result, body in stored_runs_to_draw(store, campaign_id):
        if body is None:
            missing.append(row.run_id)  # none kept, or another attempt's
            continue
        log_run_data(recorder, tracks, result, unpack(body))
        logged.append(row.run_id)
    return Replayed(logged, missing)


def rebuild(
    recorder: FleetRecorder,
    store: StoredRuns,
    campaign_id: str,
    results: Mapping[str, Any],
    tracks: Mapping[str, Any] | None = None,
) -> Replayed:
    """A campaign's whole recording from the store: tracks, every completed run, the results
    view; the recorder is closed (its ``.rrd`` complete) on return."""
    tracks = tracks or default_tracks()
    try:
        recorder.log_tracks(tracks)
        done = replay_store(recorder, store, campaign_id, tracks)
        recorder.log_results(results)
    finally:
        recorder.close()
    return done


def rebuild_from_args(
    args: argparse.Namespace,
    store: StoredRuns,
    campaign_id: str,
    out_dir: str | Path,
    results: Mapping[str, Any],
) -> str:
    """``report CAMPAIGN --rerun save|serve|connect``: :func:`rebuild` into the sink the
    options name (``OUT/fleet.rrd`` by default); one line saying what was drawn."""
    robots = sorted(results.get("robots", {}))
    recorder = recorder_from_args(args, campaign_id, out_dir, robots=robots)
    done = rebuild(recorder, store, campaign_id, results)
    line = f"rerun: {len(done.logged)} completed runs drawn"
    if done.missing:
        more = f" and {len(done.missing) - 5} more" if len(done.missing) > 5 else ""
        line += (
            f"; no samples kept of {len(done.missing)} ({', '.join(done.missing[:5])}{more}: "
            "a run that ended as the coordinator stopped, or a campaign run with --rerun off)"
        )
    return line
