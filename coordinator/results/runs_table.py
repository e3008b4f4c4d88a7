"""A campaign's runs as one table (``odocal-coordinator export``): CSV or JSON.

One row per run as stored: its identity and status, the odometry the robot reported (final
pose, linear distance, per-segment encoder deltas ``left/right`` joined by ``;``) and the
operator's end-pose measurement, if any.
"""

from __future__ import annotations

import csv
import json
from typing import TextIO

from odocal.coordinator.store import Store
from odocal.schemas import bus


def run_rows(store: Store, campaign: str) -> list[dict]:
    """Every run of ``campaign`` as a flat dict (the table's row)."""
    rows = []
    for r in store.runs(campaign):
        res = bus.decode(r.result, bus.RunResult) if r.result else None
        m = store.measurement(r.run_id) or {}
        rows.append(
            {
                "run_id": r.run_id,
                "robot": r.robot_id,
                "phase": r.phase,
                "procedure": r.procedure,
                "direction": r.direction,
                "status": r.status,
                "attempts": r.attempt,
                "reason": r.reason,
                "params_version": r.params_version,
                "distance_mm": res.distance_mm if res else None,
                "odom_x_mm": res.x_mm if res else None,
                "odom_y_mm": res.y_mm if res else None,
                "odom_theta_rad": res.theta_rad if res else None,
                "segments": ";".join(f"{s.delta_left}/{s.delta_right}" for s in res.segments)
                if res
                else "",
                "measured_x_mm": m.get("x_mm"),
                "measured_y_mm": m.get("y_mm"),
                "measured_theta_deg": m.get("theta_deg"),
            }
        )
    return rows


def write_rows(rows: list[dict], out: TextIO, fmt: str) -> None:
    """``rows`` to ``out`` as ``csv`` (a header, then one line per run) or ``json`` (an array)."""
    if fmt == "json":
        json.dump(rows, out, indent=1)
        out.write("\n")
        return
    w = csv.DictWriter(out, fieldnames=list(rows[0]) if rows else ["run_id"])
    w.writeheader()
    w.writerows(rows)
