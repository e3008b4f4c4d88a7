"""The fleet section of results.json as text a person reads: the report's and Rerun's."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


def _mm(v: Any, nd: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{float(v):.{nd}f}"


def _interval(ci: Any, nd: int = 3) -> str:
    if not ci:
        return "–"
    return f"[{_mm(ci[0], nd)}, {_mm(ci[1], nd)}]"


def defaults_table(fleet: Mapping[str, Any]) -> list[str]:
    """R_l, R_r, L, mean radius: value, 95 % interval, robots used, who was left out and why."""
    rows = fleet.get("defaults") or []
    if not rows:
        return ["No applied parameters to recommend defaults from."]
    out = ["| | default (mm) | 95 % interval | robots | left out |", "|---|---|---|---|---|"]
    why = {(o["robot"], o["parameter"]): o for o in fleet.get("outliers") or []}
    for d in rows:
        left = [
            f"{r} (z = {why[(r, d['parameter'])]['z']:.1f})" if (r, d["parameter"]) in why else r
            for r in d.get("excluded") or []
        ]
        out.append(
            f"| {d['label']} | {_mm(d['value'])} | {_interval(d['ci95'])} | {d['n_robots']} "
            f"| {', '.join(left) or '–'} |"
        )
    out += ["", "The mean radius leaves out a robot flagged on either wheel."]
    return out


def spread_table(fleet: Mapping[str, Any]) -> list[str]:
    """τ, the between-robot spread: what the outlier rule used, what the kept robots show."""
    rows = fleet.get("spread") or []
    if not rows:
        return []
    out = ["| | spread used τ (mm) | from | measured τ̂ (mm) | 95 % interval |"]
    out.append("|---|---|---|---|---|")
    out += [
        f"| {s['label']} | {_mm(s['tau_used_mm'])} | {s['source']} | "
        f"{_mm(s.get('tau_measured_mm'))} | {_interval(s.get('ci95'))} |"
        for s in rows
    ]
    return out


def outliers_text(fleet: Mapping[str, Any]) -> list[str]:
    """The rule, what it can judge at this fleet size, and every flagged value."""
    rule = fleet.get("outlier_rule") or {}
    if not rule:
        return ["No outlier rule applied (no applied parameters)."]
    out = [rule.get("note", "")]
    if not rule.get("judged"):
        return out
    out += [
        "",
        f"A value is flagged when |z| = |x − median| / √(se² + τ²) > {rule['z_critical']:.2f}, "
        f"set for a {100 * rule['family_alpha']:.0f} % chance that any of the fleet's "
        f"{3 * rule['n_robots']} values is flagged when every robot is normal.",
        "",
    ]
    flagged = fleet.get("outliers") or []
    out += [
        f"- {o['robot']}: {o['label']} = {_mm(o['value'])} mm (fleet median {_mm(o['centre'])}, "
        f"z = {o['z']:.1f})"
        for o in flagged
    ] or ["- none"]
    return out


def fleet_markdown(fleet: Mapping[str, Any]) -> list[str]:
    """The defaults, the spread and the outliers, as Markdown lines."""
    out = ["### Recommended defaults", "", *defaults_table(fleet), ""]
    spread = spread_table(fleet)
    if spread:
        out += ["### Between-robot spread", "", *spread, ""]
    return [*out, "### Outliers", "", *outliers_text(fleet)]
