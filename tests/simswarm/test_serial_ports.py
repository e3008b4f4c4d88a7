"""The simulated fleet's serial ports (:mod:`odocal.simswarm.serial_ports`)."""

from __future__ import annotations

from odocal.schemas import serial_protocol as sp
from odocal.simswarm.serial_ports import SerialPorts


def test_host_bytes_are_taken_once_and_decoded_across_writes() -> None:
    ports = SerialPorts(2)
    frame = sp.encode(sp.HelloReq(seq=3))
    ports.write(1, frame[:2])
    ports.write(1, frame[2:])
    ports.write(0, b"")  # nothing written: no input
    assert ports.has_input()
    rx = ports.take_input()
    assert list(rx) == [1] and not ports.has_input() and ports.take_input() == {}
    messages, errors = ports.decode(1, bytes(rx[1]))
    assert messages == [sp.HelloReq(seq=3)] and errors == []


def test_a_frame_split_between_steps_is_still_one_frame_and_bad_frames_are_named() -> None:
    ports = SerialPorts(1)
    frame = sp.encode(sp.HelloReq(seq=1))
    assert ports.decode(0, frame[:3]) == ([], [])
    assert ports.decode(0, frame[3:]) == ([sp.HelloReq(seq=1)], [])
    messages, errors = ports.decode(0, b"\x05\x01\x02\x00")
    assert messages == [] and len(errors) == 1 and errors[0] != "frames"


def test_output_reaches_only_an_open_port_and_every_frame_the_hook() -> None:
    ports = SerialPorts(2)
    ports.connect(0)
    msg = sp.Ack(seq=1, ref_seq=2)
    boxes: list[list[sp.RobotMessage]] = [[msg], [msg]]
    ports.transmit([0, 1], boxes)
    assert boxes == [[], []] and ports.tx_pending() == {0}
    assert ports.read(0) == sp.encode(msg) and ports.read(1) == b""
    assert ports.tx_pending() == set()
    seen = []
    ports.on_frame = lambda i, m, f: seen.append((i, m, f))
    ports.transmit([0, 1], [[msg], [msg]])
    assert seen == [(0, msg, sp.encode(msg)), (1, msg, sp.encode(msg))]
    ports.connect(0, False)  # closing drops what was not read
    assert ports.read(0) == b"" and ports.tx_pending() == set()
