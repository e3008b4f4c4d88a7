"""What the campaign shows in Rerun: each finished run, built from what crossed the bus.

The :class:`~odocal.coordinator.fleet_bus.FleetBus` hooks feed this adapter telemetry and
(simulation) truth batches as they arrive; they are buffered per run and, when the run's
result comes in, handed to :class:`~odocal.coordinator.recording.recorder.FleetRecorder` as one
batch (whole strips and ``send_columns``; never per-sample logging).

Frames: a robot's odometry is relative to its start pose; it is drawn on the printed track by
composing it with the track's nominal start pose for the run's direction
(:meth:`odocal.schemas.tracks.Circuit.start_pose` and friends). The simulator's truth is
already in the track frame. The timeline ``sim_time`` is each robot's own clock (seconds since
it booted): monotonic per robot, so a robot's runs follow each other, and shared by all robots
of a simulated fleet.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np

from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.schemas import bus
from odocal.schemas.tracks import Circuit, LinearStrip, UMBmarkSquare, pose_track_to_world

TRACK_NAME = {"circuit": "circuit/0", "linear": "linear/0", "umbmark": "umbmark/0"}


def default_tracks(arc_radius_mm: float = 150.0) -> dict[str, object]:
    """The three printed tracks of a campaign, as drawn on the floor view."""
    return {
        "circuit/0": Circuit(arc_radius_mm=arc_radius_mm),
        "linear/0": LinearStrip(),
        "umbmark/0": UMBmarkSquare(),
    }


class CampaignRerun:
    """Buffers bus data per run and logs each run once its result arrives."""

    def __init__(self, recorder: FleetRecorder, tracks: dict[str, object] | None = None) -> None:
        self.recorder = recorder
        self.tracks = tracks or default_tracks()
        recorder.log_tracks(self.tracks)
        self._t0 = time.time()
        self._lock = threading.Lock()
        self._telemetry: dict[str, list[bus.TelemetryBatch]] = defaultdict(list)
        self._truth: dict[str, list[bus.TruthBatch]] = defaultdict(list)
        self.runs_logged = 0
        self.grace_s = 1.0
        self._pending: dict[str, tuple[threading.Timer, bus.RunResult]] = {}

    def attach(self, fleet_bus) -> None:
        """Hook the bus (nothing when the recorder is off: telemetry and truth then go
        undecoded, :meth:`FleetBus._unwanted`)."""
        if not self.recorder.enabled:
            return
        fleet_bus.on_telemetry.append(self.on_telemetry)
        fleet_bus.on_truth.append(self.on_truth)
        fleet_bus.on_result.append(lambda msg, _raw: self.on_result(msg))

    def on_telemetry(self, b: bus.TelemetryBatch) -> None:
        if b.run_id:
            with self._lock:
                self._telemetry[b.run_id].append(b)

    def on_truth(self, b: bus.TruthBatch) -> None:
        if b.run_id:
            with self._lock:
                self._truth[b.run_id].append(b)

    def on_result(self, r: bus.RunResult) -> None:
        """Log the run a moment later: the last telemetry and truth batches travel on other
        keys and may be delivered after the result (each subscriber has its own thread)."""
        timer = threading.Timer(self.grace_s, self._log_run, args=(r,))
        timer.daemon = True
        with self._lock:
            self._pending[r.run_id] = (timer, r)
        timer.start()

    def _log_run(self, r: bus.RunResult) -> None:
        with self._lock:
            if self._pending.pop(r.run_id, None) is None:
                return
            tel = self._telemetry.pop(r.run_id, [])
            truth = self._truth.pop(r.run_id, [])
        if not tel:
            return
        t_ms = np.concatenate([np.asarray(b.t_ms, float) for b in tel])
        order = np.argsort(t_ms, kind="stable")

        def col(name: str) -> np.ndarray:
            return np.concatenate([np.asarray(getattr(b, name), float) for b in tel])[order]

        t_ms = t_ms[order]
        odom = np.c_[col("x_mm"), col("y_mm"), col("theta_rad")]
        track_name = TRACK_NAME.get(r.procedure, f"{r.procedure}/0")
        track = self.tracks.get(track_name)
        if track is not None:
            odom = pose_track_to_world(odom, track.start_pose(r.direction))
        counts = np.c_[col("counts_left"), col("counts_right")]
        t_s = t_ms / 1000.0  # the robot's own clock: monotonic per robot, shared in simulation
        sensors = np.concatenate([np.asarray(b.sensors, float).reshape(-1, 5) for b in tel])[order]
        speeds = None
        if len(t_s) > 1 and r.params is not None:
            rate = np.gradient(counts, t_s, axis=0)
            radii = np.array([r.params.wheel_radius_left_mm, r.params.wheel_radius_right_mm])
            speeds = rate * 2.0 * np.pi * radii / r.params.counts_per_rev
        edge_times = None
        if r.ticks:
            edge_times = np.array([k.t_ms for k in r.ticks], float) / 1000.0
        truth_xyth = None
        if truth:
            truth_xyth = np.concatenate(
                [
                    np.c_[np.asarray(b.x_mm), np.asarray(b.y_mm), np.asarray(b.theta_rad)]
                    for b in truth
                ]
            )
        phase = r.run_id.split(".")[2] if r.run_id.count(".") >= 5 else ""
        self.recorder.log_run(
            r.robot_id,
            r.run_id,
            phase=phase,
            procedure=r.procedure,
            direction=r.direction,
            t_s=t_s,
            odom_xyth=odom,
            truth_xyth=truth_xyth,
            sensors=sensors,
            threshold=500.0,
            edge_times=edge_times,
            wheel_speeds=speeds,
            counts=counts,
            track=track_name,
            status="ok" if r.status == "completed" else "aborted",
        )
        self.runs_logged += 1

    def finish(self, results: dict) -> None:
        with self._lock:
            pending = list(self._pending.values())
        for timer, r in pending:
            timer.cancel()
            self._log_run(r)
        self.recorder.log_results(results)
        self.recorder.close()
