"""A run whose acceptance comes after the command's timeout (a loaded bus) is not run twice:
the agent's ``info`` names it as its current run, and its result is waited for.

A robot on a real loopback Zenoh session that answers ``RunCmd`` only after the coordinator
has stopped waiting, says in ``info`` that it runs the run, then publishes the result.
"""

from __future__ import annotations

import threading

import msgspec
import pytest

from odocal.agent import zsession as Z
from odocal.coordinator.campaign.plan import CampaignConfig, phase_runs
from odocal.coordinator.campaign.runner import CampaignRunner
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus
from odocal.schemas.params import datasheet

CIRCUIT = next(m for m in bus.examples() if isinstance(m, bus.RunResult))
INFO = next(m for m in bus.examples() if isinstance(m, bus.RobotInfo))


class LateRobot:
    """Robot ``S``: every ``RunCmd`` is answered once the coordinator gave up (after its
    ``timeout_s``), while ``info`` already reports the run; then the run's result."""

    def __init__(self, session, keys, late_s: float) -> None:
        self.commands: list[str] = []
        self.current = ""
        self.late_s = late_s
        self.threads: list[threading.Thread] = []
        self.token = session.liveliness().declare_token(keys.alive("S"))
        self.publisher = session.declare_publisher(keys.result("S"))
        self.cmd = session.declare_queryable(keys.cmd("S"), self._on_cmd)
        self.info = session.declare_queryable(keys.info("S"), self._on_info)
        self.answered = threading.Event()

    def _on_cmd(self, query) -> None:
        cmd = bus.decode(query.payload.to_bytes())
        if not isinstance(cmd, bus.RunCmd):
            query.drop()
            return
        self.commands.append(cmd.run_id)
        self.current = cmd.run_id
        late = threading.Thread(target=self._late_reply, args=(query, cmd))
        self.threads.append(late)
        late.start()

    def _late_reply(self, query, cmd: bus.RunCmd) -> None:
        self.answered.wait(self.late_s)  # nothing sets it: the reply comes after late_s
        with query:
            ok = bus.CmdReply(status="accepted", command="run", robot_id="S", run_id=cmd.run_id)
            query.reply(query.key_expr, bus.encode(ok))
        result = msgspec.structs.replace(CIRCUIT, robot_id="S", fleet="late", run_id=cmd.run_id)
        self.publisher.put(bus.encode(result))
        self.current = ""

    def _on_info(self, query) -> None:
        with query:
            info = msgspec.structs.replace(
                INFO, robot_id="S", fleet="late", state="running" if self.current else "idle",
                current_run_id=self.current,
            )  # fmt: skip
            query.reply(query.key_expr, bus.encode(info))

    def close(self) -> None:
        for t in self.threads:
            t.join(15)
        self.cmd.undeclare()
        self.info.undeclare()
        self.publisher.undeclare()
        self.token.undeclare()


@pytest.mark.timeout(60)
def test_a_run_accepted_after_the_timeout_is_waited_for_not_driven_again(tmp_path) -> None:
    cfg = CampaignConfig(circuit_runs_per_direction=1, max_attempts=2, run_timeout_s=20.0)
    session = Z.open_session(Z.make_config(listen=[], connect=[]))
    store = Store(tmp_path / "store.sqlite")
    fb = FleetBus(session, "late", params_source=lambda _rid: datasheet(), command_timeout_s=2.0)
    robot = LateRobot(session, fb.keys, late_s=3.0)
    try:
        assert fb.wait_for_robots(robots=["S"], timeout=10) == {"S"}
        runner = CampaignRunner(store, fb, "c-late", "late", ["S"], cfg, reconnect_timeout_s=2)
        runner.start()
        spec = phase_runs(cfg, "c-late", "S", "calibration")[0]
        runner.do_run(spec, runner.pool.acquire([spec.track], 5.0))
        row = store.run(spec.run_id)
        assert (row.status, row.attempt) == ("completed", 1)
        assert robot.commands == [spec.run_id]  # one RunCmd: no stop, no second run
    finally:
        robot.close()
        fb.close()
        store.close()
        Z.close_session(session)
