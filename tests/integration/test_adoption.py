"""Adoption needs a real robot: liveliness tokens are candidates, ``info`` decides (issue 18).

A coordinator session listens on loopback TCP; a second, plain Zenoh session connects to it
and plays the crowd: many liveliness tokens with nothing behind them, a liar whose ``info``
names another robot, and a few real robots whose ``info`` answers for themselves.
"""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
from tests_support import free_port

from odocal.agent import zsession as Z
from odocal.coordinator.fleet_bus import FleetBus
from odocal.schemas import bus

INFO = next(m for m in bus.examples() if isinstance(m, bus.RobotInfo))


class Crowd:
    """Fake tokens, a liar and real robots on one session connected to the coordinator's."""

    def __init__(self, endpoint: str, keys, fakes: int, real: list[str]) -> None:
        self.session = Z.open_session(Z.make_config(connect=[endpoint], listen=[]))
        self.entities = []
        for rid in real + ["liar"]:
            claimed = "someone-else" if rid == "liar" else rid
            reply = bus.encode(msgspec.structs.replace(INFO, robot_id=claimed))
            self.entities.append(self.session.declare_queryable(keys.info(rid), self._serve(reply)))
        names = [f"fake{k:05d}" for k in range(fakes)] + real + ["liar"]
        self.entities += [self.session.liveliness().declare_token(keys.alive(n)) for n in names]

    @staticmethod
    def _serve(reply: bytes):
        def on_query(query) -> None:
            with query:
                query.reply(query.key_expr, reply)

        return on_query

    def close(self) -> None:
        for e in self.entities:
            e.undeclare()
        Z.close_session(self.session)


@pytest.fixture
def coordinator():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = Z.open_session(Z.make_config(listen=[endpoint], connect=[]))
    fb = FleetBus(session, "crowd")
    yield endpoint, fb
    fb.close()
    Z.close_session(session)


def _adopt(coordinator, fakes: int, expect: int):
    endpoint, fb = coordinator
    real = [f"robot{k}" for k in range(expect)]
    crowd = Crowd(endpoint, fb.keys, fakes, real)
    try:
        # every token known first: the liar and the fakes are candidates, not late arrivals
        assert len(fb.wait_for_robots(expect=fakes + len(real) + 1, timeout=60)) >= fakes + 3
        threads = threading.active_count()
        t0 = time.monotonic()
        found = fb.discover(timeout=60.0, expect=expect, limit=expect)
        took = time.monotonic() - t0
        extra = threading.active_count() - threads
        return real, found, took, extra
    finally:
        crowd.close()


def test_tokens_without_a_robot_and_a_liar_are_not_adopted(coordinator) -> None:
    real, found, _took, _peak = _adopt(coordinator, fakes=200, expect=2)
    assert sorted(found.adopted) == real
    assert "liar" in found.not_robots or "liar" in found.left_out
    assert not set(found.not_robots) & set(real)


def test_expect_adopts_at_most_n_and_names_the_rest(coordinator) -> None:
    endpoint, fb = coordinator
    crowd = Crowd(endpoint, fb.keys, 0, ["r1", "r2", "r3"])
    try:
        # all three tokens known first, so the third is a candidate beyond the limit
        assert {"r1", "r2", "r3"} <= fb.wait_for_robots(robots=["r1", "r2", "r3"], timeout=30)
        found = fb.discover(timeout=30.0, robots=None, expect=2, limit=2)
        assert len(found.adopted) == 2
        others = set(found.left_out) | set(found.not_robots)
        assert {"r1", "r2", "r3"} - set(found.adopted) <= others
    finally:
        crowd.close()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_three_thousand_fake_tokens_leave_a_five_robot_campaign_of_five(coordinator) -> None:
    real, found, took, extra = _adopt(coordinator, fakes=3000, expect=5)
    assert sorted(found.adopted) == real
    assert extra <= 20, f"{extra} threads left after adopting"
    print(f"3,000 fake tokens: adopted 5 in {took:.1f} s, {extra} extra threads at the end")


@pytest.mark.timeout(60)
def test_a_campaign_that_needs_a_person_refuses_to_start_without_a_terminal(tmp_path) -> None:
    import subprocess
    import sys

    from odocal.schemas.keys import Keys

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--fleet", "crowd",
           "--listen", endpoint, "--expect", "1", "--discovery-timeout", "20", "--quiet",
           "--rerun", "off", "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    crowd = Crowd(endpoint, Keys("crowd"), 0, ["robot0"])  # dials until the coordinator is up
    try:
        out, err = proc.communicate(timeout=50)
    finally:
        crowd.close()
    assert proc.returncode == 2, out + err
    assert "stdin is not a terminal" in err and "--unattended" in err
    assert "Traceback" not in err
