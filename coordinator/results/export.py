r"""Parameter export: put a calibration where users already keep their robot's kinematics.

:func:`export` renders one robot's parameters as one file; :func:`export_all` renders several
robots as one text a reader takes whole: a YAML stream of ``---``-separated documents, one JSON
array (or JSON Lines), one C header. Every file says in comments what it must be layered on (the
user's own configuration: odocal knows only the wheels) and which of its values are measured
(this robot's calibration), which are 3pi+ facts and which are placeholders.

Formats
-------
``json``
    The :class:`~odocal.schemas.params.RobotParams` as JSON (with version and provenance):
    ``{"robot": ID, "params": {...}}``; for several robots an array of those, or one per line
    (JSON Lines).
``ros2``
    A ROS 2 ``diff_drive_controller`` parameter file (the controller's name is an option). The
    controller multiplies its base ``wheel_radius`` and ``wheel_separation`` (full track, centre
    to centre of the wheels) by ``left_wheel_radius_multiplier``,
    ``right_wheel_radius_multiplier`` and ``wheel_separation_multiplier``; odocal writes the
    nominal values as the base and the calibration as multipliers, in metres:
    ``wheel_separation = 2 L_nominal``, ``left = R_l / R_nominal``, ``right = R_r / R_nominal``,
    ``separation multiplier = L / L_nominal``.
``duckietown``
    A Duckietown-style per-robot kinematics YAML (``gain``, ``trim``, ``baseline``,
    ``radius``, ``k``, ``limit``). With ``v_l ∝ (gain − trim)/R`` and ``v_r ∝ (gain + trim)/R``
    for commanded wheel speeds, equal ground speeds need ``(gain + trim) R_r = (gain −
    trim) R_l``; with ``gain = 1`` this gives ``trim = (R_l − R_r)/(R_l + R_r)``.
    ``radius`` is the mean radius and ``baseline`` the full track (metres).
``arduino``
    A C header of ``#define``\ s for people who run their own 3pi+ sketches, as the seed's
    authors did: per robot ``ODOCAL_<ID>_WHEEL_RADIUS_LEFT_MM`` and its siblings (the id in
    capitals, ``-`` as ``_``), one include guard. A one-robot header also defines the plain
    ``ODOCAL_WHEEL_RADIUS_LEFT_MM``...; a fleet's header defines them for the robot whose
    ``ODOCAL_SELECT_<ID>`` is defined before the include (``-DODOCAL_SELECT_A``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec

from odocal.schemas.params import (
    NOMINAL_HALF_WHEELBASE_MM,
    NOMINAL_WHEEL_RADIUS_MM,
    RobotParams,
)

if TYPE_CHECKING:
    from odocal.coordinator.store import Store

FORMATS = ("json", "ros2", "duckietown", "arduino")
#: The file name extension of each format (``params export --out-dir``).
EXTENSIONS = {"json": "json", "ros2": "yaml", "duckietown": "yaml", "arduino": "h"}
#: The ROS 2 controller's name unless ``--controller`` says otherwise.
DEFAULT_CONTROLLER = "diff_drive_controller"
#: A ROS 2 node name, optionally with a namespace or the ``/**`` wildcard.
CONTROLLER_PATTERN = re.compile(r"^(/\*\*/|/?([A-Za-z_][A-Za-z0-9_]*/)*)[A-Za-z_][A-Za-z0-9_]*$")

Robots = Sequence[tuple[str, RobotParams]]

_ROS2_NOTE = """\
Layer this on your own {controller} parameters (wheel joint names, frames, rates,
limits): load your file first and this one after it, e.g.
  --ros-args --params-file my_robot.yaml --params-file this.yaml
(a later file sets only its own keys). ROS 2 reads one document per file: for several
robots take one file each (params export --all --out-dir DIR).
3pi+ fact: wheel_radius 0.016 m (Pololu's 32 mm wheel, nominal).
Placeholder: wheel_separation {sep:.4f} m, twice the seed's 42.7 mm centre-to-wheel
distance (Pololu publishes no track width); a base the multiplier corrects.
Measured (this robot's calibration): the three *_multiplier values."""

_DUCKIETOWN_NOTE = """\
Layer this on your robot's own kinematics file (config/calibrations/kinematics/ROBOT.yaml):
take baseline, radius and trim from here; keep your own gain, k, limit, v_max and
omega_max if you have tuned them.
Measured (this robot's calibration): baseline, radius, trim.
Placeholders (Duckietown's defaults, not 3pi+ facts): gain 1.0, k 27.0, limit 1.0,
v_max 1.0, omega_max 8.0."""

_ARDUINO_NOTE = """\
Layer this on your sketch's own kinematics: include it and use these macros in place of
your wheel constants; the rest of your configuration stays yours.
Measured (each robot's calibration): ODOCAL_<ID>_WHEEL_RADIUS_LEFT_MM, _RIGHT_MM and
_HALF_WHEELBASE_MM. 3pi+ fact: ODOCAL_<ID>_COUNTS_PER_REV (12 counts per motor turn times
the edition's gear ratio; the value in force, not estimated).
{select}"""

_ARDUINO_FIELDS = (
    ("WHEEL_RADIUS_LEFT_MM", "wheel_radius_left_mm"),
    ("WHEEL_RADIUS_RIGHT_MM", "wheel_radius_right_mm"),
    ("HALF_WHEELBASE_MM", "half_wheelbase_mm"),  # centre of the axle to a wheel: half the track
    ("COUNTS_PER_REV", "counts_per_rev"),
)


def _origin(robot_id: str, p: RobotParams) -> str:
    prov = p.provenance
    src = prov.source + (f"/{prov.estimator}" if prov.estimator else "")
    camp = f", campaign {prov.campaign}" if prov.campaign else ""
    return f"odocal calibration of robot {robot_id}: version {p.version} ({src}{camp})"


def _comment(prefix: str, text: str) -> list[str]:
    return [f"{prefix} {line}".rstrip() for line in text.splitlines()]


def _body(robot_id: str, p: RobotParams) -> dict:
    return {"robot": robot_id, "params": msgspec.to_builtins(p)}


def to_json(robot_id: str, p: RobotParams) -> str:
    return msgspec.json.format(msgspec.json.encode(_body(robot_id, p)).decode(), indent=2) + "\n"


def check_controller(name: str) -> str:
    """``name`` if it is a ROS 2 node name (``[/ns/]name`` or ``/**/name``), else ValueError."""
    if not CONTROLLER_PATTERN.match(name):
        raise ValueError(
            f"controller name {name!r}: letters, digits and '_', optionally after a "
            "namespace ('/ns/') or '/**/'"
        )
    return name


def _ros2_doc(robot_id: str, p: RobotParams, controller: str) -> list[str]:
    key = f'"{controller}"' if "*" in controller else controller
    return [
        f"# {_origin(robot_id, p)}",
        f"{key}:",
        "  ros__parameters:",
        f"    wheel_radius: {NOMINAL_WHEEL_RADIUS_MM / 1000:.6f}",
        f"    wheel_separation: {2 * NOMINAL_HALF_WHEELBASE_MM / 1000:.6f}",
        f"    left_wheel_radius_multiplier: {p.wheel_radius_left_mm / NOMINAL_WHEEL_RADIUS_MM:.6f}",
        f"    right_wheel_radius_multiplier: "
        f"{p.wheel_radius_right_mm / NOMINAL_WHEEL_RADIUS_MM:.6f}",
        f"    wheel_separation_multiplier: {p.half_wheelbase_mm / NOMINAL_HALF_WHEELBASE_MM:.6f}",
    ]


def _duckietown_doc(robot_id: str, p: RobotParams) -> list[str]:
    r_l, r_r = p.wheel_radius_left_mm, p.wheel_radius_right_mm
    return [
        f"# {_origin(robot_id, p)}",
        f"baseline: {2 * p.half_wheelbase_mm / 1000:.6f}",
        "gain: 1.0",
        "k: 27.0",
        "limit: 1.0",
        f"radius: {(r_l + r_r) / 2000:.6f}",
        f"trim: {(r_l - r_r) / (r_l + r_r):.6f}",
        "v_max: 1.0",
        "omega_max: 8.0",
    ]


def _yaml_stream(note: list[str], docs: list[list[str]]) -> str:
    """``note`` (comments), then every document after its ``---``: one YAML stream."""
    lines = list(note)
    for doc in docs:
        lines += ["---", *doc]
    return "\n".join(lines) + "\n"


def macro_prefix(robot_id: str) -> str:
    """``ODOCAL_<ID>_``: the robot id in capitals, ``-`` as ``_``."""
    return f"ODOCAL_{_macro_id(robot_id)}_"


def _macro_id(robot_id: str) -> str:
    return robot_id.upper().replace("-", "_")


def _arduino_robot(robot_id: str, p: RobotParams) -> list[str]:
    pre = macro_prefix(robot_id)
    lines = [f"/* {_origin(robot_id, p)} */", f'#define {pre}ROBOT_ID "{robot_id}"']
    lines.append(f"#define {pre}PARAMS_VERSION {p.version}")
    lines += [f"#define {pre}{m} {getattr(p, f):.4f}f" for m, f in _ARDUINO_FIELDS]
    return lines


def _arduino_aliases(robot_id: str) -> list[str]:
    pre = macro_prefix(robot_id)
    names = ["ROBOT_ID", "PARAMS_VERSION", *(m for m, _ in _ARDUINO_FIELDS)]
    return [f"#define ODOCAL_{n} {pre}{n}" for n in names]


def to_arduino_all(robots: Robots) -> str:
    """One C header for ``robots``: per-robot prefixed macros, one include guard."""
    prefixes: dict[str, str] = {}
    for rid, _ in robots:
        other = prefixes.setdefault(macro_prefix(rid), rid)
        if other != rid:
            raise ValueError(
                f"robots {other!r} and {rid!r} would share the C macro prefix {macro_prefix(rid)}"
            )
    one = len(robots) == 1
    guard = macro_prefix(robots[0][0]) + "PARAMS_H" if one else "ODOCAL_FLEET_PARAMS_H"
    select = (
        "ODOCAL_WHEEL_RADIUS_LEFT_MM and its siblings: this robot's."
        if one
        else "Define ODOCAL_SELECT_<ID> before the include (-DODOCAL_SELECT_A) to get that\n"
        "robot's values as ODOCAL_WHEEL_RADIUS_LEFT_MM and its siblings."
    )
    lines = ["/*", *_comment(" *", _ARDUINO_NOTE.format(select=select)), " */"]
    lines += [f"#ifndef {guard}", f"#define {guard}"]
    for rid, p in robots:
        lines += ["", *_arduino_robot(rid, p)]
    if one:
        lines += ["", *_arduino_aliases(robots[0][0])]
    else:
        for rid, _ in robots:
            lines += ["", f"#if defined(ODOCAL_SELECT_{_macro_id(rid)})"]
            lines += [*_arduino_aliases(rid), "#endif"]
    lines += ["", f"#endif /* {guard} */"]
    return "\n".join(lines) + "\n"


def export_all(
    robots: Robots,
    fmt: str,
    *,
    controller: str = DEFAULT_CONTROLLER,
    json_lines: bool = False,
) -> str:
    """Render ``robots`` (id, parameters) in ``fmt`` as one text a reader takes whole.

    ``json``: an array (``json_lines``: one object per line); ``ros2``, ``duckietown``: a YAML
    stream, one ``---`` document per robot; ``arduino``: one header. Raises ValueError on an
    unknown format, a bad controller name, no robots, or ids sharing a C macro prefix.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not robots:
        raise ValueError("nothing to export: no robots")
    if fmt == "json":
        if json_lines:
            return "".join(msgspec.json.encode(_body(r, p)).decode() + "\n" for r, p in robots)
        text = msgspec.json.encode([_body(r, p) for r, p in robots]).decode()
        return msgspec.json.format(text, indent=2) + "\n"
    if fmt == "ros2":
        check_controller(controller)
        sep = 2 * NOMINAL_HALF_WHEELBASE_MM / 1000
        note = _comment("#", _ROS2_NOTE.format(controller=controller, sep=sep))
        return _yaml_stream(note, [_ros2_doc(r, p, controller) for r, p in robots])
    if fmt == "duckietown":
        return _yaml_stream(
            _comment("#", _DUCKIETOWN_NOTE), [_duckietown_doc(r, p) for r, p in robots]
        )
    return to_arduino_all(robots)


def export(robot_id: str, p: RobotParams, fmt: str, *, controller: str = DEFAULT_CONTROLLER) -> str:
    """Render one robot's ``p`` in ``fmt`` (one of :data:`FORMATS`) as one file."""
    if fmt == "json":
        return to_json(robot_id, p)
    return export_all([(robot_id, p)], fmt, controller=controller)


def stored_params(store: Store, fleet: str, robot: str | None) -> list[tuple[str, RobotParams]]:
    """``[(id, latest approved parameters)]`` of ``robot``, or of every robot of ``fleet``
    (``robot`` None). ValueError naming what is missing."""
    items = []
    for rid in store.param_robots(fleet) if robot is None else [robot]:
        p = store.latest_params(fleet, rid)
        if p is None:
            raise ValueError(f"no parameters stored for {rid} in fleet {fleet}")
        items.append((rid, p))
    if not items:
        raise ValueError(f"no parameters stored for any robot of fleet {fleet}")
    return items


def write_files(
    robots: Robots, fmt: str, out_dir: Path, *, controller: str = DEFAULT_CONTROLLER
) -> list[Path]:
    """One file per robot in ``out_dir`` (created): ``<id>.yaml``, ``.json`` or ``.h``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for rid, p in robots:
        path = out_dir / f"{rid}.{EXTENSIONS[fmt]}"
        path.write_text(export(rid, p, fmt, controller=controller))
        paths.append(path)
    return paths
