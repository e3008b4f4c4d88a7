"""Reaching simulated robots like hardware: sim:// URLs (pyserial) and ptys, with faults."""

from __future__ import annotations

import threading
import time

import pytest
import serial

from odocal.schemas import scenario as S
from odocal.schemas import serial_protocol as sp
from odocal.simswarm import protocol_sim, transport
from odocal.simswarm.ptyserver import PtyServer

SCENARIO = """seed = 21
[[robot]]
id = "A"
wheel_radius_left_mm = 16.2
wheel_radius_right_mm = 16.3
half_wheelbase_mm = 42.9
[[robot]]
id = "B"
wheel_radius_left_mm = 16.25
wheel_radius_right_mm = 16.25
half_wheelbase_mm = 42.8
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(SCENARIO)
    yield path
    transport.forget_hosts()


def url(path, robot="A", **q) -> str:
    query = "&".join(f"{k}={v}" for k, v in {"scenario": path, "clock": "virtual", **q}.items())
    return f"sim://{robot}?{query}"


def read_until(port, dec, pred, limit=20000):
    got = []
    for _ in range(limit):
        got += dec.feed(port.read(1) + port.read(port.in_waiting))
        if any(pred(m) for m in got):
            return got
    raise AssertionError(f"nothing matched; got {got[-3:]}")


def session(path, **q) -> bytes:
    """A fixed host script; returns every byte the robot sent."""
    port = serial.serial_for_url(url(path, **q), timeout=5.0)
    out = bytearray()
    dec = sp.FrameDecoder()
    port.write(sp.encode(sp.HelloReq(seq=0)))
    port.write(sp.encode(sp.Run(seq=1, run_id=3, procedure=1, direction=0)))
    for _ in range(20000):
        data = port.read(1) + port.read(port.in_waiting)
        out += data
        if any(isinstance(m, sp.Event) and m.kind == 3 for m in dec.feed(data)):
            break
    port.close()
    return bytes(out)


def test_sim_url_hello_and_run(scenario):
    port = serial.serial_for_url(url(scenario), timeout=5.0)
    assert isinstance(port, protocol_sim.Serial)
    dec = sp.FrameDecoder()
    port.write(sp.encode(sp.HelloReq(seq=0)))
    got = read_until(port, dec, lambda m: isinstance(m, sp.Hello))
    assert got[-1].robot_id == "A"
    port.write(sp.encode(sp.Run(seq=1, run_id=9, procedure=1, direction=0)))
    got = read_until(port, dec, lambda m: isinstance(m, sp.Event) and m.kind == 3)
    (res,) = [m for m in got if isinstance(m, sp.Result)]
    assert res.distance_um == pytest.approx(500_000 * 16 / 16.25, abs=3000)
    assert port.fleet_host.fleet.t < 20  # the virtual clock ran only as long as needed
    port.close()


def test_same_scenario_and_seed_give_byte_identical_serial_output(scenario):
    first = session(scenario)
    transport.forget_hosts()
    second = session(scenario)
    assert len(first) > 1000 and first == second
    transport.forget_hosts()
    assert session(scenario, seed=22) != first


def test_quantum_batches_unsolicited_output_and_keeps_replies_exact(scenario):
    port = serial.serial_for_url(url(scenario, quantum_ms=1000), timeout=30.0)
    fleet = port.fleet_host.fleet
    dec = sp.FrameDecoder()
    port.write(sp.encode(sp.Run(seq=1, run_id=9, procedure=1, direction=0)))
    written = fleet.step_index
    read_until(port, dec, lambda m: isinstance(m, sp.Accept))
    assert fleet.step_index - written <= 1  # the reply at the control period it was sent in
    batches: list[tuple[int, list]] = []
    while not any(isinstance(m, sp.Result) for _, ms in batches for m in ms):
        msgs = dec.feed(port.read(1) + port.read(port.in_waiting))
        if msgs:
            batches.append((fleet.step_index, msgs))
    assert len(batches) >= 5  # a ~9 s run: its output arrives in batches...
    assert all(k % 100 == 0 for k, _ in batches)  # ...at 1 s boundaries
    assert sum(isinstance(m, sp.Telemetry) for _, ms in batches for m in ms) >= 8 * len(batches)
    end = next(m for _, ms in batches for m in ms if isinstance(m, sp.Event) and m.kind == 3)
    k_end = next(k for k, ms in batches if any(m is end for m in ms))
    assert 0 <= k_end - end.t_ms // 10 <= 100  # up to one quantum late, never early
    port.close()


def test_readers_released_together_take_turns(scenario):
    """Both robots drive; each quantum releases both readers, which then run one at a time
    (the next wakes when the one before blocks again): their processing never overlaps, even
    when it holds the GIL for longer than the interpreter's switch interval."""
    ports = [serial.serial_for_url(url(scenario, r, quantum_ms=1000), timeout=5.0) for r in "AB"]
    fleet = ports[0].fleet_host.fleet
    lock = threading.Lock()
    running, overlaps, turns = [0], [0], [0]

    def reader(port):
        dec = sp.FrameDecoder()
        port.write(sp.encode(sp.Run(seq=1, run_id=1, procedure=1, direction=0)))
        done = False
        while not done:
            msgs = dec.feed(port.read(1) + port.read(port.in_waiting))
            with lock:
                running[0] += 1
                overlaps[0] += running[0] > 1
                turns[0] += 1
            end = time.thread_time() + 0.01  # 10 ms of work holding the GIL (switch: 5 ms)
            while time.thread_time() < end:
                pass
            with lock:
                running[0] -= 1
            done = any(isinstance(m, sp.Event) and m.kind == 3 for m in msgs)
        port.close()

    threads = [threading.Thread(target=reader, args=(p,)) for p in ports]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not any(t.is_alive() for t in threads)
    assert fleet.t > 8 and turns[0] >= 16  # two ~9 s runs, a turn per robot per quantum
    assert overlaps[0] == 0


def test_url_errors(scenario):
    with pytest.raises(serial.SerialException, match="unknown option"):
        serial.serial_for_url(url(scenario, bogus=1))
    with pytest.raises(serial.SerialException, match="no such robot"):
        serial.serial_for_url(url(scenario, robot="Z"))
    with pytest.raises(serial.SerialException, match="unknown scenario"):
        serial.serial_for_url("sim://A?scenario=nope")
    port = serial.serial_for_url(url(scenario))
    with pytest.raises(serial.SerialException, match="busy"):
        serial.serial_for_url(url(scenario))
    port.close()


def test_robots_of_one_scenario_share_one_fleet(scenario):
    a = serial.serial_for_url(url(scenario, "A"), timeout=0.5)
    b = serial.serial_for_url(url(scenario, "B"), timeout=0.5)
    assert a.fleet_host is b.fleet_host and a.fleet_host.fleet.n == 2
    a.close()
    b.close()


def test_byte_loss_and_bit_flips_are_dropped_and_counted(scenario):
    port = serial.serial_for_url(url(scenario, loss=0.002, flip=0.002), timeout=5.0)
    dec = sp.FrameDecoder()
    port.write(sp.encode(sp.Run(seq=1, run_id=9, procedure=1, direction=0, telemetry_period_ms=10)))
    got = []
    for _ in range(4000):
        got += dec.feed(port.read(1) + port.read(port.in_waiting))
        if port.fleet_host.fleet.idle() and port.fleet_host.fleet.t > 5:
            break
    assert dec.stats.dropped > 5 and dec.stats.bad_crc + dec.stats.bad_cobs > 0
    assert sum(isinstance(m, sp.Telemetry) for m in got) > 300  # most frames survive
    port.close()


def test_unplug_and_replug(scenario):
    port = serial.serial_for_url(url(scenario, unplug_at=1.0, replug_at=3.0), timeout=0.5)
    with pytest.raises(serial.SerialException, match="disconnected"):
        for _ in range(10):
            port.read(100)
    host = port.fleet_host
    assert 1.0 <= host.fleet.t < 1.6
    port.close()
    with pytest.raises(serial.SerialException, match="not present"):
        serial.serial_for_url(url(scenario, "A"))
    other = serial.serial_for_url(url(scenario, "B"), timeout=2.5)
    other.read(1)  # lets simulated time pass until the replug
    other.close()
    again = serial.serial_for_url(url(scenario), timeout=1.0)
    again.write(sp.encode(sp.HelloReq(seq=0)))
    assert read_until(again, sp.FrameDecoder(), lambda m: isinstance(m, sp.Hello))
    again.close()
    # on demand
    port = serial.serial_for_url(url(scenario, "B"), timeout=0.5)
    port.unplug()
    with pytest.raises(serial.SerialException):
        port.write(b"\x00")
    port.replug()
    port.close()


def test_1200_baud_resets_into_the_bootloader(scenario):
    port = serial.serial_for_url(url(scenario), timeout=0.5)
    port.write(sp.encode(sp.Run(seq=1, run_id=9, procedure=1, direction=0)))
    port.read(100)
    fleet = port.fleet_host.fleet
    assert fleet.firmware.mode[0] == 1
    port.baudrate = 1200
    assert fleet.firmware.mode[0] == 0  # rebooted: the run is gone
    with pytest.raises(serial.SerialException):
        port.read(1)
    port.close()


def test_realtime_clock_as_fast_as_possible(scenario):
    port = serial.serial_for_url(url(scenario, clock="realtime", speed="max"), timeout=10.0)
    dec = sp.FrameDecoder()
    port.write(sp.encode(sp.Run(seq=1, run_id=9, procedure=1, direction=0)))
    got = read_until(port, dec, lambda m: isinstance(m, sp.Event) and m.kind == 3, limit=5000)
    assert any(isinstance(m, sp.Result) for m in got)
    port.close()
    port.fleet_host.stop()


def test_pty_server(scenario):
    server = PtyServer(S.load_scenario(scenario), speed=0)
    assert set(server.paths) == {"A", "B"} and server.paths["A"].startswith("/dev/pts/")
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, kwargs={"stop": stop.is_set})
    thread.start()
    try:
        port = serial.Serial(server.paths["B"], timeout=5.0)
        port.write(sp.encode(sp.HelloReq(seq=0)))
        got = read_until(port, sp.FrameDecoder(), lambda m: isinstance(m, sp.Hello), limit=50)
        assert got[-1].robot_id == "B"
        port.close()
    finally:
        stop.set()
        thread.join()
        server.close()


def test_cli_pty_prints_one_device_per_robot(scenario, capsys):
    from odocal.simswarm.cli import main

    assert main(["pty", str(scenario), "--duration", "0.2", "--speed", "max"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["A", "B"]
    assert all(ln.split()[1].startswith("/dev/pts/") for ln in lines)
