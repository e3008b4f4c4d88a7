r"""Calibration accuracy (figure 4) and odometry improvement (figure 5) over a simulated fleet.

Every robot of a fleet drawn from the default tolerances runs a **full default campaign**
(:class:`~odocal.coordinator.campaign.plan.CampaignConfig` defaults: baseline 10 linear + 5 CW + 5
CCW UMBmark runs of 2 laps, 10 circuit runs 5 + 5, then the joint estimate applied and the baseline
tests again) in the simulator, without the bus: :meth:`odocal.simswarm.fleet.Fleet.run_procedure`
drives one run on every robot at once through its serial port (telemetry off), and each robot's
frames are assembled into a bus ``RunResult`` by the agent's own
:class:`~odocal.agent.assembly.RunAssembly`. The UMBmark end poses are the simulated operator's
measurements (ruler and angle-gauge noise). From there it is the coordinator's code path:
:class:`~odocal.coordinator.estimation.inputs.StoredRun` records →
:func:`~odocal.coordinator.estimation.inputs.robot_runs` (baseline + calibration) →
:func:`analysis.estimate_all` (``seed``, ``umbmark`` with the mean radius from the linear tests,
``joint``; track-scale uncertainty as configured) → the joint estimate quantised and written with
``ParamsSet`` → post-calibration runs →
:func:`analysis.phase_summary` for the before/after statistics.

Figure 4 (per estimator and parameter): RMS error against the truth, in µm, beside the
Cramér–Rao bound (:func:`odocal.coordinator.estimation.bounds.crlb`, evaluated per robot at its
truth and averaged as an RMS) of the data the estimator uses (seed: circuit; umbmark: UMBmark +
linear; joint: everything) and of the whole campaign; ``rms_over_crlb`` = RMS error / bound (1 is
the best any unbiased estimator can do under the stated noise model), and the coverage of the
reported 95 % intervals. Truth is compared in the firmware's counts-per-rev units
(R · C_firmware / C_true; the firmware's 358.3 against the true 358.331), which is what the
robot's odometry needs; L is unaffected.

Figure 5 (fleet): mean |linear error| and UMBmark E_max,syst before (datasheet parameters) and
after (the applied joint estimate), their ratios (Borenstein & Feng report 10–22× for E_max,syst;
the seed reports an 8.2 mm improvement of the mean linear error over 0.5 m).

Two worlds: ``print_scale_sd`` 0 (the tracks are printed exactly: what the estimators and the
bound are about) and the default scenario's 0.001 (every estimate inherits the prints' scale
error, shared by the whole fleet; with one print per track only one draw per fleet, so it is a
bias, not noise). Full size: 200 robots each; ``--quick``: 10 robots, print scale 0 only, the
shortened campaign (2 linear, 2 + 2 UMBmark, 1 + 1 circuit, post-calibration tests; the bound
for that design).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field

import numpy as np

from benchmarks import Figure, benchmark
from odocal.agent.assembly import DIRECTION_CODE, PROCEDURE_CODE, RunAssembly
from odocal.coordinator.campaign.plan import CampaignConfig, phase_runs
from odocal.coordinator.estimation.bounds import crlb
from odocal.coordinator.estimation.estimate import estimate_all
from odocal.coordinator.estimation.inputs import StoredRun, robot_runs
from odocal.coordinator.estimation.records import PARAM_NAMES, CampaignDesign
from odocal.coordinator.results.document import phase_summary
from odocal.schemas import bus as B
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.schemas.params import Provenance, RobotParams
from odocal.simswarm.fleet import Fleet

ESTIMATORS = ("seed", "umbmark", "joint")
#: The data each estimator uses (for its own bound), as in ``bounds.TABLE_ESTIMATORS``.
BOUND_PARTS = {
    "seed": ("circuit",),
    "umbmark": ("umbmark", "linear"),
    "joint": ("circuit", "linear", "umbmark"),
}
SHORT = {"wheel_radius_left_mm": "R_l", "wheel_radius_right_mm": "R_r", "half_wheelbase_mm": "L"}
CAMPAIGN = "bench"
PHASES_NO_POST = ("baseline", "calibration")


@dataclass
class FleetCampaign:
    """What one simulated campaign produced, per robot id."""

    fleet: Fleet
    config: CampaignConfig
    runs: dict[str, list[StoredRun]] = field(default_factory=dict)
    estimates: dict[str, dict[str, object]] = field(default_factory=dict)
    applied: dict[str, RobotParams] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


def _scenario(n: int, seed: int, print_scale_sd: float) -> S.Scenario:
    return S.parse_scenario(
        f"seed = {seed}\ngenerate = {n}\n[noise]\nprint_scale_sd = {print_scale_sd}\n"
    )


def _drive_phase(
    fc: FleetCampaign,
    phase: str,
    params: dict[str, RobotParams],
    base: int,
    telemetry_ms: int = 0,
) -> int:
    """Every robot does the phase's runs in the coordinator's order, all robots at once."""
    fleet, cfg = fc.fleet, fc.config
    specs = {rid: phase_runs(cfg, CAMPAIGN, rid, phase) for rid in fleet.ids}
    stride = 10 ** len(str(fleet.n))
    for k in range(len(specs[fleet.ids[0]])):
        first = specs[fleet.ids[0]][k]
        dirs = [int(DIRECTION_CODE[specs[rid][k].direction]) for rid in fleet.ids]
        run_id = base + k * stride
        n_meas = len(fleet.measurements)
        out = fleet.run_procedure(
            procedure=int(PROCEDURE_CODE[first.procedure]),
            direction=dirs,
            run_id=run_id,
            laps=first.laps,
            speed_mm_s=cfg.speed_mm_s,
            size_mm=first.size_mm,
            telemetry_period_ms=telemetry_ms,
        )
        meas = {(m.robot_id, m.run_id): m for m in fleet.measurements[n_meas:]}
        for i, rid in enumerate(fleet.ids):
            spec = specs[rid][k]
            cmd = B.RunCmd(
                run_id=spec.run_id,
                procedure=spec.procedure,
                direction=spec.direction,
                laps=spec.laps,
                speed_mm_s=cfg.speed_mm_s,
                size_mm=spec.size_mm,
                telemetry_period_ms=telemetry_ms,
            )
            asm = RunAssembly(rid, "bench", cmd, run_id + i, params[rid], 0.0)
            for msg in out[i]:
                if isinstance(msg, sp.Event):
                    asm.on_event(msg, 1.0)
                elif isinstance(msg, sp.Segment):
                    asm.on_segment(msg, 1.0)
                elif isinstance(msg, sp.Result):
                    asm.on_result(msg, 1.0)
            m = meas.get((rid, run_id + i))
            md = (
                {"x_mm": m.x_mm, "y_mm": m.y_mm, "theta_deg": m.theta_deg, "source": "simulator"}
                if m
                else None
            )  # as run-fleet stores the simulated operator's
            fc.runs[rid].append(StoredRun(phase, asm.finish(1.0), md))
    return base + len(specs[fleet.ids[0]]) * stride


def write_params(fleet: Fleet, params: dict[str, RobotParams]) -> None:
    """``ParamsSet`` to every robot; check the ``Params`` read back from EEPROM."""
    for rid, p in params.items():
        fleet.read(rid)
        fleet.send(rid, sp.ParamsSet(seq=0, **sp.params_to_wire(p)))
    fleet.step(2)
    for rid, p in params.items():
        back = [m for m in sp.FrameDecoder().feed(fleet.read(rid)) if isinstance(m, sp.Params)]
        if not back or sp.params_from_wire(back[-1]).dimensions() != p.dimensions():
            raise RuntimeError(f"{rid}: parameters not stored: {back}")


#: ``--quick``: a shortened campaign (``run-fleet --linear-runs 2 --umbmark-runs 2
#: --circuit-runs 1``: UMBmark's correction needs 2 runs per direction), post tests included.
QUICK_CONFIG = CampaignConfig(
    linear_runs=2, umbmark_runs_per_direction=2, circuit_runs_per_direction=1
)
#: ``run-fleet --linear-runs 2 --umbmark-runs 1 --circuit-runs 1 --no-post`` (bench_campaign).
SHORT_CONFIG = CampaignConfig(
    linear_runs=2,
    umbmark_runs_per_direction=1,
    circuit_runs_per_direction=1,
    post_calibration=False,
)


def design_of(cfg: CampaignConfig) -> CampaignDesign:
    """The estimators' :class:`CampaignDesign` of a campaign configuration (for the bound)."""
    return CampaignDesign(
        circuit_ccw=cfg.circuit_runs_per_direction,
        circuit_cw=cfg.circuit_runs_per_direction,
        linear_runs=cfg.linear_runs,
        strip_mm=cfg.strip_length_mm,
        umbmark_ccw=cfg.umbmark_runs_per_direction,
        umbmark_cw=cfg.umbmark_runs_per_direction,
        umbmark_laps=cfg.umbmark_laps,
        umbmark_side_mm=cfg.square_side_mm,
    )


def simulate(
    n: int,
    seed: int,
    print_scale_sd: float,
    post: bool = True,
    cfg: CampaignConfig | None = None,
) -> FleetCampaign:
    """A campaign (default: the full default one) on ``n`` simulated robots, the coordinator's
    analysis on it."""
    cfg = cfg or CampaignConfig()
    fc = FleetCampaign(Fleet(_scenario(n, seed, print_scale_sd)), cfg)
    fleet = fc.fleet
    fc.runs = {rid: [] for rid in fleet.ids}
    nominal = fleet.scenario.nominal_params()
    params = dict.fromkeys(fleet.ids, nominal)
    t0 = time.perf_counter()
    base = _drive_phase(fc, "baseline", params, 1)
    base = _drive_phase(fc, "calibration", params, base)
    t1 = time.perf_counter()
    for rid in fleet.ids:
        camp = robot_runs(fc.runs[rid], ["baseline", "calibration"], 150.0, cfg.track_scale)
        ests = estimate_all(camp, scale_sd=cfg.track_scale_sd)
        fc.estimates[rid] = ests
        joint = ests["joint"]
        new = nominal.with_dimensions(
            *joint.values,
            version=1,
            provenance=Provenance(source="calibration", estimator="joint", campaign=CAMPAIGN),
        )
        fc.applied[rid] = sp.quantize_params(new)
    t2 = time.perf_counter()
    fc.seconds = {"simulate_baseline_calibration": t1 - t0, "estimate": t2 - t1}
    if post:
        write_params(fleet, fc.applied)
        _drive_phase(fc, "post", fc.applied, base)
        fc.seconds["simulate_post"] = time.perf_counter() - t2
    return fc


def drive_runs_only(
    n: int, *, short: bool = False, telemetry_ms: int = 100, seed: int = 7
) -> float:
    """The runs of a ``run-fleet --sim n`` campaign (``short``: ``--linear-runs 2
    --umbmark-runs 1 --circuit-runs 1 --no-post``) simulated directly, no estimation (the post
    phase on the nominal parameters). Returns the robot-seconds of run time simulated."""
    cfg = CampaignConfig()
    if short:
        cfg = SHORT_CONFIG
    fc = FleetCampaign(Fleet(_scenario(n, seed, 0.001)), cfg)
    fc.runs = {rid: [] for rid in fc.fleet.ids}
    params = dict.fromkeys(fc.fleet.ids, fc.fleet.scenario.nominal_params())
    base = 1
    for phase in ("baseline", "calibration", "post") if cfg.post_calibration else PHASES_NO_POST:
        base = _drive_phase(fc, phase, params, base, telemetry_ms)
    ms = sum(r.result.t_end_ms - r.result.t_start_ms for runs in fc.runs.values() for r in runs)
    return ms / 1000


def truth_in_firmware_units(fleet: Fleet) -> np.ndarray:
    """(n, 3) true (R_l, R_r, L), radii scaled to the firmware's counts per rev."""
    c_fw = fleet.scenario.nominal_params().counts_per_rev
    out = np.array([t.dimensions() for t in fleet.truths], dtype=float)
    scale = np.array([c_fw / t.counts_per_rev for t in fleet.truths])
    out[:, :2] *= scale[:, None]
    return out


def _statistical_se(e) -> list[float]:
    """An estimate's standard errors without the track-scale term (``analysis`` keeps them)."""
    return [e.info.get(f"se_statistical_{p}", e.se[j]) for j, p in enumerate(PARAM_NAMES)]


def accuracy(fc: FleetCampaign) -> dict[str, dict[str, object]]:
    """Per estimator: RMS error, bias, bound (own data, all data), coverage, per parameter (µm)."""
    fleet = fc.fleet
    truth = truth_in_firmware_units(fleet)
    nominal = fleet.scenario.nominal_params()
    design = design_of(fc.config)
    bound_var = {name: [] for name in (*ESTIMATORS, "all")}
    for t in truth:
        for name in ESTIMATORS:
            bound_var[name].append(
                np.square(crlb(design, t, nominal=nominal, parts=BOUND_PARTS[name]).se)
            )
        bound_var["all"].append(bound_var["joint"][-1])
    b_all = np.sqrt(np.mean(bound_var["all"], axis=0))
    out = {}
    for name in ESTIMATORS:
        est = [fc.estimates[rid].get(name) for rid in fleet.ids]
        ok = [i for i, e in enumerate(est) if e is not None]
        if len(ok) < 2:
            continue
        v = np.array([est[i].values for i in ok])
        err = v - truth[ok]
        cover = np.array([est[i].covers(tuple(truth[i])) for i in ok], dtype=float)
        se_stat = np.array([_statistical_se(est[i]) for i in ok])
        cover_stat = np.abs(err) <= 1.959964 * se_stat
        rms = np.sqrt(np.mean(err**2, axis=0))
        b_own = np.sqrt(np.mean(bound_var[name], axis=0))
        out[name] = {
            "n": len(ok),
            "rms_um": (1000 * rms).tolist(),
            "bias_um": (1000 * err.mean(axis=0)).tolist(),
            "sd_um": (1000 * err.std(axis=0, ddof=1)).tolist(),
            "mean_se_um": (1000 * np.mean([est[i].se for i in ok], axis=0)).tolist(),
            "crlb_um": (1000 * b_own).tolist(),
            "crlb_all_data_um": (1000 * b_all).tolist(),
            "rms_over_crlb": (rms / b_own).tolist(),
            "rms_over_crlb_all_data": (rms / b_all).tolist(),
            "coverage": cover.mean(axis=0).tolist(),
            "coverage_statistical": cover_stat.mean(axis=0).tolist(),
        }
    return out


def improvement(fc: FleetCampaign) -> dict[str, float]:
    """Fleet before/after: mean |linear error| and E_max,syst (mm), ratios, per-robot medians."""
    lin_b, lin_a, e_b, e_a = [], [], [], []
    for rid in fc.fleet.ids:
        before, _ = phase_summary(fc.runs[rid], "baseline")
        after, _ = phase_summary(fc.runs[rid], "post")
        lin_b.append(np.mean(np.abs(before["linear_error_mm"])))
        lin_a.append(np.mean(np.abs(after["linear_error_mm"])))
        e_b.append(before["umbmark"]["e_max_syst_mm"])
        e_a.append(after["umbmark"]["e_max_syst_mm"])
    lin_b, lin_a, e_b, e_a = map(np.asarray, (lin_b, lin_a, e_b, e_a))
    return {
        "linear_abs_error_before_mm": float(lin_b.mean()),
        "linear_abs_error_after_mm": float(lin_a.mean()),
        "linear_improvement_mm": float(lin_b.mean() - lin_a.mean()),
        "linear_ratio": float(lin_b.mean() / lin_a.mean()),
        "linear_ratio_median_per_robot": float(np.median(lin_b / lin_a)),
        "e_max_syst_before_mm": float(e_b.mean()),
        "e_max_syst_after_mm": float(e_a.mean()),
        "e_max_syst_ratio": float(e_b.mean() / e_a.mean()),
        "e_max_syst_ratio_median_per_robot": float(np.median(e_b / e_a)),
    }


def measure(n: int, seed: int, print_scale_sd: float, short: bool = False) -> dict[str, object]:
    """One world: simulate, then figure 4's and figure 5's numbers."""
    t0 = time.perf_counter()
    fc = simulate(n, seed, print_scale_sd, cfg=QUICK_CONFIG if short else None)
    t1 = time.perf_counter()
    acc = accuracy(fc)
    return {
        "robots": n,
        "campaign": "quick" if short else "default",
        "seed": seed,
        "print_scale_sd": print_scale_sd,
        "print_scales": [float(t.scale) for t in fc.fleet.tracks],
        "accuracy": acc,
        "improvement": improvement(fc),
        "seconds": {
            **fc.seconds,
            "total": time.perf_counter() - t0,
            "bounds": time.perf_counter() - t1,
        },
    }


def figures(res: dict[str, object]) -> list[Figure]:
    world = {k: res[k] for k in ("robots", "campaign", "print_scale_sd")}
    world["print_scales"] = [round(x, 6) for x in res["print_scales"]]  # circuit, strip, square
    figs = []
    for name, a in res["accuracy"].items():  # type: ignore[union-attr]
        for j, p in enumerate(PARAM_NAMES):
            prm = {**world, "estimator": name, "parameter": SHORT[p]}
            figs += [
                Figure("rms_error", "µm", [a["rms_um"][j]], prm, False),
                Figure(
                    "crlb",
                    "µm",
                    [a["crlb_um"][j]],
                    {**prm, "data": "+".join(BOUND_PARTS[name])},
                    False,
                ),
                Figure("rms_over_crlb", "ratio", [a["rms_over_crlb"][j]], prm, False),
                Figure(
                    "rms_over_crlb_all_data", "ratio", [a["rms_over_crlb_all_data"][j]], prm, False
                ),
                Figure("ci95_coverage", "fraction", [a["coverage"][j]], prm),
                Figure(
                    "ci95_coverage_statistical",
                    "fraction",
                    [a["coverage_statistical"][j]],
                    prm,
                    note="±1.96 of the statistical se only (without the track-scale term)",
                ),
            ]
    imp = res["improvement"]
    units = {"ratio": "×", "mm": "mm"}
    for key, v in imp.items():  # type: ignore[union-attr]
        unit = "ratio" if "ratio" in key else "mm"
        better = "ratio" in key or key.endswith("improvement_mm")
        figs.append(Figure(key, units[unit], [v], world, better))
    return figs


@benchmark("accuracy", "Estimator RMS error vs the Cramér–Rao bound; odometry before/after")
def run(quick: bool) -> list[Figure]:
    worlds = [(10, 0.0)] if quick else [(200, 0.0), (200, 0.001)]
    figs = []
    for n, sd in worlds:
        figs += figures(measure(n, 2026, sd, short=quick))
    return figs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, default=200)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--print-scale-sd", type=float, default=0.0)
    p.add_argument("--short", action="store_true", help="the shortened campaign")
    a = p.parse_args(argv)
    print(json.dumps(measure(a.robots, a.seed, a.print_scale_sd, a.short), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
