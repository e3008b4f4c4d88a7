"""``odocal-coordinator plan``: the schedule and the expected real-world duration of a campaign.

It takes ``run-fleet``'s options (or its campaign file) and prints, from
:mod:`~odocal.coordinator.campaign.schedule`: each robot's phases on the given tracks, its
driving time and a person's time for it; each track kind's and the people's busy time and
utilisation; the bottleneck; the expected duration; the person's own time. The robots:
``--robots N`` (a count) or ``--robots ID,ID``, the ``--sim`` scenario's, else those on the bus
(found within ``--discovery-timeout``, or as soon as ``--expect N`` have joined).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.schedule import Schedule, schedule
from odocal.coordinator.commands.run_options import config_from_args, lab_from_args


def add_arguments(p) -> None:
    """``plan``'s own options (besides ``run-fleet``'s)."""
    g = p.add_argument_group("plan output")
    g.add_argument(
        "--json", action="store_true", help="the whole plan as JSON, every run with its times"
    )


def hms(seconds: float) -> str:
    """``h:mm:ss``."""
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def words(seconds: float) -> str:
    """``9 h 50 min``, ``12 min 5 s``."""
    s = round(seconds)
    h, m, sec = s // 3600, s % 3600 // 60, s % 60
    if h:
        return f"{h} h {m:02d} min"
    return f"{m} min {sec:02d} s" if m else f"{sec} s"


def plan_robots(args) -> list[str]:
    """The robots to plan for (module docstring)."""
    if args.robots:
        ids = [r for r in str(args.robots).split(",") if r]
        return _numbered(int(ids[0])) if len(ids) == 1 and ids[0].isdigit() else ids
    if args.sim:
        from odocal.coordinator.sim_process import scenario_truths, sim_scenario

        with tempfile.TemporaryDirectory(prefix="odocal-plan-") as tmp:
            return sorted(scenario_truths(sim_scenario(args.sim, Path(tmp))))
    return _robots_on_the_bus(args)


def _numbered(n: int) -> list[str]:
    """``r01`` … ``rNN``: n robots to plan for."""
    return [f"r{i:0{max(2, len(str(n)))}d}" for i in range(1, n + 1)]


def _robots_on_the_bus(args) -> list[str]:
    from odocal.agent import zsession
    from odocal.coordinator.fleet_bus import FleetBus

    print(
        f"plan: looking for robots of fleet {args.fleet!r} on the bus for "
        f"{args.discovery_timeout:g} s (or give --robots N)",
        file=sys.stderr,
    )
    session = zsession.open_session(zsession.config_from_args(args))
    try:
        fb = FleetBus(session, args.fleet)
        try:
            found = fb.discover(
                timeout=args.discovery_timeout, expect=args.expect, limit=args.max_robots
            )
        finally:
            fb.close()
    finally:
        zsession.close_session(session)
    if not found.adopted:
        raise ValueError(
            f"no robot of fleet {args.fleet!r} on the bus within {args.discovery_timeout:g} s; "
            "plan for a number of robots with --robots N"
        )
    if args.expect and len(found.adopted) < args.expect:
        print(f"plan: warning: expected {args.expect} robots, found {len(found.adopted)}",
              file=sys.stderr)  # fmt: skip
    return sorted(found.adopted)


def _protocol(cfg: CampaignConfig) -> str:
    if cfg.hands_off:
        return (
            f"hands-off: one placement per robot on a station; {2 * cfg.circuit_runs_per_direction}"
            f" circuits, {cfg.umbmark_runs_per_direction} + {cfg.umbmark_runs_per_direction} "
            f"UMBmarks of {cfg.umbmark_laps} laps on the pose target"
            + (f", post the same + {cfg.linear_runs} circuits" if cfg.post_calibration else "")
        )
    return (
        f"attended: {cfg.linear_runs} linear, {cfg.umbmark_runs_per_direction} + "
        f"{cfg.umbmark_runs_per_direction} UMBmarks of {cfg.umbmark_laps} laps, "
        f"{cfg.circuit_runs_per_direction} + {cfg.circuit_runs_per_direction} circuits"
        + (", post the baseline again" if cfg.post_calibration else "")
    )


def _tracks(cfg: CampaignConfig) -> str:
    kinds = ["station"] if cfg.hands_off else ["circuit", "square", "strip"]
    return ", ".join(
        f"{k} × {cfg.tracks[k]}" if k in cfg.tracks else f"{k} × unlimited" for k in kinds
    )


def render(plan: Schedule) -> str:
    """The plan as text (a person's, in the terminal)."""
    cfg, lab = plan.config, plan.lab
    rp0 = plan.robots[0]
    people = f"{lab.people} {'person' if lab.people == 1 else 'people'}"
    measured = "" if cfg.hands_off else f", {lab.measure_s:g} s a measurement"
    out = [
        f"plan: {len(plan.robots)} robots at {cfg.speed_mm_s} mm/s, {_protocol(cfg)}",
        f"tracks: {_tracks(cfg)}; {people}: {lab.place_s:g} s a placement{measured}",
        f"per robot: {len(rp0.runs)} runs, {words(rp0.drive_s)} of driving, "
        f"{rp0.placements} placements, {rp0.measurements} measurements",
        "",
    ]
    phases = ["baseline", "calibration", "post"]
    if cfg.hands_off:  # the chain's order
        phases = ["calibration", "baseline", "post"]
    out.append(f"{'robot':<9}" + "".join(f"{p:<20}" for p in phases)
               + f"{'done':>9} {'driving':>9} {'person':>9}")  # fmt: skip
    for rp in plan.robots:
        spans = [rp.phase_span(p) for p in phases]
        cells = "".join(f"{hms(s[0]) + '–' + hms(s[1]) if s else '-':<20}" for s in spans)
        out.append(f"{rp.robot:<9}{cells}{hms(rp.end_s):>9} {hms(rp.drive_s):>9} "
                   f"{hms(rp.person_s):>9}")  # fmt: skip
    out += ["", f"{'resource':<10}{'units':>10}{'uses':>7}{'busy':>10}  utilisation"]
    neck = plan.bottleneck
    for r in [*plan.tracks, plan.people]:
        units = str(r.units) if r.units is not None else f"∞ ({r.peak} used)"
        mark = "   ← bottleneck" if r is neck else ""
        out.append(f"{r.name:<10}{units:>10}{r.uses:>7}{hms(r.busy_s):>10}  "
                   f"{100 * r.utilisation:5.1f} %{mark}")  # fmt: skip
    out += ["", f"expected duration: {words(plan.duration_s)} ({hms(plan.duration_s)})"]
    if neck is plan.people:
        out.append(f"bottleneck: the {people}, busy {100 * neck.utilisation:.0f} % of the time "
                   "(more people, or hands-off, shorten it most)")  # fmt: skip
    elif neck is not None:
        out.append(f"bottleneck: the {neck.name} track{'s' if (neck.units or 0) > 1 else ''}, "
                   f"busy {100 * neck.utilisation:.0f} % of the time (one more shortens the "
                   "campaign most)")  # fmt: skip
    else:
        out.append("bottleneck: none (every robot has its own track and nobody is asked)")
    out.append(f"the person's own time: {words(plan.person_s)} "
               f"({100 * plan.person_s / max(plan.duration_s, 1e-9) / lab.people:.0f} % of the "
               f"campaign{' each' if lab.people > 1 else ''})")  # fmt: skip
    fleet = sum(r.drive_s for r in plan.robots)
    out.append(f"robot driving: {words(rp0.drive_s)} per robot, {words(fleet)} for the fleet")
    out.append("(every run at its first try; retries and re-placements come on top)")
    return "\n".join(out)


def document(plan: Schedule) -> dict:
    """The plan as JSON (``--json``)."""
    import msgspec

    def use(r) -> dict:
        return {"name": r.name, "units": r.units, "peak": r.peak, "uses": r.uses,
                "busy_s": r.busy_s, "utilisation": r.utilisation}  # fmt: skip

    neck = plan.bottleneck
    return {
        "config": msgspec.to_builtins(plan.config),
        "lab": msgspec.to_builtins(plan.lab),
        "duration_s": plan.duration_s,
        "person_s": plan.person_s,
        "bottleneck": neck.name if neck else None,
        "tracks": [use(t) for t in plan.tracks],
        "people": use(plan.people),
        "robots": [
            {"robot": rp.robot, "drive_s": rp.drive_s, "person_s": rp.person_s,
             "placements": rp.placements, "measurements": rp.measurements, "end_s": rp.end_s,
             "runs": [{"run_id": r.spec.run_id, "track": r.track, "start_s": r.start_s,
                       "end_s": r.end_s, "drive_s": r.drive_s, "person_s": r.person_s}
                      for r in rp.runs]}
            for rp in plan.robots
        ],
    }  # fmt: skip


def run(args) -> int:
    """The ``plan`` command."""
    cfg = config_from_args(args)
    if cfg.adaptive:
        raise ValueError(
            "--adaptive chooses each run as it is driven, so there is no schedule to plan; its "
            f"driving is at most --adaptive-budget + --post-budget ({cfg.adaptive_budget_s:g} + "
            f"{cfg.adaptive_post_budget_s:g} s) per robot"
        )
    robots = plan_robots(args)
    plan = schedule(cfg, robots, lab_from_args(args))
    print(json.dumps(document(plan), indent=1) if args.json else render(plan))
    return 0
