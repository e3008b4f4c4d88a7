"""Key expressions: built in one place, parsed back, chunks validated."""

from __future__ import annotations

import pytest
import zenoh

from odocal.schemas import keys as K


def test_every_robot_topic_round_trips() -> None:
    k = K.Keys("lab-1")
    for topic in K.ROBOT_TOPICS:
        key = k.robot("r07", topic)
        assert key == f"odocal/lab-1/robot/r07/{topic}"
        assert K.parse(key) == K.ParsedKey("lab-1", "robot", robot="r07", topic=topic)
        assert K.robot_of(key) == "r07"
        # canonical, wildcard-free, accepted by zenoh as is
        assert str(zenoh.KeyExpr(key)) == key


def test_named_helpers_match_generic_builder() -> None:
    k = K.Keys()
    assert k.fleet == "default"
    assert k.alive("A") == k.robot("A", "alive") == "odocal/default/robot/A/alive"
    assert k.cmd("A").endswith("/cmd") and k.info("A").endswith("/info")
    assert k.result("A").endswith("/result") and k.event("A").endswith("/event")
    assert k.telemetry("A").endswith("/telemetry") and k.measure("A").endswith("/measure")
    assert k.truth("A").endswith("/truth")


def test_params_and_progress_keys() -> None:
    k = K.Keys("f")
    assert k.params("A") == "odocal/f/params/A"
    assert K.parse(k.params("A")) == K.ParsedKey("f", "params", robot="A")
    assert k.progress("c-2024.01") == "odocal/f/campaign/c-2024.01/progress"
    assert K.parse(k.progress("c1")) == K.ParsedKey(
        "f", "campaign", topic="progress", campaign="c1"
    )
    with pytest.raises(K.KeyExprError):
        K.robot_of(k.progress("c1"))


def test_wildcards_match_concrete_keys() -> None:
    k = K.Keys("f")
    assert zenoh.KeyExpr(k.all_robots("alive")).intersects(k.alive("r1"))
    assert not zenoh.KeyExpr(k.all_robots("alive")).intersects(k.cmd("r1"))
    assert zenoh.KeyExpr(k.all_params()).intersects(k.params("r1"))
    assert zenoh.KeyExpr(k.all_progress()).intersects(k.progress("c"))
    assert zenoh.KeyExpr(k.everything()).includes(k.result("r1"))
    assert zenoh.KeyExpr(K.all_fleets_alive()).intersects(k.alive("r1"))
    assert not zenoh.KeyExpr(K.Keys("g").everything()).intersects(k.result("r1"))


@pytest.mark.parametrize(
    "bad", ["", "a/b", "*", "**", "a*", "$x", "a#", "a?b", ".", "..", "é", "a b", "x" * 65]
)
def test_bad_chunks_are_refused(bad: str) -> None:
    with pytest.raises(K.KeyExprError):
        K.check_chunk(bad)
    with pytest.raises(K.KeyExprError):
        K.Keys().alive(bad)
    with pytest.raises(K.KeyExprError):
        K.Keys(bad)


def test_unknown_topic_refused() -> None:
    with pytest.raises(K.KeyExprError, match="unknown robot topic"):
        K.Keys().robot("A", "status")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "key",
    [
        "other/f/robot/A/cmd",
        "odocal/f/robot/A",
        "odocal/f/robot/A/cmd/x",
        "odocal/f/robot/A/status",
        "odocal/f/robot/*/cmd",
        "odocal/f/params/A/x",
        "odocal/f/campaign/c/other",
        "odocal/f/thing/A",
    ],
)
def test_parse_rejects_foreign_keys(key: str) -> None:
    with pytest.raises(K.KeyExprError):
        K.parse(key)
