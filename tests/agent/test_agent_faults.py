"""Faults through the simulator's transport: byte loss and bit flips on the serial line, the USB
cable pulled mid-run and plugged back. The agent keeps serving, every accepted run ends in
exactly one RunResult (aborted when its frames did not all arrive), nothing completed is lost."""

from __future__ import annotations

import queue

import pytest
from tests_support import wait_for

from odocal.agent import busclient as BC
from odocal.agent import zsession as Z
from odocal.agent.bridge import Agent
from odocal.schemas import bus as B
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport


class Rig:
    """An agent (own session) and a hub session with a client, in this process."""

    def __init__(self, url: str) -> None:
        self.hub = Z.open_session(Z.loopback_config())
        self.bus = BC.BusClient(self.hub, "faults", name="fault-test")
        self.results: queue.Queue[B.RunResult] = queue.Queue()
        self.events: queue.Queue[B.RunEvent] = queue.Queue()
        self.bus.subscribe("result", B.RunResult, self.results.put)
        self.bus.subscribe("event", B.RunEvent, self.events.put)
        alive: queue.Queue[str] = queue.Queue()
        self.bus.watch_robots(lambda rid, up: alive.put(rid) if up else None)
        self.agent_session = Z.open_session(
            Z.loopback_config(listen=[], connect=Z.listen_locators(self.hub))
        )
        self.agent = Agent(self.agent_session, url, fleet="faults", serial_timeout_s=0.3)
        self.agent.start()
        self.robot = self.agent.wait_ready(20)
        # the token is declared after the queryables: once it is seen, they are known here
        wait_for(alive, lambda rid: rid == self.robot)
        self.url = url

    def run(self, run_id: str, procedure: str = "linear", attempts: int = 5) -> B.CmdReply:
        """Request a run, retrying refusals a lossy link can cause (as a coordinator does)."""
        for _ in range(attempts):
            reply = self.bus.run(self.robot, B.RunCmd(run_id=run_id, procedure=procedure))
            if reply.status == "accepted":
                return reply
            assert reply.code in ("timeout", "busy"), reply
            if reply.code == "busy":  # an orphaned run (its Accept lost) must end first
                wait_for(self.events, lambda e: e.kind in ("run_end", "run_abort"), 60)
        raise AssertionError(f"run {run_id} never accepted: {reply}")

    def close(self) -> None:
        self.agent.close()
        Z.close_session(self.agent_session)
        self.bus.close()
        Z.close_session(self.hub)


@pytest.fixture(autouse=True)
def _fresh_sim():
    yield
    transport.forget_hosts()


def test_byte_loss_and_bit_flips_never_stop_the_agent() -> None:
    url = "sim://r00?scenario=default&clock=virtual&loss=0.001&flip=0.001&fault_seed=11"
    rig = Rig(url)
    try:
        accepted = []
        for i in range(6):
            rid = f"noisy-{i}"
            rig.run(rid)
            accepted.append(rid)
            result = wait_for(rig.results, lambda r, rid=rid: r.run_id == rid, 60)
            if result.status == "completed":
                # CRC-checked frames only: a completed run's numbers are intact
                assert result.distance_mm == pytest.approx(500, rel=0.05)
                assert result.n_segments_reported == len(result.segments)
            else:
                assert result.abort_reason == "frames_lost" and result.detail, result
        info = rig.bus.info(rig.robot)
        assert info is not None and info.link.state == "connected"
        assert sum(info.link.dropped.values()) > 0, info.link
        assert info.runs_completed + info.runs_aborted == len(accepted)
        assert info.runs_completed >= 3
        assert rig.results.empty()  # exactly one result per run
    finally:
        rig.close()


def test_unplug_mid_run_reports_aborted_then_reconnects() -> None:
    url = "sim://r01?scenario=default&clock=virtual"
    rig = Rig(url)
    try:
        # a run completed before the cable is pulled is delivered and stays delivered
        rig.run("before")
        before = wait_for(rig.results, lambda r: r.run_id == "before")
        assert before.status == "completed"
        host = transport.host_for(url)
        ticks = []

        def pull_at_second_tick(i: int, msg, _frame: bytes) -> None:
            # inside the simulation step: the cable comes out at a known point of the run,
            # however fast the virtual clock runs past the bus's view of it
            if isinstance(msg, sp.Event) and msg.kind == sp.EventKind.TICK:
                ticks.append(msg)
                if len(ticks) == 2:
                    host.unplug(rig.robot)

        host.fleet.on_frame = pull_at_second_tick
        rig.run("cut", procedure="circuit")
        cut = wait_for(rig.results, lambda r: r.run_id == "cut", 10)
        assert (cut.status, cut.abort_reason) == ("aborted", "link_lost")
        host.fleet.on_frame = None
        assert len(cut.ticks) >= 1  # the partial data is kept
        wait_for(rig.events, lambda e: e.kind == "link_lost")
        info = rig.bus.info(rig.robot)
        assert info is not None and info.state == "disconnected"
        refused = rig.bus.run(rig.robot, B.RunCmd(run_id="while-out", procedure="linear"))
        assert (refused.status, refused.code) == ("error", "disconnected")
        host.replug(rig.robot)
        wait_for(rig.events, lambda e: e.kind == "link_restored", 20)
        # the robot kept driving on its battery: the agent stopped the orphaned run
        rig.run("after")
        after = wait_for(rig.results, lambda r: r.run_id == "after")
        assert after.status == "completed"
        info = rig.bus.info(rig.robot)
        assert info is not None and info.link.reconnects == 1
        assert (info.runs_completed, info.runs_aborted) == (2, 1)
    finally:
        rig.close()
