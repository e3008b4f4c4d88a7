r"""Log a calibration campaign to Rerun: :class:`FleetRecorder`, a pure logging façade.

The coordinator decides *when* to log; this module only turns plain numpy arrays and the
``results.json`` dict into Rerun entities (layout and blueprint: :mod:`.blueprint`).

Sinks: :mod:`.rerun_sinks` (``--rerun save|serve|connect|off``).

One recording per campaign: the recording id is a UUID5 of the campaign id
(:func:`recording_id_for`), so several processes that log the same campaign (coordinator,
simulated fleet) land in one recording when they stream to one viewer, and their ``.rrd``
files merge when opened together.

The roots ``tracks`` and ``fleet`` carry ``Transform3D(scale=[1, -1, 1])`` so the floor reads y up
(content: :mod:`.entities`, :mod:`.results_view`).
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import signal
import subprocess
import sys
import threading
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from odocal.coordinator.recording.blueprint import RUN_TIMELINE, TIMELINE, build_blueprint
from odocal.coordinator.recording.decimate import DEFAULT, FULL_RATE, Decimation
from odocal.coordinator.recording.entities import (
    annotation_context,
    floor_extent,
    layout_tracks,
    legend_entities,
    name_tracks,
    robot_entities,
    track_entities,
)
from odocal.coordinator.recording.results_view import results_entities
from odocal.coordinator.recording.run_entities import RunSamples, run_entities, series_columns
from odocal.coordinator.recording.sinks import SinkSpec, open_sinks, sink_from_args, stop_process

APPLICATION_ID = "odocal"
_NAMESPACE = uuid.UUID("6f646f63-616c-4000-8000-726572756e00")  # fixed: ids must be stable


def recording_id_for(campaign_id: str) -> str:
    """The campaign's recording id: ``uuid5(odocal namespace, campaign_id)``."""
    return str(uuid.uuid5(_NAMESPACE, str(campaign_id)))


class FleetRecorder:
    """One campaign's Rerun recording (an explicit :class:`rerun.RecordingStream`).

    Parameters
    ----------
    campaign_id
        Names the recording; its id is :func:`recording_id_for` of it.
    sink
        A :class:`SinkSpec`; ``kind="off"`` makes every method a no-op.
    robots
        Robots known up front (their Signals views are in the first blueprint; otherwise the
        blueprint is re-sent as the first ``max_signal_robots`` robots appear).
    strict
        Rerun strict mode (bad archetype input raises ``ValueError``); sets the process-wide
        flag while the recorder is open. Tests turn it on.
    handle_sigterm
        If SIGTERM has the default action and this is the main thread, install a handler that
        exits normally (``SystemExit(143)``) so the ``.rrd`` tail and footer are written.
    decimation
        What of each run is kept (:mod:`.decimate`): by default trajectories within 0.25 mm,
        line sensors at full rate only around the tick crossings, the rest thinned;
        :data:`~.decimate.FULL_RATE` keeps every sample (``--rerun-full-rate``).
    batch_samples
        Time series (pose, sensors, wheels, counts) are buffered per robot and sent in one
        ``send_columns`` per entity once a robot has this many samples pending (and at
        :meth:`flush` / :meth:`close`). Default: 20,000 for ``save``, 0 (every run at once) for
        the live sinks ``serve`` and ``connect``. Trajectory strips are always sent at once.
    """

    def __init__(
        self,
        campaign_id: str,
        sink: SinkSpec,
        *,
        robots: Sequence[str] = (),
        strict: bool = False,
        handle_sigterm: bool = True,
        max_signal_robots: int = 6,
        decimation: Decimation = DEFAULT,
        batch_samples: int | None = None,
    ) -> None:
        self.campaign_id = str(campaign_id)
        self.sink = sink
        self.recording_id = recording_id_for(self.campaign_id)
        self.viewer_url: str | None = None
        self.grpc_url: str | None = None
        self.server_pid: int | None = None
        self._strict = bool(strict)
        self._max_signal_robots = int(max_signal_robots)
        self.decimation = decimation
        live = sink.kind in ("serve", "connect")
        self._batch_samples = (0 if live else 20_000) if batch_samples is None else batch_samples
        self._pending: dict[str, list[RunSamples]] = {}
        self._pending_n: dict[str, int] = {}
        self._context_dirty = False
        self._robots: dict[str, int] = {}
        self._declared = [str(r) for r in robots]
        self._placements: dict[str, np.ndarray] = {}
        self._tracks: dict[str, Any] = {}
        self._tracks_extent: tuple[float, float, float, float] | None = None
        self._floor_extent: tuple[float, float, float, float] | None = None
        self._blueprint_sent = False
        self._lock = threading.Lock()
        self._run_counter = 0
        self._server: subprocess.Popen | None = None
        self._prev_sigterm: Any = None
        self._prev_strict: bool | None = None
        self._rec: rr.RecordingStream | None = None
        if sink.kind != "off":
            self._open(sink, handle_sigterm)

    def _open(self, sink: SinkSpec, handle_sigterm: bool) -> None:
        """Start the recording stream and its sinks; log the static context."""
        if self._strict:
            self._prev_strict = rr.strict_mode()
            rr.set_strict_mode(True)
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        try:
            opened = open_sinks(rec, sink, None)  # the blueprint: once the floor is known
        except BaseException:
            self._restore_strict()
            raise
        self.grpc_url, self.viewer_url, self._server = (
            opened.grpc_url,
            opened.viewer_url,
            opened.server,
        )
        self.server_pid = None if opened.server is None else opened.server.pid
        self._rec = rec
        rec.send_recording_name(self.campaign_id)
        self._log_static("tracks", rr.Transform3D(scale=[1.0, -1.0, 1.0]))
        self._log_static("fleet", rr.Transform3D(scale=[1.0, -1.0, 1.0]))
        with self._lock:
            for r in self._declared:
                self._robot_locked(r)
            self._log_context()
        if handle_sigterm:
            self._install_sigterm()
        atexit.register(self.close)

    # ------------------------------------------------------------------------------ sinks

    @property
    def enabled(self) -> bool:
        """Whether anything is being recorded."""
        return self._rec is not None

    @property
    def path(self) -> Path | None:
        """The ``.rrd`` file written, if any."""
        return self.sink.path if self.enabled else None

    def _blueprint(self):
        return build_blueprint(
            self._signal_robots(),
            max_signal_robots=self._max_signal_robots,
            floor_extent=self._floor_extent,
        )

    def _signal_robots(self) -> list[str]:
        return (self._declared or list(self._robots))[: self._max_signal_robots]

    def _install_sigterm(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
            return  # the host's own handler must exit normally (or call close())

        def _exit(signum: int, frame: Any) -> None:
            raise SystemExit(128 + signum)

        self._prev_sigterm = signal.signal(signal.SIGTERM, _exit)

    def _restore_strict(self) -> None:
        if self._prev_strict is not None:
            rr.set_strict_mode(self._prev_strict)
            self._prev_strict = None

    def close(self, *, keep_serving: bool = False) -> None:
        """Flush, disconnect (writes the ``.rrd`` footer) and stop the ``serve`` child.

        With ``keep_serving`` the ``serve`` child keeps running (its pid is ``server_pid``;
        the browser keeps the data until it is killed). Idempotent.
        """
        if self._rec is None:
            return
        self.flush()
        rec, self._rec = self._rec, None
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)
        rec.disconnect()
        if not keep_serving:
            stop_process(self._server)
        self._server = None
        if self._prev_sigterm is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._prev_sigterm)
            self._prev_sigterm = None
        self._restore_strict()

    def __enter__(self) -> FleetRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------------- helpers

    def _log_static(self, path: str, *arch: Any) -> None:
        self._rec.log(path, *arch, static=True, strict=self._strict or None)  # type: ignore[union-attr]

    def set_robots(self, robots: Sequence[str]) -> None:
        """Declare the campaign's robots (fixes the Signals tab and the colours)."""
        if self._rec is None:
            return
        with self._lock:
            self._declared = [str(r) for r in robots]
            for r in self._declared:
                self._robot_locked(r)
            self._log_context()
            self._send_blueprint()

    def _log_context(self) -> None:
        """The robots' colours and the Floor legend; the blueprint again if the legend grew
        (the Floor view opens on the tracks and the legend)."""
        if self._context_dirty and self._rec is not None:
            self._context_dirty = False
            for path, archetypes in annotation_context(self._robots):
                self._log_static(path, *archetypes)
            if self._tracks_extent is None:
                return
            legend, extent = legend_entities(self._robots, self._tracks_extent)
            for path, archetypes in legend:
                self._log_static(path, *archetypes)
            if extent != self._floor_extent:
                self._floor_extent = extent
                if self._blueprint_sent:
                    self._send_blueprint()

    def _send_blueprint(self) -> None:
        """The default blueprint, made active (first sent by :meth:`log_tracks` or the first
        :meth:`flush`, so that the Floor view opens on the tracks; again when it changes)."""
        self._blueprint_sent = True
        self._rec.send_blueprint(self._blueprint(), make_active=True, make_default=True)  # type: ignore[union-attr]

    def _robot(self, robot: str) -> int:
        with self._lock:
            return self._robot_locked(robot)

    def _robot_locked(self, robot: str) -> int:
        if robot in self._robots:
            return self._robots[robot]
        idx = self._robots[robot] = len(self._robots)
        for path, archetypes in robot_entities(robot, idx):
            self._log_static(path, *archetypes)
        self._context_dirty = True
        if self._batch_samples == 0:  # live: colours and labels at once
            self._log_context()
        if self._blueprint_sent and robot in self._signal_robots() and robot not in self._declared:
            self._send_blueprint()
        return idx

    # ------------------------------------------------------------------------------ data

    def log_tracks(
        self,
        tracks: Mapping[str, Any] | Sequence[Any],
        placements: Mapping[str, ArrayLike] | None = None,
    ) -> dict[str, np.ndarray]:
        """Draw printed tracks on the floor (static) under ``tracks/<kind>/<n>``.

        Parameters
        ----------
        tracks
            ``{"circuit/0": Circuit(...), ...}`` or a sequence of tracks (named ``<kind>/<n>``
            in order); anything with ``polylines()`` and ``bbox()`` (:mod:`odocal.schemas.tracks`).
        placements
            Floor pose ``(x, y, ψ)`` of each track's origin; by default tracks are laid out side
            by side, kinds left to right, several of one kind in a grid.

        Returns
        -------
        dict
            The placement of each name; :meth:`log_run` draws runs on that track with it.
        """
        named = name_tracks(tracks)
        layout = layout_tracks(named)
        layout.update({k: np.asarray(v, float) for k, v in (placements or {}).items()})
        if self._rec is None:
            return layout
        for name, track in named.items():
            for path, archetypes in track_entities(name, track, layout[name]):
                self._log_static(path, *archetypes)
        with self._lock:
            self._placements.update(layout)
            self._tracks.update(named)
            self._tracks_extent = floor_extent(self._tracks, self._placements)
            self._context_dirty = True
            self._log_context()
            if not self._blueprint_sent:
                self._send_blueprint()
        return layout

    def log_run(
        self,
        robot: str,
        run_id: int | str,
        *,
        phase: str,
        procedure: str,
        t_s: ArrayLike,
        odom_xyth: ArrayLike,
        direction: str | None = None,
        truth_xyth: ArrayLike | None = None,
        sensors: ArrayLike | None = None,
        threshold: float | None = None,
        rearm: float | None = None,
        edge_times: ArrayLike | None = None,
        ticks_xy: ArrayLike | None = None,
        wheel_speeds: ArrayLike | None = None,
        counts: ArrayLike | None = None,
        world_from_track: ArrayLike | None = None,
        track: str | None = None,
        status: str = "ok",
    ) -> None:
        """Log one run, batched: whole strips plus one ``send_columns`` per series.

        Parameters
        ----------
        t_s
            (n,) sample times, seconds on the campaign clock (timeline ``sim_time``).
        odom_xyth
            (n, 3) odometry poses ``(x_mm, y_mm, θ_rad)`` in the track frame.
        truth_xyth
            (m, 3) true poses (simulation), any m; drawn as a strip.
        sensors
            (n, 5) calibrated line-sensor readings DN1..DN5 (0..1000); ``threshold``,
            ``rearm`` the tick rule's levels on DN1, DN5 (:data:`~.blueprint.TICK_RISE`);
            ``edge_times`` (e,) times of the rising edges used.
        ticks_xy
            (k, 2) where ticks were detected, track frame; default: the odometry position at
            each of ``edge_times``.
        wheel_speeds, counts
            (n, 2) left/right wheel speeds (mm/s) and cumulative encoder counts (all of
            these from Telemetry rows:
            :func:`~odocal.coordinator.recording.entities.from_telemetry`).
        world_from_track
            The track's floor placement ``(x, y, ψ)``; default: the placement of ``track``
            (default ``"<procedure>/0"``) from :meth:`log_tracks`, else the identity.
        """
        if self._rec is None:
            return
        idx = self._robot(robot)
        run_seq, place = self._next_run(run_id, track or f"{procedure}/0")
        if world_from_track is not None:
            place = np.asarray(world_from_track, float)
        info = {
            "phase": phase,
            "procedure": procedure,
            "direction": direction or "",
            "status": status,
        }
        # fmt: off
        payload = run_entities(
            robot, idx, run_id, run_seq, info=info, t_s=t_s, odom_xyth=odom_xyth,
            truth_xyth=truth_xyth, sensors=sensors, threshold=threshold, rearm=rearm,
            edge_times=edge_times, ticks_xy=ticks_xy, wheel_speeds=wheel_speeds, counts=counts,
            placement=np.zeros(3) if place is None else place, decimation=self.decimation,
        )
        # fmt: on
        if payload is None:
            return
        self._log_at_end(payload, run_seq)
        self._buffer_series(robot, payload.samples)

    def _log_at_end(self, payload, run_seq: int) -> None:
        """A run's strips and markers, at its end on both timelines."""
        rec, strict = self._rec, self._strict or None
        rec.set_time(TIMELINE, duration=payload.t_end)
        rec.set_time(RUN_TIMELINE, sequence=run_seq)
        for path, archetypes in payload.at_end:
            rec.log(path, *archetypes, strict=strict)

    def _next_run(self, run_id: int | str, track: str) -> tuple[int, np.ndarray | None]:
        """The run's sequence number on the ``run`` timeline and its track's placement."""
        with self._lock:
            try:
                run_seq = int(run_id)
            except (TypeError, ValueError):
                run_seq = self._run_counter
            self._run_counter = max(self._run_counter, run_seq) + 1
            return run_seq, self._placements.get(track)

    def _buffer_series(self, robot: str, samples: RunSamples) -> None:
        """Queue a run's time series; send the robot's queue once it holds enough samples."""
        with self._lock:
            pending = self._pending.setdefault(robot, [])
            pending.append(samples)
            count = self._pending_n[robot] = self._pending_n.get(robot, 0) + samples.n
            if count < self._batch_samples:
                return
            self._pending[robot], self._pending_n[robot] = [], 0
        self._send_series(robot, pending)

    def _send_series(self, robot: str, runs: list[RunSamples]) -> None:
        strict = self._strict or None
        for path, indexes, columns in series_columns(robot, runs):
            self._rec.send_columns(path, indexes=indexes, columns=columns, strict=strict)  # type: ignore[union-attr]

    def flush(self) -> None:
        """Send every buffered series now and wait until the sinks have them."""
        if self._rec is None:
            return
        with self._lock:
            pending, self._pending, self._pending_n = self._pending, {}, {}
            self._log_context()
            if not self._blueprint_sent:
                self._send_blueprint()
        for robot, runs in pending.items():
            self._send_series(robot, runs)
        self._rec.flush()

    def log_results(self, results: Mapping[str, Any]) -> None:
        """Log the ``results.json``-shaped dict (static) under ``results/...``."""
        if self._rec is None:
            return
        for robot in sorted(results.get("robots", {})):
            self._robot(robot)
        with self._lock:
            index = dict(self._robots)
            self._log_context()
        for path, archetypes in results_entities(results, index):
            self._log_static(path, *archetypes)


# --------------------------------------------------------------------------------- CLI


def recorder_from_args(
    args: argparse.Namespace,
    campaign_id: str,
    out_dir: str | Path | None,
    *,
    robots: Sequence[str] = (),
    strict: bool = False,
) -> FleetRecorder:
    """A :class:`FleetRecorder` for the parsed ``--rerun*`` options; prints where to look."""
    full = bool(getattr(args, "rerun_full_rate", False))
    rec = FleetRecorder(
        campaign_id,
        sink_from_args(args, out_dir),
        robots=robots,
        strict=strict,
        decimation=FULL_RATE if full else DEFAULT,
    )
    if rec.viewer_url:
        print(f"rerun: web viewer at {rec.viewer_url}", file=sys.stderr)
    elif rec.path is not None:
        print(f"rerun: recording to {rec.path} (open with `rerun {rec.path}`)", file=sys.stderr)
    return rec
