"""``run-fleet``'s terminal display: the progress bar with the plan's ETA, a table per robot
under it when the terminal is big enough, and every log line above it, never through it.

One :class:`rich.live.Live` on stderr renders the bar (runs over of all, elapsed, the time
left from :class:`~odocal.coordinator.campaign.schedule.Eta`, robots per phase) and the table
(robot, phase, run i/N, track, attempts, last problem), four times a second from a snapshot of
the runner's :class:`~odocal.coordinator.campaign.progress.Progress`. While it is on, the
root logger's stderr handlers are swapped for one that prints through the live console (rich
prints it above the display), and ``print`` to stdout or stderr is redirected there too. The
table shows every robot when the terminal has the rows; otherwise the robots with a problem,
then those driving, as many as fit, and how many more there are; below
:data:`MIN_TABLE_ROWS` free rows, none. A terminal prompt (the attended operator) pauses the
display (:meth:`LiveView.paused`) so the question and the typed answer stay readable.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from rich.console import Console, Group
from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as Bar
from rich.table import Table
from rich.text import Text

from odocal.coordinator.campaign.plan import CampaignConfig
from odocal.coordinator.campaign.progress import Progress, RobotState
from odocal.coordinator.campaign.schedule import Eta, LabTimes, schedule

#: Below this many rows for the table (header included), no table.
MIN_TABLE_ROWS = 4
#: Rows kept free for the bar and the log lines above it.
RESERVED_ROWS = 6


def hms(seconds: float) -> str:
    s = max(0, round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class ConsoleLogHandler(logging.Handler):
    """Log records printed through a rich console: above its live display, if any."""

    def __init__(self, console: Console, formatter: logging.Formatter | None) -> None:
        super().__init__()
        self.console = console
        self.setFormatter(formatter or logging.Formatter())

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.console.print(Text(self.format(record)), soft_wrap=True)
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def _stderr_handlers(logger: logging.Logger) -> list[logging.StreamHandler]:
    return [
        h
        for h in logger.handlers
        if isinstance(h, logging.StreamHandler) and h.stream in (sys.stderr, sys.__stderr__)
    ]


def rows(states: dict[str, RobotState], room: int) -> tuple[list[tuple[str, RobotState]], int]:
    """The robots the table shows in ``room`` rows, and how many it leaves out: all in id order
    when they fit; else those with a problem, then those driving, then the rest."""
    items = sorted(states.items())
    if len(items) <= room:
        return items, 0
    room = max(room - 1, 0)  # one row says how many more

    def rank(item: tuple[str, RobotState]) -> int:
        st = item[1]
        return 0 if st.problem and st.phase != "calibrated" else (1 if st.run else 2)

    shown = sorted(sorted(items, key=rank)[:room])
    return shown, len(items) - len(shown)


def table(states: dict[str, RobotState], room: int) -> Table | None:
    """The per-robot table in at most ``room`` rows (header included), or None."""
    if room < MIN_TABLE_ROWS or not states:
        return None
    shown, more = rows(states, room - 1)
    t = Table(box=None, pad_edge=False, expand=True, header_style="bold")
    t.add_column("robot", no_wrap=True)
    t.add_column("phase", no_wrap=True)
    t.add_column("run", no_wrap=True, justify="right")
    t.add_column("now", no_wrap=True)
    t.add_column("track", no_wrap=True)
    t.add_column("tries", no_wrap=True, justify="right")
    t.add_column("last problem", no_wrap=True, overflow="ellipsis", ratio=1)
    for rid, st in shown:
        now = st.run + (f" (try {st.attempt})" if st.attempt > 1 else "")
        style = "red" if st.phase == "failed" else ("green" if st.phase == "calibrated" else "")
        i = st.done + bool(st.run)
        run = f"{min(i, st.total)}/{st.total}" if st.total else str(i)  # adaptive: no N ahead
        t.add_row(rid, st.phase, run, now, st.track, str(st.attempts), st.problem, style=style)
    if more:
        t.add_row(f"… {more} more robots (a taller terminal shows them)", style="dim")
    return t


class LiveView:
    """The display (module docstring). ``update`` is the runner's ``on_change`` hook: it only
    feeds the ETA; the display renders from a snapshot at its own pace."""

    def __init__(self, eta: Eta | None, console: Console | None = None) -> None:
        self.console = console or Console(stderr=True)
        self.eta = eta
        self.progress: Progress | None = None
        self.fed = 0
        self.lock = threading.Lock()
        self.t0 = time.monotonic()
        self.bar = Bar(
            TextColumn("[bold]runs"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            TextColumn("{task.fields[eta]}"), TextColumn("{task.fields[phases]}"),
            console=self.console, auto_refresh=False,
        )  # fmt: skip
        self.task = self.bar.add_task("runs", total=1, eta="", phases="")
        self.live = self.new_live()
        self.swapped: list[logging.StreamHandler] = []
        self.handler: ConsoleLogHandler | None = None

    def new_live(self) -> Live:
        """A live display (a fresh one after a pause: it must not move the cursor over what was
        printed meanwhile). stdout is redirected only when it is the terminal too (a file keeps
        what is printed to it)."""
        return Live(console=self.console, get_renderable=self.render, refresh_per_second=4,
                    redirect_stdout=sys.stdout.isatty(), redirect_stderr=True)  # fmt: skip

    def update(self, p: Progress) -> None:
        with self.lock:
            self.progress = p
            if self.eta is None:
                return
            with p.lock:
                fresh = p.done_ids[self.fed :]
                self.fed = len(p.done_ids)
                failed = [r for r, phase in p.robots.items() if phase == "failed"]
            for run_id in fresh:
                self.eta.done(run_id)
            for rid in failed:
                self.eta.failed(rid)

    def render(self) -> Group:
        p = self.progress
        if p is None:
            return Group(self.bar.get_renderable())
        states = p.snapshot()
        with p.lock:
            done, total = p.runs_done, p.runs_total
        counts: dict[str, int] = {}
        for st in states.values():
            counts[st.phase] = counts.get(st.phase, 0) + 1
        phases = " ".join(f"{k}:{v}" for k, v in sorted(counts.items()))
        self.bar.update(self.task, total=max(1, total), completed=done, phases=phases,
                        eta=self.eta_text())  # fmt: skip
        room = self.console.size.height - RESERVED_ROWS
        t = table(states, room)
        return (
            Group(self.bar.get_renderable(), t)
            if t is not None
            else Group(self.bar.get_renderable())
        )

    def eta_text(self) -> str:
        if self.eta is None:
            return ""
        with self.lock:
            left = self.eta.remaining_s(time.monotonic() - self.t0)
        return f"left ~{hms(left)} (plan {hms(self.eta.duration)})"

    # --- on and off ------------------------------------------------------------------------
    def __enter__(self) -> LiveView:
        root = logging.getLogger()
        self.swapped = _stderr_handlers(root)
        formatter = self.swapped[0].formatter if self.swapped else None
        for h in self.swapped:
            root.removeHandler(h)
        self.handler = ConsoleLogHandler(self.console, formatter)
        self.handler.setLevel(min((h.level for h in self.swapped), default=logging.NOTSET))
        root.addHandler(self.handler)
        self.t0 = time.monotonic()
        self.live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """The display off, the log handlers back (idempotent)."""
        if self.handler is None:
            return
        self.live.stop()
        root = logging.getLogger()
        root.removeHandler(self.handler)
        self.handler = None
        for h in self.swapped:
            root.addHandler(h)

    @contextmanager
    def paused(self) -> Iterator[None]:
        """The display off (and erased: the prompt takes its place) while a person answers a
        prompt; back under the answer."""
        self.live.transient = True
        self.live.stop()
        try:
            yield
        finally:
            self.live = self.new_live()
            self.live.start()


def campaign_view(
    config: CampaignConfig, robots: list[str], campaign_id: str, lab: LabTimes, done: list[str]
) -> LiveView:
    """The display of one campaign, its ETA from the plan of ``robots`` (``done``: the runs
    over before a resume); no ETA adaptive (nothing is planned ahead)."""
    if config.adaptive:
        return LiveView(None)
    plan = schedule(config, robots, lab, campaign_id=campaign_id)
    return LiveView(Eta(plan, done=done))
