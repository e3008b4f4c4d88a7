r"""``odocal-sim demo``: one simulated robot through every procedure, measured against the truth.

The demo is a small serial host: it opens ``sim://<robot>?scenario=...&clock=virtual`` with
pyserial, exactly as the agent opens a real robot, and drives the seed's experiment on one
robot:

1. baseline with the datasheet parameters: linear test (D vs the printed 500 mm) and UMBmark
   (CW and CCW end errors, measured by the simulated operator with ruler noise);
2. calibration circuit runs in both directions; the seed's equations on the reported segments:

   .. math::

       R_i = \frac{C d}{2\pi\,\Delta e_i}\ \text{(eq. 2, first straight)},\qquad
       L = \left|\frac{\pi(\Delta e_l R_l - \Delta e_r R_r)}{\alpha C}\right|\ \text{(eq. 3)}

   Eq. 3 is applied from the turn's entry tick to the last tick (turn plus second straight),
   where the heading change is exactly :math:`\alpha = \pi` because both ticks lie on
   straights. On the turn section alone it is not: the outer sensors that see the ticks sit
   ahead of the axle, so at the exit tick the robot has turned well short of π (see
   :func:`odocal.simswarm.detection.steady_arc_turn`);
3. the calibrated parameters written with ``ParamsSet`` (EEPROM), then the tests again.

Every number the robot reports comes over the serial protocol; the truth (true dimensions,
the operator's measurements) is read from the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import serial
from rich.console import Console
from rich.table import Table

from odocal.schemas import serial_protocol as sp
from odocal.simswarm import transport


@dataclass
class Host:
    """A minimal serial host: numbered requests, messages collected per run."""

    port: serial.SerialBase
    decoder: sp.FrameDecoder = field(default_factory=sp.FrameDecoder)
    seq: sp.SeqCounter = field(default_factory=sp.SeqCounter)
    inbox: list = field(default_factory=list)

    def send(self, cls: type, **fields: int) -> int:
        """Frame and write one ``cls`` request with the next sequence number; returns it."""
        seq = self.seq()
        self.port.write(sp.encode(cls(seq=seq, **fields)))
        return seq

    def pump(self) -> None:
        """Wait for bytes (up to the port's timeout) and decode what arrived into the inbox."""
        data = self.port.read(1)
        if data:
            data += self.port.read(self.port.in_waiting)
        self.inbox += self.decoder.feed(data)

    def wait(
        self, pred: Callable[[sp.RobotMessage], bool], limit: int = 100_000
    ) -> sp.RobotMessage:
        """The first message matching ``pred`` (earlier ones are dropped)."""
        for _ in range(limit):
            for k, m in enumerate(self.inbox):
                if pred(m):
                    del self.inbox[: k + 1]
                    return m
            self.pump()
        raise TimeoutError("no answer from the robot")

    def hello(self) -> sp.Hello:
        """Ask the robot who it is."""
        self.send(sp.HelloReq)
        return self.wait(lambda m: isinstance(m, sp.Hello))

    def run(self, run_id: int, **fields: int) -> list:
        """One run; returns every message of it (Accept .. run_end/run_abort)."""
        self.inbox.clear()
        self.send(sp.Run, run_id=run_id, **fields)
        got: list = []
        while True:
            self.pump()
            got += self.inbox
            self.inbox = []
            if any(
                isinstance(m, sp.Event) and m.run_id == run_id and m.kind in (3, 4) for m in got
            ):
                return got
            if any(isinstance(m, sp.Reject) for m in got):
                raise RuntimeError(f"run rejected: {got}")

    def set_params(self, version: int, rl: float, rr: float, hl: float, c: float) -> sp.Params:
        """Write parameters (mm, counts per revolution) to EEPROM; the robot's answer."""
        ref = self.send(
            sp.ParamsSet,
            version=version,
            wheel_radius_left_um=round(rl * 1000),
            wheel_radius_right_um=round(rr * 1000),
            half_wheelbase_um=round(hl * 1000),
            counts_per_rev_milli=round(c * 1000),
        )
        return self.wait(lambda m: isinstance(m, sp.Params | sp.Error) and m.ref_seq == ref)


def _of(msgs: list, cls: type) -> list:
    return [m for m in msgs if isinstance(m, cls)]


def seed_equations(
    segments: list[list[sp.Segment]], d_mm: float, counts_per_rev: float
) -> tuple[float, float, float, np.ndarray]:
    """Eq. 2 on the first straight, eq. 3 from the turn's entry tick to the last tick.

    Returns the means ``R_l, R_r, L`` and the per-run ``(R_l, R_r, L)`` rows.
    """
    c = counts_per_rev
    radii = np.array(
        [
            [
                c * d_mm / (2 * math.pi * s[0].delta_left),
                c * d_mm / (2 * math.pi * s[0].delta_right),
            ]
            for s in segments
        ]
    )
    rl, rr = radii.mean(axis=0)
    wheel_l = np.array([s[1].delta_left + s[2].delta_left for s in segments])
    wheel_r = np.array([s[1].delta_right + s[2].delta_right for s in segments])
    half = np.abs(math.pi * (wheel_l * rl - wheel_r * rr) / (math.pi * c))
    rows = np.column_stack([radii, half])
    return float(rl), float(rr), float(half.mean()), rows


def section_paths(event_truth: list, robot: int) -> list[list[tuple[float, float]]]:
    """Per circuit run, the true (left, right) wheel paths of each section (mm).

    A section runs from the first tick edge of one crossing to the first of the next; its
    ``Segment`` is sent at the closing edge, so the opening edge is the tick event whose counts
    are the closing counts minus the segment's deltas.
    """
    out: list[list[tuple[float, float]]] = []
    ticks: list = []
    for e in event_truth:
        if e.robot != robot:
            continue
        m = e.message
        if isinstance(m, sp.Event) and m.kind == sp.EventKind.RUN_START:
            out.append([])
            ticks = []
        elif isinstance(m, sp.Event) and m.kind == sp.EventKind.TICK:
            ticks.append(e)
        elif isinstance(m, sp.Segment) and ticks:
            close = ticks[-1]
            cl = close.message.counts_left - m.delta_left
            cr = close.message.counts_right - m.delta_right
            start = next(
                t for t in ticks if (t.message.counts_left, t.message.counts_right) == (cl, cr)
            )
            out[-1].append(
                (close.path_mm[0] - start.path_mm[0], close.path_mm[1] - start.path_mm[1])
            )
    return out


class _Session:
    """The demo's runs on one robot: its serial host, and the fleet for the operator's ruler."""

    def __init__(self, host: Host, port: serial.SerialBase, console: Console, runs: int) -> None:
        self.host, self.port, self.console, self.runs = host, port, console, runs
        self.fleet = port.fleet_host.fleet
        self.run_id = 0

    def run(self, **f: int) -> list:
        self.run_id += 1
        with self.console.status(f"run {self.run_id}: {f}", spinner="dots"):
            return self.host.run(self.run_id, telemetry_period_ms=0, **f)

    def linear(self) -> np.ndarray:
        """Reported distances (mm) of ``runs`` linear tests, alternating direction."""
        return np.array(
            [
                _of(self.run(procedure=1, direction=k % 2), sp.Result)[0].distance_um / 1000
                for k in range(self.runs)
            ]
        )

    def umbmark(self) -> dict[int, np.ndarray]:
        """Measured end poses (x, y, θ) per direction of ``runs`` UMBmark tests each."""
        fleet, port = self.fleet, self.port
        out: dict[int, list] = {0: [], 1: []}
        for k in range(2 * self.runs):
            d = k % 2
            before = len(fleet.measurements)
            self.run(procedure=2, direction=d, laps=2)
            port.timeout = 0.1  # virtual clock: a read timeout lets 0.1 simulated s pass
            while len(fleet.measurements) == before:  # the operator comes with the ruler
                port.read(1)
            port.timeout = 600.0
            m = fleet.measurements[-1]
            out[d].append((m.x_mm, m.y_mm, m.theta_deg))
        return {d: np.array(v) for d, v in out.items()}


def _sections_table(segs: list, paths: list, truth) -> Table:
    t = Table(title="Circuit sections: encoder counts × 2πR/C (true R, C) vs true wheel paths (mm)")
    for col in ("section", "runs", "left enc", "left true", "right enc", "right true"):
        t.add_column(col, justify="right")
    k_l = 2 * math.pi * truth.wheel_radius_left_mm / truth.counts_per_rev
    k_r = 2 * math.pi * truth.wheel_radius_right_mm / truth.counts_per_rev
    for k, name in enumerate(("0 straight", "1 turn", "2 straight")):
        enc = np.array([[s[k].delta_left * k_l, s[k].delta_right * k_r] for s in segs])
        true = np.array([p[k] for p in paths if len(p) == 3])
        d = [r % 2 for r in range(len(segs))]
        for direction in (0, 1):
            rows_d = [j for j in range(len(segs)) if d[j] == direction]
            e = enc[rows_d].mean(axis=0)
            tr = true[rows_d].mean(axis=0) if len(true) == len(segs) else (math.nan, math.nan)
            t.add_row(
                f"{name} {'CW' if direction else 'CCW'}", str(len(rows_d)),
                f"{e[0]:.2f}", f"{tr[0]:.2f}", f"{e[1]:.2f}", f"{tr[1]:.2f}",
            )  # fmt: skip
    return t


def _dimensions_table(hello: sp.Hello, cal: tuple, rows: np.ndarray, truth) -> Table:
    rl, rr, hl = cal
    t = Table(title="Dimensions: seed eq. (2)/(3) on the circuit vs the truth (mm)")
    for col in ("", "R left", "R right", "L (half-wheelbase)"):
        t.add_column(col, justify="right")
    t.add_row(
        "datasheet (firmware start)", "16.000", "16.000", f"{hello.half_wheelbase_um / 1000:.3f}"
    )
    t.add_row(f"calibrated (mean of {len(rows)} runs)", f"{rl:.3f}", f"{rr:.3f}", f"{hl:.3f}")
    t.add_row("  run-to-run sd", *(f"{v:.3f}" for v in rows.std(axis=0)))
    t.add_row(
        "truth",
        f"{truth.wheel_radius_left_mm:.3f}",
        f"{truth.wheel_radius_right_mm:.3f}",
        f"{truth.half_wheelbase_mm:.3f}",
    )
    return t


def _linear_table(strip, runs: int, base: np.ndarray, cal: np.ndarray, truth, radii: tuple):
    expect = strip.length_mm * strip.scale
    t = Table(title=f"Linear test: reported D − {strip.length_mm:g} mm ({runs} runs)")
    for col in ("", "mean error", "sd", "expected from truth"):
        t.add_column(col, justify="right")
    rbar = 0.5 * (truth.wheel_radius_left_mm + truth.wheel_radius_right_mm)
    t.add_row(
        "datasheet",
        f"{(base - strip.length_mm).mean():+.2f}",
        f"{base.std():.2f}",
        f"{expect * 16.0 / rbar - strip.length_mm:+.2f}",
    )
    t.add_row(
        "calibrated",
        f"{(cal - strip.length_mm).mean():+.2f}",
        f"{cal.std():.2f}",
        f"{expect * 0.5 * (radii[0] + radii[1]) / rbar - strip.length_mm:+.2f}",
    )
    return t


def _umbmark_table(runs: int, base: dict, cal: dict) -> Table:
    t = Table(title=f"UMBmark 2 laps, end pose measured by ruler ({runs} runs per direction)")
    for col in ("", "dir", "x mm", "y mm", "θ deg", "|r| mm"):
        t.add_column(col, justify="right")
    for name, res in (("datasheet", base), ("calibrated", cal)):
        for d, label in ((1, "CW"), (0, "CCW")):
            m = res[d].mean(axis=0)
            t.add_row(
                name,
                label,
                f"{m[0]:+.1f}",
                f"{m[1]:+.1f}",
                f"{m[2]:+.2f}",
                f"{np.hypot(res[d][:, 0], res[d][:, 1]).mean():.1f}",
            )
    return t


def _separation(res: dict[int, np.ndarray]) -> float:
    """Distance between the mean CCW and CW end positions, mm."""
    return float(np.hypot(*(res[0][:, :2].mean(0) - res[1][:, :2].mean(0))))


def run_demo(
    scenario: str = "seed-fleet",
    robot: str = "A",
    runs: int = 2,
    console: Console | None = None,
) -> dict[str, float]:
    """Run the demo and print its tables; returns the headline numbers."""
    con = console or Console()
    url = f"sim://{robot}?scenario={scenario}&clock=virtual"
    port = serial.serial_for_url(url, timeout=600.0)  # virtual clock: simulated seconds
    host = Host(port)
    demo = _Session(host, port, con, runs)
    fleet = demo.fleet
    i = fleet.robot(robot)
    truth = fleet.truths[i]
    hello = host.hello()
    c_fw = hello.counts_per_rev_milli / 1000
    con.print(
        f"[bold]odocal-sim demo[/bold]: robot [cyan]{hello.robot_id}[/cyan] firmware "
        f"{hello.firmware_version}, scenario {scenario!r} (seed {fleet.scenario.seed}), via {url}"
    )
    strip, circuit = fleet.tracks[1], fleet.tracks[0]
    base_lin, base_umb = demo.linear(), demo.umbmark()
    fleet.truth.record_events = True  # the simulator notes the true wheel paths at each frame
    segs = [_of(demo.run(procedure=0, direction=k % 2), sp.Segment) for k in range(2 * runs)]
    fleet.truth.record_events = False
    paths = section_paths(fleet.truth.events, i)
    rl, rr, hl, rows = seed_equations(segs, circuit.straight_mm, c_fw)
    stored = host.set_params(1, rl, rr, hl, c_fw)
    cal_lin, cal_umb = demo.linear(), demo.umbmark()
    port.close()

    con.print(_sections_table(segs, paths, truth))
    con.print(_dimensions_table(hello, (rl, rr, hl), rows, truth))
    if isinstance(stored, sp.Params):
        con.print(f"ParamsSet -> robot stores version {stored.version} (EEPROM)")
    con.print(_linear_table(strip, runs, base_lin, cal_lin, truth, (rl, rr)))
    con.print(_umbmark_table(runs, base_umb, cal_umb))
    con.print(f"simulated time {fleet.t:.0f} s")
    return {
        "linear_error_mm_datasheet": float((base_lin - strip.length_mm).mean()),
        "linear_error_mm_calibrated": float((cal_lin - strip.length_mm).mean()),
        "umbmark_cluster_separation_mm_datasheet": _separation(base_umb),
        "umbmark_cluster_separation_mm_calibrated": _separation(cal_umb),
        "R_left": rl,
        "R_right": rr,
        "L": hl,
    }


transport.register()
