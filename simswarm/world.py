"""The simulated world: one print of each track, and where each robot stands on them.

Each robot lives in its own copy of the world (robots never collide); one print of each track
(circuit, linear strip, UMBmark square, the hands-off station) is shared by all robots. A robot's
pose is in the frame of the track it was put on; its **run frame** has its origin at the nominal
start pose of the run's direction, x along the nominal start heading. On the station
(``umbmark_target``) the start is S, heading towards the pose target, so the run frame is the
target frame of :mod:`odocal.schemas.station`; the transitions (``turn_around``, ``move``) start
where a person places a robot on the station (:meth:`~odocal.schemas.station.Station.start_pose`).

In **hands-off** mode every run is on the station (:data:`STATION`) and the run frame is the
station's own frame, but for ``umbmark_target`` (the target frame) and the blind ``umbmark`` and
``linear`` runs (their nominal start, where the operator would put and measure them).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.schemas import tracks as T
from odocal.schemas.station import PoseTarget, Station
from odocal.simswarm.sensors import Lighting

FloatArray = NDArray[np.float64]

#: Index into the fleet's tracks of each procedure's track.
TRACK_OF_PROCEDURE = {
    sp.Procedure.CIRCUIT: 0,
    sp.Procedure.LINEAR: 1,
    sp.Procedure.UMBMARK: 2,
    sp.Procedure.UMBMARK_TARGET: 3,
    sp.Procedure.TURN_AROUND: 3,
    sp.Procedure.MOVE: 3,
}
#: The station's index among the fleet's tracks.
STATION = 3
#: A track of the world: a printed track or the station.
WorldTrack = T.Track | Station


def tracks_from_scenario(
    scenario: S.Scenario, scales: tuple[float, float, float]
) -> list[WorldTrack]:
    """Circuit, linear strip, UMBmark square and station as a scenario's ``[tracks]`` describes
    them.

    The station is the scenario's circuit with the default approach and pose target; the whole
    station sheet set shares the circuit's print scale (``scales[0]``), the target too.
    """
    t = scenario.tracks
    line = {
        "line_width_mm": t.line_width_mm,
        "tick_width_mm": t.tick_width_mm,
        "tick_length_mm": t.tick_length_mm,
    }
    circuit = T.Circuit(
        straight_mm=t.straight_mm,
        arc_radius_mm=t.circuit_arc_radius_mm,
        scale=scales[0],
        **line,
    )
    return [
        circuit,
        T.LinearStrip(length_mm=t.strip_length_mm, scale=scales[1], **line),
        T.UMBmarkSquare(side_mm=t.square_side_mm, scale=scales[2]),
        Station(circuit=circuit, target=PoseTarget(scale=scales[0])),
    ]


def nominal_start(track: WorldTrack, procedure: int, direction: int) -> FloatArray:
    """The nominal start pose (track frame) of a run of ``procedure`` in ``direction`` on
    ``track``: the track's start for the direction; on the station S for ``umbmark_target``,
    the circuit's start for the direction for a circuit, else where a person places a robot
    (the circuit's ccw start, on the approach line)."""
    if not isinstance(track, Station):
        return np.asarray(track.start_pose(T.direction_of(direction)), float)
    if procedure == sp.Procedure.UMBMARK_TARGET:
        return track.umbmark_start()
    if procedure == sp.Procedure.CIRCUIT:
        return np.asarray(track.circuit.start_pose(T.direction_of(direction)), float)
    return np.asarray(track.start_pose(), float)


def hands_off_frame(procedure: int, nominal: ArrayLike) -> FloatArray:
    """The run frame's origin (station frame) of a hands-off run whose nominal start is
    ``nominal``: the station's origin but for ``umbmark_target``, ``umbmark`` and ``linear``."""
    own = (sp.Procedure.UMBMARK_TARGET, sp.Procedure.UMBMARK, sp.Procedure.LINEAR)
    return np.asarray(nominal, float) if procedure in own else np.zeros(3)


class Placements:
    """Where each of ``n`` robots stands: its track, its run's start pose, its lighting.

    Parameters
    ----------
    lighting
        The initial lighting, arrays (n, 5); updated in place at each placement.

    Attributes
    ----------
    track_index
        (n,) index of each robot's track, -1 for none (blank floor).
    start_pose
        (n, 3) the origin of each robot's current run frame (track frame): the run's nominal
        start pose, or in hands-off mode :func:`hands_off_frame`.
    lighting
        The robots' :class:`~odocal.simswarm.sensors.Lighting`.
    track_arg
        ``track_index`` as the sensors take it: an int when every robot is on one track.
    """

    def __init__(self, lighting: Lighting) -> None:
        n = len(lighting.offset)
        self.track_index = np.full(n, -1, dtype=np.intp)
        self.start_pose = np.zeros((n, 3))
        self.lighting = lighting
        self.track_arg: int | np.ndarray = -1

    def put(self, i: int, track: int, nominal: ArrayLike) -> None:
        """Robot ``i`` starts a run on track ``track`` whose run frame has its origin at
        ``nominal`` (track frame)."""
        self.track_index[i] = track
        ti = self.track_index
        self.track_arg = int(ti[0]) if (ti == ti[0]).all() else ti
        self.start_pose[i] = nominal

    def light(self, i: int, lighting: Lighting) -> None:
        """Robot ``i``'s lighting becomes the first row of ``lighting``."""
        self.lighting.offset[i], self.lighting.gain[i] = lighting.offset[0], lighting.gain[0]

    def run_frame(self, i: int, pose: ArrayLike) -> FloatArray:
        """Robot ``i``'s ``pose`` (track frame) in its run frame (heading not wrapped)."""
        return T.pose_world_to_track(pose, self.start_pose[i])
