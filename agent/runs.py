"""The agent's run bookkeeping: the open run, the serial run ids it issued, the telemetry stream.

:class:`RunTracker` holds at most one open :class:`~odocal.agent.assembly.RunAssembly`, maps the
uint32 serial run ids it issues back to the caller's bus run ids (the most recent
:data:`SERIAL_MAP_SIZE`), counts finished runs and batches telemetry tagged with the open run.

Its lock guards all of that and is held only for bookkeeping: never across serial I/O, a bus
publication or a callback, so any thread (the link thread included) may call any method.
"""

from __future__ import annotations

import itertools
import secrets
import threading
from collections import OrderedDict

from odocal.agent.assembly import RunAssembly, TelemetryBuffer
from odocal.agent.refusals import Refused
from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp
from odocal.schemas.params import RobotParams

#: Serial run ids remembered after their run ended (late frames still find their bus run id).
SERIAL_MAP_SIZE = 4096


class RunTracker:
    """The open run, the serial-run-id map and the telemetry batches of one agent.

    Parameters
    ----------
    telemetry_max_samples, telemetry_max_age_s
        A telemetry batch is ready at this many samples or this age, whichever first.
    """

    def __init__(self, telemetry_max_samples: int = 50, telemetry_max_age_s: float = 0.2) -> None:
        self._lock = threading.Lock()
        self._run: RunAssembly | None = None
        self._serial_ids = itertools.count(1 + secrets.randbelow(2**31))
        self._serial_map: OrderedDict[int, str] = OrderedDict()
        self._batching = (telemetry_max_samples, telemetry_max_age_s)
        self._telemetry: TelemetryBuffer | None = None
        self.completed = 0
        self.aborted = 0

    # --- the open run ------------------------------------------------------------------------
    @property
    def current(self) -> RunAssembly | None:
        """The open run (``None`` if none)."""
        return self._run

    @property
    def run_id(self) -> str:
        """Bus run id of the open run (``""`` if none)."""
        run = self._run
        return run.run_id if run is not None else ""

    def open(
        self,
        cmd: B.RunCmd,
        *,
        robot_id: str,
        fleet: str,
        params: RobotParams | None,
        dropped_at_start: int,
        now: float,
    ) -> RunAssembly:
        """Open the run ``cmd`` asks for under a new serial run id; its assembly.

        Raises
        ------
        Refused
            ``busy`` while another run is open.
        """
        with self._lock:
            if self._run is not None:
                raise Refused("busy", f"run {self._run.run_id} in progress")
            serial = next(self._serial_ids) & 0xFFFFFFFF
            run = RunAssembly(
                robot_id=robot_id,
                fleet=fleet,
                cmd=cmd,
                serial_run_id=serial,
                params=params,
                requested_unix_s=now,
                dropped_at_start=dropped_at_start,
            )
            self._run = run
            self._serial_map[serial] = cmd.run_id
            while len(self._serial_map) > SERIAL_MAP_SIZE:
                self._serial_map.popitem(last=False)
            return run

    def discard(self, run: RunAssembly) -> None:
        """Forget ``run`` (the robot never started it), if it is still the open one."""
        with self._lock:
            if self._run is run:
                self._run = None

    def close(self, now: float) -> tuple[RunAssembly | None, B.TelemetryBatch | None]:
        """Close the open run: it (``None`` if none) and the telemetry buffered until now."""
        with self._lock:
            run, self._run = self._run, None
            if run is None:
                return None, None
            return run, self._flush(now)

    def count(self, result: B.RunResult) -> None:
        """Count a finished run as completed or aborted."""
        if result.status == "completed":
            self.completed += 1
        else:
            self.aborted += 1

    # --- serial run ids ----------------------------------------------------------------------
    def for_serial(self, serial_run_id: int) -> RunAssembly | None:
        """The open run if its serial run id is ``serial_run_id``."""
        run = self._run
        return run if run is not None and run.serial_run_id == serial_run_id else None

    def run_id_for_serial(self, serial_run_id: int) -> str | None:
        """The bus run id of a serial run id issued here (recent runs)."""
        with self._lock:
            return self._serial_map.get(serial_run_id)

    # --- telemetry ---------------------------------------------------------------------------
    def start_telemetry(self, robot_id: str) -> None:
        """Batch telemetry for ``robot_id`` from now on (before that it is dropped)."""
        with self._lock:
            self._telemetry = TelemetryBuffer(robot_id, *self._batching)

    def add_telemetry(self, msg: sp.Telemetry, now: float) -> list[B.TelemetryBatch]:
        """Buffer one sample under the open run's id; the batches that became ready."""
        with self._lock:
            if self._telemetry is None:
                return []
            return self._telemetry.add(msg, self.run_id, now)

    def telemetry_due(self, now: float) -> bool:
        """Whether the buffered telemetry is old enough to be sent."""
        with self._lock:
            return self._telemetry is not None and self._telemetry.due(now)

    def flush_telemetry(self, now: float) -> B.TelemetryBatch | None:
        """The telemetry buffered until now as one batch (``None`` if none)."""
        with self._lock:
            return self._flush(now)

    def _flush(self, now: float) -> B.TelemetryBatch | None:
        return self._telemetry.flush(now) if self._telemetry is not None else None
