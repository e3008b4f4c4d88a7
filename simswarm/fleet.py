r"""A simulated fleet: physics, sensors and firmware of many robots stepped together.

One :meth:`Fleet.step` is one firmware control period (default 10 ms) for **every** robot:

1. bytes the host wrote since the last step are decoded and handled by each robot's firmware
   (commands take effect at the period boundary, like the real loop polling USB);
2. operator actions that fell due (button presses);
3. line sensors are read at the true poses (one vectorised raster lookup for all robots);
4. the firmware control loop runs (one vectorised pass) and yields motor commands;
5. physics integrates ``motion.physics_dt_ms`` sub-steps under those commands;
6. messages the firmware produced are framed onto each robot's serial TX buffer (only while a
   host is connected: the real robot drops what it writes while DTR is low).

Simulated time is ``step × control_period``; nothing in this module reads the wall clock.

The world
---------
Each robot lives in its own copy of the world (robots never collide); one print of each track
(circuit, linear strip, UMBmark square) is shared by all robots, each printed with a scale
error :math:`1 + N(0, \sigma)` (``noise.print_scale_sd``). When a robot accepts a ``Run`` the
simulated operator puts it on the procedure's track at the start pose for the direction, with
a placement error :math:`N(0, \sigma_{xy})` per axis and :math:`N(0, \sigma_\psi)` in heading
(``noise.placement_sd_mm``, ``noise.placement_heading_sd_deg``) and the run's lighting is drawn
(ambient offset and gain per sensor). If the run waits for button A the operator presses it
:attr:`Fleet.button_delay_s` later.

Ground truth
------------
:attr:`Fleet.on_truth` (optional) receives :class:`TruthBatch` es of the true poses of every
robot with a run in progress (accepted, waiting for its button or driving), sampled every
``truth_period_ms`` and emitted every ``truth_batch`` samples, one batch per robot and run
(a run's last samples go out with the next block, or at once with :meth:`Fleet.flush_truth`).
Robots without a run produce none.

At the end of every successful UMBmark run the operator "measures" the real end pose
(:attr:`Fleet.measure_delay_s` after the run ended, once the robot has come to rest):
:class:`Measurement` in the **run frame** (origin at the printed origin, x along the nominal
start heading of that direction, so a perfect run ends at (0, 0, 0°) both CW and
CCW), with ruler noise :math:`N(0, \sigma_r)` per axis and angle-gauge noise
:math:`N(0, \sigma_g)` (``noise.ruler_sd_mm``, ``noise.angle_gauge_sd_deg``); it goes to
:attr:`Fleet.on_measurement` and :attr:`Fleet.measurements`.

Random streams (all from the scenario seed via :meth:`Scenario.rng`): 1 physics, 2 sensors,
3 operator (print scales, placements, lighting, measurements).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import msgspec
import numpy as np

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.schemas import tracks as T
from odocal.simswarm import sensors as SN
from odocal.simswarm.firmware import Firmware, FirmwareConfig, FirmwareHooks, geometry_from_scenario
from odocal.simswarm.physics import Physics, PhysicsConfig, physics_from_truths

PHYSICS_STREAM, SENSOR_STREAM, OPERATOR_STREAM = 1, 2, 3
TRACK_OF_PROCEDURE = {sp.Procedure.CIRCUIT: 0, sp.Procedure.LINEAR: 1, sp.Procedure.UMBMARK: 2}


class Measurement(msgspec.Struct, frozen=True, kw_only=True):
    """An external measurement of where a robot really ended a UMBmark run (run frame).

    ``x_mm``, ``y_mm``: end position of the axle centre relative to the printed origin, x along
    the run's nominal start heading, y to its left; ``theta_deg``: end heading minus the nominal
    start heading, wrapped to (−180, 180]. ``source`` is ``simulator`` (ground truth + ruler
    noise) or, from other producers, e.g. ``operator``.
    """

    robot_id: str
    run_id: int
    x_mm: float
    y_mm: float
    theta_deg: float
    source: str = "simulator"


class TruthBatch(msgspec.Struct, frozen=True, kw_only=True):
    """True poses of one robot during one run (frame of the run's track)."""

    robot_id: str
    run_id: int  # the serial run id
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


def tracks_from_scenario(scenario: S.Scenario, scales: tuple[float, float, float]) -> list[T.Track]:
    """Circuit, linear strip and UMBmark square as a scenario's ``[tracks]`` describes them."""
    t = scenario.tracks
    line = {
        "line_width_mm": t.line_width_mm,
        "tick_width_mm": t.tick_width_mm,
        "tick_length_mm": t.tick_length_mm,
    }
    return [
        T.Circuit(
            straight_mm=t.straight_mm,
            arc_radius_mm=t.circuit_arc_radius_mm,
            scale=scales[0],
            **line,
        ),
        T.LinearStrip(length_mm=t.strip_length_mm, scale=scales[1], **line),
        T.UMBmarkSquare(side_mm=t.square_side_mm, scale=scales[2]),
    ]


class Fleet(FirmwareHooks):
    """Every robot of a scenario, simulated together.

    Parameters
    ----------
    scenario
        The parsed scenario.
    truth_period_ms
        Ground-truth sampling period for :attr:`on_truth` (multiple of the control period).
    truth_batch
        Samples per :class:`TruthBatch`.
    button_delay_s
        How long the simulated operator takes to press button A after a run is accepted.
    measure_delay_s
        How long after a UMBmark run ends the operator measures (the robot has stopped).
    record_event_truth
        Keep an :class:`EventTruth` for every Event/Segment/Result message (tests, demo).
    """

    def __init__(
        self,
        scenario: S.Scenario,
        *,
        truth_period_ms: int = 50,
        truth_batch: int = 20,
        button_delay_s: float = 1.0,
        measure_delay_s: float = 1.0,
        record_event_truth: bool = False,
    ) -> None:
        self.scenario = scenario
        self.truths = scenario.robots()
        self.ids = [t.id for t in self.truths]
        self.index = {rid: i for i, rid in enumerate(self.ids)}
        n = self.n = len(self.ids)
        m = scenario.motion
        self.control_ms = m.control_period_ms
        self.substeps = m.substeps
        self.dt_physics = m.physics_dt_ms / 1000.0
        self._period_s = self.control_ms / 1000.0
        self.rng_physics = scenario.rng(PHYSICS_STREAM)
        self.rng_sensors = scenario.rng(SENSOR_STREAM)
        self.rng_operator = scenario.rng(OPERATOR_STREAM)
        scales = 1.0 + scenario.noise.print_scale_sd * self.rng_operator.standard_normal(3)
        self.tracks = tracks_from_scenario(scenario, tuple(np.clip(scales, 0.9, 1.1).tolist()))
        self.physics: Physics = physics_from_truths(
            self.truths, PhysicsConfig.from_scenario(scenario), self.rng_physics
        )
        self.geometry = geometry_from_scenario(scenario)
        self.sensors = SN.LineSensors(
            self.tracks,
            self.geometry,
            SN.SensorResponse(
                ambient_sd_run=scenario.noise.ambient_offset_sd,
                noise_sd=scenario.noise.sensor_noise,
            ),
        )
        light = self.sensors.draw_lighting(self.rng_operator, n)
        self.light_offset, self.light_gain = light.offset, light.gain
        self.track_index = np.full(n, -1, dtype=np.intp)
        self._track_arg: int | np.ndarray = -1  # an int when every robot is on one track
        self._light = SN.Lighting(self.light_offset, self.light_gain)
        self._dark = np.zeros((n, 5))
        self.start_pose = np.zeros((n, 3))  # nominal start pose of the current run (track frame)
        self.firmware = Firmware(
            self.ids, FirmwareConfig.from_scenario(scenario), scenario.nominal_params(), self
        )
        self.step_index = 0
        self.connected = np.zeros(n, dtype=bool)
        self.tx: list[bytearray] = [bytearray() for _ in range(n)]
        self._tx_ready: set[int] = set()  # robots whose tx holds bytes
        self._rx: dict[int, bytearray] = {}
        self._decoders = [sp.FrameDecoder() for _ in range(n)]
        self._buttons: dict[int, int] = {}
        self._measure: dict[int, tuple[int, sp.Run]] = {}
        self.button_delay_s = button_delay_s
        self.measure_delay_s = measure_delay_s
        self.measurements: list[Measurement] = []
        self.on_measurement: Callable[[Measurement], None] | None = None
        self.on_truth: Callable[[TruthBatch], None] | None = None
        self.on_frame: Callable[[int, sp.RobotMessage, bytes], None] | None = None
        self.truth_every = max(1, round(truth_period_ms / self.control_ms))
        self.truth_batch = truth_batch
        # truth: the current block of samples, (t_ms, poses (n, 3), run ids (n,), tracks (n,))
        self._truth_buf: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._truth_from = np.zeros(n, dtype=np.intp)  # per robot: first sample not yet emitted
        self.truth_run = np.full(n, -1, dtype=np.int64)  # serial run id in progress, -1 none
        self.record_event_truth = record_event_truth
        self.event_truth: list[EventTruth] = []
        counts = self.physics.counts()
        for i in range(n):
            self.firmware.boot(i, 0, counts[:, i])
        self._flush_output()

    # ---------------------------------------------------------------------------- serial I/O
    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.step_index * self.control_ms / 1000.0

    def robot(self, robot: int | str) -> int:
        """Index of a robot given its index or id."""
        return self.index[robot] if isinstance(robot, str) else int(robot)

    def connect(self, robot: int | str, connected: bool = True) -> None:
        """A host opens (DTR high) or closes the robot's USB serial port."""
        i = self.robot(robot)
        self.connected[i] = connected
        if not connected:
            self.tx[i].clear()
            self._tx_ready.discard(i)

    def write(self, robot: int | str, data: bytes) -> None:
        """Bytes from the host; handled at the next control step."""
        if data:
            self._rx.setdefault(self.robot(robot), bytearray()).extend(data)

    def read(self, robot: int | str) -> bytes:
        """Everything the robot sent since the last read."""
        i = self.robot(robot)
        buf = self.tx[i]
        out = bytes(buf)
        buf.clear()
        self._tx_ready.discard(i)
        return out

    def tx_pending(self) -> set[int]:
        """The robots that sent bytes not yet :meth:`read` (do not modify)."""
        return self._tx_ready

    def send(self, robot: int | str, msg: sp.HostMessage) -> None:
        """Convenience: frame and write one host message."""
        self.write(robot, sp.encode(msg))

    def power_cycle(self, robot: int | str) -> None:
        """Battery off and on: RAM state lost (a run in progress just stops), EEPROM kept."""
        i = self.robot(robot)
        self.physics.omega[:, i] = 0.0
        self._buttons.pop(i, None)
        self._measure.pop(i, None)
        self.truth_run[i] = -1
        self.firmware.boot(i, self.step_index, self.physics.counts()[:, i])
        self._flush_output()

    # ------------------------------------------------------------------------- the world
    def run_accepted(self, i: int, run: sp.Run) -> None:
        """Hook: the operator puts the robot on the procedure's track (with placement error)."""
        k = TRACK_OF_PROCEDURE[sp.Procedure(run.procedure)]
        track = self.tracks[k]
        nominal = np.asarray(track.start_pose(T.direction_of(run.direction)), float)
        noise = self.scenario.noise
        pose = T.perturb_pose(
            nominal,
            self.rng_operator,
            noise.placement_sd_mm,
            math.radians(noise.placement_heading_sd_deg),
        )
        self.track_index[i] = k
        self.truth_run[i] = run.run_id
        ti = self.track_index
        self._track_arg = int(ti[0]) if (ti == ti[0]).all() else ti
        self.start_pose[i] = nominal
        self.physics.place(i, pose[0], pose[1], pose[2])
        light = self.sensors.draw_lighting(self.rng_operator, 1)
        self.light_offset[i], self.light_gain[i] = light.offset[0], light.gain[0]
        if run.start_on_button:
            delay = max(1, round(self.button_delay_s * 1000 / self.control_ms))
            self._buttons[i] = self.step_index + delay

    def run_finished(self, i: int, run: sp.Run, status: int) -> None:
        """Hook: after a completed UMBmark run the operator comes to measure the end pose."""
        self.truth_run[i] = -1
        if run.procedure == sp.Procedure.UMBMARK and status == sp.RunStatus.OK:
            delay = max(1, round(self.measure_delay_s * 1000 / self.control_ms))
            self._measure[i] = (self.step_index + delay, run)

    def _take_measurement(self, i: int, run: sp.Run) -> None:
        noise = self.scenario.noise
        end = T.pose_world_to_track(self.physics.pose()[i], self.start_pose[i])
        z = self.rng_operator.standard_normal(3)
        th = math.degrees(math.remainder(float(end[2]), 2 * math.pi))
        meas = Measurement(
            robot_id=self.firmware.ids[i],
            run_id=run.run_id,
            x_mm=float(end[0]) + noise.ruler_sd_mm * float(z[0]),
            y_mm=float(end[1]) + noise.ruler_sd_mm * float(z[1]),
            theta_deg=th + noise.angle_gauge_sd_deg * float(z[2]),
        )
        self.measurements.append(meas)
        if self.on_measurement is not None:
            self.on_measurement(meas)

    def true_end_pose(self, robot: int | str) -> np.ndarray:
        """The robot's true pose in its current run frame (noise-free measurement)."""
        i = self.robot(robot)
        return T.pose_world_to_track(self.physics.pose()[i], self.start_pose[i])

    # ------------------------------------------------------------------------------ stepping
    def step(self, n_steps: int = 1) -> None:
        """Advance every robot by ``n_steps`` control periods."""
        fw, ph = self.firmware, self.physics
        for _ in range(n_steps):
            k = self.step_index
            if self._rx:
                self._deliver(k)
            if self._buttons:
                for i in [i for i, at in self._buttons.items() if at <= k]:
                    del self._buttons[i]
                    fw.press_button(i, k)
            if self._measure:
                for i in [i for i, (at, _) in self._measure.items() if at <= k]:
                    self._take_measurement(i, self._measure.pop(i)[1])
            busy = bool(fw.mode.any())
            if busy:
                readings = self.sensors.read(ph.q.T, self._track_arg, self._light, self.rng_sensors)
            else:  # nobody runs: nobody looks at the sensors
                readings = self._dark
            cmd = fw.control(k, ph.counts(), ph.edge_age(self._period_s), readings)
            if self.record_event_truth:  # the truth at the instant the firmware sampled
                for i in fw.pending:
                    self._record_truth(i, fw.out[i])
            if busy or not ph.at_rest():
                ph.advance(cmd, self.dt_physics, self.substeps)
            else:  # the whole fleet stands still: time passes, nothing moves
                ph.t += self.substeps * self.dt_physics
            self._flush_output()
            self.step_index = k + 1
            if self.on_truth is not None and (k + 1) % self.truth_every == 0:
                self._sample_truth()

    def advance(self, seconds: float) -> None:
        """Advance simulated time by ``seconds`` (rounded to whole control periods)."""
        self.step(max(0, round(seconds * 1000 / self.control_ms)))

    def run_until(self, done: Callable[[], bool], max_seconds: float, chunk: int = 10) -> bool:
        """Step until ``done()`` (checked every ``chunk`` steps) or ``max_seconds``."""
        end = self.step_index + round(max_seconds * 1000 / self.control_ms)
        while self.step_index < end:
            if done():
                return True
            self.step(min(chunk, end - self.step_index))
        return done()

    def has_input(self) -> bool:
        """Host bytes are waiting to be handled at the next step."""
        return bool(self._rx)

    def idle(self) -> bool:
        """True when no robot is running or waiting for its button and no measurement is due."""
        return not self._measure and not bool(self.firmware.mode.any())

    def run_procedure(
        self,
        robots: list[int | str] | None = None,
        *,
        procedure: int,
        direction: int | list[int] = 0,
        run_id: int = 1,
        max_seconds: float = 600.0,
        **run_fields: int,
    ) -> dict[int, list[sp.RobotMessage]]:
        """Drive one run on each of ``robots`` (default all) through their serial ports.

        A host's view: connects each robot, frames a ``Run`` (``run_id`` + robot index), steps
        until every robot is idle again, and returns the decoded messages each robot sent. A
        ``direction`` list gives one direction per robot.
        """
        idx = [self.robot(r) for r in (robots if robots is not None else range(self.n))]
        dirs = direction if isinstance(direction, list) else [direction] * len(idx)
        decoders = {i: sp.FrameDecoder() for i in idx}
        out: dict[int, list[sp.RobotMessage]] = {i: [] for i in idx}
        for i, d in zip(idx, dirs, strict=True):
            if not self.connected[i]:
                self.connect(i)
            self.read(i)
            self.send(
                i, sp.Run(seq=0, run_id=run_id + i, procedure=procedure, direction=d, **run_fields)
            )
        self.step(1)
        self.run_until(self.idle, max_seconds, chunk=50)
        for i in idx:
            out[i] = decoders[i].feed(self.read(i))
        return out

    # ------------------------------------------------------------------------------ internals
    def _deliver(self, k: int) -> None:
        rx, self._rx = self._rx, {}
        fw = self.firmware
        for i, data in rx.items():
            dec = self._decoders[i]
            before = dataclasses.asdict(dec.stats)
            for msg in dec.feed(bytes(data)):
                fw.receive(i, msg, k)
            after = dataclasses.asdict(dec.stats)
            for kind, v in after.items():
                if kind != "frames" and v > before[kind]:
                    for _ in range(v - before[kind]):
                        fw.frame_error(i, kind)
        if self.record_event_truth:
            for i in fw.pending:
                self._record_truth(i, fw.out[i])
        self._flush_output()

    def _flush_output(self) -> None:
        fw = self.firmware
        if not fw.pending:
            return
        pending = sorted(fw.pending)
        fw.pending.clear()
        for i in pending:
            box = fw.out[i]
            if not box:
                continue
            connected = self.connected[i]
            if self.on_frame is None:
                if connected:  # the common case: every frame straight onto the TX buffer
                    self.tx[i] += b"".join(map(sp.encode, box))
                    self._tx_ready.add(i)
            else:
                for msg in box:
                    frame = sp.encode(msg)
                    if connected:
                        self.tx[i] += frame
                        self._tx_ready.add(i)
                    self.on_frame(i, msg, frame)
            box.clear()

    def _record_truth(self, i: int, box: list[sp.RobotMessage]) -> None:
        ph = self.physics
        for msg in box:
            if isinstance(msg, sp.Event | sp.Segment | sp.Result):
                self.event_truth.append(
                    EventTruth(
                        i,
                        msg,
                        (float(ph.path_mm[0, i]), float(ph.path_mm[1, i])),
                        (float(ph.x[i]), float(ph.y[i]), float(ph.theta[i])),
                    )
                )

    def _sample_truth(self) -> None:
        if not self._truth_buf and not (self.truth_run >= 0).any():
            return  # nobody is running: nothing to record
        self._truth_buf.append(
            (
                self.step_index * self.control_ms,
                self.physics.pose(),
                self.truth_run.copy(),
                self.track_index.copy(),
            )
        )
        if len(self._truth_buf) >= self.truth_batch:
            self._emit_truth(np.nonzero(self._truth_from < len(self._truth_buf))[0])
            self._truth_buf = []
            self._truth_from[:] = 0

    def flush_truth(self, robot: int | str) -> None:
        """Emit robot's samples of the current block now (its run ended: do not wait)."""
        if self.on_truth is not None and self._truth_buf:
            self._emit_truth([self.robot(robot)])

    def _emit_truth(self, robots) -> None:
        """One :class:`TruthBatch` per robot and run from the block's not yet emitted samples."""
        buf = self._truth_buf
        if self.on_truth is None or not buf:
            return
        k = len(buf)
        t_ms = np.array([b[0] for b in buf])
        poses = np.stack([b[1] for b in buf])  # (k, n, 3)
        runs = np.stack([b[2] for b in buf])  # (k, n)
        tracks = np.stack([b[3] for b in buf])
        names = ("circuit", "linear", "umbmark")
        for i in robots:
            j0 = int(self._truth_from[i])
            self._truth_from[i] = k
            r = runs[j0:, i]
            if not (r >= 0).any():
                continue
            cut = np.flatnonzero(np.diff(r)) + 1  # where the run id changes
            for a, b in zip([0, *cut.tolist()], [*cut.tolist(), len(r)], strict=True):
                if r[a] < 0:
                    continue
                p = poses[j0 + a : j0 + b, i]
                tk = int(tracks[j0 + a, i])
                self.on_truth(
                    TruthBatch(
                        robot_id=self.firmware.ids[i],
                        run_id=int(r[a]),
                        track=names[tk] if tk >= 0 else "",
                        t_ms=t_ms[j0 + a : j0 + b].tolist(),
                        x_mm=p[:, 0].tolist(),
                        y_mm=p[:, 1].tolist(),
                        theta_rad=p[:, 2].tolist(),
                    )
                )
