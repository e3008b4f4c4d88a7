r"""What results.json and the report say of an adaptive robot (``run-fleet --adaptive``).

Per robot, ``adaptive`` (the walk's note :data:`ADAPTIVE_NOTE`, written after every run):

``runs``
    Every run in the order driven: ``run_id``, ``phase`` (``calibration`` before the
    parameters change, ``post`` after), ``kind`` (``circuit.ccw``, ``linear``,
    ``umbmark.cw.1x200`` = 1 lap of a 200 mm square), ``why`` (``opening``, ``design``,
    ``sequential test``), its ``seconds`` of driving and the robot's ``driving_s`` so far.
    A design run carries ``expected_gain`` (the criterion's reduction it promised),
    ``gain_per_s`` and ``predicted_se_mm``; every calibration run the standard errors after it
    (``se_mm``, the model's, statistical part) and the estimate (``values_mm``); a post run
    ``expected_log_e``, ``log_e_per_s``, the test's ``decision`` and per family (``distance``,
    ``heading``) its ``z``, ``lam1``, ``lam_low``, ``log_lr`` and ``log_e``.
``stop``, ``post_stop``
    Why calibrating stopped (``targets met``, ``budget spent``) and why the test did.
``driving_s``
    ``{calibration, post, total}``, robot seconds.
``se_mm``, ``targets_se_mm``, ``targets_met``, ``budget_s``, ``criterion``
``fleet_noise``, ``own_noise``
    The noise the robot's last estimate used (:mod:`odocal.coordinator.estimation.fleet_noise`):
    ``block_scale`` (circuit and linear variance factors) and the UMBmark components
    (``process_scale``, ``position_sd_mm``, ``heading_sd_deg``), and whether its own data
    overrode them.
``improvement``
    The sequential test (:mod:`odocal.coordinator.estimation.sequential`): ``decision``
    (``improved``, ``not_improved``, ``undecided``, ``not_off``), ``alpha``, ``beta``, the
    boundaries on log e, per family its decision and log e, the baseline ``references``, and
    every ``step``.

The seed's fixed-n tests (``tests``) are still computed from an adaptive robot's runs but are
not its proof: its post sample is as small as the sequential test needed, and those tests,
peeked at after every run, would not keep their level.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

#: Note key of an adaptive robot's record (the section above).
ADAPTIVE_NOTE = "adaptive"
#: Note key of what a robot taught the fleet's noise pool (its fits and UMBmark residuals).
FLEET_NOISE_NOTE = "fleet_noise"


def adaptive_robots(results: Mapping) -> dict[str, dict]:
    """The robots of ``results`` with an ``adaptive`` section."""
    return {rid: r["adaptive"] for rid, r in results["robots"].items() if r.get("adaptive")}


def markdown(results: Mapping) -> list[str]:
    """The report's adaptive section (empty when no robot was adaptive)."""
    robots = adaptive_robots(results)
    if not robots:
        return []
    lines = [
        "## Adaptive campaign",
        "",
        "Each robot's runs were chosen by the expected reduction of its joint estimator's "
        "variance (target-scaled, truncated at the targets) per second of driving, and its "
        "improvement proven by a sequential test (see `adaptive.runs` and "
        "`adaptive.improvement` in results.json). ![se against driving time](fig_adaptive_se.png)",
        "",
        "| robot | runs | driving s (calibration + post) | stop | se R_l / R_r / L µm | test |",
        "|---|---:|---:|---|---|---|",
    ]
    for rid in sorted(robots):
        a = robots[rid]
        d = a.get("driving_s") or {}
        se = a.get("se_mm") or {}
        se_txt = " / ".join(f"{1000 * v:.1f}" for v in se.values()) if se else "–"
        test = (a.get("improvement") or {}).get("decision", "–")
        lines.append(
            f"| {rid} | {len(a.get('runs') or [])} | {d.get('calibration', 0):.0f} + "
            f"{d.get('post', 0):.0f} | {a.get('stop', '')} | {se_txt} | {test} |"
        )
    return [*lines, ""]


def figure(results: Mapping, path: Path) -> bool:
    """se of each parameter against driving time, one line per robot (``False``: no adaptive
    robot, nothing drawn)."""
    robots = adaptive_robots(results)
    if not robots:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("R_l", "R_r", "L")
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for a in robots.values():
        rows = [r for r in a.get("runs") or [] if r.get("se_mm") and r["phase"] == "calibration"]
        t = [r["driving_s"] for r in rows]
        for j, ax in enumerate(axes):
            ax.plot(t, [1000 * r["se_mm"][j] for r in rows], lw=0.8, alpha=0.7)
    targets = next(iter(robots.values())).get("targets_se_mm") or {}
    for j, ax in enumerate(axes):
        tgt = targets.get("radius" if j < 2 else "half_wheelbase")
        if tgt:
            ax.axhline(1000 * tgt, color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("driving time (s)")
        ax.set_ylabel(f"se {names[j]} (µm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
