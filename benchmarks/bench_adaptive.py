r"""The adaptive campaign against the seed's fixed protocol (issue 21, item 4).

**Simulator** (``sim_*``): one fleet of ``N`` robots drawn from the default tolerances
(``generate = N``; print scales exact, ``print_scale_sd = 0``, so the figures are about the
design and the estimators, not about one draw of the prints), driven through the serial
protocol without the bus. The fixed protocol is ``bench_accuracy``'s full default campaign
(the seed's: 10 linear + 5 + 5 UMBmark of 2 laps before and after, 5 + 5 circuits; the joint
estimate applied). The adaptive one is :func:`benchmarks.adaptive_lab.run_adaptive` with the
default :class:`AdaptiveSettings` (study-mode targets, α = 0.01), ``WAVE`` robots at a time
with the fleet's noise pooled as the coordinator pools it, and a placebo post phase per robot
(the datasheet parameters "applied" again: the sequential test must not claim an improvement).
Truth in the firmware's counts-per-rev units (``bench_accuracy.truth_in_firmware_units``).

* ``driving_s_{fixed,adaptive}`` per robot (robot clock, every run), their mean ratio
  (target ≤ 0.40), the adaptive robots' mean per wave (later waves start from the pool);
* ``rms_um_<p>_{fixed,adaptive}`` and ``rms_ratio_<p>`` (adaptive / fixed, with a bootstrap
  95 % interval over robots in the note; target: ≤ 1), ``bias_um_<p>_*``;
* ``coverage_<p>_{fixed,adaptive}`` of the statistical 95 % intervals (target 0.93–0.97);
* ``improvement_shown_adaptive`` / ``robots_off`` (robots whose datasheet parameters were off:
  a true systematic error of ≥ 3 run sd in a linear test or a seed UMBmark), the placebo's
  false claims, and the fixed protocol's (its Holm-adjusted fixed-n tests at 5 %);
* ``e_max_syst_true_mm_{before,after_fixed,after_adaptive}``: Borenstein's E_max,syst of the
  seed's square (2 laps of 500 mm) from the truth and the parameters in force, noise-free.

**Synthetic** (``syn_*``, item 2): ``N_SYN`` robots under the stated model exactly
(:mod:`odocal.coordinator.estimation.synthetic`) with absolute targets (3.3 µm, 22.7 µm), the
adaptive policy stopping on the model's standard errors (the default) against one stopping on
its own χ²-scaled ones (``chi2``), coverage and bias of each, the seed's fixed design on the
same robots (``fixed``), and the sequential test's placebo claims over many robots.

**Design only** (``design_*``): driving time to the study-mode targets at a typical robot from
its opening, choosing by the truncated target-scaled criterion against D-optimality.
``--quick``: 6 simulated robots in waves of 3, 12 synthetic.
"""

from __future__ import annotations

import copy
import math
import os
import time

import numpy as np

from benchmarks import Figure, benchmark
from benchmarks.adaptive_lab import SimLab, placebo_params, run_adaptive
from benchmarks.bench_accuracy import simulate, truth_in_firmware_units
from odocal.coordinator.campaign.adaptive_policy import RobotPolicy
from odocal.coordinator.campaign.adaptive_settings import AdaptiveSettings, attended_noise
from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import sequential as SQ
from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.inputs import StoredRun
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.line_target import predict_umbmark_error
from odocal.coordinator.estimation.records import PARAM_NAMES, NoiseModel, default_nominal
from odocal.coordinator.results.document import phase_summary, robot_tests
from odocal.schemas import scenario as S

#: 200 simulated robots: coverage's binomial sd is then 0.015, so the 0.93–0.97 band is ± 1.3
#: sd (at 50 robots, ± 0.65 sd: a calibrated estimator falls outside it half the time)
SEED, N, WAVE, N_SYN = 21, 200, 10, 100
SHORT = ("R_l", "R_r", "L")


def e_max_syst(truth: np.ndarray, params) -> float:
    """E_max,syst (mm) of the seed's square (2 laps, 500 mm) for a robot of dimensions
    ``truth`` driving on ``params``: the larger of the two directions' end errors."""
    return max(
        math.hypot(*predict_umbmark_error(tuple(truth), params, d, 2, 500.0)[:2])
        for d in ("cw", "ccw")
    )


def off(truth: np.ndarray, nominal, noise: NoiseModel) -> bool:
    """Whether the datasheet parameters were off: a true systematic error of at least 3 run
    sd (λ ≥ 9) in a linear test or in either direction of the seed's UMBmark."""
    kinds = [D.RunKind(procedure="linear")] + [
        D.RunKind(procedure="umbmark", direction=d, laps=2) for d in ("cw", "ccw")
    ]
    for k in kinds:
        y, _ = SQ.whitened_error(
            D.run_record(k, truth, nominal), nominal.dimensions(), truth, noise
        )
        if float(y @ y) >= 9.0:
            return True
    return False


def _bootstrap_ratio(a: np.ndarray, b: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """95 % percentile interval of RMS(a)/RMS(b) over robots resampled (paired)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(2000, len(a)))
    r = np.sqrt((a[idx] ** 2).mean(axis=1) / (b[idx] ** 2).mean(axis=1))
    return float(np.quantile(r, 0.025)), float(np.quantile(r, 0.975))


def _fixed_shown(runs) -> bool:
    """The fixed protocol's claim: its Holm-adjusted linear and a UMBmark test both < 5 %."""
    runs = [  # bench_accuracy's measurements do not say whose they are: the simulator's
        StoredRun(r.phase, r.result, {**r.measurement, "source": "simulator"})
        if r.measurement
        else r
        for r in runs
    ]
    base, b = phase_summary(runs, "baseline")
    post, a = phase_summary(runs, "post")
    t = robot_tests(b, a, base, post)

    def p(key: str) -> float:
        return t.get(key, {}).get("p_adjusted", 1.0)

    return p("linear_abs_error") < 0.05 and min(p("orientation_error"), p("return_error")) < 0.05


def _accuracy_figures(
    tag: str, err: dict, cover: dict, params: dict, zsq: dict | None = None
) -> list[Figure]:
    """RMS, bias, coverage (with its binomial sd) and, where given, the z-scores' mean square
    (``zsq``: (robots, 3) squared z per protocol; 1 when the intervals are right, and far more
    sensitive than coverage: its sd is √(2/n), coverage's 0.22/√n in the same units)."""
    zsq = zsq or {}
    out = []
    for j, name in enumerate(SHORT):
        for proto in ("fixed", "adaptive"):
            e = err[proto][:, j]
            out.append(
                Figure(
                    f"{tag}_rms_um_{name}_{proto}",
                    "um",
                    [1000 * float(np.sqrt(np.mean(e**2)))],
                    params,
                    False,
                )
            )
            out.append(
                Figure(
                    f"{tag}_bias_um_{name}_{proto}", "um", [1000 * float(e.mean())], params, False
                )
            )
            c, n = float(cover[proto][:, j].mean()), len(cover[proto])
            sd = math.sqrt(0.95 * 0.05 / n)
            out.append(
                Figure(
                    f"{tag}_coverage_{name}_{proto}",
                    "fraction",
                    [c],
                    params,
                    note=f"{n} robots: binomial sd {sd:.3f} at 0.95",
                )
            )
            if proto in zsq:
                m = float(np.mean(zsq[proto][:, j]))
                out.append(
                    Figure(
                        f"{tag}_z2_{name}_{proto}",
                        "x",
                        [m],
                        params,
                        note=f"mean squared z-score; 1 ± {1.96 * math.sqrt(2 / n):.2f} (95 %)",
                    )
                )
        a, b = err["adaptive"][:, j], err["fixed"][:, j]
        lo, hi = _bootstrap_ratio(a, b)
        ratio = float(np.sqrt(np.mean(a**2) / np.mean(b**2)))
        out.append(
            Figure(
                f"{tag}_rms_ratio_{name}",
                "x",
                [ratio],
                params,
                False,
                note=f"adaptive/fixed, bootstrap 95 % [{lo:.2f}, {hi:.2f}]",
            )
        )
    return out


def sim_figures(n: int, wave: int) -> list[Figure]:
    """The simulator's figures (module docstring)."""
    t0 = time.perf_counter()
    fixed = simulate(n, SEED, 0.0)
    t1 = time.perf_counter()
    lab = SimLab(n, SEED, 0.0)
    settings = AdaptiveSettings()
    robots, pool = run_adaptive(lab, settings, wave)
    t2 = time.perf_counter()
    ids, nominal = list(lab.fleet.ids), lab.nominal
    truth = truth_in_firmware_units(lab.fleet)
    params = {"robots": n, "wave": wave, "seed": SEED, "print_scale_sd": 0.0}
    err = {"fixed": [], "adaptive": []}
    cover = {"fixed": [], "adaptive": []}
    zsq: dict[str, list] = {"fixed": [], "adaptive": []}
    t_fix, t_ad, t_post, shown, placebo, fixed_shown, is_off = [], [], [], [], [], [], []
    e_before, e_fix, e_ad, used = [], [], [], []
    noise = attended_noise(settings)
    for i, rid in enumerate(ids):
        rb, joint = robots[rid], fixed.estimates[rid]["joint"]
        se_fix = np.array([joint.info[f"se_statistical_{p}"] for p in PARAM_NAMES])
        err["fixed"].append(np.array(fixed.applied[rid].dimensions()) - truth[i])
        cover["fixed"].append(np.abs(np.array(joint.values) - truth[i]) <= 1.959964 * se_fix)
        zsq["fixed"].append(((np.array(joint.values) - truth[i]) / se_fix) ** 2)
        est = rb.policy.estimate
        err["adaptive"].append(np.array(rb.applied.dimensions()) - truth[i])
        cover["adaptive"].append(np.array(est.covers(tuple(truth[i]))))
        zsq["adaptive"].append(((np.array(est.values) - truth[i]) / np.array(est.se)) ** 2)
        t_fix.append(sum(s.result.t_end_ms - s.result.t_start_ms for s in fixed.runs[rid]) / 1e3)
        t_ad.append(rb.policy.driving_s())
        t_post.append(rb.policy.driving_s(post=True))
        shown.append(rb.policy.test.decision == "improved")
        placebo.append(rb.placebo.test.decision)
        fixed_shown.append(_fixed_shown(fixed.runs[rid]))
        is_off.append(off(truth[i], nominal, noise))
        e_before.append(e_max_syst(truth[i], nominal))
        e_fix.append(e_max_syst(truth[i], fixed.applied[rid]))
        e_ad.append(e_max_syst(truth[i], rb.applied))
        used.append(rb.policy.targets(est.values))
    err = {k: np.array(v) for k, v in err.items()}
    cover = {k: np.array(v, dtype=float) for k, v in cover.items()}
    out = _accuracy_figures("sim", err, cover, params, {k: np.array(v) for k, v in zsq.items()})
    t_fix, t_ad = np.array(t_fix), np.array(t_ad)

    def add(name: str, unit: str, values, lower: bool = True, note: str = "") -> None:
        out.append(
            Figure(
                f"sim_{name}",
                unit,
                [float(v) for v in values],
                params,
                higher_is_better=not lower,
                note=note,
            )
        )

    add("driving_s_fixed", "s", t_fix)
    add("driving_s_adaptive", "s", t_ad)
    add("driving_s_adaptive_post", "s", t_post)
    add("driving_ratio", "x", [t_ad.mean() / t_fix.mean()], note="mean adaptive / mean fixed")
    for w in range(0, n, wave):
        add(f"driving_s_adaptive_wave{w // wave + 1}", "s", [t_ad[w : w + wave].mean()])
    off_shown = sum(s for s, o in zip(shown, is_off, strict=True) if o)
    decisions = {r.policy.test.decision for r in robots.values()}
    add("robots_off", "robots", [sum(is_off)])
    add(
        "improvement_shown_adaptive",
        "robots",
        [off_shown],
        lower=False,
        note=f"of {sum(is_off)} off; decisions: {sorted(decisions)}",
    )
    add(
        "improvement_shown_fixed",
        "robots",
        [sum(fixed_shown)],
        lower=False,
        note="seed's paired t-tests, Holm within robot, 5 %",
    )
    add(
        "placebo_claims",
        "robots",
        [placebo.count("improved")],
        note=f"of {n}; not_improved {placebo.count('not_improved')}, "
        f"undecided {placebo.count('undecided')}",
    )
    add("e_max_syst_true_mm_before", "mm", e_before)
    add("e_max_syst_true_mm_after_fixed", "mm", e_fix)
    add("e_max_syst_true_mm_after_adaptive", "mm", e_ad)
    used = 1000 * np.array(used)
    for j, name in enumerate(SHORT):
        add(f"target_se_um_{name}", "um", used[:, j], note="the study-mode targets used")
    fleet = pool.noise()
    add("fleet_umbmark_position_sd_mm", "mm", [fleet.umbmark.position_sd_mm])
    add("fleet_umbmark_heading_sd_deg", "deg", [math.degrees(fleet.umbmark.heading_sd_rad)])
    add("fleet_umbmark_process_scale", "x", [fleet.umbmark.process_scale])
    for g, f in fleet.factors.items():
        add(f"fleet_factor_{g}", "x", [f.value])
    add("wall_s_fixed", "s", [t1 - t0])
    add("wall_s_adaptive", "s", [t2 - t1])
    return out


class ChiSquaredStop(RobotPolicy):
    """Stops on this robot's own χ²-scaled standard errors (``scale="chi2"``: σ estimated
    from its residuals): the rule item 2 warns of, for comparison only."""

    def fit(self):
        camp = self.campaign()
        if not (camp.circuits or camp.linears):
            return None
        noise = self.fleet().model(self.stated)
        est = joint_estimate(camp, noise=noise, scale="chi2")
        f = est.info.get("cov_scale", 1.0)
        self.model = (noise, {g: f for g in ("circuit", "linear", "umbmark")})
        return est


def _drive(policy: RobotPolicy, truth, nominal, rng, noise) -> RobotPolicy:
    while choices := policy.next_runs():
        k = choices[0].kind
        rec = D.run_record(k, truth, nominal, rng=rng, noise=noise)
        policy.add(k, rec, nominal, policy.settings.durations.seconds(k), why=choices[0])
    return policy


def synthetic_figures(n: int) -> list[Figure]:
    """Item 2 under the stated model exactly (module docstring)."""
    sc = S.parse_scenario(f"seed = {SEED}\ngenerate = {n}\n")
    nominal = sc.nominal_params()
    truths = []
    for t in sc.robots():  # the firmware's counts-per-rev units, as the simulator's truth
        d = np.array(t.dimensions(), dtype=float)
        d[:2] *= nominal.counts_per_rev / t.counts_per_rev
        truths.append(d)
    # absolute targets (the study mode's bound at a typical robot): a study-mode target is
    # computed under the robot's own noise scale, which makes any common scale cancel
    exact = AdaptiveSettings(
        placement_sd_mm=0.0,
        placement_heading_sd_deg=0.0,
        target_se_radius_mm=0.0033,
        target_se_half_wheelbase_mm=0.0227,
    )
    nz = NoiseModel()
    rows = {"model": [], "chi2": [], "fixed": []}
    placebo, times = [], []
    for i, t in enumerate(truths):
        for name, cls in (("model", RobotPolicy), ("chi2", ChiSquaredStop)):
            pol = _drive(cls(exact, nominal), t, nominal, np.random.default_rng(1000 + i), nz)
            e = pol.estimate
            rows[name].append((np.array(e.values) - t, e.covers(tuple(t)), np.array(e.se)))
            if name == "model":
                times.append(pol.driving_s())
                twin = copy.deepcopy(pol)
                twin.start_post(placebo_params(nominal))
                rng = np.random.default_rng(5000 + i)
                while ch := twin.next_posts():
                    k = ch[0].kind
                    twin.add_post(
                        k, D.run_record(k, t, nominal, rng=rng, noise=nz), nominal, 1.0, why=ch[0]
                    )
                placebo.append(twin.test.decision)
        camp = synthetic.campaign(np.random.default_rng(1000 + i), t, nominal=nominal, noise=nz)
        est = joint_estimate(camp, noise=nz)
        rows["fixed"].append((np.array(est.values) - t, est.covers(tuple(t)), np.array(est.se)))
    params = {"robots": n, "seed": SEED, "model": "stated (synthetic)"}
    out = []
    for name, r in rows.items():
        err = np.array([e for e, _, _ in r])
        cov = np.array([c for _, c, _ in r], dtype=float)
        z2 = (err / np.array([se for _, _, se in r])) ** 2
        for j, p in enumerate(SHORT):
            out.append(
                Figure(f"syn_coverage_{p}_{name}", "fraction", [float(cov[:, j].mean())], params,
                       note=f"{n} robots: binomial sd {math.sqrt(0.0475 / n):.3f} at 0.95")
            )  # fmt: skip
            out.append(
                Figure(f"syn_z2_{p}_{name}", "x", [float(z2[:, j].mean())], params,
                       note=f"mean squared z-score; 1 ± {1.96 * math.sqrt(2 / n):.2f} (95 %)")
            )  # fmt: skip
            out.append(
                Figure(
                    f"syn_bias_um_{p}_{name}", "um", [1000 * float(err[:, j].mean())], params, False
                )
            )
            out.append(
                Figure(
                    f"syn_rms_um_{p}_{name}",
                    "um",
                    [1000 * float(np.sqrt(np.mean(err[:, j] ** 2)))],
                    params,
                    False,
                )
            )
    out.append(Figure("syn_driving_s_adaptive", "s", times, params, False))
    out.append(
        Figure(
            "syn_placebo_claims",
            "robots",
            [placebo.count("improved")],
            params,
            False,
            note=f"of {n} (α = 0.01); not_improved {placebo.count('not_improved')}",
        )
    )
    return out


def design_figures() -> list[Figure]:
    """Driving time to the study targets at a typical robot, by criterion (stated model)."""
    s = AdaptiveSettings()
    truth = np.array([16.22, 16.28, 42.87])
    pol = RobotPolicy(s, default_nominal())
    noise, scale = pol.current_model()
    nominal = pol.nominal
    targets = pol.study_se(truth)
    opening = [
        D.information(D.run_record(k, truth, nominal, noise=noise), truth, noise, scale)
        for k in pol.opening()
    ]
    cands = pol.candidates(truth)
    out = []
    for name in ("truncated_a", "d_optimal"):
        info = sum(opening)
        secs = sum(s.durations.seconds(k) for k in pol.opening())
        while not D.met(D.covariance(info), targets) and secs < 5000:
            if name == "truncated_a":
                kind = D.rank(info, cands, targets)[0].kind
            else:
                kind = D.d_optimal_rank(info, cands)[0][0]
            ik, ks = next((i, t) for k, i, t in cands if k.key == kind.key)
            info, secs = info + ik, secs + ks
        out.append(
            Figure(
                f"design_time_to_target_s_{name}",
                "s",
                [secs],
                {"targets_um": (1000 * targets).round(2).tolist()},
                False,
            )
        )
    return out


@benchmark("adaptive", "Adaptive campaign (design + sequential test) against the fixed protocol")
def run(quick: bool, robots: int = N, synthetic_robots: int = N_SYN) -> list[Figure]:
    n, wave, n_syn = (6, 3, 12) if quick else (robots, WAVE, synthetic_robots)
    return [*design_figures(), *sim_figures(n, wave), *synthetic_figures(n_syn)]


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.bench_adaptive [--robots N] [--synthetic N] [--out FILE]``: the
    benchmark at another size (the document ``python -m benchmarks --only adaptive`` writes)."""
    import argparse
    import datetime
    import json
    from pathlib import Path

    import benchmarks

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, default=N, help=f"simulated robots (default {N})")
    p.add_argument("--synthetic", type=int, default=N_SYN, help=f"synthetic ones ({N_SYN})")
    p.add_argument("--out", default="benchmarks/results/adaptive.json")
    a = p.parse_args(argv)
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    doc: dict = {"schema": benchmarks.SCHEMA, "created": now, "quick": False,
                 "machine": benchmarks.machine()}  # fmt: skip
    t0 = time.perf_counter()
    figures = run(False, a.robots, a.synthetic)
    doc["benchmarks"] = {"adaptive": {
        "description": "Adaptive campaign (design + sequential test) against the fixed protocol",
        "seconds": round(time.perf_counter() - t0, 3),
        "figures": [f.summary() for f in figures]}}  # fmt: skip
    doc["machine"]["load_average_after"] = list(os.getloadavg())
    Path(a.out).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    for f in figures:
        s = f.summary()
        print(f"{f.name}: median {s['median']:.4g} {f.unit} {f.note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
