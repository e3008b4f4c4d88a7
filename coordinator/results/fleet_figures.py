"""The report's per-robot figures for a fleet too big for one marker per robot.

Above :data:`PER_ROBOT_MAX` robots a strip of markers per robot is thousands of pixels wide
(at 1,000 robots, 55,000) and nobody can read it; :mod:`.report` draws these instead: the same
quantities as distributions over the fleet.

* Fig. 4: per dimension, the histogram over robots of each estimator's error against the truth
  (simulation), or of its values; the fleet's median and 5–95 % range in the legend.
* Figs. 6–8: per phase (before / after calibration), the histogram over robots of each
  robot's mean, with the fleet's median marked.

Matplotlib's Agg backend, like :mod:`.report`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: Robots above which the report draws fleet-level figures.
PER_ROBOT_MAX = 30
PARAMS = ("wheel_radius_left_mm", "wheel_radius_right_mm", "half_wheelbase_mm")
LABELS = {"wheel_radius_left_mm": "R_l", "wheel_radius_right_mm": "R_r", "half_wheelbase_mm": "L"}
PHASES = (("baseline", "before"), ("calibrated", "after"))


def _spread(v: np.ndarray, unit: str) -> str:
    lo, mid, hi = np.percentile(v, [5, 50, 95])
    return f"median {mid:.3g} {unit}, 5–95 % [{lo:.3g}, {hi:.3g}], n = {len(v)}"


def _bins(values: list[np.ndarray]) -> np.ndarray:
    every = np.concatenate(values) if values else np.zeros(1)
    lo, hi = np.percentile(every, [0.5, 99.5]) if len(every) else (0.0, 1.0)
    return np.linspace(lo, hi if hi > lo else lo + 1e-9, 41)


def fig_dimensions(results: dict, path: Path) -> None:
    """Fig. 4 for a large fleet: each estimator's errors (µm; values, mm, without truths)."""
    robots = results["robots"].values()
    estimators = sorted({e for r in robots for e in r.get("estimates", {})})
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, param in zip(axes, PARAMS, strict=True):
        series, errors = {}, True
        for est in estimators:
            vals, errs = [], []
            for r in robots:
                e = (r.get("estimates", {}).get(est) or {}).get(param)
                t = (r.get("truth") or {}).get(param)
                if e:
                    vals.append(e["value"])
                    errs.append(1000.0 * (e["value"] - t) if t is not None else np.nan)
            errs = np.asarray(errs, float)
            errors = errors and len(errs) > 0 and not np.isnan(errs).any()
            series[est] = (np.asarray(vals, float), errs)
        data = {est: (e if errors else v) for est, (v, e) in series.items() if len(v)}
        bins = _bins(list(data.values()))
        for est, v in data.items():
            unit = "µm" if errors else "mm"
            ax.hist(v, bins=bins, histtype="step", lw=1.5, label=f"{est}: {_spread(v, unit)}")
        if errors:
            ax.axvline(0.0, color="k", lw=0.8)
        what = "error against the truth (µm)" if errors else "value (mm)"
        ax.set_xlabel(f"{LABELS[param]} {what}")
        ax.set_ylabel("robots")
        ax.legend(fontsize=6, loc="upper left")
        ax.grid(alpha=0.3)
    n = len(results["robots"])
    fig.suptitle(f"Measured dimensions over the fleet ({n} robots): one histogram per estimator")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_before_after(
    results: dict,
    path: Path,
    values: Callable[[dict, str], list[float]],
    ylabel: str,
    title: str,
) -> None:
    """Figs. 6–8 for a large fleet: each robot's mean, before and after, as two histograms."""
    robots = results["robots"].values()
    means = {}
    for phase, label in PHASES:
        m = [np.mean(v) for r in robots if len(v := values(r, phase))]
        means[label] = np.asarray(m, float)
    fig, ax = plt.subplots(figsize=(8, 4))
    bins = _bins([m for m in means.values() if len(m)])
    for k, (label, m) in enumerate(means.items()):
        if not len(m):
            continue
        unit = ylabel.rsplit("(", 1)[-1].rstrip(")") if "(" in ylabel else ""
        ax.hist(m, bins=bins, alpha=0.55, color=f"C{k}", label=f"{label}: {_spread(m, unit)}")
        ax.axvline(float(np.median(m)), color=f"C{k}", lw=1.5, ls="--")
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_xlabel(f"per-robot mean {ylabel}")
    ax.set_ylabel("robots")
    ax.set_title(f"{title}: {len(results['robots'])} robots (dashed: the fleet's median)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
