r"""The simulated operator: prints the tracks, places the robots, presses button A, measures.

Everything the operator does by hand, with its errors. What is done once, when the fleet is
set up, comes from the operator's own stream (the scenario's fleet-wide operator stream);
what is done for one run comes from that robot's and that run's operator stream
(:func:`odocal.simswarm.streams.run_stream`), drawn when the run is accepted in a fixed order
(placement, lighting, ruler and gauge), so the draws do not depend on when or in which order
the robots' runs start, nor on when the measurement is taken:

* **printing** the tracks, once: each print has a scale error :math:`1 + N(0, \sigma)`
  (``noise.print_scale_sd``, clipped to ±10 %) — :meth:`SimOperator.print_scales`;
* **lighting** at each placement: ambient offset and gain per sensor
  (:meth:`odocal.simswarm.sensors.LineSensors.draw_lighting`) — :meth:`SimOperator.lighting`;
* **placing** a robot at a start pose, with an error :math:`N(0, \sigma_{xy})` per axis and
  :math:`N(0, \sigma_\psi)` in heading (``noise.placement_sd_mm``,
  ``noise.placement_heading_sd_deg``) — :meth:`SimOperator.place`;
* **pressing button A** :attr:`SimOperator.button_delay_s` after a run waiting for it was
  accepted (a fixed delay: no draw) — :meth:`SimOperator.press_button_later`,
  :meth:`SimOperator.buttons_due`;
* **measuring** the end pose of a successful UMBmark run :attr:`SimOperator.measure_delay_s`
  after it ended (the robot has come to rest), with ruler noise :math:`N(0, \sigma_r)` per axis
  and angle-gauge noise :math:`N(0, \sigma_g)` (``noise.ruler_sd_mm``,
  ``noise.angle_gauge_sd_deg``) — :meth:`SimOperator.measure`.

:meth:`SimOperator.prepare_run` does a run's placement and lighting and draws its ruler and
gauge errors; :meth:`SimOperator.measure_later` keeps them with the pending measurement.

On a hands-off station the operator places a robot only when asked to (a run waiting for button
A, or a robot never placed); a run that finds the robot where its last run left it draws only
the ruler and gauge errors (:meth:`SimOperator.keep_in_place`). For every completed
``umbmark_target`` there the simulator reports the noise-free truth of the classic UMBmark error
(:meth:`SimOperator.report_truth`, :func:`classic_error`): the coordinator scores its own
line-target measurement against it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.sensors import Lighting, LineSensors

FloatArray = NDArray[np.float64]


class SerialRunMeasurement(msgspec.Struct, frozen=True, kw_only=True):
    """The operator's measurement of where a robot really ended a UMBmark run (run frame).

    Keyed by the **serial** run id the robot was given (the simulator knows no bus run ids;
    :mod:`odocal.simswarm.busfleet` turns it into a bus
    :class:`~odocal.schemas.bus.Measurement` once the robot's agent names the bus run).
    ``x_mm``, ``y_mm``: end position of the axle centre relative to the printed origin, x along
    the run's nominal start heading, y to its left; ``theta_deg``: end heading minus the nominal
    start heading, wrapped to (−180, 180], plus the gauge's noise.
    """

    robot_id: str
    run_id: int
    x_mm: float
    y_mm: float
    theta_deg: float
    source: str = "simulator"
    truth: bool = False  # the noise-free truth (hands-off ``umbmark_target``), not a measurement
    rest: bool = False  # with ``truth``: the true pose at rest after the run (run frame), not ε


def wrap_deg(theta_rad: float) -> float:
    """``theta_rad`` in degrees, wrapped to (−180, 180]."""
    deg = math.degrees(math.remainder(theta_rad, 2 * math.pi))
    return 180.0 if deg <= -180.0 else deg


def classic_error(start: ArrayLike, end: ArrayLike) -> tuple[float, float, float]:
    r"""The classic UMBmark error: the pose ``end`` in the frame of the pose ``start`` (both
    (x, y, θ) in one frame): :math:`x` along the start heading, :math:`y` to its left (mm),
    :math:`\theta` the heading change in degrees CCW, wrapped to (−180, 180]."""
    x0, y0, th0 = (float(v) for v in np.asarray(start, float))
    x1, y1, th1 = (float(v) for v in np.asarray(end, float))
    c, s = math.cos(th0), math.sin(th0)
    dx, dy = x1 - x0, y1 - y0
    return c * dx + s * dy, -s * dx + c * dy, wrap_deg(th1 - th0)


def perturb_pose(
    pose: ArrayLike, rng: np.random.Generator, sd_xy_mm: float, sd_heading_rad: float
) -> FloatArray:
    """A placement error: ``pose`` (..., 3) plus N(0, sd) in x, y (track frame) and heading."""
    p = np.asarray(pose, float)
    sd = np.array([sd_xy_mm, sd_xy_mm, sd_heading_rad])
    return p + rng.standard_normal(p.shape) * sd


class SimOperator:
    """The operator of a simulated fleet.

    Parameters
    ----------
    noise
        The scenario's ``[noise]`` table.
    rng
        The operator's own stream: the prints, the lighting before any run, and whatever a
        caller asks for without giving a run's stream.
    control_ms
        The fleet's control period: delays are counted in whole control steps.
    button_delay_s, measure_delay_s
        How long the operator takes to press button A after a run is accepted, and after a
        UMBmark run ends until the end pose is measured.

    Attributes
    ----------
    measurements
        Every :class:`SerialRunMeasurement` taken.
    on_measurement
        Optional callback for each measurement as it is taken.
    """

    def __init__(
        self,
        noise: S.Noise,
        rng: np.random.Generator,
        control_ms: int,
        *,
        button_delay_s: float = 1.0,
        measure_delay_s: float = 1.0,
    ) -> None:
        self.noise = noise
        self.rng = rng
        self.control_ms = control_ms
        self.button_delay_s = button_delay_s
        self.measure_delay_s = measure_delay_s
        self.measurements: list[SerialRunMeasurement] = []
        self.on_measurement: Callable[[SerialRunMeasurement], None] | None = None
        self._buttons: dict[int, int] = {}  # robot -> step to press at
        self._measure: dict[int, tuple[int, sp.Run, FloatArray | None]] = {}  # step, run, z
        self._ruler: dict[int, FloatArray] = {}  # robot -> its run's ruler and gauge draws
        self._due_z: dict[int, FloatArray | None] = {}

    def print_scales(self) -> tuple[float, float, float]:
        """Scale errors of the circuit, strip and square prints (three draws)."""
        scales = 1.0 + self.noise.print_scale_sd * self.rng.standard_normal(3)
        return tuple(np.clip(scales, 0.9, 1.1).tolist())

    def lighting(self, sensors: LineSensors, n: int) -> Lighting:
        """The lighting of ``n`` placements."""
        return sensors.draw_lighting(self.rng, n)

    def place(self, nominal: ArrayLike, rng: np.random.Generator | None = None) -> FloatArray:
        """Where the robot really stands when put at the ``nominal`` pose (x, y, θ); the error
        from ``rng`` (default: the operator's own stream)."""
        noise = self.noise
        return perturb_pose(
            nominal,
            self.rng if rng is None else rng,
            noise.placement_sd_mm,
            math.radians(noise.placement_heading_sd_deg),
        )

    def prepare_run(
        self, i: int, nominal: ArrayLike, sensors: LineSensors, rng: np.random.Generator
    ) -> tuple[FloatArray, Lighting]:
        """Robot ``i``'s run is accepted: with ``rng`` (the run's operator stream), in this
        order, the operator puts it down near ``nominal`` (3 draws), the run's lighting is drawn
        (11) and so are the errors of the ruler and gauge that may measure its end (3).

        Returns the true start pose (x, y, θ) and the run's lighting (one row).
        """
        pose = self.place(nominal, rng)
        lighting = sensors.draw_lighting(rng, 1)
        self._ruler[i] = rng.standard_normal(3)
        return pose, lighting

    def keep_in_place(self, i: int, rng: np.random.Generator) -> None:
        """Robot ``i``'s run is accepted where it stands (hands-off): only the errors of the
        ruler and gauge that may measure its end are drawn from ``rng`` (3)."""
        self._ruler[i] = rng.standard_normal(3)

    def report_truth(
        self, robot_id: str, run_id: int, start: ArrayLike, end: ArrayLike
    ) -> SerialRunMeasurement:
        """The noise-free :func:`classic_error` of ``end`` against ``start`` (true poses),
        reported as a measurement marked ``truth``."""
        x, y, th = classic_error(start, end)
        meas = SerialRunMeasurement(
            robot_id=robot_id, run_id=run_id, x_mm=x, y_mm=y, theta_deg=th, truth=True
        )
        self._report(meas)
        return meas

    def report_rest_truth(
        self, robot_id: str, run_id: int, rest: ArrayLike
    ) -> SerialRunMeasurement:
        """The noise-free pose ``rest`` (run frame) where the robot stands after the run, as a
        measurement marked ``truth`` and ``rest``: what the end pose fix measured, exactly."""
        x, y, th = (float(v) for v in np.asarray(rest, float))
        meas = SerialRunMeasurement(
            robot_id=robot_id, run_id=run_id, x_mm=x, y_mm=y, theta_deg=wrap_deg(th),
            truth=True, rest=True,
        )  # fmt: skip
        self._report(meas)
        return meas

    def _report(self, meas: SerialRunMeasurement) -> None:
        self.measurements.append(meas)
        if self.on_measurement is not None:
            self.on_measurement(meas)

    def _steps(self, seconds: float) -> int:
        return max(1, round(seconds * 1000 / self.control_ms))

    def press_button_later(self, i: int, step: int) -> None:
        """Robot ``i`` waits for button A since control step ``step``."""
        self._buttons[i] = step + self._steps(self.button_delay_s)

    def measure_later(self, i: int, step: int, run: sp.Run) -> None:
        """Robot ``i`` ended UMBmark ``run`` successfully at control step ``step`` (the ruler
        and gauge errors drawn for the run by :meth:`prepare_run` go with it)."""
        self._measure[i] = (step + self._steps(self.measure_delay_s), run, self._ruler.pop(i, None))

    def buttons_due(self, step: int) -> list[int]:
        """The robots whose button is pressed at ``step`` (each once)."""
        if not self._buttons:
            return []
        due = [i for i, at in self._buttons.items() if at <= step]
        for i in due:
            del self._buttons[i]
        return due

    def measurements_due(self, step: int) -> list[tuple[int, sp.Run]]:
        """The robots (and runs) whose end pose is measured at ``step`` (each once): call
        :meth:`measure_due` for each."""
        if not self._measure:
            return []
        due = [i for i, (at, _, _) in self._measure.items() if at <= step]
        out = []
        for i in due:
            _, run, z = self._measure.pop(i)
            self._due_z[i] = z
            out.append((i, run))
        return out

    def measure_due(self, i: int, robot_id: str, run_id: int, end: ArrayLike):
        """:meth:`measure` of robot ``i``'s run just returned by :meth:`measurements_due`, with
        the ruler and gauge errors drawn for that run."""
        return self.measure(robot_id, run_id, end, self._due_z.pop(i, None))

    def busy(self) -> bool:
        """A measurement is still to be taken."""
        return bool(self._measure)

    def forget(self, i: int) -> None:
        """Robot ``i`` lost power: no button to press, nothing to measure."""
        self._buttons.pop(i, None)
        self._measure.pop(i, None)
        self._ruler.pop(i, None)

    def measure(
        self, robot_id: str, run_id: int, end: ArrayLike, z: ArrayLike | None = None
    ) -> SerialRunMeasurement:
        """Measure the true end pose ``end`` (x, y, θ in the run frame) with ruler and gauge;
        ``z`` the three standard-normal errors (x, y, θ; default drawn from the operator's own
        stream)."""
        noise = self.noise
        end = np.asarray(end, float)
        z = self.rng.standard_normal(3) if z is None else np.asarray(z, float)
        th = math.degrees(math.remainder(float(end[2]), 2 * math.pi))
        meas = SerialRunMeasurement(
            robot_id=robot_id,
            run_id=run_id,
            x_mm=float(end[0]) + noise.ruler_sd_mm * float(z[0]),
            y_mm=float(end[1]) + noise.ruler_sd_mm * float(z[1]),
            theta_deg=th + noise.angle_gauge_sd_deg * float(z[2]),
        )
        self.measurements.append(meas)
        if self.on_measurement is not None:
            self.on_measurement(meas)
        return meas
