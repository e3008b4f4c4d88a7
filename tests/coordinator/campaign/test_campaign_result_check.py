"""A ``completed`` result the estimators cannot use costs one attempt, not the robot's campaign.

Unit cases on :func:`result_problem`; then a robot on a real loopback Zenoh session that
answers every run with a circuit result missing its sections.
"""

from __future__ import annotations

import math
import threading

import msgspec
import pytest

from odocal.agent import zsession as Z
from odocal.coordinator.campaign.plan import CampaignConfig, phase_runs
from odocal.coordinator.campaign.result_check import result_problem
from odocal.coordinator.campaign.runner import CampaignRunner, RobotFailed
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus
from odocal.schemas.params import datasheet

CIRCUIT = next(m for m in bus.examples() if isinstance(m, bus.RunResult))


def _replace(result: bus.RunResult, **fields) -> bus.RunResult:
    return msgspec.structs.replace(result, **fields)


def test_a_well_formed_circuit_result_is_usable() -> None:
    assert CIRCUIT.procedure == "circuit" and result_problem(CIRCUIT) == ""


@pytest.mark.parametrize(
    ("fields", "says"),
    [
        ({"segments": []}, "straight, turn, straight"),
        ({"segments": CIRCUIT.segments[:2]}, "straight, turn, straight"),
        ({"params": None}, "no parameters"),
        ({"theta_rad": math.nan}, "non-finite"),
        ({"x_mm": math.inf}, "non-finite"),
        ({"procedure": "linear", "segments": [], "distance_mm": 0.0}, "without a distance"),
        ({"procedure": "linear", "distance_mm": math.nan}, "without a distance"),
    ],
)
def test_a_malformed_result_is_named(fields: dict, says: str) -> None:
    assert says in result_problem(_replace(CIRCUIT, **fields))


def test_a_linear_result_with_its_distance_is_usable() -> None:
    linear = _replace(CIRCUIT, procedure="linear", segments=CIRCUIT.segments[:1], distance_mm=498.7)
    assert result_problem(linear) == ""


class MalformedRobot:
    """A robot ``Z`` on the bus that accepts every run and publishes a completed result whose
    circuit sections are missing — until ``good_after`` runs, then a well-formed one."""

    def __init__(self, session, keys, good_after: int) -> None:
        self.runs = 0
        self.good_after = good_after
        self.sends: list[threading.Thread] = []
        self.token = session.liveliness().declare_token(keys.alive("Z"))
        self.publisher = session.declare_publisher(keys.result("Z"))
        self.queryable = session.declare_queryable(keys.cmd("Z"), self._on_cmd)

    def _on_cmd(self, query) -> None:
        with query:
            cmd = bus.decode(query.payload.to_bytes())
            reply = bus.CmdReply(status="accepted", command="run", robot_id="Z", run_id=cmd.run_id)
            query.reply(query.key_expr, bus.encode(reply))
        self.runs += 1
        segments = CIRCUIT.segments if self.runs > self.good_after else []
        result = _replace(
            CIRCUIT, robot_id="Z", fleet="check", run_id=cmd.run_id, segments=segments
        )
        send = threading.Thread(target=self.publisher.put, args=(bus.encode(result),))
        self.sends.append(send)
        send.start()

    def close(self) -> None:
        self.queryable.undeclare()
        for send in self.sends:  # a put still running holds the publisher ("Already borrowed")
            send.join(10)
        self.publisher.undeclare()
        self.token.undeclare()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("good_after", [1, 99])
def test_a_malformed_result_costs_an_attempt_and_is_counted_failed(tmp_path, good_after) -> None:
    cfg = CampaignConfig(circuit_runs_per_direction=1, max_attempts=2, run_timeout_s=10.0)
    session = Z.open_session(Z.make_config(listen=[], connect=[]))
    store = Store(tmp_path / "store.sqlite")
    fb = FleetBus(session, "check", params_source=lambda _rid: datasheet())
    robot = MalformedRobot(session, fb.keys, good_after)
    try:
        assert fb.wait_for_robots(robots=["Z"], timeout=10) == {"Z"}
        runner = CampaignRunner(store, fb, "c-check", "check", ["Z"], cfg, reconnect_timeout_s=2)
        runner.start()
        spec = phase_runs(cfg, "c-check", "Z", "calibration")[0]
        slot = runner.pool.acquire([spec.track], 5.0)
        if good_after < cfg.max_attempts:
            runner.do_run(spec, slot)
            row = store.run(spec.run_id)
            assert (row.status, row.attempt) == ("completed", 2)
        else:
            with pytest.raises(RobotFailed, match="2 attempts failed.*unusable result"):
                runner.do_run(spec, slot)
            row = store.run(spec.run_id)
            assert row.status == "failed" and "straight, turn, straight" in row.reason
            assert len(store.runs("c-check", "Z", status="failed")) == 1
        assert robot.runs == 2
    finally:
        robot.close()
        fb.close()
        store.close()
        Z.close_session(session)
