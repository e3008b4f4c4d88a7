"""The SQLite store on real files: runs complete once, resume sees what is left, params versions."""

from __future__ import annotations

import itertools
import sqlite3

import pytest

from odocal.coordinator.store import MAX_TELEMETRY_BYTES, Store, StoreError
from odocal.schemas.params import Provenance, datasheet


@pytest.fixture
def store(tmp_path):
    clock = itertools.count(1000.0)
    with Store(tmp_path / "odocal.sqlite", clock=lambda: next(clock)) as s:
        yield s


def _plan(store, n=3):
    store.create_campaign("c-1", "default", {"linear": n})
    store.add_robot("c-1", "A", nominal=datasheet(), truth={"half_wheelbase_mm": 42.9})
    for k in range(n):
        store.plan_run(f"c-1.A.baseline.linear.{k}", "c-1", "A", "baseline", "linear", "ccw", k)


def test_run_lifecycle_and_resume_view(store, tmp_path):
    _plan(store)
    store.start_run("c-1.A.baseline.linear.0", 0)
    assert store.complete_run("c-1.A.baseline.linear.0", b"\x81\xa1a\x01")
    assert not store.complete_run("c-1.A.baseline.linear.0", b"other")  # exactly once
    store.start_run("c-1.A.baseline.linear.1", 0)
    store.abort_run("c-1.A.baseline.linear.1", "unplugged")
    # re-planning (resume) does not reset anything
    store.plan_run("c-1.A.baseline.linear.0", "c-1", "A", "baseline", "linear", "ccw", 0)
    rows = {r.run_id[-1]: r for r in store.runs("c-1", "A")}
    assert rows["0"].status == "completed" and rows["0"].result == b"\x81\xa1a\x01"
    assert rows["1"].status == "aborted" and rows["1"].reason == "unplugged"
    assert rows["2"].status == "planned"
    # a second connection (a resumed coordinator) sees the same
    with Store(tmp_path / "odocal.sqlite") as again:
        done = again.runs("c-1", status="completed")
        assert [r.run_id for r in done] == ["c-1.A.baseline.linear.0"]
        assert again.robots("c-1")[0]["nominal"] == datasheet()


def test_retry_counts_attempts_and_final_failure(store):
    _plan(store, 1)
    rid = "c-1.A.baseline.linear.0"
    for _ in range(3):
        store.start_run(rid, 0)
        store.abort_run(rid, "line lost")
    store.abort_run(rid, "gave up after 3 attempts", final=True)
    row = store.run(rid)
    assert row.attempt == 3 and row.status == "failed"


def test_events_measurements_estimates(store):
    _plan(store, 1)
    rid = "c-1.A.baseline.linear.0"
    for k in range(3):
        store.add_event(rid, bytes([k]))
    assert store.events(rid) == [b"\x00", b"\x01", b"\x02"]
    store.add_measurement(rid, "A", 1.0, -2.0, 0.5, "operator")
    store.add_measurement(rid, "A", 1.5, -2.0, 0.5, "operator")  # a correction replaces
    assert store.measurement(rid) == {
        "x_mm": 1.5,
        "y_mm": -2.0,
        "theta_deg": 0.5,
        "source": "operator",
    }
    store.put_estimate("c-1", "A", "joint", {"wheel_radius_left_mm": {"value": 16.2, "se": 0.01}})
    assert store.estimates("c-1", "A")["joint"]["wheel_radius_left_mm"]["se"] == 0.01


def test_telemetry_one_bounded_body_per_known_run(store, tmp_path):
    _plan(store, 1)
    rid = "c-1.A.baseline.linear.0"
    assert store.telemetry(rid) is None
    assert store.put_telemetry(rid, b"first attempt")
    assert store.put_telemetry(rid, b"the attempt that completed")  # replaces
    assert store.telemetry(rid) == b"the attempt that completed"
    assert not store.put_telemetry("c-1.A.baseline.linear.9", b"x")  # no such run: not kept
    assert not store.put_telemetry(rid, bytes(MAX_TELEMETRY_BYTES + 1))  # over the bound
    assert store.telemetry(rid) == b"the attempt that completed"
    with sqlite3.connect(tmp_path / "odocal.sqlite") as db:
        assert db.execute("SELECT COUNT(*) FROM telemetry").fetchone() == (1,)


def test_a_store_from_before_the_telemetry_table_gets_it(tmp_path):
    path = tmp_path / "old.sqlite"
    with Store(path) as s:
        _plan(s, 1)
    with sqlite3.connect(path) as db:
        db.execute("DROP TABLE telemetry")
    with Store.existing(path) as s:
        assert s.put_telemetry("c-1.A.baseline.linear.0", b"kept")
        assert [r.run_id for r in s.runs("c-1")] == ["c-1.A.baseline.linear.0"]


def test_param_versions_history_and_rollback(store):
    base = datasheet()
    store.record_baseline_params("default", "A", base)
    v1 = store.approve_params(
        "default",
        "A",
        base.with_dimensions(
            16.2, 16.3, 42.9, version=0, provenance=Provenance(source="calibration")
        ),
        "c-1",
    )
    assert v1.version == 1 and store.latest_params("default", "A") == v1
    store.mark_in_force("default", "A", 1)
    v2 = store.approve_params(
        "default",
        "A",
        base.with_dimensions(
            16.25, 16.3, 43.0, version=0, provenance=Provenance(source="calibration")
        ),
    )
    assert v2.version == 2
    back = store.rollback_params("default", "A")
    assert back.version == 3 and back.dimensions() == v1.dimensions()
    assert back.provenance.source == "rollback"
    states = [(r.version, r.state) for r in store.params_history("default", "A")]
    assert states == [(0, "superseded"), (1, "superseded"), (2, "rolled_back"), (3, "approved")]
    assert store.param_robots("default") == ["A"]


def test_rollback_without_history_is_a_clear_error(store):
    store.record_baseline_params("default", "B", datasheet())
    with pytest.raises(StoreError, match="no earlier parameter version"):
        store.rollback_params("default", "B")


def test_disk_full_is_a_clear_error_and_keeps_what_was_committed(store):
    _plan(store, 1)
    rid = "c-1.A.baseline.linear.0"
    store.start_run(rid, 0)
    store.complete_run(rid, b"kept")
    (pages,) = store._db.execute("PRAGMA page_count").fetchone()
    store._db.execute(f"PRAGMA max_page_count={pages}")  # the file may not grow: SQLITE_FULL
    with pytest.raises(StoreError, match="full"):
        for k in range(10_000):
            store.add_event(rid, bytes(1000) + k.to_bytes(4, "big"))
    assert store.run(rid).result == b"kept"
    assert store.campaign("c-1")["status"] == "running"


def test_campaign_ids(store):
    assert store.next_campaign_id("20261212") == "c-20261212-0001"
    store.create_campaign("c-20261212-0001", "default", {})
    assert store.next_campaign_id("20261212") == "c-20261212-0002"
    assert [c["id"] for c in store.campaigns()] == ["c-20261212-0001"]


def test_notes_and_skipped_runs(store, tmp_path):
    _plan(store, 2)
    store.put_note("c-1", "A", "operator_actions", {"placements": [{"run_id": "r"}]})
    store.put_note("c-1", "A", "truth/c-1.A.x", {"x_mm": 1.5})
    store.put_note("c-1", "A", "truth/c-1.A.x", {"x_mm": 2.5})  # replaced, not added
    store.put_note("c-1", "B", "truth/c-1.B.x", {"x_mm": 9.0})
    store.abort_run("c-1.A.baseline.linear.0", "not measurable hands-off", skipped=True)
    with Store(tmp_path / "odocal.sqlite") as again:
        assert again.notes("c-1", "A") == {
            "operator_actions": {"placements": [{"run_id": "r"}]},
            "truth/c-1.A.x": {"x_mm": 2.5},
        }
        assert again.notes("c-2", "A") == {}
        row = again.run("c-1.A.baseline.linear.0")
        assert (row.status, row.reason, row.attempt) == ("skipped", "not measurable hands-off", 0)
