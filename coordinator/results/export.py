"""Parameter export: put a calibration where users already keep their robot's kinematics.

Formats
-------
``json``
    The :class:`~odocal.schemas.params.RobotParams` as JSON (with version and provenance).
``ros2``
    A ROS 2 ``diff_drive_controller`` parameter file. The controller multiplies its base
    ``wheel_radius`` and ``wheel_separation`` (full track, centre to centre of the wheels) by
    ``left_wheel_radius_multiplier``, ``right_wheel_radius_multiplier`` and
    ``wheel_separation_multiplier``; odocal writes the datasheet values as the base and the
    calibration as multipliers, in metres:
    ``wheel_separation = 2 L_nominal``, ``left = R_l / R_nominal``, ``right = R_r / R_nominal``,
    ``separation multiplier = L / L_nominal``.
``duckietown``
    A Duckietown-style per-robot kinematics YAML (``gain``, ``trim``, ``baseline``,
    ``radius``, ``k``, ``limit``). With ``v_l ∝ (gain − trim)/R`` and ``v_r ∝ (gain + trim)/R``
    for commanded wheel speeds, equal ground speeds need ``(gain + trim) R_r = (gain −
    trim) R_l``; with ``gain = 1`` this gives ``trim = (R_l − R_r)/(R_l + R_r)``.
    ``radius`` is the mean radius and ``baseline`` the full track (metres).
``arduino``
    A C header of ``#define``\\ s for people who run their own 3pi+ sketches, as the seed's
    authors did.
"""

from __future__ import annotations

import msgspec

from odocal.schemas.params import (
    NOMINAL_HALF_WHEELBASE_MM,
    NOMINAL_WHEEL_RADIUS_MM,
    RobotParams,
)

FORMATS = ("json", "ros2", "duckietown", "arduino")


def _header(robot_id: str, p: RobotParams) -> list[str]:
    prov = p.provenance
    src = prov.source + (f"/{prov.estimator}" if prov.estimator else "")
    camp = f", campaign {prov.campaign}" if prov.campaign else ""
    return [f"odocal calibration of robot {robot_id}: version {p.version} ({src}{camp})"]


def to_json(robot_id: str, p: RobotParams) -> str:
    body = {"robot": robot_id, "params": msgspec.to_builtins(p)}
    return msgspec.json.format(msgspec.json.encode(body).decode(), indent=2) + "\n"


def to_ros2(robot_id: str, p: RobotParams, controller: str = "diff_drive_controller") -> str:
    r0 = NOMINAL_WHEEL_RADIUS_MM / 1000
    m_l = p.wheel_radius_left_mm / NOMINAL_WHEEL_RADIUS_MM
    m_r = p.wheel_radius_right_mm / NOMINAL_WHEEL_RADIUS_MM
    m_sep = p.half_wheelbase_mm / NOMINAL_HALF_WHEELBASE_MM
    sep0 = 2 * NOMINAL_HALF_WHEELBASE_MM / 1000
    lines = [f"# {h}" for h in _header(robot_id, p)]
    lines += [
        f"{controller}:",
        "  ros__parameters:",
        f"    wheel_radius: {r0:.6f}",
        f"    wheel_separation: {sep0:.6f}",
        f"    left_wheel_radius_multiplier: {m_l:.6f}",
        f"    right_wheel_radius_multiplier: {m_r:.6f}",
        f"    wheel_separation_multiplier: {m_sep:.6f}",
    ]
    return "\n".join(lines) + "\n"


def to_duckietown(robot_id: str, p: RobotParams) -> str:
    r_l, r_r = p.wheel_radius_left_mm, p.wheel_radius_right_mm
    trim = (r_l - r_r) / (r_l + r_r)
    lines = [f"# {h}" for h in _header(robot_id, p)]
    lines += [
        f"baseline: {2 * p.half_wheelbase_mm / 1000:.6f}",
        "gain: 1.0",
        "k: 27.0",
        "limit: 1.0",
        f"radius: {(r_l + r_r) / 2000:.6f}",
        f"trim: {trim:.6f}",
        "v_max: 1.0",
        "omega_max: 8.0",
    ]
    return "\n".join(lines) + "\n"


def to_arduino(robot_id: str, p: RobotParams) -> str:
    guard = "ODOCAL_PARAMS_" + "".join(c if c.isalnum() else "_" for c in robot_id.upper()) + "_H"
    lines = [f"// {h}" for h in _header(robot_id, p)]
    lines += [
        f"#ifndef {guard}",
        f"#define {guard}",
        f'#define ODOCAL_ROBOT_ID "{robot_id}"',
        f"#define ODOCAL_PARAMS_VERSION {p.version}",
        f"#define WHEEL_RADIUS_LEFT_MM {p.wheel_radius_left_mm:.4f}f",
        f"#define WHEEL_RADIUS_RIGHT_MM {p.wheel_radius_right_mm:.4f}f",
        "/* centre of the axle to a wheel: half the track */",
        f"#define HALF_WHEELBASE_MM {p.half_wheelbase_mm:.4f}f",
        f"#define COUNTS_PER_REV {p.counts_per_rev:.4f}f",
        f"#endif /* {guard} */",
    ]
    return "\n".join(lines) + "\n"


def export(robot_id: str, p: RobotParams, fmt: str) -> str:
    """Render ``p`` in ``fmt`` (one of :data:`FORMATS`)."""
    try:
        render = {
            "json": to_json,
            "ros2": to_ros2,
            "duckietown": to_duckietown,
            "arduino": to_arduino,
        }[fmt]
    except KeyError:
        raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}") from None
    return render(robot_id, p)
