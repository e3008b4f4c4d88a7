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


def test_effort_fields_attended_and_hands_off(tmp_path) -> None:
    """``operator_actions`` and ``robot_time_s``: attended from the runs' tries and the person's
    measurements; hands-off from what the campaign recorded asking a person."""
    store = Store(tmp_path / "odocal.sqlite")
    umb = msgspec.structs.replace(CIRCUIT, procedure="umbmark", segments=[], ticks=[])
    for cid, hands_off in (("c-att", False), ("c-ho", True)):
        store.create_campaign(cid, "lab", {"hands_off": hands_off})
        store.add_robot(cid, "A")
        runs = [("calibration", "circuit", "ccw", 0), ("baseline", "umbmark", "cw", 0),
                ("baseline", "umbmark", "ccw", 0), ("baseline", "linear", "ccw", 0)]  # fmt: skip
        for phase, proc, d, k in runs:
            run_id = f"{cid}.A.{phase}.{proc}.{d}.0{k}"
            store.plan_run(run_id, cid, "A", phase, proc, d, k)
            for _ in range(2 if proc == "circuit" else 1):  # the circuit took two tries
                store.start_run(run_id, 0)
            res = CIRCUIT if proc == "circuit" else umb
            res = msgspec.structs.replace(res, run_id=run_id, direction=d, procedure=proc)
            if proc == "linear":  # its last try failed with a result: its time counts too
                store.save_result_payload(run_id, bus.encode(res))
                store.abort_run(run_id, "aborted: line_lost", final=True)
                continue
            store.complete_run(run_id, bus.encode(res))
            if proc == "umbmark":
                src = "line_target" if d == "ccw" else "operator"
                store.add_measurement(run_id, "A", 1.0, 2.0, 0.5, src)
    asked = {"placements": [{"run_id": "x", "why": "placement on the station"},
                            {"run_id": "y", "why": "y: aborted: target_not_found"}]}  # fmt: skip
    store.put_note("c-ho", "A", "operator_actions", asked)
    att = campaign_results(store, "c-att", "lab")["robots"]["A"]
    ho = campaign_results(store, "c-ho", "lab")["robots"]["A"]
    store.close()
    # attended: 2 + 1 + 1 + 1 tries placed, one measurement by a person
    assert att["operator_actions"] == {"placements": 5, "measurements": 1, "confirmations": 0,
                                       "total": 6}  # fmt: skip
    assert ho["operator_actions"]["total"] == ho["operator_actions"]["placements"] == 2
    assert [a["why"] for a in ho["operator_actions"]["asked"]][1].endswith("target_not_found")
    one = (CIRCUIT.t_end_ms - CIRCUIT.t_start_ms) / 1000
    assert att["robot_time_s"] == ho["robot_time_s"] == pytest.approx(4 * one)
    assert att["runs"] == {"completed": 3, "failed": 1, "skipped": 0}
    umbmark = att["phases"]["baseline"]["umbmark"]
    assert umbmark["source"] == "mixed"
    assert umbmark["sources"] == {"line_target": 1, "operator": 1}
