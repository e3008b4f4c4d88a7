"""The person in the loop: placing robots on tracks and measuring UMBmark end poses.

Real robots need a person twice: to put a robot on a track (the coordinator says which robot,
which track, which direction; the robot then starts on its button A or on the operator's
confirmation) and to measure where a UMBmark run really ended. In simulation nobody is asked:
the simulator places robots itself and publishes its own ruler-noise measurements.

Measurements reach the coordinator on the bus (``robot/<id>/measure``) whoever makes them —
the simulator, ``odocal-coordinator measure ROBOT RUN --x --y --theta`` from another terminal,
a measurements file (:func:`load_measurements`), or the terminal prompt of
:class:`TerminalOperator`.
"""

from __future__ import annotations

import csv
import io
import sys
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Protocol, TextIO

import msgspec

from odocal.coordinator.campaign.plan import RunSpec
from odocal.coordinator.campaign.retry import Outcome
from odocal.coordinator.campaign.track_pool import TrackSlot
from odocal.schemas.bus import EndOffsetMM, HeadingDeg, RunId


class MeasurementRecord(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One end-pose measurement, start frame: x along the start heading, y to its left (mm),
    theta the heading change (degrees, CCW positive, in (−180, 180]); the same bounds as the
    bus's :class:`~odocal.schemas.bus.Measurement`, so a bad row is refused before any is
    published."""

    robot: RunId
    run_id: RunId
    x_mm: EndOffsetMM
    y_mm: EndOffsetMM
    theta_deg: HeadingDeg


class Operator(Protocol):
    """What the campaign asks of a person."""

    wants_button: bool

    def place(self, spec: RunSpec, slot: TrackSlot) -> None: ...

    def measure(self, spec: RunSpec) -> MeasurementRecord | None: ...


class StartPolicy(Protocol):
    """How each try of a run starts: ``start`` readies the robot (asking a person, or not) and
    says whether it waits for its button; ``failed`` hears of every try that did not complete
    (``outcome.kind`` ``failed``: it started; ``refused``: it never did)."""

    def start(self, spec: RunSpec, slot: TrackSlot) -> bool: ...

    def failed(self, spec: RunSpec, outcome: Outcome) -> None: ...


class AttendedStart:
    """Every try starts with a placement by the operator (the attended protocol)."""

    def __init__(self, operator: Operator) -> None:
        self.operator = operator

    def start(self, spec: RunSpec, slot: TrackSlot) -> bool:
        self.operator.place(spec, slot)
        return self.operator.wants_button

    def failed(self, spec: RunSpec, outcome: Outcome) -> None:
        return None


class AutoOperator:
    """Simulation: nobody is asked; the simulator places robots and measures."""

    wants_button = False

    def place(self, spec: RunSpec, slot: TrackSlot) -> None:
        return None

    def measure(self, spec: RunSpec) -> MeasurementRecord | None:
        return None


class TerminalOperator:
    """Prompts on a terminal. One prompt at a time (robots run concurrently).

    Parameters
    ----------
    button
        Robots start on their button A (``True``) or on the operator's Enter (``False``).
    measure_in_terminal
        Ask for UMBmark measurements here; otherwise wait for them on the bus (file or
        ``odocal-coordinator measure``).
    """

    def __init__(
        self,
        *,
        button: bool = True,
        measure_in_terminal: bool = True,
        stdin: TextIO | None = None,
        stdout: TextIO | None = None,
    ) -> None:
        self.wants_button = button
        self.measure_in_terminal = measure_in_terminal
        self._in = stdin or sys.stdin
        self._out = stdout or sys.stdout
        self._lock = threading.Lock()
        #: what a prompt runs inside (the terminal display pauses for it)
        self.around_prompt: Callable[[], AbstractContextManager] = nullcontext

    def _ask(self, text: str) -> str:
        with self._lock, self.around_prompt():
            self._out.write(text)
            self._out.flush()
            line = self._in.readline()
            if not line:
                raise EOFError("operator input closed")
            return line.strip()

    def place(self, spec: RunSpec, slot: TrackSlot) -> None:
        start = "press its button A" if self.wants_button else "press Enter here"
        if slot.kind == "station":
            self._ask(
                f"\n>>> Put robot {spec.robot_id} on {slot} {station_mark(spec)} (run "
                f"{spec.run_id}). Then {start}. [Enter when placed] "
            )
            return
        self._ask(
            f"\n>>> Put robot {spec.robot_id} on {slot} for run {spec.run_id}: "
            f"{spec.procedure}, direction {spec.direction.upper()}"
            + (f", {spec.laps} laps" if spec.procedure == "umbmark" else "")
            + f". Then {start}. [Enter when placed] "
        )

    def measure(self, spec: RunSpec) -> MeasurementRecord | None:
        if not self.measure_in_terminal:
            return None
        while True:
            text = self._ask(
                f"\n>>> Robot {spec.robot_id} finished {spec.run_id}. Measure its end pose "
                "relative to the start: x (mm, along the start heading), y (mm, to its left), "
                "theta (deg, CCW positive), e.g. '12.5 -30 1.9': "
            )
            try:
                x, y, th = (float(v) for v in text.replace(",", " ").split())
            except ValueError:
                self._out.write("    need three numbers: x_mm y_mm theta_deg\n")
                continue
            return MeasurementRecord(spec.robot_id, spec.run_id, x, y, th)


def station_mark(spec: RunSpec) -> str:
    """Where on a station a person puts a robot for ``spec`` (its printed start mark)."""
    if spec.procedure == "umbmark_target":
        return "at S, the UMBmark start cross, facing the pose target"
    if spec.procedure == "circuit" and spec.direction == "cw":
        return "at the CW start: on the far straight's line, before T3, heading towards T3"
    return "at the start mark: the robot outline on the approach line, arrow towards T0"


def load_measurements(path: str | Path) -> list[MeasurementRecord]:
    """Read a measurements file: CSV with a header ``robot,run_id,x_mm,y_mm,theta_deg`` or a
    JSON list of objects with those fields.

    Raises
    ------
    ValueError
        Naming the file, the row and the offending field.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: {exc}") from None
    if p.suffix.lower() == ".json":
        try:
            return msgspec.json.decode(text.encode(), type=list[MeasurementRecord])
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise ValueError(f"{p}: {exc}") from None
    reader = csv.DictReader(io.StringIO(text))
    want = ["robot", "run_id", "x_mm", "y_mm", "theta_deg"]
    if reader.fieldnames != want:
        raise ValueError(f"{p}: header must be {','.join(want)}, got {reader.fieldnames}")
    out = []
    for k, row in enumerate(reader, start=2):
        try:
            out.append(msgspec.convert(row, MeasurementRecord, strict=False))
        except msgspec.ValidationError as exc:
            raise ValueError(f"{p}, line {k}: {exc}") from None
    return out


PublishMeasurement = Callable[[MeasurementRecord, str], None]
