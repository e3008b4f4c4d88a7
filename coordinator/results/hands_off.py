r"""What results.json says of a robot's effort and of its self-measured UMBmarks.

Per robot:

``operator_actions``
    ``{placements, measurements, confirmations, total}``: what a person did for the robot.
    Attended, every try of every run starts with a placement (``placements`` = the runs'
    attempts) and every UMBmark end pose is a ruler and gauge reading (``measurements`` = the
    stored ``operator`` or ``simulator`` measurements: in simulation the simulated person's);
    the seed's protocol makes that 50 + 20 = 70. Hands-off the campaign records each time it
    asks a person (the :data:`ACTIONS_NOTE` note: the one placement on the station, then one per
    run the robot could not start by itself), with the run and the reason (``asked``).
    ``confirmations`` are go-aheads a person gives without placing or measuring (neither
    protocol asks for one today).
``robot_time_s``
    Robot clock, s: :math:`\sum (t_\text{end} - t_\text{start})` over every run with a stored
    result — measured and transition runs, completed, and the last try of failed ones.

Per phase, under ``umbmark``: ``source`` (``line_target``, ``operator``, ``simulator``, or
``mixed``) with the count per source in ``sources``; in simulation, hands-off, two scores of
the self-measurement against the simulator's truth, each an RMS over the phase's runs:

* ``pose_fix_error_mm`` / ``_deg``: the **end pose** the pose target measured (where the robot
  stands after the run, target frame: the end fix and the few millimetres of odometry to the
  stop) against the true one (note :data:`REST_TRUTH_NOTE` + run id) — the issue's "measured
  against true end position";
* ``epsilon_error_mm`` / ``_deg``: the UMBmark error ε the campaign uses (both fixes, carried
  back to the start and the end of the square over the partial legs) against the true ε
  (note :data:`TRUTH_NOTE` + run id) — what replaces the ruler, with both fixes' errors:

.. math::

    e_{xy} = \sqrt{\tfrac1n \textstyle\sum_i \lVert (x_i, y_i) - (x_i^*, y_i^*) \rVert^2},
    \qquad e_\theta = \sqrt{\tfrac1n \textstyle\sum_i \operatorname{wrap}(\theta_i -
    \theta_i^*)^2}

over the pairs (measured, true), with ``pose_fix_runs`` / ``epsilon_runs`` = n. A phase
whose UMBmarks were not sent (the capture check, :data:`CAPTURE_NOTE` + phase) says why in
``not_measured``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence

from odocal.schemas import bus

#: Note key prefix of the simulator's truth ε of one run (``TRUTH_NOTE + run_id``).
TRUTH_NOTE = "truth/"
#: Note key prefix of the simulator's true rest pose after one run (target frame).
REST_TRUTH_NOTE = "truth_rest/"
#: The bus ``Measurement.note`` of each truth the simulator publishes, and its note prefix.
TRUTH_NOTES = {"truth": TRUTH_NOTE, "truth_rest": REST_TRUTH_NOTE}
#: Note key of what a person was asked for a hands-off robot.
ACTIONS_NOTE = "operator_actions"
#: Note key prefix of a phase's capture check (``CAPTURE_NOTE + phase``).
CAPTURE_NOTE = "capture/"
#: Kinds of operator action, as results.json names them.
ACTION_KINDS = ("placements", "measurements", "confirmations")
#: Measurement sources that are a person's reading (the simulator's stands in for one).
PERSON_SOURCES = ("operator", "simulator")


def action_counts(
    notes: Mapping[str, dict], hands_off: bool, attempts: int, person_measurements: int
) -> dict:
    """``operator_actions`` of one robot (module docstring).

    Parameters
    ----------
    notes
        The robot's notes (hands-off: :data:`ACTIONS_NOTE`).
    hands_off
        The campaign's protocol.
    attempts, person_measurements
        Attended: the tries of all its runs, and its stored measurements by a person.
    """
    if hands_off:
        asked = notes.get(ACTIONS_NOTE) or {}
        counts = {k: len(asked.get(k) or []) for k in ACTION_KINDS}
        detail = [{"action": k, **a} for k in ACTION_KINDS for a in asked.get(k) or []]
    else:
        counts = {"placements": attempts, "measurements": person_measurements, "confirmations": 0}
        detail = None
    out: dict = {**counts, "total": sum(counts.values())}
    if detail is not None:
        out["asked"] = detail
    return out


def robot_time_s(results: Iterable[bus.RunResult]) -> float:
    """Robot-clock seconds of the runs (module docstring); runs without both times count 0."""
    ms = sum(r.t_end_ms - r.t_start_ms for r in results if r.t_start_ms >= 0 and r.t_end_ms >= 0)
    return ms / 1000.0


def wrap_deg(a: float) -> float:
    """Degrees wrapped to (−180, 180]."""
    return -((-a + 180.0) % 360.0 - 180.0)


def pose_fix_errors(
    pairs: Sequence[tuple[Sequence[float], Mapping[str, float]]], name: str = "pose_fix"
) -> dict:
    """RMS position and heading error of (measured ``[x, y, θ°]``, truth) pairs (module
    docstring) as ``<name>_error_mm``, ``<name>_error_deg``, ``<name>_runs``; empty when
    there are none."""
    if not pairs:
        return {}
    d2 = [(m[0] - t["x_mm"]) ** 2 + (m[1] - t["y_mm"]) ** 2 for m, t in pairs]
    a2 = [wrap_deg(m[2] - t["theta_deg"]) ** 2 for m, t in pairs]
    return {
        f"{name}_error_mm": math.sqrt(sum(d2) / len(d2)),
        f"{name}_error_deg": math.sqrt(sum(a2) / len(a2)),
        f"{name}_runs": len(pairs),
    }


def source_fields(sources: Iterable[str]) -> dict:
    """``source`` (the one source, or ``mixed``; None without measurements) and ``sources``."""
    n = Counter(sources)
    one = next(iter(n)) if len(n) == 1 else ("mixed" if n else None)
    return {"source": one, "sources": dict(sorted(n.items()))}


def not_measured(notes: Mapping[str, dict], phase: str) -> dict | None:
    """A phase's failed capture check (``{reason, predicted_error, …}``), else None."""
    check = notes.get(CAPTURE_NOTE + phase)
    return check if check and not check.get("measurable", True) else None
