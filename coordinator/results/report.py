"""``report.md`` and its figures: the seed's Results section regenerated for a fleet.

Input is the campaign's ``results.json`` content (schema ``odocal.CampaignResults/1``, see the
README); output, in one directory:

``report.md``                 the text, tables and statistics
``fig4_dimensions.png``       measured R_l, R_r, L per robot and estimator with 95 % CIs
``fig5_umbmark.png``          UMBmark return positions by direction and phase, centres of gravity
``fig6_linear.png``           linear error over the strip, before/after, per robot
``fig7_orientation.png``      UMBmark orientation error, before/after, per robot
``fig8_euclidean.png``        UMBmark Euclidean return error, before/after, per robot
``fig_adaptive_se.png``       adaptive robots only: each one's se against its driving time

Above :data:`~.fleet_figures.PER_ROBOT_MAX` robots figures 4, 6, 7 and 8 show the fleet's
distributions instead of one marker per robot (:mod:`.fleet_figures`).

Figures use matplotlib's non-interactive Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from odocal.coordinator.results import (
    adaptive,  # noqa: E402
    fleet_figures,  # noqa: E402
)
from odocal.coordinator.results.fleet_text import fleet_markdown  # noqa: E402
from odocal.coordinator.results.statistics_text import (  # noqa: E402
    appendix_markdown,
    fmt,
    statistics_markdown,
)

PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")
LABELS = {
    "wheel_radius_left_mm": "R_l (mm)",
    "wheel_radius_right_mm": "R_r (mm)",
    "half_wheelbase_mm": "L (mm)",
}
PHASE_NAMES = (("baseline", "before"), ("calibrated", "after"))


def _umb(robot: dict, phase: str) -> dict:
    return robot.get("phases", {}).get(phase, {}).get("umbmark", {}) or {}


def _linear(robot: dict, phase: str) -> list[float]:
    return list(robot.get("phases", {}).get(phase, {}).get("linear_error_mm", []) or [])


def _fig_dimensions(results: dict, path: Path) -> None:
    if len(results["robots"]) > fleet_figures.PER_ROBOT_MAX:
        fleet_figures.fig_dimensions(results, path)
        return
    robots = sorted(results["robots"])
    estimators = sorted({e for r in results["robots"].values() for e in r.get("estimates", {})})
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    width = 0.8 / max(1, len(estimators))
    for ax, param in zip(axes, PARAMS, strict=True):
        for k, est in enumerate(estimators):
            xs, ys, lo, hi = [], [], [], []
            for i, rid in enumerate(robots):
                e = results["robots"][rid].get("estimates", {}).get(est, {}).get(param)
                if not e:
                    continue
                xs.append(i + (k - (len(estimators) - 1) / 2) * width)
                ys.append(e["value"])
                ci = e.get("ci95") or [e["value"], e["value"]]
                lo.append(e["value"] - ci[0])
                hi.append(ci[1] - e["value"])
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=est, ms=4)
        truth = [
            (i, (results["robots"][rid].get("truth") or {}).get(param))
            for i, rid in enumerate(robots)
        ]
        truth = [(i, v) for i, v in truth if v is not None]
        if truth:  # one artist for every robot's truth bar, however large the fleet
            xs, vs = np.array(truth, dtype=float).T
            ax.hlines(vs, xs - 0.4, xs + 0.4, colors="k", lw=1)
        ax.set_xticks(range(len(robots)), robots, rotation=90 if len(robots) > 12 else 0)
        ax.set_ylabel(LABELS[param])
        ax.grid(alpha=0.3)
    _legend(axes[0], fontsize=7)
    fig.suptitle("Measured dimensions (95 % CI; black bar = truth, simulation only)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_umbmark(results: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    robots = sorted(results["robots"])
    labelled = len(robots) <= 8  # a legend entry per robot and direction
    for ax, (phase, title) in zip(axes, PHASE_NAMES, strict=True):
        for direction, marker in (("cw", "o"), ("ccw", "^")):
            pts, pc, cgs, cc, names = [], [], [], [], []
            for i, rid in enumerate(robots):
                p = np.asarray(_umb(results["robots"][rid], phase).get(direction) or [], float)
                p = p.reshape(-1, 3)
                if not len(p):
                    continue
                c = colors[i % len(colors)]
                pts.append(p[:, :2])
                pc += [c] * len(p)
                cgs.append(p[:, :2].mean(axis=0))
                cc.append(c)
                names.append(f"{rid} {direction}")
            if not pts:
                continue
            # one artist per kind of marker, not per robot: a large fleet draws in one call
            xy = np.vstack(pts)
            ax.scatter(xy[:, 0], xy[:, 1], marker=marker, s=14, color=pc, alpha=0.45)
            if labelled:
                for cg, c, name in zip(cgs, cc, names, strict=True):
                    ax.scatter(*cg, marker=marker, s=80, color=c, edgecolor="k", label=name)
            else:
                cg = np.array(cgs)
                ax.scatter(cg[:, 0], cg[:, 1], marker=marker, s=80, color=cc, edgecolor="k")
        ax.axhline(0, color="k", lw=0.5)
        ax.axvline(0, color="k", lw=0.5)
        ax.set_title(f"UMBmark return positions, {title} calibration")
        ax.set_xlabel("x error (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y error (mm)")
    if len(results["robots"]) <= 8:
        _legend(axes[1], fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legend(ax, **kwargs) -> None:
    """A legend if anything on ``ax`` is labelled (matplotlib warns of an empty one)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _fig_before_after(results: dict, path: Path, values, ylabel: str, title: str) -> None:
    if len(results["robots"]) > fleet_figures.PER_ROBOT_MAX:
        fleet_figures.fig_before_after(results, path, values, ylabel, title)
        return
    robots = sorted(results["robots"])
    fig, ax = plt.subplots(figsize=(max(5, 0.5 * len(robots) + 2), 3.8))
    for k, (phase, label) in enumerate(PHASE_NAMES):
        data = [values(results["robots"][rid], phase) for rid in robots]
        pos = np.arange(len(robots)) + (k - 0.5) * 0.35
        xs = np.concatenate([np.full(len(d), x) for x, d in zip(pos, data, strict=True)])
        if len(xs):  # every robot's runs in one artist
            ax.scatter(xs, np.concatenate([np.asarray(d, float) for d in data]), s=10, alpha=0.5,
                       color=f"C{k}")  # fmt: skip
        means = [np.mean(d) if len(d) else np.nan for d in data]
        ax.scatter(pos, means, marker="_", s=300, color=f"C{k}", label=f"{label} (mean)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(range(len(robots)), robots, rotation=90 if len(robots) > 12 else 0)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    _legend(ax, fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _orientation(robot: dict, phase: str) -> list[float]:
    umb = _umb(robot, phase)
    return [p[2] for d in ("cw", "ccw") for p in umb.get(d) or []]


def _euclidean(robot: dict, phase: str) -> list[float]:
    umb = _umb(robot, phase)
    return [float(np.hypot(p[0], p[1])) for d in ("cw", "ccw") for p in umb.get(d) or []]


def _markdown(results: dict) -> str:
    """The report's text: header, then one section per table, in the seed's order."""
    robots = results["robots"]
    out = [
        f"# Calibration report — campaign {results.get('campaign', '?')}",
        "",
        f"Fleet `{results.get('fleet_name', '?')}`, {len(robots)} robots. Generated by odocal from "
        "`results.json`; figures beside this file.",
        "",
    ]
    out += _robots_section(robots)
    out += _dimensions_section(robots)
    out += _linear_section(robots)
    out += _umbmark_section(robots)
    out += _effort_section(robots)
    out += adaptive.markdown(results)
    out += _statistics_section(robots, results.get("fleet", {}))
    out += _fleet_section(results.get("fleet", {}))
    out += _appendix_section(robots, results.get("fleet", {}))
    return "\n".join(out) + "\n"


def _robots_section(robots: dict) -> list[str]:
    """Status, applied parameters and (simulation only) the truth of every robot."""
    out = [
        "## Robots",
        "",
        "| robot | status | applied R_l | applied R_r | applied L | version "
        "| truth R_l / R_r / L |",
        "|---|---|---|---|---|---|---|",
    ]
    for rid in sorted(robots):
        r = robots[rid]
        a = r.get("applied") or {}
        t = r.get("truth") or {}
        truth = " / ".join(fmt(t.get(p)) for p in PARAMS) if t else "–"
        status = r.get("status", "?") + (f" ({r['reason']})" if r.get("reason") else "")
        out.append(
            f"| {rid} | {status} | {fmt(a.get(PARAMS[0]))} | {fmt(a.get(PARAMS[1]))} | "
            f"{fmt(a.get(PARAMS[2]))} | {a.get('version', '–')} | {truth} |"
        )
    return out


def _dimensions_section(robots: dict) -> list[str]:
    """Every estimator's dimensions with standard errors and 95 % intervals (Fig. 4)."""
    out = ["", "## Measured dimensions (Fig. 4)", "", "![dimensions](fig4_dimensions.png)", ""]
    out += [
        "| robot | estimator | " + " | ".join(LABELS[p] + " ± se [95 % CI]" for p in PARAMS) + " |"
    ]
    out += ["|---|---|" + "---|" * len(PARAMS)]
    for rid in sorted(robots):
        for est, vals in sorted(robots[rid].get("estimates", {}).items()):
            cells = []
            for p in PARAMS:
                e = vals.get(p)
                if not e:
                    cells.append("–")
                    continue
                ci = e.get("ci95") or [None, None]
                cells.append(f"{fmt(e['value'])} ± {fmt(e.get('se'))} [{fmt(ci[0])}, {fmt(ci[1])}]")
            out.append(f"| {rid} | {est} | " + " | ".join(cells) + " |")
    return out


def _linear_section(robots: dict) -> list[str]:
    """Mean and mean absolute linear error before and after calibration (Fig. 6)."""
    out = ["", "## Linear accuracy (Fig. 6)", "", "![linear](fig6_linear.png)", ""]
    out += [
        "| robot | mean error before (mm) | mean \\|error\\| before | mean error after "
        "| mean \\|error\\| after |"
    ]
    out += ["|---|---|---|---|---|"]
    for rid in sorted(robots):
        b, a = _linear(robots[rid], "baseline"), _linear(robots[rid], "calibrated")
        row = [np.mean(b) if b else None, np.mean(np.abs(b)) if b else None]
        row += [np.mean(a) if a else None, np.mean(np.abs(a)) if a else None]
        out.append(
            f"| {rid} | " + " | ".join(fmt(None if v is None else float(v), 2) for v in row) + " |"
        )
    return out


def _umbmark_section(robots: dict) -> list[str]:
    """Borenstein's E_max,syst before and after calibration, and their ratio (Figs. 5, 7, 8)."""
    out = ["", "## UMBmark (Figs. 5, 7, 8)", "", "![umbmark](fig5_umbmark.png)", ""]
    out += ["![orientation](fig7_orientation.png) ![euclidean](fig8_euclidean.png)", ""]
    out += [
        "| robot | E_max,syst before (mm) | E_max,syst after (mm) | ratio |",
        "|---|---|---|---|",
    ]
    for rid in sorted(robots):
        b = _umb(robots[rid], "baseline").get("e_max_syst_mm")
        a = _umb(robots[rid], "calibrated").get("e_max_syst_mm")
        ratio = b / a if a and b else None
        out.append(f"| {rid} | {fmt(b, 1)} | {fmt(a, 1)} | {fmt(ratio, 1)} |")
    return out


def _effort_section(robots: dict) -> list[str]:
    """What a person did per robot, the robot's time on the tracks, where its UMBmark end
    poses came from and (simulation, hands-off) how far the pose fix was from the truth."""
    out = ["", "## Operator actions, robot time, UMBmark measurements", ""]
    out += [
        "| robot | placements | measurements | confirmations | total | robot time (s) "
        "| source before | end pose fix / ε before (mm / °) | source after "
        "| end pose fix / ε after (mm / °) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    notes = []
    for rid in sorted(robots):
        r = robots[rid]
        a = r.get("operator_actions") or {}
        cells = [str(a.get(k, "–")) for k in ("placements", "measurements", "confirmations")]
        cells += [str(a.get("total", "–")), fmt(r.get("robot_time_s"), 0)]
        for phase in ("baseline", "calibrated"):
            u = _umb(r, phase)
            fix = " · ".join(
                f"{fmt(u[k + '_error_mm'], 2)} / {fmt(u.get(k + '_error_deg'), 2)}"
                for k in ("pose_fix", "epsilon")
                if u.get(k + "_error_mm") is not None
            )
            cells += [u.get("source") or "–", fix or "–"]
            if u.get("not_measured"):
                notes.append(f"- {rid}, {phase}: {u['not_measured'].get('reason', '')}")
        out.append(f"| {rid} | " + " | ".join(cells) + " |")
    asked = [
        f"- {rid}: asked for {x.get('run_id')} ({x.get('why')})"
        for rid in sorted(robots)
        for x in (robots[rid].get("operator_actions") or {}).get("asked") or []
        if not str(x.get("why", "")).startswith("placement on the station")
    ]
    if notes or asked:
        out += ["", *notes, *asked]
    return out


def _statistics_section(robots: dict, fleet: dict) -> list[str]:
    """The compact per-robot table, the print check and how p-values are adjusted."""
    return ["", "## Statistics", "", *statistics_markdown(robots, fleet)]


def _appendix_section(robots: dict, fleet: dict) -> list[str]:
    """Every test of every robot and of the fleet, raw and adjusted p side by side."""
    return ["", "## Appendix: every test", "", *appendix_markdown(robots, fleet)]


def _fleet_section(fleet: dict) -> list[str]:
    """Recommended defaults, the between-robot spread and the outliers."""
    return ["", "## Fleet", "", *fleet_markdown(fleet)]


def write_report(results: dict, out_dir: str | Path) -> Path:
    """Write ``report.md`` and the figures into ``out_dir``; return the report's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _fig_dimensions(results, out / "fig4_dimensions.png")
    _fig_umbmark(results, out / "fig5_umbmark.png")
    _fig_before_after(
        results, out / "fig6_linear.png", _linear, "linear error (mm)", "Linear error over 0.5 m"
    )
    _fig_before_after(
        results,
        out / "fig7_orientation.png",
        _orientation,
        "orientation error (deg)",
        "UMBmark orientation error",
    )
    _fig_before_after(
        results,
        out / "fig8_euclidean.png",
        _euclidean,
        "return error (mm)",
        "UMBmark Euclidean return error",
    )
    adaptive.figure(results, out / "fig_adaptive_se.png")
    path = out / "report.md"
    path.write_text(_markdown(results))
    return path
