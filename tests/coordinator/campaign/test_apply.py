"""Putting parameters in force over a real loopback Zenoh session: the agent's announcement is
the confirmation, its ``info`` the fallback when the announcement does not come."""

from __future__ import annotations

import msgspec
import pytest

from odocal.agent import zsession as Z
from odocal.coordinator.campaign.apply import ApplyError, ParamsApplier
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus
from odocal.schemas.params import datasheet

INFO = next(m for m in bus.examples() if isinstance(m, bus.RobotInfo))


class SilentAgent:
    """Robot ``Q``: takes every published set (``writes``: whether it keeps it) and answers
    ``info`` with what it holds, but never announces ``params_in_force``."""

    def __init__(self, session, keys, writes: bool) -> None:
        self.in_force = datasheet()
        self.writes = writes
        self.sub = session.declare_subscriber(keys.params("Q"), self._on_params)
        self.queryable = session.declare_queryable(keys.info("Q"), self._on_info)

    def _on_params(self, sample) -> None:
        approved = bus.decode(sample.payload.to_bytes())
        if self.writes:
            self.in_force = approved.params

    def _on_info(self, query) -> None:
        with query:
            info = msgspec.structs.replace(INFO, robot_id="Q", fleet="apply", params=self.in_force)
            query.reply(query.key_expr, bus.encode(info))

    def close(self) -> None:
        self.queryable.undeclare()
        self.sub.undeclare()


@pytest.fixture
def parts(tmp_path):
    session = Z.open_session(Z.make_config(listen=[], connect=[]))
    store = Store(tmp_path / "store.sqlite")
    fb = FleetBus(session, "apply", params_source=lambda _rid: None)
    yield store, fb
    fb.close()
    store.close()
    Z.close_session(session)


def _approved(store: Store):
    new = msgspec.structs.replace(datasheet(), half_wheelbase_mm=42.93, version=1)
    return store.approve_params("apply", "Q", new, "c-apply")


@pytest.mark.timeout(60)
def test_a_missed_announcement_is_confirmed_by_the_agents_info(parts) -> None:
    store, fb = parts
    robot = SilentAgent(fb.session, fb.keys, writes=True)
    try:
        approved = _approved(store)
        applier = ParamsApplier(store, fb, "apply", "c-apply", "joint", confirm_timeout_s=0.3)
        got = applier.apply("Q", {}, datasheet())
        assert got.version == approved.version and robot.in_force.version == approved.version
        assert store.params_history("apply", "Q")[-1].state == "in_force"
    finally:
        robot.close()


@pytest.mark.timeout(60)
def test_a_set_never_in_force_fails_saying_what_the_agent_reports(parts) -> None:
    store, fb = parts
    robot = SilentAgent(fb.session, fb.keys, writes=False)
    try:
        _approved(store)
        applier = ParamsApplier(store, fb, "apply", "c-apply", "joint", confirm_timeout_s=0.3)
        with pytest.raises(ApplyError, match=r"not confirmed.*state idle, parameters v0"):
            applier.apply("Q", {}, datasheet())
        assert store.params_history("apply", "Q")[-1].state == "approved"
    finally:
        robot.close()
