"""Hands-off against attended on the same simulated robots (issue 16, item 6).

Each protocol runs exactly as a user runs it, ``python -m odocal.coordinator.cli run-fleet
--sim SCENARIO [--hands-off] --quiet --telemetry-ms 0`` in a subprocess, on the same scenario
(the same robots, the same seed, the default noise); the figures come from the two
``results.json``:

* ``pose_fix_error_{mm,deg}_{baseline,calibrated}``: per robot, the RMS over the phase's
  ``umbmark_target`` runs of the end pose the target measured (where the robot stands after
  the run) against the simulator's true one (targets: ≤ 1.0 mm and ≤ 0.3°; the issue's "done
  when": ≤ 1.5 mm in every phase);
* ``epsilon_error_{mm,deg}_{baseline,calibrated}``: the same for the UMBmark error ε the
  campaign uses (both fixes, carried back over the partial legs) against the true ε;
* ``applied_error_{R_l,R_r,L}_{hands_off,attended}``: per robot, |applied − truth| (µm);
* ``e_max_syst_{before,after}_mm_*`` and ``e_max_syst_improvement_*``: Borenstein's
  E_max,syst per robot before and after calibration and their ratio (a robot whose baseline
  the target cannot catch has no "before" hands-off: ``umbmark_not_measured_hands_off``);
* ``robot_time_s_hands_off`` against ``robot_time_s_attended`` (the attended protocol's
  driving time: the sum of its runs' durations on the robot clock);
* ``operator_actions_*``: what a person did per robot (goal hands-off: 1);
* ``wall_s_*``: the campaign's wall time on this machine.

Fleets: the seed's (``simswarm/scenarios/seed-fleet.toml``: A, B, C and Table I's ``notyre``
and ``wide``) and, full run only, 10 robots drawn from the default tolerances
(``--sim 10``). ``--quick``: 2 default robots and a short chain.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import Figure, benchmark

ROOT = Path(__file__).resolve().parents[1]
SEED_FLEET = str(ROOT / "simswarm" / "scenarios" / "seed-fleet.toml")
PARAMS = (("R_l", "wheel_radius_left_mm"), ("R_r", "wheel_radius_right_mm"),
          ("L", "half_wheelbase_mm"))  # fmt: skip
SHORT = ["--circuit-runs", "2", "--umbmark-runs", "1", "--linear-runs", "2", "--umbmark-laps", "1"]


def campaign(scenario: str, hands_off: bool, extra: list[str], out: Path) -> tuple[dict, float]:
    """One ``run-fleet --sim`` in a subprocess: its results.json and its wall time (s)."""
    cmd = [
        sys.executable,
        "-m",
        "odocal.coordinator.cli",
        "run-fleet",
        "--sim",
        scenario,
        "--quiet",
        "--telemetry-ms",
        "0",
        "--fleet",
        "bench",
        "--out",
        str(out),
        *extra,
    ]
    if hands_off:
        cmd.append("--hands-off")  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):  # 1: not every robot calibrated (the figures say so)
        raise RuntimeError(f"run-fleet failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads((out / "results.json").read_text()), wall


def _umb(robot: dict, phase: str) -> dict:
    return ((robot.get("phases") or {}).get(phase) or {}).get("umbmark") or {}


def _per_robot(results: dict, value) -> list[float]:
    out = []
    for rid in sorted(results["robots"]):
        v = value(results["robots"][rid])
        if v is not None:
            out.append(float(v))
    return out


def _applied_error_um(robot: dict, key: str) -> float | None:
    a, t = robot.get("applied") or {}, robot.get("truth") or {}
    return abs(a[key] - t[key]) * 1000.0 if a.get(key) is not None and key in t else None


def _e_max(robot: dict, phase: str) -> float | None:
    return _umb(robot, phase).get("e_max_syst_mm")


def _ratio(robot: dict) -> float | None:
    b, a = _e_max(robot, "baseline"), _e_max(robot, "calibrated")
    return b / a if b and a else None


def figures(label: str, ho: dict, att: dict, walls: tuple[float, float]) -> list[Figure]:
    """The figures of one fleet (module docstring)."""
    params = {"fleet": label, "robots": sorted(ho["robots"])}
    out: list[Figure] = []

    def add(name: str, unit: str, values: list[float], lower: bool = True, note: str = "") -> None:
        out.append(Figure(name, unit, values, params, higher_is_better=not lower, note=note))

    for phase in ("baseline", "calibrated"):
        for key, unit in (("pose_fix_error_mm", "mm"), ("pose_fix_error_deg", "deg"),
                          ("epsilon_error_mm", "mm"), ("epsilon_error_deg", "deg")):  # fmt: skip
            vals = _per_robot(ho, lambda r, k=key, p=phase: _umb(r, p).get(k))
            add(f"{key}_{phase}", unit, vals, note="per robot: RMS over the phase's runs")
    for proto, res in (("hands_off", ho), ("attended", att)):
        for short, key in PARAMS:
            add(f"applied_error_{short}_{proto}", "um",
                _per_robot(res, lambda r, k=key: _applied_error_um(r, k)))  # fmt: skip
        for when, phase in (("before", "baseline"), ("after", "calibrated")):
            add(f"e_max_syst_{when}_mm_{proto}", "mm",
                _per_robot(res, lambda r, p=phase: _e_max(r, p)))  # fmt: skip
        add(f"e_max_syst_improvement_{proto}", "x", _per_robot(res, _ratio), lower=False)
        add(f"robot_time_s_{proto}", "s", _per_robot(res, lambda r: r.get("robot_time_s")))
        add(f"operator_actions_{proto}", "actions",
            _per_robot(res, lambda r: (r.get("operator_actions") or {}).get("total")))  # fmt: skip
        done = sum(r["status"] == "calibrated" for r in res["robots"].values())
        add(f"robots_calibrated_{proto}", "robots", [done], lower=False)
    missing = sum(bool(_umb(r, "baseline").get("not_measured")) for r in ho["robots"].values())
    add("umbmark_not_measured_hands_off", "robots", [missing], note="outside the target's catch")
    for proto, wall in zip(("hands_off", "attended"), walls, strict=True):
        add(f"wall_s_{proto}", "s", [wall])
    return out


@benchmark("handsoff", "Hands-off vs attended campaign on the same simulated robots")
def run(quick: bool) -> list[Figure]:
    fleets = [("2-default", "2", SHORT)] if quick else [("seed", SEED_FLEET, []),
                                                          ("10-default", "10", [])]  # fmt: skip
    out: list[Figure] = []
    with tempfile.TemporaryDirectory(prefix="odocal-handsoff-") as tmp:
        for label, scenario, extra in fleets:
            ho, w_ho = campaign(scenario, True, extra, Path(tmp) / f"{label}-ho")
            att, w_att = campaign(scenario, False, extra, Path(tmp) / f"{label}-att")
            out += figures(label, ho, att, (w_ho, w_att))
    return out
