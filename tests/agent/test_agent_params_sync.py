"""The agent's parameter part on its own: validate, write, read back, announce, defer."""

from __future__ import annotations

import msgspec
import pytest
from agent_parent_stub import ScriptedLink, StubAgent, params_reply

from odocal.agent.link import LinkDown, RequestTimeout
from odocal.agent.refusals import Refused
from odocal.schemas import bus as B
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp

WANTED = msgspec.structs.replace(P.datasheet(), half_wheelbase_mm=42.91, version=7)


def _hello(params: P.RobotParams) -> sp.Hello:
    w = sp.params_to_wire(params)
    return sp.Hello(seq=0, protocol_version=sp.PROTOCOL_VERSION, firmware_version="1.0",
                    robot_id="A", edition=0, state=0, params_version=w.pop("version"),
                    **w)  # fmt: skip


def _start_run(agent: StubAgent) -> None:
    agent.runs.open(B.RunCmd(run_id="r1", procedure="linear"), robot_id="A", fleet="f",
                    params=None, dropped_at_start=0, now=0.0)  # fmt: skip


def test_written_and_read_back_then_announced() -> None:
    agent = StubAgent(ScriptedLink(params_reply(WANTED), params_reply(WANTED)))
    in_force = agent.params.write(WANTED)
    assert agent.params.in_force == in_force
    assert sp.params_to_wire(in_force) == sp.params_to_wire(WANTED)
    assert [type(m) for m in agent.link.sent] == [sp.ParamsSet, sp.ParamsGet]
    assert agent.events == [("params_in_force", {"params": in_force,
                                                 "detail": "written and read back"})]  # fmt: skip


def test_out_of_bounds_is_refused_before_anything_is_written() -> None:
    agent = StubAgent(ScriptedLink())
    bad = msgspec.structs.replace(WANTED, half_wheelbase_mm=1.0)
    with pytest.raises(Refused) as exc:
        agent.params.write(bad)
    assert exc.value.code == "out_of_bounds" and agent.link.sent == []


@pytest.mark.parametrize(
    ("replies", "code"),
    [
        ((sp.Error(seq=0, ref_seq=0, code=sp.ErrorCode.PARAMS_OUT_OF_BOUNDS),), "out_of_bounds"),
        ((sp.Error(seq=0, ref_seq=0, code=sp.ErrorCode.EEPROM),), "robot_error"),
        ((params_reply(P.datasheet()),), "readback_mismatch"),
        ((params_reply(WANTED), params_reply(P.datasheet())), "readback_mismatch"),
        ((RequestTimeout("no reply"),), "timeout"),
        ((LinkDown("unplugged"),), "disconnected"),
    ],
)
def test_a_write_the_robot_does_not_confirm_is_refused(replies: tuple, code: str) -> None:
    agent = StubAgent(ScriptedLink(*replies))
    with pytest.raises(Refused) as exc:
        agent.params.write(WANTED)
    assert exc.value.code == code
    assert agent.params.in_force is None and agent.events == []


def test_busy_while_a_run_is_open() -> None:
    agent = StubAgent(ScriptedLink())
    _start_run(agent)
    with pytest.raises(Refused) as exc:
        agent.params.write(WANTED)
    assert exc.value.code == "busy" and agent.link.sent == []


def test_an_approved_set_waits_for_the_run_to_end() -> None:
    agent = StubAgent(ScriptedLink(params_reply(WANTED), params_reply(WANTED)))
    approved = B.ApprovedParams(robot_id="A", params=WANTED)
    _start_run(agent)
    agent.params.apply(approved, "publication")
    assert agent.link.sent == []
    agent.runs.close(1.0)
    deferred = agent.params.take_deferred()
    assert deferred is approved and agent.params.take_deferred() is None
    agent.params.apply(deferred, "deferred push")
    assert agent.params.in_force is not None and agent.params.in_force.version == 7


def test_apply_skips_another_robots_set_an_invalid_one_and_the_one_in_force() -> None:
    agent = StubAgent(ScriptedLink())
    agent.params.apply(B.ApprovedParams(robot_id="B", params=WANTED), "publication")
    bad = msgspec.structs.replace(WANTED, half_wheelbase_mm=1.0)
    agent.params.apply(B.ApprovedParams(robot_id="A", params=bad), "publication")
    agent.params.adopt(_hello(WANTED))
    agent.params.apply(B.ApprovedParams(robot_id="A", params=WANTED), "publication")
    assert agent.link.sent == []


def test_adopt_takes_the_hellos_set_and_remembers_written_provenance() -> None:
    agent = StubAgent(ScriptedLink(params_reply(WANTED), params_reply(WANTED)))
    assert agent.params.adopt(_hello(P.datasheet())).provenance.source == "robot"
    provenance = P.Provenance(source="calibration", campaign="c1")
    agent.params.write(msgspec.structs.replace(WANTED, provenance=provenance))
    again = agent.params.adopt(_hello(WANTED))  # the robot rebooted with the written set
    assert again is not None and again.provenance == provenance
    bad = msgspec.structs.replace(WANTED, half_wheelbase_mm=1.0)
    assert agent.params.adopt(_hello(bad)) is None and agent.params.in_force is None


def test_a_set_published_again_is_announced_again_not_written_again() -> None:
    # the coordinator publishes again when it missed the announcement: answer, do not rewrite
    agent = StubAgent(ScriptedLink(params_reply(WANTED), params_reply(WANTED)))
    approved = B.ApprovedParams(robot_id="A", params=WANTED)
    agent.params.apply(approved, "publication")
    agent.params.apply(approved, "publication")
    assert [type(m) for m in agent.link.sent] == [sp.ParamsSet, sp.ParamsGet]
    in_force = agent.params.in_force
    assert agent.events == [
        ("params_in_force", {"params": in_force, "detail": "written and read back"}),
        ("params_in_force", {"params": in_force, "detail": "already in force"}),
    ]
