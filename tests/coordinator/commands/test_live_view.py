"""run-fleet's terminal display: the table per robot under the bar, logs above it, the plan's
ETA; on a real rich console (and, slow, a real campaign on a pseudo-terminal)."""

from __future__ import annotations

import io
import logging
import os
import pty
import subprocess
import sys
import time

import pytest
from rich.console import Console

from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.progress import Progress
from odocal.coordinator.campaign.schedule import NO_PEOPLE, Eta, schedule
from odocal.coordinator.commands.live_view import LiveView, rows, table


def _progress(n: int) -> Progress:
    p = Progress(runs_total=10 * n)
    for i in range(n):
        p.planned(f"r{i:02d}", 10, [])
        p.set_phase(f"r{i:02d}", "baseline")
    return p


def _console(height: int = 30) -> tuple[Console, io.StringIO]:
    out = io.StringIO()
    return Console(file=out, force_terminal=True, width=120, height=height), out


def test_the_rows_that_fit_put_problems_first_then_the_robots_driving() -> None:
    p = _progress(10)
    p.trying("r05", "umbmark cw", "square #1", 1)
    p.trying("r07", "linear ccw", "strip #1", 2)
    p.problem("r07", "aborted: line_lost")
    shown, more = rows(p.snapshot(), 4)
    assert [r for r, _ in shown] == ["r00", "r05", "r07"] and more == 7
    shown, more = rows(p.snapshot(), 10)
    assert len(shown) == 10 and more == 0
    assert table(p.snapshot(), 3) is None  # too small a terminal: the bar alone


def test_the_table_says_phase_run_track_tries_and_the_last_problem() -> None:
    cfg = CampaignConfig(linear_runs=2, umbmark_runs_per_direction=1, circuit_runs_per_direction=1)
    plan = schedule(cfg, ["r00", "r01"], NO_PEOPLE)
    console, out = _console()
    view = LiveView(Eta(plan), console)
    p = _progress(2)
    p.run_done("r00", plan.robots[0].runs[0].spec.run_id)
    p.trying("r00", "linear ccw", "strip #1", 2)
    p.problem("r00", "aborted: line_lost")
    view.update(p)
    console.print(view.render())
    text = out.getvalue()
    for word in (
        "robot",
        "phase",
        "run",
        "track",
        "tries",
        "last problem",
        "r01",
        "strip #1",
        "linear ccw (try 2)",
        "aborted: line_lost",
        "2/10",
        "left ~",
        "plan 0:",
    ):
        assert word in text, word  # fmt: skip


def test_log_records_go_above_the_display_and_the_handlers_come_back(capsys) -> None:
    """The root logger's stderr handler is swapped for the console's while the display is on:
    the record is printed by the console (above its live display), not on stderr."""
    root = logging.getLogger()
    mine = logging.StreamHandler(sys.stderr)
    root.addHandler(mine)
    console, out = _console()
    try:
        with LiveView(None, console) as view:
            view.update(_progress(3))
            assert mine not in root.handlers
            logging.getLogger("odocal.test").error("a line for the log")
        assert mine in root.handlers and view.handler is None
        logging.getLogger("odocal.test").error("after")
    finally:
        root.removeHandler(mine)
    assert "a line for the log" in out.getvalue()
    err = capsys.readouterr().err
    assert "a line for the log" not in err and "after" in err


@pytest.mark.slow
def test_a_campaign_on_a_terminal_shows_the_table_and_logs_above_it(tmp_path) -> None:
    """``run-fleet --sim 3`` on a pseudo-terminal of 40 rows: the screen shows the table with
    every robot, and the info log lines."""
    leader, follower = pty.openpty()
    env = {**os.environ, "COLUMNS": "120", "LINES": "40"}
    cmd = [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--sim", "3",
           "--linear-runs", "2", "--umbmark-runs", "1", "--circuit-runs", "1", "--rerun", "off",
           "--telemetry-ms", "0", "--out-dir", str(tmp_path), "--log-level", "info"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=follower, stdout=follower, stderr=follower, env=env)
    os.close(follower)
    chunks = []
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            data = os.read(leader, 65536)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=30)
    os.close(leader)
    screen = b"".join(chunks).decode(errors="replace")
    assert proc.returncode == 0, screen[-2000:]
    assert "last problem" in screen and "left ~" in screen
    assert all(f"r0{i}" in screen for i in range(3))
    assert "INFO odocal.coordinator.fleet_bus: robot r00 joined" in screen
    assert "3/3 robots calibrated" in screen
