"""results.json from a real store: one robot's unusable data fails that robot, not the document.

The store is a real SQLite file; the runs are the contract's example circuit result, one of
them stored malformed (a circuit without its sections, or bytes that are not a RunResult).
"""

from __future__ import annotations

import msgspec
import pytest

from odocal.coordinator.cli import main
from odocal.coordinator.results.from_store import campaign_results
from odocal.coordinator.store import Store
from odocal.schemas import bus

CID = "c-20261217-0001"
CIRCUIT = next(m for m in bus.examples() if isinstance(m, bus.RunResult))


def _store_with(tmp_path, bad_payload: bytes) -> Store:
    store = Store(tmp_path / "odocal.sqlite")
    store.create_campaign(CID, "lab", {})
    for rid in ("A", "B", "C"):
        store.add_robot(CID, rid)
        for k, direction in enumerate(("ccw", "cw")):
            run_id = f"{CID}.{rid}.calibration.circuit.{direction}.0{k}"
            store.plan_run(run_id, CID, rid, "calibration", "circuit", direction, k)
            store.start_run(run_id, 0)
            good = msgspec.structs.replace(CIRCUIT, robot_id=rid, run_id=run_id)
            payload = bad_payload if (rid, k) == ("B", 1) else bus.encode(good)
            store.complete_run(run_id, payload)
    return store


@pytest.mark.parametrize(
    "bad",
    [
        bus.encode(msgspec.structs.replace(CIRCUIT, robot_id="B", segments=[])),
        b"\x93\x01\x02\x03",  # MessagePack, but not a RunResult
    ],
    ids=["circuit-without-sections", "not-a-run-result"],
)
def test_a_robot_whose_stored_data_cannot_be_analysed_fails_alone(tmp_path, bad: bytes) -> None:
    with _store_with(tmp_path, bad) as store:
        results = campaign_results(store, CID, "lab")
    robots = results["robots"]
    assert robots["B"]["status"] == "failed"
    assert robots["B"]["reason"].startswith("analysis error:")
    for rid in ("A", "C"):
        assert robots[rid]["status"] == "pending" and "phases" in robots[rid]
    assert results["fleet"]["tests"]  # the other robots' between-robot tests are still there


def test_report_command_works_on_such_a_store(tmp_path, capsys) -> None:
    _store_with(tmp_path, b"\x93\x01\x02\x03").close()
    out = tmp_path / "again"
    code = main(["report", CID, "--store", str(tmp_path / "odocal.sqlite"), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert (out / "results.json").is_file() and (out / "report.md").is_file()
    assert "analysis error" in (out / "results.json").read_text()
