r"""A simulated fleet: physics, sensors and firmware of many robots stepped together.

One :meth:`Fleet.step` is one firmware control period (default 10 ms) for **every** robot:

1. bytes the host wrote since the last step are decoded and handled by each robot's firmware
   (commands take effect at the period boundary, like the real loop polling USB);
2. operator actions that fell due (button presses, end-pose measurements);
3. line sensors are read at the true poses (one vectorised raster lookup for all robots);
4. the firmware control loop runs (one vectorised pass) and yields motor commands;
5. physics integrates ``motion.physics_dt_ms`` sub-steps under those commands;
6. messages the firmware produced are framed onto each robot's serial TX buffer (only while a
   host is connected: the real robot drops what it writes while DTR is low).

Simulated time is ``step × control_period``; nothing in this module reads the wall clock.

The fleet is composed of parts, each with its own module and a small public API:

* :attr:`Fleet.ports` — the USB serial ports (:class:`~odocal.simswarm.serial_ports.SerialPorts`);
* :attr:`Fleet.operator` — the simulated operator: track prints, placements, lighting, button
  presses and UMBmark end-pose measurements (:class:`~odocal.simswarm.operator.SimOperator`);
* :attr:`Fleet.truth` — ground truth of runs and of firmware messages
  (:class:`~odocal.simswarm.truth.TruthRecorder`);
* :attr:`Fleet.placements` — which track each robot stands on, its run's start pose and
  lighting (:class:`~odocal.simswarm.world.Placements`);
* :attr:`Fleet.physics`, :attr:`Fleet.sensors`, :attr:`Fleet.firmware` — the robots.

When a robot accepts a ``Run`` (or a ``Move``) the operator puts it on the procedure's track at
the start pose for the direction (with a placement error) and the run's lighting is drawn; if
the run waits for button A the operator presses it later. After a successful UMBmark run the
operator measures the end pose in the run frame (so a perfect run ends at (0, 0, 0°) both CW
and CCW).

**Hands-off mode** (``hands_off=True``, the hands-off campaign's station): every run is on the
station (:data:`~odocal.simswarm.world.STATION`) and starts where the robot's last run left it;
the operator places it (placement error, lighting, as above) only for a run with
``start_on_button`` or a robot never placed, at the run's nominal start on the station
(:func:`~odocal.simswarm.world.nominal_start`); run frames as
:func:`~odocal.simswarm.world.hands_off_frame` says. After every completed ``umbmark_target``
the operator reports the noise-free classic UMBmark error
(:meth:`~odocal.simswarm.operator.SimOperator.report_truth`): the true pose when the last turn
had settled (the search's start) in the frame of the true pose at the run's start.

Random streams (:mod:`odocal.simswarm.streams`), all from the scenario seed: at load, the
physics stream (encoder phases) and the operator's (print scales, the lighting before any run);
then every accepted ``Run`` of robot ``i`` (its run ordinal ``r``: its count of accepted runs
since the fleet was built, :attr:`Fleet.run_ordinal`, kept across power cycles) gets its own
slip, glitch, sensor-noise and operator streams ``SeedSequence(seed, spawn_key=(use, i, r))``.
Nothing another robot does, nor when the run starts, changes what the run draws; and the
robot's state carried into the run (its encoders' phase) is its own history: the operator lets
its wheels run down (:meth:`~odocal.simswarm.physics.Physics.spin_down`) before lifting it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import sensors as SN
from odocal.simswarm.firmware import Firmware, FirmwareConfig, FirmwareHooks, geometry_from_scenario
from odocal.simswarm.operator import SerialRunMeasurement, SimOperator
from odocal.simswarm.physics import Physics, PhysicsConfig, physics_from_truths
from odocal.simswarm.procedures import RunRequest, procedure_of
from odocal.simswarm.serial_ports import FrameHook, SerialPorts
from odocal.simswarm.streams import (
    GLITCH,
    OPERATOR,
    OPERATOR_AT_LOAD,
    PHYSICS_AT_LOAD,
    SENSOR_NOISE,
    SLIP,
    DrawBlocks,
    run_stream,
)
from odocal.simswarm.truth import TruthRecorder
from odocal.simswarm.world import (
    STATION,
    TRACK_OF_PROCEDURE,
    Placements,
    hands_off_frame,
    nominal_start,
    tracks_from_scenario,
)

#: Control periods of sensor noise per robot and block.
SENSOR_BLOCK = 128


class Fleet(FirmwareHooks):
    """Every robot of a scenario, simulated together.

    Parameters
    ----------
    scenario
        The parsed scenario.
    truth_period_ms
        Ground-truth sampling period (multiple of the control period).
    truth_batch
        Samples per block of ground truth (:class:`~odocal.simswarm.truth.TruthRecorder`).
    button_delay_s
        How long the simulated operator takes to press button A after a run is accepted.
    measure_delay_s
        How long after a UMBmark run ends the operator measures (the robot has stopped).
    record_event_truth
        Keep an :class:`~odocal.simswarm.truth.EventTruth` for every Event/Segment/Result.
    hands_off
        The hands-off station mode (module docstring).
    robots
        Simulate only these of the scenario's robots (a shard: ``odocal-sim run --shard``),
        each with its true dimensions from the whole scenario.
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
        hands_off: bool = False,
        robots: Sequence[str] | None = None,
    ) -> None:
        self.scenario = scenario
        self.hands_off = hands_off
        everyone = scenario.robots()
        chosen = None if robots is None else set(robots)
        #: each simulated robot's index in the whole scenario: its random streams are keyed by
        #: it, so a robot draws the same in a shard as in the whole fleet
        self.scenario_index = [
            k for k, t in enumerate(everyone) if chosen is None or t.id in chosen
        ]
        self.truths = [everyone[k] for k in self.scenario_index]
        self.ids = [t.id for t in self.truths]
        self.index = {rid: i for i, rid in enumerate(self.ids)}
        n = self.n = len(self.ids)
        m = scenario.motion
        self.control_ms = m.control_period_ms
        self.step_index = 0
        self.run_ordinal = np.zeros(n, dtype=np.int64)
        #: (n,) hands-off: the robot has been placed on the station (it stays where it drove)
        self.placed = np.zeros(n, dtype=bool)
        # hands-off umbmark_target: the true poses at the run's start and the search's start
        self._truth_start: dict[int, np.ndarray] = {}
        self._truth_search: dict[int, np.ndarray] = {}
        self.operator = SimOperator(
            scenario.noise,
            scenario.rng(OPERATOR_AT_LOAD),
            self.control_ms,
            button_delay_s=button_delay_s,
            measure_delay_s=measure_delay_s,
        )
        self.tracks = tracks_from_scenario(scenario, self.operator.print_scales())
        self.physics: Physics = physics_from_truths(
            self.truths,
            PhysicsConfig.from_scenario(scenario),
            scenario.rng(PHYSICS_AT_LOAD),
            self.scenario_index,
            len(everyone),
        )
        self.sensor_noise = DrawBlocks(n, SENSOR_BLOCK, SN.N_SENSORS)
        self.geometry = geometry_from_scenario(scenario)
        response = SN.SensorResponse(
            ambient_sd_run=scenario.noise.ambient_offset_sd, noise_sd=scenario.noise.sensor_noise
        )
        self.sensors = SN.LineSensors(self.tracks, self.geometry, response)
        lit = self.operator.lighting(self.sensors, len(everyone))  # the whole fleet's, as above
        self.placements = Placements(SN.Lighting(*(a[self.scenario_index] for a in lit)))
        self.firmware = Firmware(
            self.ids, FirmwareConfig.from_scenario(scenario), scenario.nominal_params(), self
        )
        self.ports = SerialPorts(n)
        self.truth = TruthRecorder(
            n,
            self.robot_id,
            every=max(1, round(truth_period_ms / self.control_ms)),
            batch=truth_batch,
            record_events=record_event_truth,
        )
        self._dark = np.zeros((n, SN.N_SENSORS))  # what the sensors read while nobody runs
        counts = self.physics.counts()
        for i in range(n):
            self.firmware.boot(i, 0, counts[:, i])
        self._flush_output()

    # --------------------------------------------------------------------------- identity
    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.step_index * self.control_ms / 1000.0

    def robot(self, robot: int | str) -> int:
        """Index of a robot given its index or id."""
        return self.index[robot] if isinstance(robot, str) else int(robot)

    def robot_id(self, i: int) -> str:
        """The id robot ``i``'s firmware reports (its EEPROM's)."""
        return self.firmware.ids[i]

    # ------------------------------------------------------------------------- serial I/O
    @property
    def connected(self) -> np.ndarray:
        """(n,) bool: a host holds the robot's port open."""
        return self.ports.connected

    @property
    def on_frame(self) -> FrameHook | None:
        """Optional hook seeing every frame a robot sends (:attr:`SerialPorts.on_frame`)."""
        return self.ports.on_frame

    @on_frame.setter
    def on_frame(self, hook: FrameHook | None) -> None:
        self.ports.on_frame = hook

    def connect(self, robot: int | str, connected: bool = True) -> None:
        """A host opens (DTR high) or closes the robot's USB serial port."""
        self.ports.connect(self.robot(robot), connected)

    def write(self, robot: int | str, data: bytes) -> None:
        """Bytes from the host; handled at the next control step."""
        self.ports.write(self.robot(robot), data)

    def read(self, robot: int | str) -> bytes:
        """Everything the robot sent since the last read."""
        return self.ports.read(self.robot(robot))

    def tx_pending(self) -> set[int]:
        """The robots that sent bytes not yet :meth:`read` (do not modify)."""
        return self.ports.tx_pending()

    def has_input(self) -> bool:
        """Host bytes are waiting to be handled at the next step."""
        return self.ports.has_input()

    def send(self, robot: int | str, msg: sp.HostMessage) -> None:
        """Convenience: frame and write one host message."""
        self.write(robot, sp.encode(msg))

    def power_cycle(self, robot: int | str) -> None:
        """Battery off and on: RAM state lost (a run in progress just stops), EEPROM kept."""
        i = self.robot(robot)
        self.physics.omega[:, i] = 0.0
        self.operator.forget(i)
        self.truth.run_ended(i)
        self.firmware.boot(i, self.step_index, self.physics.counts()[:, i])
        self._flush_output()

    def set_millis(self, robot: int | str, ms: int) -> None:
        """The robot's ``millis()`` reads ``ms`` now, as if it had been powered up that long ago
        (its clock on the wire wraps at 2³² ms, 49.7 days, as the real 3pi+'s does; this lets a
        run cross the wrap). A power cycle starts it at 0 again."""
        self.firmware.set_millis(self.robot(robot), ms, self.step_index)

    # -------------------------------------------------------------------------- the world
    @property
    def measurements(self) -> list[SerialRunMeasurement]:
        """Every end-pose measurement the operator took (:attr:`SimOperator.measurements`)."""
        return self.operator.measurements

    def run_accepted(self, i: int, run: RunRequest) -> None:
        """Hook: the operator lets the robot's wheels stop, puts it on the procedure's track
        (with placement error) and the run's lighting is drawn; the run's streams start.
        Hands-off, a robot already on the station stays where it is unless the run waits for
        button A."""
        r, seed = int(self.run_ordinal[i]), self.scenario.seed
        key = self.scenario_index[i]
        self.run_ordinal[i] = r + 1
        ph, motion = self.physics, self.scenario.motion
        ph.spin_down(i, motion.physics_dt_ms / 1000.0, motion.substeps)
        self.firmware.read_encoders(i, ph.counts()[:, i])
        procedure = procedure_of(run)
        direction = run.direction if isinstance(run, sp.Run) else sp.Direction.CCW
        k = STATION if self.hands_off else TRACK_OF_PROCEDURE[sp.Procedure(procedure)]
        nominal = nominal_start(self.tracks[k], procedure, direction)
        place = not self.hands_off or bool(run.start_on_button) or not self.placed[i]
        rng = run_stream(seed, OPERATOR, key, r)
        if place:
            pose, lighting = self.operator.prepare_run(i, nominal, self.sensors, rng)
        else:
            self.operator.keep_in_place(i, rng)
        frame = hands_off_frame(procedure, nominal) if self.hands_off else nominal
        self.placements.put(i, k, frame)
        self.truth.run_started(i, run.run_id)
        if place:
            ph.place(i, pose[0], pose[1], pose[2])
            self.placed[i] = True
        ph.start_run(i, run_stream(seed, SLIP, key, r), run_stream(seed, GLITCH, key, r))
        self.sensor_noise.start(i, run_stream(seed, SENSOR_NOISE, key, r))
        if place:
            self.placements.light(i, lighting)
        if run.start_on_button:
            self.operator.press_button_later(i, self.step_index)

    def run_started(self, i: int, run: RunRequest) -> None:
        """Hook: hands-off, the true pose an ``umbmark_target`` starts from is kept."""
        if self.hands_off and procedure_of(run) == sp.Procedure.UMBMARK_TARGET:
            self._truth_start[i] = self.physics.pose()[i].copy()

    def search_started(self, i: int, run: RunRequest) -> None:
        """Hook: hands-off, the true pose where the square ended (the search's start) is kept."""
        if self.hands_off:
            self._truth_search[i] = self.physics.pose()[i].copy()

    def run_finished(self, i: int, run: RunRequest, status: int) -> None:
        """Hook: after a completed UMBmark run the operator comes to measure the end pose;
        hands-off, a completed ``umbmark_target``'s true classic error is reported."""
        self.truth.run_ended(i)
        procedure = procedure_of(run)
        start, end = self._truth_start.pop(i, None), self._truth_search.pop(i, None)
        if status != sp.RunStatus.OK:
            return
        if procedure == sp.Procedure.UMBMARK:
            self.operator.measure_later(i, self.step_index, run)
        elif procedure == sp.Procedure.UMBMARK_TARGET and start is not None and end is not None:
            self.operator.report_truth(self.robot_id(i), run.run_id, start, end)
            self.operator.report_rest_truth(self.robot_id(i), run.run_id, self.true_end_pose(i))

    def true_end_pose(self, robot: int | str) -> np.ndarray:
        """The robot's true pose in its current run frame (noise-free measurement)."""
        i = self.robot(robot)
        return self.placements.run_frame(i, self.physics.pose()[i])

    # --------------------------------------------------------------------------- stepping
    def step(self, n_steps: int = 1) -> None:
        """Advance every robot by ``n_steps`` control periods."""
        fw, ph, op, truth = self.firmware, self.physics, self.operator, self.truth
        place, motion = self.placements, self.scenario.motion
        period_s, dt = self.control_ms / 1000.0, motion.physics_dt_ms / 1000.0
        for _ in range(n_steps):
            k = self.step_index
            if self.ports.has_input():
                self._deliver(k)
            for i in op.buttons_due(k):
                fw.press_button(i, k)
            for i, run in op.measurements_due(k):
                op.measure_due(i, self.robot_id(i), run.run_id, self.true_end_pose(i))
            busy = bool(fw.mode.any())
            if busy:  # robots in a run take their next row of sensor noise
                readings = self.sensors.read_from(
                    ph.q.T, place.track_arg, place.lighting, self.sensor_noise, fw.mode
                )
            else:  # nobody runs: nobody looks at the sensors
                readings = self._dark
            cmd = fw.control(k, ph.counts(), ph.edge_age(period_s), readings)
            if truth.record_events:  # the truth at the instant the firmware sampled
                truth.note(fw.pending, fw.out, ph)
            if busy or not ph.at_rest():
                ph.advance(cmd, dt, motion.substeps)
            else:  # the whole fleet stands still: time passes, nothing moves
                ph.t += motion.substeps * dt
            self._flush_output()
            self.step_index = k + 1
            if truth.due(k + 1):
                truth.sample((k + 1) * self.control_ms, ph.pose(), place.track_index)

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

    def idle(self) -> bool:
        """True when no robot is running or waiting for its button and no measurement is due."""
        return not self.operator.busy() and not bool(self.firmware.mode.any())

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
        for i, d in zip(idx, dirs, strict=True):
            if not self.ports.connected[i]:
                self.connect(i)
            self.read(i)
            self.send(
                i, sp.Run(seq=0, run_id=run_id + i, procedure=procedure, direction=d, **run_fields)
            )
        self.step(1)
        self.run_until(self.idle, max_seconds, chunk=50)
        return {i: sp.FrameDecoder().feed(self.read(i)) for i in idx}

    # -------------------------------------------------------------------------- internals
    def _deliver(self, k: int) -> None:
        """Hand the host bytes written since the last step to the firmware."""
        fw = self.firmware
        for i, data in self.ports.take_input().items():
            messages, errors = self.ports.decode(i, bytes(data))
            for msg in messages:
                fw.receive(i, msg, k)
            for kind in errors:
                fw.frame_error(i, kind)
        if self.truth.record_events:
            self.truth.note(fw.pending, fw.out, self.physics)
        self._flush_output()

    def _flush_output(self) -> None:
        """Put what the firmware sent onto the serial ports, robot by robot in index order."""
        fw = self.firmware
        if not fw.pending:
            return
        pending = sorted(fw.pending)
        fw.pending.clear()
        self.ports.transmit(pending, fw.out)
