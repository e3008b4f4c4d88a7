"""The simulated firmware, driven only through serial frames (via the fleet's byte API)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odocal.schemas import kinematics
from odocal.schemas import params as P
from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm.fleet import Fleet

TRUE = {"wheel_radius_left_mm": 16.22, "wheel_radius_right_mm": 16.28, "half_wheelbase_mm": 42.9}


def clones(n: int = 1, seed: int = 1, **changes) -> S.Scenario:
    robots = [{"id": f"R{i}", **TRUE} for i in range(n)]
    return S.parse_scenario(f"seed = {seed}").replace(robot=robots, **changes)


class Host:
    """Talks to robot 0 of a fleet through frames only."""

    def __init__(self, fleet: Fleet, robot: int = 0) -> None:
        self.fleet, self.i = fleet, robot
        self.dec = sp.FrameDecoder()
        self.seq = sp.SeqCounter(100)
        fleet.connect(robot)
        self.got: list = []
        self.seen = 0  # messages already returned by until()

    def send(self, cls, **fields) -> int:
        seq = self.seq()
        self.fleet.write(self.i, sp.encode(cls(seq=seq, **fields)))
        return seq

    def step(self, n: int = 1) -> list:
        self.fleet.step(n)
        new = self.dec.feed(self.fleet.read(self.i))
        self.got += new
        return new

    def until(self, pred, seconds: float = 200.0):
        """The next message (after the last one returned) matching ``pred``."""
        for _ in range(round(seconds * 100) + 1):
            while self.seen < len(self.got):
                m = self.got[self.seen]
                self.seen += 1
                if pred(m):
                    return m
            self.step()
        raise AssertionError(f"timed out; last messages {self.got[-5:]}")

    def run(self, **fields) -> list:
        self.seen = start = len(self.got)
        self.send(sp.Run, **{"run_id": 7, "telemetry_period_ms": 0, **fields})
        self.until(lambda m: isinstance(m, sp.Event) and m.kind in (3, 4))
        return self.got[start:]


def of(msgs, cls):
    return [m for m in msgs if isinstance(m, cls)]


@pytest.fixture
def host() -> Host:
    return Host(Fleet(clones()))


def test_hello_params_get_and_set_with_eeprom(host: Host):
    ref = host.send(sp.HelloReq)
    hello = host.until(lambda m: isinstance(m, sp.Hello))
    assert (hello.robot_id, hello.state, hello.params_version) == ("R0", 0, 0)
    assert (hello.wheel_radius_left_um, hello.counts_per_rev_milli) == (16000, 358300)
    ref = host.send(
        sp.ParamsSet,
        version=3,
        wheel_radius_left_um=16220,
        wheel_radius_right_um=16280,
        half_wheelbase_um=42900,
        counts_per_rev_milli=358331,
    )
    stored = host.until(lambda m: isinstance(m, sp.Params))
    assert stored.ref_seq == ref and stored.version == 3 and stored.half_wheelbase_um == 42900
    fw = host.fleet.firmware
    assert fw.radius[:, 0] == pytest.approx([16.22, 16.28]) and fw.cpr[0] == 358.331
    writes = fw.eeprom[0].writes.sum()
    host.send(sp.ParamsSet, **{f: getattr(stored, f) for f in sp.ParamsSet.__struct_fields__[1:]})
    host.until(lambda m: isinstance(m, sp.Params))
    assert fw.eeprom[0].writes.sum() == writes  # unchanged values are not rewritten
    # survives a power cycle; the robot greets with a Hello at boot
    host.fleet.power_cycle(0)
    hello = host.until(lambda m: isinstance(m, sp.Hello))
    assert (hello.params_version, hello.wheel_radius_right_um) == (3, 16280)
    assert fw.half_wheelbase[0] == pytest.approx(42.9)


def test_params_out_of_bounds_and_unknown_type(host: Host):
    ref = host.send(
        sp.ParamsSet,
        version=1,
        wheel_radius_left_um=12000,
        wheel_radius_right_um=16000,  # |left - right| = 4 mm > 3 mm
        half_wheelbase_um=42700,
        counts_per_rev_milli=358300,
    )
    err = host.until(lambda m: isinstance(m, sp.Error))
    assert (err.ref_seq, err.code) == (ref, sp.ErrorCode.PARAMS_OUT_OF_BOUNDS)
    assert host.fleet.firmware.stored[0][0] == 0
    host.fleet.write(0, sp.encode(sp.Ack(seq=5, ref_seq=1)))  # a robot message sent to a robot
    err = host.until(lambda m: isinstance(m, sp.Error))
    assert (err.ref_seq, err.code) == (0, sp.ErrorCode.UNKNOWN_TYPE)  # ref_seq 0: untrusted
    frame = bytearray(sp.encode(sp.ParamsGet(seq=9)))
    frame[1] ^= 0x40
    host.fleet.write(0, bytes(frame))
    err = host.until(lambda m: isinstance(m, sp.Error))
    assert err.code == sp.ErrorCode.BAD_FRAME


def test_set_id_busy_reject_stop_and_laps(host: Host):
    ref = host.send(sp.SetId, robot_id="newid")
    assert host.until(lambda m: isinstance(m, sp.Ack)).ref_seq == ref
    host.send(sp.Run, run_id=1, procedure=0, direction=0, laps=2)
    rej = host.until(lambda m: isinstance(m, sp.Reject))
    assert rej.reason == sp.RejectReason.BAD_ARGUMENT
    host.send(sp.Run, run_id=2, procedure=1, direction=0)
    assert host.until(lambda m: isinstance(m, sp.Accept)).run_id == 2
    ref = host.send(sp.Run, run_id=3, procedure=1, direction=0)
    rej = host.until(lambda m: isinstance(m, sp.Reject))
    assert (rej.ref_seq, rej.reason) == (ref, sp.RejectReason.BUSY)
    ref = host.send(sp.Run, run_id=2, procedure=1, direction=0)  # a retransmission
    again = host.until(lambda m: isinstance(m, sp.Accept))
    assert (again.ref_seq, again.run_id) == (ref, 2)
    assert sum(isinstance(m, sp.Event) and m.kind == 0 for m in host.got) == 1  # not restarted
    datasheet = sp.params_to_wire(P.datasheet(358.3))
    err_ref = host.send(sp.ParamsSet, **datasheet)
    err = host.until(lambda m: isinstance(m, sp.Error))
    assert (err.ref_seq, err.code) == (err_ref, sp.ErrorCode.BAD_STATE)
    host.step(100)
    host.send(sp.Stop)
    result = host.until(lambda m: isinstance(m, sp.Result))
    abort = host.until(lambda m: isinstance(m, sp.Event))
    assert result.status == sp.RunStatus.ABORTED and result.run_id == 2
    assert (abort.kind, abort.arg) == (sp.EventKind.RUN_ABORT, sp.AbortReason.STOP)
    host.send(sp.HelloReq)
    hello = host.until(lambda m: isinstance(m, sp.Hello))
    assert (hello.robot_id, hello.state) == ("newid", 0)


def test_linear_run_messages_and_distance(host: Host):
    msgs = host.run(procedure=1, direction=0, telemetry_period_ms=100)
    kinds = [type(m).__name__ for m in msgs if not isinstance(m, sp.Telemetry | sp.Event)]
    assert kinds == ["Accept", "Segment", "Result"]
    events = of(msgs, sp.Event)
    assert events[0].kind == sp.EventKind.RUN_START and events[-1].kind == sp.EventKind.RUN_END
    ticks = [e for e in events if e.kind == sp.EventKind.TICK]
    assert 2 <= len(ticks) <= 4 and all(e.arg in (1, 2, 3) for e in ticks)
    (seg,) = of(msgs, sp.Segment)
    (res,) = of(msgs, sp.Result)
    # D = pi (R_l de_l + R_r de_r) / C with the datasheet parameters in force
    d = math.pi * 16.0 * (seg.delta_left + seg.delta_right) / 358.3
    assert res.distance_um == round(d * 1000)
    assert res.n_segments == 1 and res.status == 0
    # telemetry every 100 ms of the run, counts monotone
    tel = of(msgs, sp.Telemetry)
    assert np.all(np.diff([t.t_ms for t in tel]) == 100)
    assert len(tel) == pytest.approx((events[-1].t_ms - events[0].t_ms) / 100, abs=2)


def test_odometry_is_the_exact_arc_of_its_counts_with_params_in_force(host: Host):
    wire = {"wheel_radius_left_um": 16100, "wheel_radius_right_um": 16300}
    host.send(sp.ParamsSet, version=1, half_wheelbase_um=43000, counts_per_rev_milli=358300, **wire)
    host.until(lambda m: isinstance(m, sp.Params))
    msgs = host.run(procedure=0, direction=1, telemetry_period_ms=10)
    tel = of(msgs, sp.Telemetry)
    start = of(msgs, sp.Event)[0]
    cl = np.array([start.counts_left] + [t.counts_left for t in tel])
    cr = np.array([start.counts_right] + [t.counts_right for t in tel])
    poses = kinematics.odometry_from_counts([0, 0, 0], cl, cr, 16.1, 16.3, 43.0, 358.3)
    last = tel[-1]
    assert poses[-1, 0] * 1000 == pytest.approx(last.x_um, abs=2)
    assert poses[-1, 1] * 1000 == pytest.approx(last.y_um, abs=2)
    assert poses[-1, 2] * 1e6 == pytest.approx(last.theta_urad, abs=2)
    # the cw circuit turns right by about pi in odometry (these parameters are not the truth)
    assert of(msgs, sp.Result)[0].theta_urad == pytest.approx(-math.pi * 1e6, rel=0.1)


def test_circuit_segments_and_umbmark_return_to_internal_origin():
    fleet = Fleet(clones(2))
    res = fleet.run_procedure(procedure=0, direction=[0, 1], telemetry_period_ms=0)
    for i, d in ((0, 0), (1, 1)):
        segs = of(res[i], sp.Segment)
        assert [s.kind for s in segs] == [0, 1, 0] and [s.index for s in segs] == [0, 1, 2]
        turn = segs[1]
        outer = turn.delta_right - turn.delta_left
        assert outer > 500 if d == 0 else outer < -500  # ccw: right wheel on the outside
    res = fleet.run_procedure(
        procedure=2, direction=[0, 1], laps=1, size_mm=200, telemetry_period_ms=0
    )
    for i, sign in ((0, 1), (1, -1)):
        (r,) = of(res[i], sp.Result)
        assert abs(r.x_um) < 1500 and abs(r.y_um) < 1500  # stops at its internal origin
        assert r.theta_urad == pytest.approx(sign * 2 * math.pi * 1e6, abs=0.008e6)  # a few counts


def test_line_lost_aborts(host: Host):
    host.send(sp.Run, run_id=4, procedure=0, direction=0, telemetry_period_ms=0)
    host.step(200)
    host.fleet.physics.place(0, 250.0, 150.0, 0.0)  # lift it off the line
    result = host.until(lambda m: isinstance(m, sp.Result))
    abort = host.until(lambda m: isinstance(m, sp.Event) and m.kind == sp.EventKind.RUN_ABORT)
    assert result.status == sp.RunStatus.ABORTED and abort.arg == sp.AbortReason.LINE_LOST


def test_start_on_button(host: Host):
    host.fleet.operator.button_delay_s = 2.0
    host.send(sp.Run, run_id=5, procedure=1, direction=0, start_on_button=1)
    wait = host.until(lambda m: isinstance(m, sp.Event))
    assert wait.kind == sp.EventKind.WAITING_BUTTON
    start = host.until(lambda m: isinstance(m, sp.Event))
    assert start.kind == sp.EventKind.RUN_START and start.t_ms - wait.t_ms == 2000
