"""Results content of a campaign's recording, from the ``results.json``-shaped dict.

``results/umbmark/<phase>/<robot>/<dir>`` UMBmark end errors (circles CW, squares CCW) with
``.../cg`` their centre of gravity (the seed's Fig. 5); ``results/linear/<phase>`` the mean
linear error per robot as bars (``Boxes2D`` on a 2D view, y up, mm: Rerun's bar chart can only
number its bars, so the robot ids under the bars, ``results/linear/robots``, a labelled grid
and a legend are drawn beside them), ``results/linear/table`` the numbers (Fig. 6);
``results/dimensions`` the measured R_l, R_r, L with se and 95 % CI per estimator, applied and
truth (Fig. 4); ``results/statistics``, ``results/outliers``, ``results/summary`` Markdown.
All static. Pure: returns ``(entity path, [archetypes])``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr

from odocal.coordinator.recording.blueprint import PHASES, Entities
from odocal.coordinator.results.fleet_text import fleet_markdown
from odocal.coordinator.results.statistics_text import (
    appendix_markdown,
    fmt,
    statistics_markdown,
)

PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")
SHORT = {"wheel_radius_left_mm": "R_l", "wheel_radius_right_mm": "R_r", "half_wheelbase_mm": "L"}
PHASE_COLOURS = {"baseline": (235, 110, 80), "calibrated": (90, 200, 120)}


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _md(text: str) -> list[Any]:
    return [rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN)]


def _phase(robot: Mapping[str, Any], phase: str) -> Mapping[str, Any]:
    return (robot.get("phases") or {}).get(phase) or {}


def _umbmark_entities(robots: Mapping[str, Any], index: Mapping[str, int]) -> Entities:
    out: Entities = []
    labels = len(robots) <= 12
    for phase in PHASES:
        root = f"results/umbmark/{phase}"
        pts_all = []
        for rid in sorted(robots):
            umb = _phase(robots[rid], phase).get("umbmark") or {}
            for d in ("cw", "ccw"):
                p = np.asarray(umb.get(d) or [], float).reshape(-1, 3)[:, :2]
                if len(p):
                    pts_all.append((rid, d, p))
        if not pts_all:
            continue
        ext = max(5.0, 1.15 * max(float(np.abs(p).max()) for _, _, p in pts_all))
        out.append((root, [rr.Transform3D(scale=[1.0, -1.0, 1.0])]))
        axes = [[[-ext, 0.0], [ext, 0.0]], [[0.0, -ext], [0.0, ext]]]
        out.append(
            (f"{root}/axes", [rr.LineStrips2D(axes, colors=[(120, 120, 120)], radii=[-0.5])])
        )
        half = 0.012 * ext
        for rid, d, p in pts_all:
            cid, path = index.get(rid, 0), f"{root}/{rid}/{d}"
            cg = p.mean(axis=0, keepdims=True)
            lab = [f"{rid} {d}"]
            if d == "cw":
                pts = rr.Points2D(p, class_ids=[cid] * len(p), radii=[-3.0], show_labels=False)
                out.append((path, [pts]))
                cg_arch = [
                    rr.Points2D(cg, class_ids=[cid], radii=[-7.0], labels=lab, show_labels=labels)
                ]
            else:
                sq = rr.Boxes2D(
                    centers=p,
                    half_sizes=[[half, half]] * len(p),
                    class_ids=[cid] * len(p),
                    radii=[-1.0],
                    show_labels=False,
                )
                out.append((path, [sq]))
                box = rr.Boxes2D(
                    centers=cg,
                    half_sizes=[[2.5 * half, 2.5 * half]],
                    class_ids=[cid],
                    radii=[-2.5],
                    show_labels=False,
                )
                # a box's label is misplaced under the y flip: carry it on a zero-size point
                mark = rr.Points2D(cg, class_ids=[cid], radii=[0.0], labels=lab, show_labels=labels)
                cg_arch = [box, mark]
            out.append((f"{path}/cg", cg_arch))
    return out


def _nice_step(span: float) -> float:
    """A grid step of 1, 2 or 5 × 10^k giving about four lines over ``span``."""
    raw = max(span, 1e-9) / 4.0
    mag = 10.0 ** math.floor(math.log10(raw))
    return next(k * mag for k in (1.0, 2.0, 5.0, 10.0) if k * mag >= raw)


def _text(path: str, xy: Sequence[Sequence[float]], labels: Sequence[str]) -> tuple:
    """Labels on zero-size points (a box's own label is misplaced under the y flip)."""
    pts = rr.Points2D(xy, radii=[0.0], labels=list(labels), show_labels=True, colors=[(90, 90, 90)])
    return (path, [pts])


#: The bar chart's frame (chart units, y up): bars span y 0..CHART_H, slots x 0..CHART_W;
#: the blueprint's bounds (:data:`~.blueprint.LINEAR_BOUNDS`) hold it with its labels.
CHART_W, CHART_H = 100.0, 60.0


def _bar_chart(ids: Sequence[str], means: Mapping[str, np.ndarray]) -> Entities:
    """Mean linear error per robot as bars on a 2D view (y up): before left, after right of
    each robot's slot, robot ids under the slots, a grid labelled in mm and a legend. Values
    are scaled into a fixed frame (:data:`CHART_W` × :data:`CHART_H`) so the view's bounds
    are known in advance."""
    vals = np.concatenate([v for v in means.values()] + [np.zeros(1)])
    step = _nice_step(float(vals.max() - vals.min()))
    lo = step * math.floor(min(vals.min(), 0.0) / step)
    hi = step * math.ceil(max(vals.max(), 0.0) / step)
    k = CHART_H / max(hi - lo, 1e-9)

    def y(v):
        return (np.asarray(v, float) - lo) * k

    slot = CHART_W / len(ids)
    half_w = min(0.18 * slot, 6.0)
    x = slot * (np.arange(len(ids)) + 0.5)
    out: Entities = [("results/linear", [rr.Transform3D(scale=[1.0, -1.0, 1.0])])]
    for j, (ph, v) in enumerate(means.items()):
        cx, colour = x + (2 * j - 1) * 1.1 * half_w, PHASE_COLOURS[ph]
        half = np.c_[np.full(len(v), half_w), np.abs(v) * k / 2.0 + 1e-6]
        box = rr.Boxes2D(
            centers=np.c_[cx, y(v / 2.0)], half_sizes=half, colors=[colour], radii=[-1.5]
        )
        inner = 0.6 * half_w  # a fill: wide lines (round ends) inside the outline
        tall = np.abs(v) * k > 2.0 * inner
        fill = [[[c, y(0.0) + np.sign(e) * inner], [c, y(e) - np.sign(e) * inner]]
                for c, e in zip(cx[tall], v[tall], strict=True)]  # fmt: skip
        arch: list[Any] = [box]
        if fill:
            arch.append(rr.LineStrips2D(fill, radii=[inner], colors=[colour]))
        out.append((f"results/linear/{ph}", arch))
        if len(ids) <= 12:
            at = np.c_[cx, y(v) + np.where(v < 0, -4.0, 4.0)]
            out.append(_text(f"results/linear/{ph}/values", at, [f"{e:.1f}" for e in v]))
    grid = np.arange(round(lo / step), round(hi / step) + 1) * step
    lines = [[[0.0, y(g)], [CHART_W, y(g)]] for g in grid]
    width = [-1.0 if g == 0 else -0.3 for g in grid]
    out.append(("results/linear/grid", [rr.LineStrips2D(lines, radii=width, colors=[(150,) * 3])]))
    out.append(_text("results/linear/grid/labels", [[-12.0, y(g)] for g in grid],
                     [f"{g:g} mm" for g in grid]))  # fmt: skip
    if len(ids) <= 30:
        out.append(_text("results/linear/robots", np.c_[x, np.full(len(ids), -9.0)], ids))
    for j, (ph, text) in enumerate((("baseline", "before"), ("calibrated", "after"))):
        kx = 30.0 * j
        box = rr.LineStrips2D([[[kx, CHART_H + 12.0], [kx + 6.0, CHART_H + 12.0]]],
                              radii=[1.5], colors=[PHASE_COLOURS[ph]])  # fmt: skip
        out.append((f"results/linear/legend/{ph}", [box]))
        out.append(_text(f"results/linear/legend/{ph}/text", [[kx + 15.0, CHART_H + 12.0]], [text]))
    return out


def _linear_entities(robots: Mapping[str, Any]) -> Entities:
    ids = sorted(robots)
    errs = {
        ph: [list(_phase(robots[r], ph).get("linear_error_mm") or []) for r in ids] for ph in PHASES
    }
    means = {
        ph: np.array([np.mean(e) if e else 0.0 for e in errs[ph]]) for ph in PHASES if any(errs[ph])
    }
    out = _bar_chart(ids, means) if means and ids else []
    rows = []
    for i, rid in enumerate(ids):
        cells: list[Any] = [rid]
        for ph in PHASES:
            e = errs[ph][i]
            cells += [
                fmt(float(np.mean(e)), 2) if e else "–",
                fmt(float(np.mean(np.abs(e))), 2) if e else "–",
                len(e),
            ]
        rows.append(cells)
    head = [
        "robot",
        "mean before",
        "mean \\|e\\| before",
        "n",
        "mean after",
        "mean \\|e\\| after",
        "n",
    ]
    text = "Linear error over the strip (mm), baseline = before, calibrated = after.\n\n" + _table(
        head, rows
    )
    out.append(("results/linear/table", _md(text)))
    return out


def _est(e: Mapping[str, Any] | None) -> str:
    if not e:
        return "–"
    ci = e.get("ci95") or [None, None]
    return f"{fmt(e.get('value'))} ± {fmt(e.get('se'))} [{fmt(ci[0])}, {fmt(ci[1])}]"


def _dimensions(robots: Mapping[str, Any]) -> str:
    rows = []
    for rid in sorted(robots):
        r = robots[rid]
        for est, vals in sorted((r.get("estimates") or {}).items()):
            rows.append([rid, est, *(_est(vals.get(p)) for p in PARAMS)])
        for what in ("applied", "truth", "nominal"):
            v = r.get(what) or {}
            if v:
                rows.append([rid, f"*{what}*", *(fmt(v.get(p)) for p in PARAMS)])
    head = ["robot", "estimator", *(f"{SHORT[p]} (mm) ± se [95 % CI]" for p in PARAMS)]
    return "## Measured dimensions\n\n" + _table(head, rows)


def _statistics(results: Mapping[str, Any]) -> str:
    """The report's statistics: the compact per-robot table, the print check, then every
    test with its raw, Holm-adjusted and Benjamini–Hochberg p (the report's appendix)."""
    robots, fleet = results["robots"], _fleet_stats(results)
    has_tests = any(r.get("tests") for r in robots.values()) or fleet.get("tests")
    if not has_tests:
        return "## Statistics\n\nNo tests in the results."
    lines = ["## Statistics", "", *statistics_markdown(robots, fleet)]
    lines += ["", "### Every test", "", *appendix_markdown(robots, fleet)]
    return "\n".join(lines)


def _outliers(results: Mapping[str, Any]) -> str:
    return "\n".join(["## Fleet", "", *fleet_markdown(_fleet_stats(results))])


def _fleet_stats(results: Mapping[str, Any]) -> Mapping[str, Any]:
    fleet = results.get("fleet")
    return fleet if isinstance(fleet, Mapping) else (results.get("fleet_stats") or {})


def _fleet_name(results: Mapping[str, Any]) -> str:
    """``fleet`` is the fleet's name in some results and the fleet statistics in others."""
    name = results.get("fleet_name") or results.get("fleet")
    name = name.get("name") if isinstance(name, Mapping) else name
    return f"Fleet `{name}`, " if name else ""


def _summary(results: Mapping[str, Any]) -> str:
    robots = results["robots"]
    rows = []
    for rid in sorted(robots):
        r = robots[rid]
        e = [(_phase(r, ph).get("umbmark") or {}).get("e_max_syst_mm") for ph in PHASES]
        status = r.get("status", "?") + (f" ({r['reason']})" if r.get("reason") else "")
        rows.append(
            [
                rid,
                status,
                (r.get("applied") or {}).get("version", "–"),
                fmt(e[0], 1),
                fmt(e[1], 1),
            ]
        )
    head = ["robot", "status", "params version", "E_max,syst before (mm)", "after (mm)"]
    return (
        f"## Campaign {results.get('campaign', '?')}\n\n{_fleet_name(results)}"
        f"{len(robots)} robots.\n\n" + _table(head, rows)
    )


def results_entities(results: Mapping[str, Any], index: Mapping[str, int]) -> Entities:
    """The Results tab's entities from a ``results.json``-shaped dict (static).

    ``index`` maps robot id to its class id (colour). UMBmark end errors ``[x, y, θ°]`` are
    drawn as points (CW) and squares (CCW) with their centre of gravity (the mean of x, y).
    """
    robots = results.get("robots") or {}
    out = _umbmark_entities(robots, index) + _linear_entities(robots)
    out += [
        ("results/dimensions", _md(_dimensions(robots))),
        ("results/statistics", _md(_statistics({**results, "robots": robots}))),
        ("results/outliers", _md(_outliers(results))),
        ("results/summary", _md(_summary({**results, "robots": robots}))),
    ]
    return out
