r"""What an adaptive robot drives next, when it stops, and whether its improvement is shown.

Pure (no bus, no store): :class:`RobotPolicy` is fed the records of the runs the robot drove
and answers with the next run. The coordinator's walk
(:mod:`~odocal.coordinator.campaign.adaptive`) drives it over the bus; the benchmark feeds it
simulated or synthetic runs.

1. **Opening** (:meth:`RobotPolicy.opening`): one circuit CCW and one CW, one linear test, one
   UMBmark CW and one CCW (one lap of the smallest square): every data type once, CW with CCW,
   so the three dimensions are identified, every data type's noise is seen on every robot
   (the fleet pool's check, :mod:`~odocal.coordinator.estimation.fleet_noise`), and each
   family of the before/after test has a baseline.
2. **Design** (:meth:`RobotPolicy.next_runs`): the joint estimate at the fleet's noise
   factors, then the candidates ranked by the truncated, target-scaled A-optimal criterion's
   reduction per second of driving (:mod:`~odocal.coordinator.estimation.design`), until the
   model standard errors reach the targets or the budget is spent. The stopping rule uses the
   model covariance (data-independent but for the estimate it is evaluated at), never this
   robot's χ²-scaled one: stopping on a noisy standard error selects the runs whose χ² came out
   small and leaves intervals too short (measured in the benchmark). Near-ties between
   candidates go to the direction driven less (:func:`~odocal.coordinator.estimation.design.untie`),
   so the design does not read p̂'s noise.
3. **Apply** (the walk), then **post**: the sequential test
   (:mod:`~odocal.coordinator.estimation.sequential`) against the runs before the change, each
   post run the kind with the largest expected log-likelihood ratio per second (capped at what
   each family still needs), until the improvement is shown, shown absent, or the post budget
   is spent. A robot whose calibration runs would leave the test unable to decide within
   that budget first drives a block of baseline runs for it (:mod:`.adaptive_topup`).

Every run before the parameters change is baseline evidence (and estimation data); every run
after is post evidence only.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec
import numpy as np

from odocal.coordinator.campaign import adaptive_topup as AT
from odocal.coordinator.campaign.adaptive_settings import (
    AdaptiveSettings,
    DoneRun,
    attended_noise,
    merge,
)
from odocal.coordinator.estimation import design as D
from odocal.coordinator.estimation import fleet_noise as FN
from odocal.coordinator.estimation import sequential as SQ
from odocal.coordinator.estimation import synthetic
from odocal.coordinator.estimation.estimate import with_scale_uncertainty
from odocal.coordinator.estimation.joint import joint_estimate
from odocal.coordinator.estimation.records import (
    PARAM_NAMES,
    DimensionEstimate,
    NoiseModel,
    RobotRuns,
)
from odocal.coordinator.estimation.seed import seed_estimate
from odocal.schemas.params import RobotParams

#: A robot whose own χ² of a data type has a p-value below this under the fleet's factor is
#: not the fleet's: it is re-weighted by its own data (``scale="groups"``).
MISFIT_P = 1e-3


def _rounded(xs, digits: int = 6) -> list[float]:
    return [round(float(x), digits) for x in xs]


@dataclass
class RobotPolicy:
    """One robot's adaptive campaign (module docstring).

    ``fleet`` returns the fleet's pooled noise at the moment it is called (later robots start
    from what earlier ones measured); ``stated`` is the model it refines. The post phase
    keeps the model it started with (:attr:`post_model`): the test's references and its post
    runs are whitened alike.
    """

    settings: AdaptiveSettings
    nominal: RobotParams
    stated: NoiseModel | None = None
    fleet: Callable[[], FN.FleetNoise] = FN.FleetNoise
    runs: list[DoneRun] = field(default_factory=list)
    trace: list[dict] = field(default_factory=list)
    estimate: DimensionEstimate | None = None
    stop_reason: str = ""
    post_stop: str = ""
    applied: RobotParams | None = None
    test: SQ.ImprovementTest | None = None
    own_noise: bool = False
    #: the noise model and block scales of :attr:`estimate` (the fleet's, or this robot's own
    #: re-weighting when its data do not fit the fleet's)
    model: tuple[NoiseModel, dict[str, float]] | None = None
    post_model: tuple[NoiseModel, dict[str, float]] | None = None
    #: the test's baseline block, decided when calibration stopped (:mod:`.adaptive_topup`)
    top_up: AT.TopUp | None = None

    def __post_init__(self) -> None:
        if self.stated is None:
            self.stated = attended_noise(self.settings)

    # --- calibration ---------------------------------------------------------------------
    def opening(self) -> list[D.RunKind]:
        s = self.settings
        side = min(s.sides_mm)
        kinds = [
            D.RunKind(procedure="circuit", direction=d, size_mm=s.circuit_mm) for d in ("ccw", "cw")
        ]
        if s.strip_mm is not None:
            kinds.append(D.RunKind(procedure="linear", size_mm=s.strip_mm))
        kinds += [
            D.RunKind(procedure="umbmark", direction=d, laps=1, size_mm=side) for d in ("cw", "ccw")
        ]
        return kinds

    def opening_left(self) -> list[D.RunKind]:
        done = [r.kind.key for r in self.runs if not r.post]
        left = []
        for k in self.opening():
            if k.key in done:
                done.remove(k.key)
            else:
                left.append(k)
        return left

    def driving_s(self, post: bool | None = None) -> float:
        return sum(r.seconds for r in self.runs if post is None or r.post == post)

    def raw_campaign(self) -> RobotRuns:
        """The runs before the parameters changed, as recorded."""
        return merge([r for r in self.runs if not r.post])

    def campaign(self) -> RobotRuns:
        """The estimator's input: :meth:`raw_campaign` with the strip's length at the fleet's
        strip-over-circuit print ratio (:meth:`~FN.FleetNoise.strip_scale`)."""
        camp = self.raw_campaign()
        k = self.fleet().strip_scale()
        if k == 1.0 or not camp.linears:
            return camp
        lin = tuple(msgspec.structs.replace(x, strip_mm=x.strip_mm * k) for x in camp.linears)
        return msgspec.structs.replace(camp, linears=lin)

    def current_model(self) -> tuple[NoiseModel, dict[str, float]]:
        """(noise model, block scales) now: the estimate's, else the fleet's."""
        if self.model is not None:
            return self.model
        fleet = self.fleet()
        return fleet.model(self.stated), fleet.block_scale()

    def fit(self) -> DimensionEstimate | None:
        """The joint estimate of the runs so far at the fleet's noise (model covariance);
        sets :attr:`model`."""
        camp = self.campaign()
        if not (camp.circuits or camp.linears):
            return None
        fleet = self.fleet()
        noise, scale = fleet.model(self.stated), fleet.block_scale()
        est = joint_estimate(camp, noise=noise, scale="model", block_scale=scale)
        misfit = FN.robot_misfit(FN.block_fits("", est.info), fleet)
        self.own_noise = bool(misfit) and min(misfit.values()) < MISFIT_P
        if self.own_noise:
            est = joint_estimate(camp, noise=noise, scale="groups", block_scale=scale)
            f = est.info.get("cov_scale", 1.0)
            names = [k[len("scale_") :] for k in est.info if k.startswith("scale_")]
            scale = {g: est.info[f"scale_{g}"] * f for g in names}
        self.model = (noise, scale)
        return est

    def study_se(self, p) -> np.ndarray:
        """The standard errors the study mode (the seed's fixed protocol, ``settings.study``)
        would give this robot under the noise model in force now (its bound: the joint
        estimator reaches it)."""
        noise, scale = self.current_model()
        camp = synthetic.campaign(
            np.random.default_rng(0),
            p,
            design=self.settings.study,
            noise=noise,
            nominal=self.nominal,
            expected=True,
        )
        return np.sqrt(np.diag(np.linalg.inv(D.information(camp, p, noise, scale))))

    def targets(self, p) -> np.ndarray:
        """(t_Rl, t_Rr, t_L): the given targets, the study mode's precision where none."""
        t = self.settings.given
        if np.isnan(t).any():
            t = np.where(np.isnan(t), self.study_se(np.asarray(p, dtype=float)), t)
        return t

    def _targets_summary(self) -> dict:
        s = self.settings
        est = self.estimate
        used = self.targets(est.values) if est is not None else s.given
        return {
            "given": {
                "radius": s.target_se_radius_mm,
                "half_wheelbase": s.target_se_half_wheelbase_mm,
            },
            "used_mm": dict(zip(PARAM_NAMES, _rounded(used, 7), strict=True)),
            "study_mode": bool(np.isnan(s.given).any()),
        }

    def candidates(self, p: np.ndarray) -> list[tuple[D.RunKind, np.ndarray, float]]:
        s, (noise, fac) = self.settings, self.current_model()
        kinds = D.candidate_kinds(
            circuit_mm=s.circuit_mm, strip_mm=s.strip_mm, sides_mm=s.sides_mm, laps=s.laps
        )
        out = []
        for k in kinds:
            rec = D.run_record(k, p, self.nominal, arc_radius_mm=s.arc_radius_mm, noise=noise)
            secs = s.durations.seconds(k, s.arc_radius_mm)
            out.append((k, D.information(rec, p, noise, fac), secs))
        return out

    def next_runs(self) -> list[D.Choice]:
        """The next run's candidates, best first ([] when the robot stops; why in
        :attr:`stop_reason`): the opening as it is, the design's, then the test's block."""
        out = self._design_runs()
        return out if out or self.estimate is None else AT.next_runs(self)

    def top_up_driven(self, seconds: bool = False) -> float:
        """How many of the test's block runs were driven (``seconds``: how long)."""
        return sum(r.seconds if seconds else 1 for r in self.runs if r.test)

    def _design_runs(self) -> list[D.Choice]:
        left = self.opening_left()
        if left:
            secs = self.settings.durations.seconds(left[0], self.settings.arc_radius_mm)
            return [
                D.Choice(
                    kind=left[0],
                    gain=math.nan,
                    seconds=secs,
                    rate=math.nan,
                    se_after=(math.nan,) * 3,
                    criterion_after=math.nan,
                )
            ]
        est = self.estimate
        if est is None:
            self.stop_reason = "no estimate from the opening"
            return []
        s = self.settings
        targets = self.targets(est.values)
        p = np.asarray(est.values)
        info = D.information(self.campaign(), p, *self.current_model())
        if self._met(est, info):
            self.stop_reason = "targets met"
            return []
        spent = self.driving_s(post=False)
        every = D.rank(info, self.candidates(p), targets)
        ranked = [c for c in every if spent + c.seconds <= s.budget_s and c.gain > 0]
        driven = Counter(r.kind.key for r in self.runs if not r.post)
        ranked = D.untie(ranked, driven)
        if not ranked:
            phi = D.criterion(D.covariance(info), targets)
            why = "budget spent" if any(c.gain > 0 for c in every) else "no run would help"
            self.stop_reason = f"{why} ({spent:.0f} of {s.budget_s:.0f} s, criterion {phi:.3g})"
        return ranked

    def _met(self, est, info: np.ndarray | None = None) -> bool:
        """The stop rule's "targets met": the estimate's standard errors, or those the runs
        driven give at the estimate under the fleet's noise model (Cramér–Rao), reach the
        targets."""
        targets = self.targets(est.values)
        if D.met(est.cov, targets):
            return True
        if info is None:
            info = D.information(self.campaign(), np.asarray(est.values), *self.current_model())
        return D.met(D.covariance(info), targets)

    def add(
        self,
        kind: D.RunKind,
        record: RobotRuns,
        in_force: RobotParams,
        seconds: float,
        run_id: str = "",
        why: D.Choice | None = None,
    ) -> dict:
        """A run before the parameters change (estimation data and baseline evidence)."""
        t, pre = self.top_up, sum(1 for r in self.runs if not r.post)
        block = t is not None and t.kind is not None and t.kind.key == kind.key and pre >= t.after
        self.runs.append(DoneRun(kind, record, in_force, float(seconds), run_id, test=block))
        self.estimate = self.fit()
        entry = self._entry(kind, seconds, run_id, "calibration")
        if block:
            entry["why"] = "test baseline"
        elif why is not None and math.isfinite(why.gain):
            entry |= {
                "why": "design",
                "expected_gain": why.gain,
                "gain_per_s": why.rate,
                "predicted_se_mm": _rounded(why.se_after, 7),
            }
        else:
            entry["why"] = "opening"
        if self.estimate is not None:
            entry |= {
                "se_mm": _rounded(self.estimate.se, 7),
                "values_mm": _rounded(self.estimate.values),
            }
        self.trace.append(entry)
        return entry

    def _entry(self, kind: D.RunKind, seconds: float, run_id: str, phase: str) -> dict:
        return {
            "run_id": run_id,
            "phase": phase,
            "kind": kind.key,
            "procedure": kind.procedure,
            "direction": kind.direction,
            "laps": kind.laps,
            "size_mm": kind.size_mm,
            "seconds": float(seconds),
            "driving_s": self.driving_s(),
        }

    def estimates(self) -> dict[str, DimensionEstimate]:
        """What is stored and applied: ``joint`` (the applied one, with the print's scale
        term) and ``seed`` (circuits) for comparison."""
        out: dict[str, DimensionEstimate] = {}
        camp = self.campaign()
        if self.estimate is not None:
            info = {**self.estimate.info, "fleet_noise_own": float(self.own_noise)}
            info |= {f"block_scale_{g}": v for g, v in self.current_model()[1].items()}
            est = msgspec.structs.replace(self.estimate, info=info)
            out["joint"] = with_scale_uncertainty(est, self.settings.track_scale_sd)
        if len(camp.circuits) >= 2:
            seed = seed_estimate(camp.circuits).estimate
            out["seed"] = with_scale_uncertainty(seed, self.settings.track_scale_sd)
        return out

    # --- before/after --------------------------------------------------------------------
    def start_post(self, applied: RobotParams) -> SQ.ImprovementTest:
        """The parameters changed: the sequential test's references from every run before."""
        assert self.estimate is not None, "start_post before any estimate"
        self.applied = applied
        p = np.asarray(self.estimate.values)
        self.post_model = noise, fac = self.current_model()
        baseline = AT.baseline(self, p, noise, fac)
        s = self.settings
        self.test = SQ.ImprovementTest(
            baseline, alpha=s.alpha, beta=s.beta, inflation=self.inflation()
        )
        return self.test

    def inflation(self) -> dict[str, float]:
        """Per kind this robot drove, max(1, χ²/ν) of its data type in the robot's own fit at
        the model it used: how much noisier its runs look than that model says."""
        info = self.estimate.info if self.estimate is not None else {}
        out = {}
        for r in self.runs:
            g = r.kind.data_type
            chi2, dof = info.get(f"chi2_{g}"), info.get(f"dof_{g}")
            out[r.kind.key] = max(1.0, chi2 / dof) if chi2 is not None and dof else 1.0
        return out

    def alternative(self, kind: D.RunKind) -> dict[str, float]:
        r"""λ₁ per family of a post run of ``kind``: :math:`\operatorname{tr}(J_F C J_F^T)`, the
        systematic error the estimate's own covariance C leaves (expected record)."""
        assert self.estimate is not None and self.applied is not None
        return AT.alternative(self, kind, self.applied, self.post_model or self.current_model())

    def next_posts(self) -> list[D.Choice]:
        """The next post run's candidates, best first: the kinds with a baseline, valued by the
        expected log-likelihood ratio they add (capped per family) per second."""
        test = self.test
        assert test is not None, "next_posts before start_post"
        if test.decision != "undecided":
            self.post_stop = f"test: {test.decision}"
            return []
        spent, s = self.driving_s(post=True) + self.top_up_driven(seconds=True), self.settings
        kinds = {r.kind.key: r.kind for r in self.runs if not r.post}
        out = []
        for kind in kinds.values():
            lam1 = self.alternative(kind)
            comps = SQ.components(kind)
            value = sum(test.value(kind.key, f, len(comps[f]), lam1[f]) for f in comps)
            secs = s.durations.seconds(kind, s.arc_radius_mm)
            if value > 0 and spent + secs <= s.post_budget_s:
                out.append(
                    D.Choice(
                        kind=kind,
                        gain=value,
                        seconds=secs,
                        rate=value / secs,
                        se_after=(math.nan,) * 3,
                        criterion_after=math.nan,
                    )
                )
        out.sort(key=lambda c: (-c.rate, c.seconds))
        if not out:
            self.post_stop = f"post budget spent ({spent:.0f} s) or no kind can show it"
        return out

    def add_post(
        self,
        kind: D.RunKind,
        record: RobotRuns,
        in_force: RobotParams,
        seconds: float,
        run_id: str = "",
        why: D.Choice | None = None,
    ) -> dict:
        """A run after the change: post evidence only."""
        test = self.test
        assert test is not None and self.estimate is not None
        lam1 = self.alternative(kind)  # fixed before the run's data are looked at
        self.runs.append(DoneRun(kind, record, in_force, float(seconds), run_id, post=True))
        p = np.asarray(self.estimate.values)
        noise, fac = self.post_model or self.current_model()
        y, _ = SQ.whitened_error(record, in_force.dimensions(), p, noise, fac)
        steps = {}
        for fam, idx in SQ.components(kind).items():
            st = test.update(kind.key, fam, y[idx], lam1[fam])
            if st is not None:
                steps[fam] = {
                    "z": st.z,
                    "lam1": st.lam1,
                    "lam_low": st.lam_low,
                    "log_lr": st.log_lr,
                    "log_e": st.log_e,
                    "decision": st.decision,
                }
        entry = self._entry(kind, seconds, run_id, "post")
        entry |= {"why": "sequential test", "decision": test.decision, "families": steps}
        if why is not None:
            entry |= {"expected_log_e": why.gain, "log_e_per_s": why.rate}
        self.trace.append(entry)
        return entry

    # --- the record --------------------------------------------------------------------------
    def contribution(self, robot: str) -> FN.Contribution:
        """What this robot's latest fit teaches the fleet's pool: every robot teaches it, also
        one whose data did not fit the pool as it was (that is how the pool learns that the
        stated model is wrong). The strip offset is the recorded runs' (not corrected by the
        pool's ratio, which it measures)."""
        est = self.estimate
        if est is None:
            return FN.Contribution(robot=robot)
        noise, _ = self.current_model()
        return FN.Contribution(
            robot=robot,
            fits=[f for f in FN.block_fits(robot, est.info) if f.data_type in FN.FACTOR_TYPES],
            umbmark=FN.umbmark_residuals(robot, self.campaign(), est.values, est.cov, noise),
            strip=FN.strip_offset(robot, self.raw_campaign(), est.values, noise),
        )

    def _model_summary(self) -> dict:
        noise, scale = self.current_model()
        ratio = self.fleet().strip_ratio
        return {
            "block_scale": scale,
            "strip_over_circuit": {
                "value": ratio.value,
                "se": ratio.se,
                "robots": ratio.robots,
                "applied": self.fleet().strip_scale(),
            },  # fmt: skip
            "umbmark": {
                "process_scale": noise.slip_var_per_mm / self.stated.slip_var_per_mm,
                "position_sd_mm": noise.ruler_sd_mm,
                "heading_sd_deg": math.degrees(noise.angle_gauge_sd_rad),
            },
        }

    def summary(self) -> dict:
        """results.json's ``adaptive`` section of the robot (README)."""
        s = self.settings
        est = self.estimate
        return {
            "criterion": "A-optimal on the target-scaled parameters, truncated at the targets,"
            " per second of driving (estimation/design.py)",
            "targets_se_mm": self._targets_summary(),
            "budget_s": {"calibration": s.budget_s, "post": s.post_budget_s},
            "stop": self.stop_reason,
            "post_stop": self.post_stop,
            "driving_s": {
                "calibration": self.driving_s(False),
                "post": self.driving_s(True),
                "total": self.driving_s(),
            },
            "se_mm": dict(zip(PARAM_NAMES, _rounded(est.se, 7), strict=True)) if est else None,
            # met when calibration stopped for it (the fleet's noise model moves on after), or
            # by the final estimate
            "targets_met": self.stop_reason == "targets met" or bool(est and self._met(est)),
            "fleet_noise": self._model_summary(),
            "own_noise": self.own_noise,
            "runs": self.trace,
            "improvement": self.test.summary() if self.test is not None else None,
            "top_up": msgspec.to_builtins(self.top_up) if self.top_up is not None else None,
        }
