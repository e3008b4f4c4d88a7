"""The hands-off chain as run specifications: blocks, order, transitions, station, ids."""

from __future__ import annotations

from collections import Counter

import pytest

from odocal.coordinator.campaign.plan import (
    CampaignConfig,
    campaign_runs,
    hands_off_plan,
    parse_tracks,
    phase_runs,
)


def _kinds(specs):
    return [(s.procedure, s.direction) for s in specs]


def test_default_chain_is_the_agreed_one():
    cfg = CampaignConfig(hands_off=True)
    plan = hands_off_plan(cfg, "c-1", "A")
    cal = plan.calibration
    # 10 circuits ccw, cw, ... with a turn_around after each but the last, towards the inside
    assert [s.procedure for s in cal] == ["circuit", "turn_around"] * 9 + ["circuit"]
    for k in range(1, len(cal), 2):
        assert cal[k].direction == cal[k - 1].direction
        assert cal[k + 1].direction != cal[k - 1].direction
    want = {("circuit", "ccw"): 5, ("circuit", "cw"): 5, ("turn_around", "ccw"): 5}
    assert Counter(_kinds(cal)) == {**want, ("turn_around", "cw"): 4}
    # a move before each umbmark_target, CW first
    for block, phase in ((plan.baseline, "baseline"), (plan.post_umbmark, "post")):
        assert [s.procedure for s in block] == ["move", "umbmark_target"] * 10
        assert [s.direction for s in block[1::2]] == ["cw", "ccw"] * 5
        assert {s.phase for s in block} == {phase}
        assert all(s.laps == 2 and s.size_mm == 500 for s in block[1::2])
    # post: a move to the approach line, then 10 circuits (one linear sample each)
    post = plan.post_circuits
    assert post[0].procedure == "move" and post[0].ordinal == 10
    assert [s.direction for s in post if s.procedure == "circuit"] == ["ccw", "cw"] * 5
    runs = plan.runs()
    assert len(runs) == 79 and len({s.run_id for s in runs}) == 79
    assert {s.track for s in runs} == {"station"}
    assert runs[1].run_id == "c-1.A.calibration.turn_around.ccw.00"
    assert runs[19].run_id == "c-1.A.baseline.move.ccw.00"
    assert sum(s.transition for s in runs) == 9 + 10 + 10 + 1 + 9
    assert campaign_runs(cfg, "c-1", "A") == runs


def test_counts_follow_the_config():
    cfg = CampaignConfig(hands_off=True, circuit_runs_per_direction=2, umbmark_runs_per_direction=1,
                         linear_runs=2, umbmark_laps=1, post_calibration=True)  # fmt: skip
    plan = hands_off_plan(cfg, "c", "B")
    assert _kinds(plan.calibration) == [("circuit", "ccw"), ("turn_around", "ccw"),
        ("circuit", "cw"), ("turn_around", "cw"), ("circuit", "ccw"), ("turn_around", "ccw"),
        ("circuit", "cw")]  # fmt: skip
    assert [s.procedure for s in plan.baseline] == ["move", "umbmark_target"] * 2
    assert [s.procedure for s in plan.post_circuits] == ["move", "circuit", "turn_around",
                                                         "circuit"]  # fmt: skip
    # turn_around's budget covers the approach (past T0 to S) and then some
    assert plan.calibration[1].size_mm > cfg.station_approach_mm
    no_post = hands_off_plan(CampaignConfig(hands_off=True, post_calibration=False), "c", "B")
    assert no_post.post_umbmark == () and no_post.post_circuits == ()


def test_attended_runs_unchanged():
    cfg = CampaignConfig()
    expected = [
        s for p in ("baseline", "calibration", "post") for s in phase_runs(cfg, "c", "A", p)
    ]
    assert campaign_runs(cfg, "c", "A") == expected and len(expected) == 50
    assert not any(s.transition or s.track == "station" for s in expected)


def test_station_is_a_track_kind():
    assert parse_tracks("station=3") == {"station": 3}
    with pytest.raises(ValueError, match="station=N"):
        parse_tracks("stations=3")
