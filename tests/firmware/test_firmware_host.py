"""The 3pi+ firmware: host build and unit tests, AVR build size limits, and conformance with the
simulator's firmware model.

* ``make -C firmware host-test`` compiles the portable C++ core with g++ and runs its unit tests
  (golden serial vectors, params store, procedures against a kinematic plant).
* ``make -C firmware`` builds the AVR image with Debian's toolchain and enforces the flash and
  static-RAM limits.
* Conformance: the host-compiled core (``firmware/build/host/core_cli``) and
  :class:`odocal.simswarm.firmware.Firmware` are driven side by side, each closing the loop
  through an identical deterministic plant written here, with the same host requests at the same
  control steps. Their serial output must agree: the same messages in the same order, equal
  protocol replies, and segment counts, durations and result poses within small tolerances
  (the core computes in 32-bit float as the AVR does, the simulator in float64, so the two
  closed loops drift apart by a few encoder counts over a run).

Tests skip, saying why, when g++/make (or avr-gcc and the Arduino core) are missing.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp
from odocal.schemas import tracks as T
from odocal.schemas.station import Station
from odocal.simswarm.ink import track_coverage

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
CORE_CLI = FIRMWARE / "build" / "host" / "core_cli"
ARDUINO_CORE = Path("/usr/share/arduino/hardware/arduino/avr")
FLASH_LIMIT, RAM_LIMIT = 26624, 2048

HOST_TOOLS = [t for t in ("g++", "make") if shutil.which(t) is None]
AVR_MISSING = [t for t in ("avr-gcc", "avr-g++", "avr-objcopy", "avr-size") if not shutil.which(t)]
if not ARDUINO_CORE.is_dir():
    AVR_MISSING.append(str(ARDUINO_CORE))

needs_host = pytest.mark.skipif(
    bool(HOST_TOOLS), reason=f"host firmware build needs {', '.join(HOST_TOOLS)} (not found)"
)
needs_avr = pytest.mark.skipif(
    bool(AVR_MISSING),
    reason="AVR build needs Debian's gcc-avr, avr-libc and arduino-core-avr; missing: "
    + ", ".join(AVR_MISSING),
)


def _make(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    jobs = f"-j{min(8, os.cpu_count() or 1)}"
    return subprocess.run(
        ["make", "-C", str(FIRMWARE), jobs, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# ----------------------------------------------------------------------------- host build
@pytest.fixture(scope="module")
def host_build() -> Path:
    if HOST_TOOLS:
        pytest.skip(f"host firmware build needs {', '.join(HOST_TOOLS)} (not found)")
    r = _make("host-build")
    assert r.returncode == 0, r.stdout + r.stderr
    return CORE_CLI


@needs_host
def test_host_unit_tests_pass(host_build):
    r = _make("host-test")
    print(r.stdout[-3000:])
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-3000:]
    m = re.search(r"(\d+) tests, (\d+) checks, (\d+) failures", r.stdout)
    assert m, r.stdout[-2000:]
    tests, checks, failures = map(int, m.groups())
    assert failures == 0
    assert tests >= 40 and checks >= 1000
    assert "golden_valid_vectors_roundtrip" in r.stdout
    assert "golden_invalid_vectors_rejected" in r.stdout


# ------------------------------------------------------------------------------ AVR build
def _avr_size(*args: str) -> tuple[int, int, str]:
    r = _make(*args)
    out = r.stdout + r.stderr
    m = re.search(r"flash (\d+) B .* static RAM (\d+) B", out)
    assert m, out[-3000:]
    return int(m.group(1)), int(m.group(2)), out if r.returncode else ""


@needs_avr
def test_avr_build_fits():
    flash, ram, failed = _avr_size()
    print(f"odocal3pi (standard): flash {flash} B, static RAM {ram} B")
    assert not failed, failed[-3000:]
    assert flash <= FLASH_LIMIT and ram <= RAM_LIMIT
    hexfile = FIRMWARE / "build" / "odocal3pi.hex"
    assert hexfile.is_file() and hexfile.read_text().startswith(":")


@needs_avr
@pytest.mark.slow
@pytest.mark.parametrize("edition", [1, 2], ids=["turtle", "hyper"])
def test_avr_build_other_editions(edition, tmp_path):
    flash, ram, failed = _avr_size(f"EDITION={edition}", f"BUILD={tmp_path}")
    print(f"odocal3pi (edition {edition}): flash {flash} B, static RAM {ram} B")
    assert not failed, failed[-3000:]
    assert flash <= FLASH_LIMIT and ram <= RAM_LIMIT


# -------------------------------------------------------------------------- co-simulation
SENSOR_FORWARD = 38.0  # the scenario defaults ([sensors]): what the firmware is built for
SENSOR_LATERAL = (24.0, 9.5, 0.0, -9.5, -24.0)
FOOTPRINT = 3.0
PERIOD_MS = 10


class Plant:
    """A deterministic differential-drive robot: first-order motors, integer encoders, exact arcs.

    The same rules as ``firmware/tests/plant.cpp`` (and the simulator's physics without noise):
    command ``u`` sets a wheel speed ``k u`` (``k = v_top / (400 R_nom)``) reached with time
    constant ``tau``; counts are the floor of the fractional encoder position.
    """

    def __init__(self, track, pose, radii=(16.0, 16.0), half_wheelbase=42.7, cpr=358.331):
        self.track = track
        self.x, self.y, self.th = (float(v) for v in pose)
        self.radii = radii
        self.half_wheelbase = half_wheelbase
        self.cpr = cpr
        self.k = 1500.0 / (400.0 * 16.0)
        self.tau = 0.05
        self.w = [0.0, 0.0]
        self.phi = [0.0, 0.0]
        self.phase = [0.25, 0.6]
        self.blocked = False

    def step(self, cmd, dt: float) -> None:
        d = [0.0, 0.0]
        for i in range(2):
            target = 0.0 if self.blocked else self.k * float(cmd[i])
            dw = (target - self.w[i]) * (1.0 - math.exp(-dt / self.tau))
            dphi = (self.w[i] + 0.5 * dw) * dt
            self.w[i] += dw
            self.phi[i] += dphi
            d[i] = self.radii[i] * dphi
        s = 0.5 * (d[0] + d[1])
        dth = (d[1] - d[0]) / (2.0 * self.half_wheelbase)
        u = 0.5 * dth
        chord = s if abs(u) < 1e-12 else s * math.sin(u) / u
        self.x += chord * math.cos(self.th + u)
        self.y += chord * math.sin(self.th + u)
        self.th += dth

    def _enc(self, i: int) -> float:
        return self.cpr * self.phi[i] / (2 * math.pi) + self.phase[i]

    def counts(self) -> list[int]:
        return [math.floor(self._enc(0)), math.floor(self._enc(1))]

    def edge_age(self, max_age: float) -> list[float]:
        out = []
        for i in range(2):
            e = self._enc(i)
            frac = e - math.floor(e)
            rate = self.w[i] * self.cpr / (2 * math.pi)
            if rate < 0:
                frac = 1.0 - frac
            out.append(max_age if rate == 0 else min(frac / abs(rate), max_age))
        return out

    def readings(self) -> list[int]:
        if self.track is None:
            return [0] * 5
        c, s = math.cos(self.th), math.sin(self.th)
        pts = np.array(
            [
                [self.x + SENSOR_FORWARD * c - y * s, self.y + SENSOR_FORWARD * s + y * c]
                for y in SENSOR_LATERAL
            ]
        )
        return [int(v) for v in np.rint(1000.0 * track_coverage(self.track, pts, FOOTPRINT))]


class CoreProcess:
    """The host-compiled firmware core (``core_cli``) behind a pipe."""

    def __init__(self, exe: Path) -> None:
        self.p = subprocess.Popen(
            [str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )

    def command(self, line: str) -> tuple[list[bytes], tuple[int, int] | None]:
        assert self.p.stdin and self.p.stdout
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()
        frames, cmd = [], None
        while True:
            out = self.p.stdout.readline().strip()
            if out == "ok":
                return frames, cmd
            if out.startswith("tx "):
                frames.append(bytes.fromhex(out[3:]))
            elif out.startswith("cmd "):
                a, b = out[4:].split()
                cmd = (int(a), int(b))
            else:
                raise AssertionError(f"core_cli: {out!r}")

    def close(self) -> None:
        if self.p.poll() is None:
            assert self.p.stdin
            self.p.stdin.write("quit\n")
            self.p.stdin.flush()
            self.p.wait(timeout=5)


class CoSim:
    """simswarm's Firmware and the C++ core, each with its own identical plant, in lockstep."""

    def __init__(self, exe: Path, track=None, pose=(0.0, 0.0, 0.0), **body) -> None:
        from odocal.simswarm import firmware
        from odocal.simswarm import sensors as SN

        geometry = SN.SensorGeometry(
            forward_mm=(SENSOR_FORWARD,) * 5,
            lateral_mm=SENSOR_LATERAL,
            footprint_radius_mm=(FOOTPRINT,) * 5,
        )
        self.fw = firmware.Firmware(
            ["r01"], firmware.FirmwareConfig(geometry=geometry), P.datasheet()
        )
        self.plants = (Plant(track, pose, **body), Plant(track, pose, **body))
        self.core = CoreProcess(exe)
        self.decoder = sp.FrameDecoder()  # reads the core's frames (the agent's view)
        self.host_decoder = sp.FrameDecoder()  # the simulated robot's receiver
        self.py: list = []  # messages from the Python firmware
        self.cc: list = []  # messages from the C++ core
        self.commands: list[tuple[tuple[int, int], tuple[int, int]]] = []
        self.k = 0
        self.button_steps: set[int] = set()
        self.press_at = -1
        # the same EEPROM contents (robot id and datasheet parameters, provisioned by the sim)
        self.core.command(f"eeprom 0 {bytes(self.fw.eeprom[0].data[:64]).hex()}")
        c = self.plants[0].counts()
        self.fw.boot(0, 0, np.array(c, dtype=np.int64))
        self._collect(self.core.command(f"boot 0 {c[0]} {c[1]}")[0])

    def _collect(self, frames: list[bytes]) -> None:
        for f in frames:
            assert len(f) <= sp.MAX_FRAME_BYTES
        got = self.decoder.feed(b"".join(frames))
        assert len(got) == len(frames), f"core frames rejected by the Python codec: {frames}"
        assert self.decoder.stats.dropped == 0
        self.cc.extend(got)
        self.py.extend(self.fw.out[0])
        self.fw.out[0].clear()

    def send(self, msg) -> None:
        frame = sp.encode(msg)
        self.send_bytes(frame)

    def send_bytes(self, data: bytes) -> None:
        st = self.host_decoder.stats
        before = {k: getattr(st, k) for k in ("oversize", "bad_cobs", "truncated", "bad_crc")}
        before.update(unknown_type=st.unknown_type, bad_payload=st.bad_payload)
        for m in self.host_decoder.feed(data):
            self.fw.receive(0, m, self.k)
        for kind, v in before.items():
            for _ in range(getattr(st, kind) - v):
                self.fw.frame_error(0, kind)
        self._collect(self.core.command(f"rx {self.k * PERIOD_MS} {data.hex()}")[0])

    def press_button(self) -> None:
        """Button A: the core sees it held for 50 ms from now (a run waiting for it starts on
        release); the simulator, whose button is an instant, gets the press at the release."""
        self.button_steps = set(range(self.k, self.k + 5))
        self.press_at = self.k + 5

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            k = self.k
            t = k * PERIOD_MS
            p_py, p_cc = self.plants
            if k == self.press_at:
                self.fw.press_button(0, k)
            cmd_py = self.fw.control(
                k,
                np.array(p_py.counts(), dtype=np.int64).reshape(2, 1),
                np.array(p_py.edge_age(PERIOD_MS / 1000), float).reshape(2, 1),
                np.array([p_py.readings()], float),
            )
            cmd_py = (int(cmd_py[0, 0]), int(cmd_py[1, 0]))
            cl, cr = p_cc.counts()
            al, ar = (round(a * 1e6) for a in p_cc.edge_age(PERIOD_MS / 1000))
            sens = " ".join(str(v) for v in p_cc.readings())
            button = 1 if k in self.button_steps else 0
            frames, cmd_cc = self.core.command(
                f"step {t} {t * 1000} {cl} {cr} {al} {ar} {sens} {button} 65535"
            )
            self._collect(frames)
            self.commands.append((cmd_py, cmd_cc))
            for _ in range(2):
                p_py.step(cmd_py, 0.005)
                p_cc.step(cmd_cc, 0.005)
            self.k += 1

    def run_until_idle(self, max_s: float) -> None:
        for _ in range(int(max_s * 1000 / PERIOD_MS)):
            self.step()
            last = self.py[-1] if self.py else None
            ended = isinstance(last, sp.Event) and last.kind in (
                sp.EventKind.RUN_END,
                sp.EventKind.RUN_ABORT,
            )
            if self.fw.mode[0] == 0 and ended:
                # let the core finish too (it may end a step or two later)
                for _ in range(50):
                    if self._core_done():
                        return
                    self.step()
                return

    def _core_done(self) -> bool:
        return any(
            isinstance(m, sp.Event) and m.kind in (sp.EventKind.RUN_END, sp.EventKind.RUN_ABORT)
            for m in self.cc[-3:]
        )

    def close(self) -> None:
        self.core.close()


def shape(msgs) -> list[tuple]:
    """Messages as comparable keys: type and the fields that must agree exactly (no telemetry,
    no tick events: their number depends on whether both outer sensors rise in one period)."""
    out = []
    for m in msgs:
        if isinstance(m, sp.Telemetry | sp.Crossing):  # crossings: see assert_crossings_agree
            continue
        if isinstance(m, sp.Event):
            if m.kind == sp.EventKind.TICK:
                continue
            out.append(("Event", m.run_id, m.kind, m.arg))
        elif isinstance(m, sp.Segment):
            out.append(("Segment", m.run_id, m.index, m.kind))
        elif isinstance(m, sp.Result):
            out.append(("Result", m.run_id, m.procedure, m.status, m.n_segments))
        elif isinstance(m, sp.Hello):
            fields = [f for f in m.__struct_fields__ if f not in ("seq", "firmware_version")]
            out.append(("Hello", *(getattr(m, f) for f in fields)))
        else:
            out.append((type(m).__name__, *(getattr(m, f) for f in m.__struct_fields__[1:])))
    return out


def of(msgs, cls, kind=None):
    return [m for m in msgs if isinstance(m, cls) and (kind is None or m.kind == kind)]


def assert_run_conforms(cs: CoSim, counts_tol: int = 4, time_tol_ms: int = 60) -> None:
    """Same message sequence; numbers within the float32-vs-float64 drift of the closed loops."""
    assert shape(cs.cc) == shape(cs.py)
    for seq_of in (cs.cc, cs.py):  # each sender's seq counts up by one
        seqs = [m.seq for m in seq_of]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for a, b in zip(of(cs.cc, sp.Segment), of(cs.py, sp.Segment), strict=True):
        assert abs(a.delta_left - b.delta_left) <= counts_tol, (a, b)
        assert abs(a.delta_right - b.delta_right) <= counts_tol, (a, b)
        assert abs(a.duration_ms - b.duration_ms) <= time_tol_ms, (a, b)
    for a, b in zip(of(cs.cc, sp.Result), of(cs.py, sp.Result), strict=True):
        assert abs(a.x_um - b.x_um) <= 3000 and abs(a.y_um - b.y_um) <= 3000, (a, b)
        assert abs(a.theta_urad - b.theta_urad) <= 20000, (a, b)
        assert abs(a.distance_um - b.distance_um) <= 1500, (a, b)
    for kind in (sp.EventKind.RUN_END, sp.EventKind.RUN_ABORT):
        for a, b in zip(of(cs.cc, sp.Event, kind), of(cs.py, sp.Event, kind), strict=True):
            # (the simulator checks the line-lost timer only every 5 periods; phase changes
            # may each come a period apart, so long runs get 0.2 % more)
            assert abs(a.t_ms - b.t_ms) <= max(time_tol_ms, 40) + 0.002 * b.t_ms, (a, b)
    assert_crossings_agree(cs, counts_tol)
    ticks_cc, ticks_py = of(cs.cc, sp.Event, 1), of(cs.py, sp.Event, 1)
    assert abs(len(ticks_cc) - len(ticks_py)) <= 2
    tm_cc, tm_py = of(cs.cc, sp.Telemetry), of(cs.py, sp.Telemetry)
    assert abs(len(tm_cc) - len(tm_py)) <= 2
    for a, b in zip(tm_cc, tm_py, strict=False):
        assert a.t_ms == b.t_ms
    # motor commands: identical until the loops' rounding first differs, then dithering by a
    # unit around each other (and shifted by a period around phase changes)
    n = max(1, len(cs.commands))
    same = sum(a == b for a, b in cs.commands) / n
    close = sum(abs(a[0] - b[0]) <= 2 and abs(a[1] - b[1]) <= 2 for a, b in cs.commands) / n
    print(
        f"motor commands over {n} periods: {100 * same:.1f} % identical, "
        f"{100 * close:.1f} % within 2"
    )
    assert close > 0.9


def assert_crossings_agree(cs: CoSim, counts_tol: int) -> None:
    """The same crossings (fix, line, sensor) with counts within ``counts_tol``, all between
    the run's start and its Result. Their order may differ where two sensors rise a period apart
    in one loop and in the same period in the other."""
    got = []
    for msgs in (cs.cc, cs.py):
        kinds = [type(m) for m in msgs]
        xs = [k for k, m in enumerate(msgs) if isinstance(m, sp.Crossing)]
        if xs:
            start = next(k for k, m in enumerate(msgs) if isinstance(m, sp.Event) and m.kind == 0)
            assert start < xs[0] and xs[-1] < kinds.index(sp.Result)
        got.append({(m.fix, m.line, m.sensor): m for m in msgs if isinstance(m, sp.Crossing)})
    cc, py = got
    assert sorted(cc) == sorted(py)
    for key, a in cc.items():
        b = py[key]
        assert a.run_id == b.run_id
        assert abs(a.counts_left - b.counts_left) <= counts_tol, (a, b)
        assert abs(a.counts_right - b.counts_right) <= counts_tol, (a, b)


@pytest.fixture
def cosim(host_build):
    pytest.importorskip("odocal.simswarm.firmware")
    sims: list[CoSim] = []

    def make(**kw) -> CoSim:
        cs = CoSim(host_build, **kw)
        sims.append(cs)
        return cs

    yield make
    for cs in sims:
        cs.close()


@needs_host
def test_conformance_protocol_replies(cosim):
    """Requests without motion: the replies are the same messages, field for field."""
    cs = cosim()
    cs.send(sp.HelloReq(seq=1))
    cs.send(sp.HelloReq(seq=2, protocol_version=9))
    cs.send(sp.ParamsGet(seq=3))
    cs.send(sp.ParamsSet(seq=4, version=2, **_wire(16.21, 16.27, 42.95)))
    cs.send(sp.ParamsSet(seq=5, version=3, **_wire(9.0, 16.0, 42.7)))
    cs.send(sp.ParamsSet(seq=6, version=3, **_wire(16.0, 16.0, 61.0)))
    cs.send(sp.SetId(seq=7, robot_id="A-07_x"))
    cs.send(sp.HelloReq(seq=8))
    cs.send(sp.Stop(seq=9))
    cs.send(sp.Run(seq=10, run_id=5, procedure=1, direction=0, laps=3))  # bad argument
    good = sp.encode(sp.ParamsGet(seq=11))
    cs.send_bytes(good[:2] + bytes([good[2] ^ 0x20]) + good[3:])  # bad CRC
    cs.send_bytes(bytes([0x42] * 80) + b"\x00")  # oversize
    assert shape(cs.cc) == shape(cs.py)
    assert [m.seq for m in cs.cc] == [m.seq for m in cs.py]
    names = [type(m).__name__ for m in cs.cc]
    assert names == [
        "Hello",
        "Hello",
        "Reject",
        "Hello",
        "Params",
        "Params",
        "Error",
        "Error",
        "Ack",
        "Hello",
        "Ack",
        "Reject",
        "Error",
        "Error",
    ]
    assert cs.cc[-5].robot_id == "A-07_x"
    assert bytes(cs.fw.eeprom[0].data[:33]) == _core_eeprom_after(cs)


def _wire(rl: float, rr: float, hl: float) -> dict[str, int]:
    return {
        "wheel_radius_left_um": round(rl * 1000),
        "wheel_radius_right_um": round(rr * 1000),
        "half_wheelbase_um": round(hl * 1000),
        "counts_per_rev_milli": 358331,
    }


def _core_eeprom_after(cs: CoSim) -> bytes:
    """The core's EEPROM record, read back through its Hello/Params (the record is rebuilt from
    what it reports: the same layout as simswarm.eeprom)."""
    from odocal.simswarm.eeprom import Eeprom

    hello = of(cs.cc, sp.Hello)[-1]
    e = Eeprom()
    e.store(
        hello.robot_id,
        hello.params_version,
        hello.wheel_radius_left_um,
        hello.wheel_radius_right_um,
        hello.half_wheelbase_um,
        hello.counts_per_rev_milli,
    )
    return bytes(e.data[:33])


@needs_host
def test_conformance_circuit_ccw(cosim):
    cs = cosim(track=T.Circuit(), pose=(-150.0, 0.0, 0.0), radii=(16.21, 16.27))
    cs.send(sp.Run(seq=1, run_id=7, procedure=0, direction=0))
    cs.run_until_idle(90)
    assert [k[0] for k in shape(cs.cc)] == [
        "Hello",
        "Accept",
        "Event",
        "Segment",
        "Event",
        "Segment",
        "Event",
        "Segment",
        "Event",
        "Result",
        "Event",
    ]
    assert of(cs.cc, sp.Result)[0].status == 0
    assert_run_conforms(cs)


@needs_host
def test_conformance_linear(cosim):
    cs = cosim(track=T.LinearStrip(), pose=(-150.0, 0.0, 0.0), radii=(16.25, 16.25))
    cs.send(sp.Run(seq=1, run_id=70000, procedure=1, direction=0, telemetry_period_ms=50))
    cs.run_until_idle(40)
    assert of(cs.cc, sp.Result)[0].n_segments == 1
    assert_run_conforms(cs)
    d = of(cs.cc, sp.Result)[0].distance_um / 1000
    assert d == pytest.approx(500.0 * 16.0 / 16.25, abs=1.5)


@needs_host
def test_conformance_umbmark_one_lap(cosim):
    cs = cosim(track=None, half_wheelbase=43.2)
    cs.send(sp.Run(seq=1, run_id=9, procedure=2, direction=1, laps=1, telemetry_period_ms=0))
    cs.run_until_idle(120)
    assert [k[0] for k in shape(cs.cc)] == ["Hello", "Accept", "Event", "Result", "Event"]
    assert_run_conforms(cs)
    # both believe they are home, facing their start heading after a full turn clockwise
    for r in (of(cs.cc, sp.Result)[0], of(cs.py, sp.Result)[0]):
        assert abs(r.x_um) < 3000 and abs(r.y_um) < 3000
        assert r.theta_urad == pytest.approx(-2e6 * math.pi, abs=30000)


@needs_host
def test_conformance_stop_aborts(cosim):
    cs = cosim(track=T.Circuit(), pose=(-150.0, 0.0, 0.0))
    cs.send(sp.Run(seq=1, run_id=3, procedure=0, direction=0))
    cs.step(400)
    cs.send(sp.Stop(seq=2))
    cs.step(5)
    tail = [k[0] for k in shape(cs.cc)][-3:]
    assert tail == ["Ack", "Result", "Event"]
    assert of(cs.cc, sp.Event, sp.EventKind.RUN_ABORT)[0].arg == sp.AbortReason.STOP
    assert_run_conforms(cs)
    assert cs.commands[-1] == ((0, 0), (0, 0))


@needs_host
def test_conformance_line_lost(cosim):
    cs = cosim(track=T.Circuit(), pose=(-150.0, 150.0, 0.0))  # between the straights
    cs.send(sp.Run(seq=1, run_id=4, procedure=0, direction=0))
    cs.run_until_idle(5)
    assert of(cs.cc, sp.Event, sp.EventKind.RUN_ABORT)[0].arg == sp.AbortReason.LINE_LOST
    assert_run_conforms(cs, time_tol_ms=0)
    ab_cc, ab_py = (of(m, sp.Event, sp.EventKind.RUN_ABORT)[0] for m in (cs.cc, cs.py))
    assert ab_cc.t_ms == ab_py.t_ms == 500


@needs_host
@pytest.mark.slow
def test_conformance_circuit_cw_and_button(cosim):
    cs = cosim(track=T.Circuit(), pose=(-150.0, 300.0, 0.0))
    cs.send(sp.Run(seq=1, run_id=8, procedure=0, direction=1, start_on_button=1))
    cs.step(100)
    cs.press_button()
    cs.run_until_idle(90)
    names = [k[0] for k in shape(cs.cc)]
    assert names[:3] == ["Hello", "Accept", "Event"]  # waiting_button
    assert of(cs.cc, sp.Event, sp.EventKind.WAITING_BUTTON)
    assert_run_conforms(cs)


@needs_host
@pytest.mark.slow
def test_conformance_umbmark_two_laps_ccw(cosim):
    cs = cosim(track=None, radii=(16.2, 16.3))
    cs.send(sp.Run(seq=1, run_id=10, procedure=2, direction=0, laps=2, telemetry_period_ms=200))
    cs.run_until_idle(200)
    assert_run_conforms(cs)


@needs_host
def test_conformance_run_retransmission(cosim):
    """A Run repeated with the same run_id is accepted again and the run is not restarted; a
    different run_id is refused as busy."""
    cs = cosim(track=T.LinearStrip(), pose=(-150.0, 0.0, 0.0))
    cs.send(sp.Run(seq=1, run_id=21, procedure=1, direction=0, telemetry_period_ms=0))
    cs.step(50)
    cs.send(sp.Run(seq=2, run_id=21, procedure=1, direction=0, telemetry_period_ms=0))
    cs.send(sp.Run(seq=3, run_id=22, procedure=1, direction=0, telemetry_period_ms=0))
    replies = [(type(m).__name__, m.ref_seq) for m in cs.cc if isinstance(m, sp.Accept | sp.Reject)]
    assert replies == [("Accept", 1), ("Accept", 2), ("Reject", 3)]
    assert len(of(cs.cc, sp.Event, sp.EventKind.RUN_START)) == 1
    assert shape(cs.cc) == shape(cs.py)


@needs_host
def test_conformance_umbmark_target(cosim):
    """UMBmark from the pose target on the station: leg 1's start fix, the square, the search's
    end fix; the same 30 crossings from the C++ core and the model."""
    station = Station()
    x, y, th = station.umbmark_start()
    cs = cosim(track=station, pose=(x + 3.0, y - 4.0, th + 0.02), radii=(16.2, 16.3))
    cs.send(sp.Run(seq=1, run_id=11, procedure=3, direction=0, laps=1, telemetry_period_ms=0))
    cs.run_until_idle(150)
    assert [k[0] for k in shape(cs.cc)] == ["Hello", "Accept", "Event", "Result", "Event"]
    assert of(cs.cc, sp.Result)[0].status == sp.RunStatus.OK
    xs = of(cs.cc, sp.Crossing)
    assert [m.fix for m in xs] == [0] * 15 + [1] * 15
    assert_run_conforms(cs)


@needs_host
@pytest.mark.slow
def test_conformance_umbmark_target_without_the_target(cosim):
    """The station's circuit without its approach line and target: no crossings, and after the
    square the search gives up with target_not_found, in both."""
    x, y, th = Station().umbmark_start()
    cs = cosim(track=T.Circuit(), pose=(x, y, th))
    cs.send(sp.Run(seq=1, run_id=12, procedure=3, direction=1, laps=1, telemetry_period_ms=0))
    cs.run_until_idle(150)
    abort = of(cs.cc, sp.Event, sp.EventKind.RUN_ABORT)
    assert abort and abort[0].arg == sp.AbortReason.TARGET_NOT_FOUND
    assert not of(cs.cc, sp.Crossing) and not of(cs.py, sp.Crossing)
    # the search ends as a leg does, creeping the last 0.3 mm below a count: float32 and float64
    # call it done some periods apart at the same counts (every other leg's end is hidden in
    # the settling that follows it; this one ends the run)
    assert_run_conforms(cs, time_tol_ms=300)
    ends = [of(m, sp.Event, sp.EventKind.RUN_ABORT)[0] for m in (cs.cc, cs.py)]
    assert abs(ends[0].counts_left - ends[1].counts_left) <= 2
    assert abs(ends[0].counts_right - ends[1].counts_right) <= 2


@needs_host
def test_conformance_umbmark_target_bad_side(cosim):
    cs = cosim()
    cs.send(sp.Run(seq=1, run_id=13, procedure=3, direction=0, size_mm=sp.TARGET_MIN_SIDE_MM - 1))
    cs.send(sp.Run(seq=2, run_id=14, procedure=3, direction=0, laps=2, telemetry_period_ms=0))
    cs.step(3)
    assert shape(cs.cc) == shape(cs.py)
    names = [type(m).__name__ for m in cs.cc]
    assert names == ["Hello", "Reject", "Accept", "Event"]
    assert cs.cc[1].reason == sp.RejectReason.BAD_ARGUMENT


# ------------------------------------------------------------ transitions: turn_around, move
def _plants_agree(cs: CoSim, mm: float = 3.0, rad: float = 0.02) -> None:
    """Both plants (the model's and the core's) ended where the other did."""
    a, b = cs.plants
    assert abs(a.x - b.x) <= mm and abs(a.y - b.y) <= mm, (a.x, a.y, b.x, b.y)
    assert abs(a.th - b.th) <= rad, (a.th, b.th)


@needs_host
def test_conformance_turn_around(cosim):
    """turn_around on the strip: it follows the line (ticks crossed without events) to its end,
    stops and turns half a turn left; the same messages, pose and plant pose from both."""
    cs = cosim(track=T.LinearStrip(), pose=(250.0, 2.0, 0.01), radii=(16.2, 16.3))
    cs.send(
        sp.Run(seq=1, run_id=15, procedure=4, direction=0, size_mm=1000, telemetry_period_ms=200)
    )
    cs.run_until_idle(40)
    assert [k[0] for k in shape(cs.cc)] == ["Hello", "Accept", "Event", "Result", "Event"]
    for msgs in (cs.cc, cs.py):
        res = of(msgs, sp.Result)[0]
        assert res.status == sp.RunStatus.OK and res.procedure == sp.Procedure.TURN_AROUND
        assert res.theta_urad == pytest.approx(math.pi * 1e6, abs=50000)
        assert not of(msgs, sp.Event, sp.EventKind.TICK) and not of(msgs, sp.Segment)
    assert_run_conforms(cs)
    _plants_agree(cs)
    # stopped past the line's end (700 mm; the sensors 38 mm ahead), turned on the spot
    assert 690.0 < cs.plants[1].x < 725.0
    # (the odometric half turn on wheels 1.6 % larger than the 16 mm in force)
    assert cs.plants[1].th == pytest.approx(0.01 + math.pi * 16.25 / 16.0, abs=0.03)


@needs_host
def test_conformance_turn_around_aborts(cosim):
    """No line at the first sample: line_lost at once; more line than size_mm:
    line_end_not_found."""
    cs = cosim(track=T.LinearStrip(), pose=(-150.0, 40.0, 0.0))  # beside the line
    cs.send(sp.Run(seq=1, run_id=16, procedure=4, direction=1, size_mm=600))
    cs.run_until_idle(5)
    assert of(cs.cc, sp.Event, sp.EventKind.RUN_ABORT)[0].arg == sp.AbortReason.LINE_LOST
    assert_run_conforms(cs, time_tol_ms=0)
    cs = cosim(track=T.LinearStrip(), pose=(-150.0, 0.0, 0.0))
    cs.send(sp.Run(seq=1, run_id=17, procedure=4, direction=0, size_mm=250))
    cs.run_until_idle(20)
    for msgs in (cs.cc, cs.py):
        abort = of(msgs, sp.Event, sp.EventKind.RUN_ABORT)
        assert abort and abort[0].arg == sp.AbortReason.LINE_END_NOT_FOUND
        assert of(msgs, sp.Result)[0].x_um == pytest.approx(250000, abs=1500)
    assert_run_conforms(cs)


@needs_host
@pytest.mark.slow
def test_conformance_turn_around_end_and_timeouts(cosim):
    """The line's end is the line-lost condition, 500 ms after the sensors left the line: with
    size_mm between the two (the strip's end at 812 mm of travel, declared at ~847) both give up;
    a robot that cannot move times out at the same time in a turn_around and in a move."""
    cs = cosim(track=T.LinearStrip(), pose=(-150.0, 0.0, 0.0))
    cs.send(sp.Run(seq=1, run_id=18, procedure=4, direction=0, size_mm=840))
    cs.run_until_idle(30)
    for msgs in (cs.cc, cs.py):
        assert of(msgs, sp.Event, sp.EventKind.RUN_ABORT)[0].arg == (
            sp.AbortReason.LINE_END_NOT_FOUND
        )
    assert_run_conforms(cs)
    for run in (
        sp.Run(seq=1, run_id=19, procedure=4, direction=1, speed_mm_s=200, size_mm=300),
        sp.Move(seq=1, run_id=20, turn_cdeg=9000, distance_mm=300, final_turn_cdeg=-500),
    ):
        cs = cosim(track=T.LinearStrip(), pose=(-150.0, 0.0, 0.0))
        for p in cs.plants:
            p.blocked = True
        cs.send(run)
        cs.run_until_idle(60)
        ends = [of(m, sp.Event, sp.EventKind.RUN_ABORT) for m in (cs.cc, cs.py)]
        assert ends[0] and ends[1]
        assert ends[0][0].arg == ends[1][0].arg == sp.AbortReason.TIMEOUT
        assert abs(ends[0][0].t_ms - ends[1][0].t_ms) <= 10
        assert_run_conforms(cs)


@needs_host
def test_conformance_move(cosim):
    """A Move (the golden vector's: -90 deg, 250 mm, +45.5 deg) on a robot whose wheels are
    not its parameters: the same messages and odometry from both, and the plants agree."""
    cs = cosim(track=None, radii=(16.2, 16.3), half_wheelbase=43.2)
    cs.send(
        sp.Move(
            seq=1, run_id=70004, turn_cdeg=-9000, distance_mm=250, final_turn_cdeg=4550,
            telemetry_period_ms=100,
        )
    )  # fmt: skip
    cs.run_until_idle(40)
    assert [k[0] for k in shape(cs.cc)] == ["Hello", "Accept", "Event", "Result", "Event"]
    for msgs in (cs.cc, cs.py):
        res = of(msgs, sp.Result)[0]
        assert res.procedure == sp.Procedure.MOVE and res.status == sp.RunStatus.OK
        # by odometry: 250 mm along -y, then facing -44.5 deg
        assert res.x_um == pytest.approx(0, abs=2000)
        assert res.y_um == pytest.approx(-250000, abs=1500)
        assert res.theta_urad == pytest.approx(math.radians(-44.5) * 1e6, abs=10000)
    assert_run_conforms(cs)
    _plants_agree(cs)


@needs_host
def test_conformance_move_requests(cosim):
    """A Move is accepted and refused as a Run is: a Run asking for procedure 5 is a bad
    argument, a move of nothing ends at once, a Move while busy is refused, its retransmission
    accepted again; Stop aborts it."""

    def move(seq: int, run_id: int, turn: int, distance: int) -> sp.Move:
        return sp.Move(
            seq=seq, run_id=run_id, turn_cdeg=turn, distance_mm=distance, final_turn_cdeg=0,
            telemetry_period_ms=0,
        )  # fmt: skip

    cs = cosim()
    cs.send(sp.Run(seq=1, run_id=30, procedure=5, direction=0))
    cs.send(move(2, 31, 0, 0))
    cs.step(2)
    cs.send(move(3, 32, 0, 400))
    cs.step(50)
    cs.send(move(4, 32, 0, 400))
    cs.send(move(5, 33, 9000, 0))
    cs.step(50)
    cs.send(sp.Stop(seq=6))
    cs.step(3)
    assert shape(cs.cc) == shape(cs.py)
    names = [type(m).__name__ for m in cs.cc]
    assert names == [
        "Hello", "Reject", "Accept", "Event", "Result", "Event", "Accept", "Event", "Accept",
        "Reject", "Ack", "Result", "Event",
    ]  # fmt: skip
    assert cs.cc[1].reason == sp.RejectReason.BAD_ARGUMENT
    assert cs.cc[9].reason == sp.RejectReason.BUSY
    assert [m.procedure for m in of(cs.cc, sp.Result)] == [sp.Procedure.MOVE] * 2
    assert_run_conforms(cs)


@needs_host
@pytest.mark.slow
def test_conformance_station_chain(cosim):
    """The hands-off chain on the station from the person's one placement: circuit ccw,
    turn_around ccw (the cw start), circuit cw, turn_around cw (at S: the ccw start), a move
    back along the approach line; the same messages throughout."""
    station = Station()
    cs = cosim(track=station, pose=station.start_pose(), radii=(16.2, 16.3))
    runs = [
        sp.Run(seq=1, run_id=41, procedure=0, direction=0, telemetry_period_ms=0),
        sp.Run(seq=2, run_id=42, procedure=4, direction=0, size_mm=600, telemetry_period_ms=0),
        sp.Run(seq=3, run_id=43, procedure=0, direction=1, telemetry_period_ms=0),
        sp.Run(seq=4, run_id=44, procedure=4, direction=1, size_mm=600, telemetry_period_ms=0),
        sp.Move(
            seq=5, run_id=45, turn_cdeg=0, distance_mm=150, final_turn_cdeg=0,
            telemetry_period_ms=0,
        ),
    ]  # fmt: skip
    for run in runs:
        cs.send(run)
        cs.run_until_idle(90)
    results = of(cs.cc, sp.Result)
    assert [(r.run_id, r.status) for r in results] == [(41 + k, 0) for k in range(5)]
    assert [r.n_segments for r in results] == [3, 0, 3, 0, 0]
    assert_run_conforms(cs)
    _plants_agree(cs, mm=5.0, rad=0.03)
    # after the cw turn_around the robot stood near S facing +x; the move took it 150 mm on
    x_s = -station.approach_mm
    assert x_s + 100.0 < cs.plants[1].x < x_s + 200.0
    assert abs(cs.plants[1].y) < 10.0 and abs(cs.plants[1].th) < 0.1  # (+pi +pi -pi -pi)
