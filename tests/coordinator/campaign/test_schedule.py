"""The lab's plan: the schedule's rules on small cases, and its robot time against real
simulated campaigns (``run-fleet --sim``, attended and hands-off, results.json's
``robot_time_s``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from odocal.coordinator.campaign.drive_time import run_times
from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.schedule import NO_PEOPLE, Eta, LabTimes, schedule

SHORT = dict(linear_runs=2, umbmark_runs_per_direction=1, circuit_runs_per_direction=1)
#: The plan's robot time against results.json's, relative (nominal robots: the model's 1.5 %
#: per procedure, which averages out over a campaign).
CAMPAIGN_TOLERANCE = 0.02
NOMINAL = "seed = 21\n" + "".join(
    f'[[robot]]\nid = "N{k}"\nwheel_radius_left_mm = 16.0\nwheel_radius_right_mm = 16.0\n'
    "half_wheelbase_mm = 42.7\ncounts_per_rev = 358.331\n"
    for k in range(2)
)


def test_one_robot_unlimited_tracks_is_its_runs_end_to_end() -> None:
    cfg = CampaignConfig(**SHORT)
    lab = LabTimes(place_s=10.0, measure_s=30.0, run_overhead_s=1.0, apply_s=5.0)
    plan = schedule(cfg, ["a"], lab)
    runs = run_times(cfg)
    (rp,) = plan.robots
    assert rp.drive_s == pytest.approx(sum(d for _, d in runs))
    assert rp.placements == len(runs) and rp.measurements == 4  # 2 + 2 UMBmarks
    assert plan.person_s == pytest.approx(len(runs) * 10.0 + 4 * 30.0)
    assert plan.duration_s == pytest.approx(rp.drive_s + plan.person_s + len(runs) * 1.0 + 5.0)
    assert rp.phase_span("baseline")[1] <= rp.phase_span("calibration")[0]
    assert rp.phase_span("calibration")[1] + 5.0 == pytest.approx(rp.phase_span("post")[0])


def test_one_square_for_four_robots_is_the_bottleneck_and_sets_the_duration() -> None:
    cfg = CampaignConfig(**SHORT, tracks={"square": 1, "strip": 1, "circuit": 1})
    plan = schedule(cfg, [f"r{i}" for i in range(4)], NO_PEOPLE)
    square = next(t for t in plan.tracks if t.name == "square")
    assert plan.bottleneck is square and square.uses == 4 * 4
    # the square never stands idle once the first robot reaches it, nor is it ever shared
    on_square = sorted((r.start_s, r.end_s) for r in plan.runs() if r.track == "square #1")
    assert all(a[1] <= b[0] + 1e-9 for a, b in zip(on_square, on_square[1:], strict=False))
    assert square.utilisation > 0.9
    assert plan.duration_s >= square.busy_s


def test_the_person_is_the_bottleneck_when_tracks_are_plenty() -> None:
    cfg = CampaignConfig(**SHORT)
    lab = LabTimes(place_s=60.0, measure_s=120.0)
    one = schedule(cfg, [f"r{i}" for i in range(6)], lab)
    two = schedule(cfg, [f"r{i}" for i in range(6)], LabTimes(people=2, place_s=60.0,
                                                              measure_s=120.0))  # fmt: skip
    assert one.bottleneck is one.people and one.people.utilisation > 0.9
    assert two.duration_s < 0.6 * one.duration_s
    assert two.person_s == pytest.approx(one.person_s)


def test_hands_off_asks_one_placement_per_robot_and_queues_for_stations() -> None:
    cfg = CampaignConfig(**SHORT, hands_off=True, tracks={"station": 2})
    plan = schedule(cfg, ["a", "b", "c"], LabTimes(place_s=20.0))
    assert [r.placements for r in plan.robots] == [1, 1, 1]
    assert plan.person_s == pytest.approx(60.0)
    first_two = max(r.end_s for r in plan.robots[:2])
    assert plan.robots[2].runs[0].start_s >= min(r.end_s for r in plan.robots[:2]) - 1e-9
    assert plan.duration_s > first_two and plan.bottleneck.name == "station"


def test_the_eta_follows_the_plan_and_scales_with_reality() -> None:
    plan = schedule(CampaignConfig(**SHORT, tracks={"square": 1}), ["a", "b"], LabTimes())
    runs = sorted(plan.runs(), key=lambda r: r.end_s)
    half = runs[: len(runs) // 2]
    on_time = half[-1].end_s
    done = [r.spec.run_id for r in half]

    def eta_after(ids, failed=()) -> Eta:
        eta = Eta(plan)
        for run_id in ids:
            eta.done(run_id)
        for robot in failed:
            eta.failed(robot)
        return eta

    assert Eta(plan).remaining_s(0.0) == pytest.approx(plan.duration_s)
    assert eta_after(done).remaining_s(on_time) == pytest.approx(plan.duration_s - on_time)
    # reality twice as slow as the plan: twice the time left
    slow = eta_after(done).remaining_s(2 * on_time)
    assert slow == pytest.approx(2 * (plan.duration_s - on_time))
    # robot b failed: only a's remaining work is left
    left_b = eta_after(done, failed=["b"]).remaining_s(on_time)
    assert 0 < left_b < plan.duration_s - on_time
    # a resumed campaign: the runs done before do not count as progress made now
    resumed = Eta(plan, done=done)
    assert resumed.remaining_s(10.0) == pytest.approx(plan.duration_s - on_time - 10.0)
    nxt = runs[len(half)]
    resumed.done(nxt.spec.run_id)
    assert resumed.remaining_s(nxt.end_s - on_time) == pytest.approx(plan.duration_s - nxt.end_s)


def _campaign(tmp_path: Path, *extra: str) -> dict:
    scenario = tmp_path / "nominal.toml"
    scenario.write_text(NOMINAL)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim", str(scenario),
           "--linear-runs", "2", "--umbmark-runs", "1", "--circuit-runs", "1", "--rerun", "off",
           "--telemetry-ms", "0", "--quiet", "--out-dir", str(out), *extra]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "results.json").read_text())


@pytest.mark.parametrize("hands_off", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_the_plans_robot_time_is_the_simulated_campaigns(tmp_path: Path, hands_off) -> None:
    results = _campaign(tmp_path, *(["--hands-off"] if hands_off else []))
    cfg = CampaignConfig(**SHORT, hands_off=hands_off)
    plan = schedule(cfg, sorted(results["robots"]), NO_PEOPLE)
    for rp in plan.robots:
        measured = results["robots"][rp.robot]["robot_time_s"]
        assert results["robots"][rp.robot]["status"] == "calibrated"
        assert rp.drive_s == pytest.approx(measured, rel=CAMPAIGN_TOLERANCE), rp.robot
