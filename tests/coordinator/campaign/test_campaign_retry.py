"""The retry policy: what a try's outcome costs (coordinator/campaign/retry.py)."""

import pytest

from odocal.coordinator.campaign.retry import (
    COMPLETED,
    FREE_REFUSALS,
    RetryBudget,
    failed,
    lost,
    refused,
)


def test_a_started_run_that_fails_costs_an_attempt() -> None:
    budget = RetryBudget(3)
    assert budget.charge(failed("aborted: line_lost")) is True
    assert budget.charge(failed("no result within 120 s")) is True
    assert not budget.exhausted
    assert budget.charge(failed("no end-pose measurement")) is True
    assert budget.exhausted
    assert budget.last.reason == "no end-pose measurement"


@pytest.mark.parametrize("code", ["no_agent", "disconnected", "busy", "timeout"])
def test_refusals_before_the_start_are_free_up_to_the_limit(code: str) -> None:
    budget = RetryBudget(2)
    for _ in range(FREE_REFUSALS):
        assert budget.charge(refused(code, "x")) is False
    assert budget.attempts == 0
    assert budget.charge(refused(code, "x")) is True  # past the limit they cost attempts too
    assert budget.charge(refused(code, "x")) is True
    assert budget.exhausted


def test_a_run_whose_agent_left_the_bus_is_free_up_to_the_same_limit() -> None:
    """The link failed, not the robot: free like a refusal, and sharing its limit."""
    budget = RetryBudget(1)
    outcome = lost("r03 left the bus")
    assert outcome.free and not outcome.never_started and not outcome.robot_away
    for _ in range(FREE_REFUSALS - 1):
        assert budget.charge(outcome) is False
    assert budget.charge(refused("timeout", "x")) is False  # the last free one
    assert budget.attempts == 0 and not budget.exhausted
    assert budget.charge(outcome) is True
    assert budget.exhausted and budget.last.reason == "r03 left the bus"
    assert not failed("aborted: line_lost").free


def test_a_refusal_that_says_the_request_is_wrong_costs_an_attempt() -> None:
    budget = RetryBudget(1)
    outcome = refused("bad_argument", "laps out of range")
    assert not outcome.never_started and not outcome.robot_away
    assert budget.charge(outcome) is True
    assert budget.exhausted
    assert outcome.reason == "run refused (bad_argument): laps out of range"


def test_only_the_away_codes_make_the_runner_wait_for_the_robot() -> None:
    assert refused("no_agent", "").robot_away and refused("disconnected", "").robot_away
    assert not refused("busy", "").robot_away and not failed("x").robot_away


def test_a_completed_run_is_not_charged_and_a_budget_needs_an_attempt() -> None:
    with pytest.raises(ValueError, match="completed"):
        RetryBudget(1).charge(COMPLETED)
    with pytest.raises(ValueError, match="max_attempts"):
        RetryBudget(0)
