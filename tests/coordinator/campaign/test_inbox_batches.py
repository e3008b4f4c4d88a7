"""RunInbox writes events in batches: a run's events are in the store before its result, and
nothing judged is lost (by age, by count, at close). A real SQLite store with a stepped clock;
the hooks are called as FleetBus calls them (its public hook lists)."""

from __future__ import annotations

import sqlite3
from contextlib import closing

import msgspec
import pytest

from odocal.coordinator.campaign.inbox import EVENT_FLUSH_COUNT, EVENT_FLUSH_S, RunInbox
from odocal.coordinator.store import Store
from odocal.schemas import bus

CID = "c-20261217-0099"
RUN = f"{CID}.A.baseline.linear.ccw.00"


class Hooks:
    """The three hook lists of a FleetBus, nothing else (the inbox only appends to them)."""

    def __init__(self) -> None:
        self.on_result: list = []
        self.on_event: list = []
        self.on_measurement: list = []

    def event(self, seq: int) -> bytes:
        ev = bus.RunEvent(robot_id="A", run_id=RUN, kind="tick", event_seq=seq, t_ms=seq)
        raw = bus.encode(ev)
        for hook in self.on_event:
            hook(ev, raw)
        return raw

    def result(self) -> bytes:
        example = next(m for m in bus.examples() if isinstance(m, bus.RunResult))
        res = msgspec.structs.replace(example, robot_id="A", run_id=RUN)
        raw = bus.encode(res)
        for hook in self.on_result:
            hook(res, raw)
        return raw


class Clock:
    def __init__(self) -> None:
        self.t = 1_800_000_000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def setup(tmp_path):
    clock = Clock()
    store = Store(tmp_path / "s.sqlite", clock=clock)
    store.create_campaign(CID, "f", {})
    store.add_robot(CID, "A")
    store.plan_run(RUN, CID, "A", "baseline", "linear", "ccw", 0)
    store.start_run(RUN, 0)
    hooks = Hooks()
    inbox = RunInbox(store, hooks, CID)
    yield store, hooks, inbox, clock
    store.close()


def test_a_runs_events_are_stored_in_order_before_its_result(setup) -> None:
    store, hooks, _inbox, clock = setup
    sent = []
    for k in range(5):
        sent.append(hooks.event(k))
        clock.t += 0.01
    assert store.events(RUN) == []  # pending: judged, not written yet
    raw = hooks.result()
    assert store.events(RUN) == sent
    assert store.run(RUN).result == raw
    # each event keeps the time it came, not the time the batch was written
    with closing(sqlite3.connect(store.path)) as db:  # the file, as any reader sees it
        stamps = [r[0] for r in db.execute("SELECT received_at FROM events ORDER BY seq")]
    assert stamps == pytest.approx([1_800_000_000.0 + 0.01 * k for k in range(5)])


def test_pending_events_are_written_once_the_oldest_is_old_enough(setup) -> None:
    store, hooks, _inbox, clock = setup
    first = hooks.event(0)
    clock.t += EVENT_FLUSH_S / 2
    second = hooks.event(1)
    assert store.events(RUN) == []
    clock.t += EVENT_FLUSH_S / 2
    third = hooks.event(2)
    assert store.events(RUN) == [first, second, third]


def test_a_full_batch_is_written_at_once(setup) -> None:
    store, hooks, _inbox, _clock = setup
    sent = [hooks.event(k) for k in range(EVENT_FLUSH_COUNT - 1)]
    assert store.events(RUN) == []
    sent.append(hooks.event(EVENT_FLUSH_COUNT))
    assert store.events(RUN) == sent


def test_close_writes_what_is_pending_and_later_events_at_once(setup) -> None:
    store, hooks, inbox, _clock = setup
    first = hooks.event(0)
    inbox.close()
    assert store.events(RUN) == [first]
    second = hooks.event(1)
    assert store.events(RUN) == [first, second]


def test_events_are_judged_when_written_so_a_state_change_flushes_first(setup) -> None:
    store, hooks, inbox, _clock = setup
    kept = hooks.event(0)
    inbox.flush()  # what the campaign's worker does before it aborts a try
    store.abort_run(RUN, "lost")
    hooks.event(1)  # pending while the run is no longer open: refused when judged
    inbox.flush()
    assert store.events(RUN) == [kept]
    assert inbox.refused["event"] == 1
