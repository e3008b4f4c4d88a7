"""Campaign plan (the seed's protocol) and the track pool (limited, fair, never idle)."""

from __future__ import annotations

import threading
from collections import Counter

import pytest

from odocal.coordinator.campaign.plan import CampaignConfig, parse_tracks, phase_runs
from odocal.coordinator.campaign.track_pool import TrackPool, TrackSlot


def test_default_plan_is_the_seeds():
    cfg = CampaignConfig()
    base = phase_runs(cfg, "c-1", "A", "baseline")
    assert Counter((r.procedure, r.direction) for r in base) == {
        ("linear", "ccw"): 10,
        ("umbmark", "cw"): 5,
        ("umbmark", "ccw"): 5,
    }
    assert all(r.laps == 2 and r.size_mm == 500 for r in base if r.procedure == "umbmark")
    cal = phase_runs(cfg, "c-1", "A", "calibration")
    assert [r.direction for r in cal[:4]] == ["ccw", "cw", "ccw", "cw"] and len(cal) == 10
    ids = [r.run_id for r in base + cal + phase_runs(cfg, "c-1", "A", "post")]
    assert len(set(ids)) == len(ids)
    assert cal[3].run_id == "c-1.A.calibration.circuit.cw.01" and cal[3].track == "circuit"


def test_parse_tracks():
    assert parse_tracks("circuit=2, square=1,strip=1") == {"circuit": 2, "square": 1, "strip": 1}
    assert parse_tracks("") == {}
    for bad, what in [("ring=1", "ring"), ("circuit=0", "at least 1"), ("strip=x", "integer")]:
        with pytest.raises(ValueError, match=what):
            parse_tracks(bad)


def test_pool_limits_and_numbers():
    pool = TrackPool({"circuit": 2})
    a, b = pool.acquire(["circuit"]), pool.acquire(["circuit"])
    assert {a, b} == {TrackSlot("circuit", 1), TrackSlot("circuit", 2)}
    assert pool.acquire(["circuit"], timeout=0.01) is None
    # unlimited kinds never block
    assert pool.acquire(["strip"], timeout=0.01) is not None
    pool.release(a)
    assert pool.acquire(["circuit"], timeout=0.01) == a
    with pytest.raises(ValueError, match="twice"):
        pool.release(b)
        pool.release(b)


def test_waiter_takes_any_free_kind():
    pool = TrackPool({"square": 1, "strip": 1})
    sq = pool.acquire(["square"])
    assert pool.acquire(["square", "strip"], timeout=0.01) == TrackSlot("strip", 1)
    pool.release(sq)


def test_first_come_first_served_per_kind():
    pool = TrackPool({"circuit": 1})
    held = pool.acquire(["circuit"])
    order: list[str] = []
    started = [threading.Event() for _ in range(3)]

    def worker(name: str, ev: threading.Event, gate: threading.Event | None) -> None:
        if gate is not None:
            gate.wait(5)
        ev.set()
        slot = pool.acquire(["circuit"], timeout=5)
        order.append(name)
        pool.release(slot)

    threads = []
    gate = None
    for k in range(3):
        t = threading.Thread(target=worker, args=(f"w{k}", started[k], gate))
        t.start()
        threads.append(t)
        started[k].wait(5)
        # make sure w_k is queued inside acquire before the next one arrives
        with pool._cond:
            pool._cond.wait_for(lambda k=k: len(pool._waiting) == k + 1, 5)
        gate = None
    pool.release(held)
    for t in threads:
        t.join(5)
    assert order == ["w0", "w1", "w2"]
