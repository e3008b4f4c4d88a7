"""The agent's command part on its own: RobotInfo, and commands executed against the robot."""

from __future__ import annotations

import msgspec
import pytest
from agent_parent_stub import ScriptedLink, StubAgent, params_reply

from odocal.agent.commands import AGENT_VERSION
from odocal.agent.link import LinkDown, RequestTimeout
from odocal.agent.refusals import Refused
from odocal.schemas import bus as B
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp

RUN = B.RunCmd(run_id="r1", procedure="circuit", direction="cw", laps=2)


def _hello() -> sp.Hello:
    w = sp.params_to_wire(P.datasheet())
    return sp.Hello(seq=0, protocol_version=sp.PROTOCOL_VERSION, firmware_version="1.2.3",
                    robot_id="A", edition=sp.Edition.HYPER, state=0,
                    params_version=w.pop("version"), **w)  # fmt: skip


def _refused(agent: StubAgent, cmd: B.Cmd) -> str:
    with pytest.raises(Refused) as exc:
        agent.commands.handle(cmd)
    return exc.value.code


def test_a_run_is_sent_as_the_command_says_and_tracked() -> None:
    agent = StubAgent(ScriptedLink(lambda m: sp.Accept(seq=0, ref_seq=m.seq, run_id=m.run_id)))
    reply = agent.commands.handle(RUN)
    (sent,) = agent.link.sent
    assert isinstance(sent, sp.Run) and sent.laps == 2
    assert (sent.procedure, sent.direction) == (sp.Procedure.CIRCUIT, sp.Direction.CW)
    assert (reply.status, reply.run_id, reply.serial_run_id) == ("accepted", "r1", sent.run_id)
    run = agent.runs.current
    assert run is not None and run.accepted and run.serial_run_id == sent.run_id
    assert _refused(agent, B.RunCmd(run_id="r2", procedure="linear")) == "busy"


def test_a_lost_accept_is_proven_by_the_runs_own_frames() -> None:
    agent = StubAgent(ScriptedLink())

    def lost(msg: sp.Message) -> sp.Message:
        run = agent.runs.current
        assert run is not None
        run.on_event(sp.Event(seq=0, run_id=run.serial_run_id, kind=sp.EventKind.RUN_START,
                              t_ms=0, counts_left=0, counts_right=0, arg=0), 1.0)  # fmt: skip
        raise RequestTimeout("Accept lost")

    agent.link.replies.append(lost)
    assert agent.commands.handle(RUN).status == "accepted"
    assert len(agent.link.sent) == 1 and agent.runs.current is not None


@pytest.mark.parametrize(
    ("replies", "code"),
    [
        ((sp.Reject(seq=0, ref_seq=0, reason=sp.RejectReason.BUSY),), "busy"),
        ((sp.Reject(seq=0, ref_seq=0, reason=sp.RejectReason.UNSUPPORTED),), "unsupported"),
        ((sp.Error(seq=0, ref_seq=0, code=sp.ErrorCode.BAD_STATE),), "robot_error"),
        ((sp.Ack(seq=0, ref_seq=0),), "robot_error"),
        ((RequestTimeout("1"), RequestTimeout("2")), "timeout"),
        ((LinkDown("unplugged"),), "disconnected"),
    ],
)
def test_a_run_the_robot_does_not_accept_is_refused_and_forgotten(replies, code) -> None:
    agent = StubAgent(ScriptedLink(*replies))
    assert _refused(agent, RUN) == code
    assert agent.runs.current is None
    assert agent.runs.run_id_for_serial(agent.link.sent[0].run_id) == "r1"


def test_stop_needs_a_run_and_the_robots_ack() -> None:
    agent = StubAgent(ScriptedLink(lambda m: sp.Accept(seq=0, ref_seq=m.seq, run_id=m.run_id)))
    assert _refused(agent, B.StopCmd()) == "not_running"
    agent.commands.handle(RUN)
    agent.link.replies += [lambda m: sp.Ack(seq=0, ref_seq=m.seq), params_reply(P.datasheet())]
    reply = agent.commands.handle(B.StopCmd(reason="operator"))
    assert isinstance(agent.link.sent[-1], sp.Stop)
    assert (reply.status, reply.run_id) == ("accepted", "r1")
    assert _refused(agent, B.StopCmd()) == "robot_error"  # Params is no answer to Stop


def test_set_params_goes_through_the_parameter_part() -> None:
    wanted = msgspec.structs.replace(P.datasheet(), version=3)
    agent = StubAgent(ScriptedLink(params_reply(wanted), params_reply(wanted)))
    reply = agent.commands.handle(B.SetParamsCmd(params=wanted))
    assert reply.status == "accepted" and reply.params == agent.params.in_force
    assert reply.params is not None and reply.params.version == 3


def test_no_command_reaches_a_foreign_or_disconnected_robot() -> None:
    agent = StubAgent(ScriptedLink())
    agent.foreign = "B"
    assert _refused(agent, RUN) == "wrong_robot"
    agent.foreign = ""
    agent.link.connected.clear()
    assert _refused(agent, RUN) == "disconnected" and agent.link.sent == []


def test_info_reports_the_robot_the_link_and_the_run() -> None:
    agent = StubAgent(ScriptedLink(lambda m: sp.Accept(seq=0, ref_seq=m.seq, run_id=m.run_id)))
    agent.link.connected.clear()
    info = agent.commands.info()
    assert (info.state, info.link.state) == ("disconnected", "disconnected")
    assert info.firmware_version == "" and info.params is None
    agent.link.connected.set()
    agent.link.hello = _hello()
    agent.params.adopt(agent.link.hello)
    info = agent.commands.info()
    assert (info.state, info.robot_id, info.fleet) == ("idle", "A", "stub")
    assert info.agent_version == AGENT_VERSION
    assert (info.firmware_version, info.edition) == ("1.2.3", "hyper")
    assert info.params is not None and info.params == agent.params.in_force
    agent.commands.handle(RUN)
    info = agent.commands.info()
    assert (info.state, info.current_run_id) == ("running", "r1")
    run = agent.runs.current
    assert run is not None
    run.waiting_button = True
    assert agent.commands.info().state == "waiting_button"
    agent.foreign = "B"
    assert agent.commands.info().link.last_error == "foreign robot B"
