"""The statistics of results.json as text a person reads: the report's and Rerun's.

A compact table (one row per robot: linear |error|, UMBmark return error and |orientation|
before → after with the paired test's effect size, Holm-adjusted p and Benjamini–Hochberg q;
the CW/CCW centroid separation after calibration with its interval), the fleet's print check,
and the appendix with every test. Reads results.json-shaped dicts; entries written before
these keys existed render as "–".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

PHASES = ("baseline", "calibrated")


def fmt(v: Any, nd: int = 3) -> str:
    """A number as the report prints it: ``nd`` decimals, scientific when tiny or huge, "–"
    for missing or non-finite values."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
            return f"{v:.2e}"
        return f"{v:.{nd}f}"
    return str(v)


def _phase(robot: Mapping[str, Any], phase: str) -> Mapping[str, Any]:
    return (robot.get("phases") or {}).get(phase) or {}


def _abs_linear(robot: Mapping[str, Any], phase: str) -> list[float]:
    return [abs(v) for v in _phase(robot, phase).get("linear_error_mm") or []]


def _umbmark_points(robot: Mapping[str, Any], phase: str) -> list[list[float]]:
    umb = _phase(robot, phase).get("umbmark") or {}
    return [p for d in ("cw", "ccw") for p in umb.get(d) or []]


def _euclidean(robot: Mapping[str, Any], phase: str) -> list[float]:
    return [math.hypot(p[0], p[1]) for p in _umbmark_points(robot, phase)]


def _abs_orientation(robot: Mapping[str, Any], phase: str) -> list[float]:
    return [abs(p[2]) for p in _umbmark_points(robot, phase)]


def _p_cell(t: Mapping[str, Any] | None) -> tuple[str, str]:
    """(Holm-adjusted p, BH q) of a test as table cells (raw p when no adjusted one)."""
    if not t:
        return "–", "–"
    return fmt(t.get("p_adjusted", t.get("p"))), fmt(t.get("q_fleet"))


def _before_after(
    robot: Mapping[str, Any], values, test: Mapping[str, Any] | None, nd: int = 2
) -> str:
    """``mean before → mean after`` with the test's effect size."""
    b, a = (values(robot, ph) for ph in PHASES)
    if not b or not a:
        return "–"
    cell = f"{fmt(float(np.mean(b)), nd)} → {fmt(float(np.mean(a)), nd)}"
    eff = (test or {}).get("effect_size") or {}
    for name, v in eff.items():
        short = name.replace("Cohen's ", "")
        cell += f" ({short} {fmt(v, 1)})"
    return cell


def _separation_cell(robot: Mapping[str, Any]) -> str:
    sep = (robot.get("cw_ccw_separation") or {}).get("calibrated")
    if not sep:
        return "–"
    lo, hi = sep["ci95_mm"]
    return f"{fmt(sep['value_mm'], 1)} [{fmt(lo, 1)}, {fmt(hi, 1)}]"


def _compact_table(robots: Mapping[str, Any]) -> list[str]:
    """One row per robot: the tests that matter, with effect, Holm p and BH q."""
    out = [
        "| robot | linear \\|e\\| before → after (mm) | p | q | return error before → after "
        "(mm) | p | q | \\|θ\\| before → after (°) | p | q | CW/CCW separation after (mm) "
        "[95 % CI] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for rid in sorted(robots):
        r, tests = robots[rid], robots[rid].get("tests") or {}
        cells = [rid]
        for key, values in (
            ("linear_abs_error", _abs_linear),
            ("return_error", _euclidean),
            ("orientation_error", _abs_orientation),
        ):
            cells += [_before_after(r, values, tests.get(key)), *_p_cell(tests.get(key))]
        cells.append(_separation_cell(r))
        out.append("| " + " | ".join(cells) + " |")
    return out


def _print_check_lines(fleet: Mapping[str, Any]) -> list[str]:
    pc = (fleet.get("print_check") or {}).get("strip_over_circuit") or {}
    if not pc:
        return []
    if not pc.get("judged"):
        return ["", f"**Print check** (strip over circuit): not judged — {pc.get('note', '')}."]
    lo, hi = pc["ci95"]
    out = [
        "",
        f"**Print check**: the strip's print scale over the circuit's = {pc['value']:.4f} ± "
        f"{pc['se']:.4f} (95 % interval {lo:.4f}–{hi:.4f}, {pc['n_robots']} robots; "
        f"{pc.get('model', '')}).",
    ]
    if pc.get("advice"):
        out += ["", f"> {pc['advice']}"]
    else:
        out += ["", "1 is inside the interval: the prints agree as far as the fleet can tell."]
    return out


def statistics_markdown(robots: Mapping[str, Any], fleet: Mapping[str, Any]) -> list[str]:
    """The compact per-robot table (the tests that matter, effect, Holm p, BH q, the CW/CCW
    separation after calibration) and the print check, as Markdown lines."""
    out = [
        "Before → after means with the paired test's effect size d_z (the seed's one-tailed "
        "paired t on |error|, H1: it fell); p: Holm-adjusted within the robot's tests; q: "
        "Benjamini–Hochberg across the fleet's robots. The CW/CCW separation after calibration "
        "is the distance between the two UMBmark centroids, with its 95 % interval (a lower "
        "bound of 0 means the clusters cannot be told apart; the upper bound is how far apart "
        "they may still be). Every test, raw and adjusted: the appendix.",
        "",
        *_compact_table(robots),
    ]
    return out + _print_check_lines(fleet)


def _appendix_row(who: str, name: str, t: Mapping[str, Any]) -> str:
    eff = t.get("effect_size") or {}
    effect = ", ".join(f"{k} {fmt(v, 2)}" for k, v in eff.items()) or "–"
    df = ", ".join(fmt(float(v), 1) for v in t.get("df") or []) or "–"
    test = f"{name}: {t.get('test', '')}".replace("|", "\\|")  # a cell, not a column break
    return (
        f"| {who} | {test} | {fmt(t.get('statistic'))} | {df} | "
        f"{fmt(t.get('p'))} | {fmt(t.get('p_adjusted'))} | {fmt(t.get('q_fleet'))} | "
        f"{effect} | {t.get('n', '–')} | {t.get('assumption', '')} |"
    )


def appendix_markdown(robots: Mapping[str, Any], fleet: Mapping[str, Any]) -> list[str]:
    """Every test of every robot and of the fleet, raw and adjusted p side by side, and the
    adjustment rules (``fleet.multiplicity``), as Markdown lines."""
    mult = fleet.get("multiplicity") or {}
    out: list[str] = []
    if mult:
        out += [f"- {mult['within_robot_note']}.", f"- {mult['across_robots_note']}.", ""]
    out += [
        "| robot | test | statistic | df | p | p (Holm, robot) | q (BH, fleet) | effect | n "
        "| assumption |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for rid in sorted(robots):
        out += [_appendix_row(rid, n, t) for n, t in sorted(robots[rid].get("tests", {}).items())]
    out += [_appendix_row("fleet", n, t) for n, t in sorted(fleet.get("tests", {}).items())]
    return out
