"""``benchmarks.campaign_gaps`` reads the gaps and hops of known runs back from a real store."""

from __future__ import annotations

import json

import msgspec
import pytest

from benchmarks.campaign_gaps import campaign_gaps, main
from odocal.coordinator.store import Store
from odocal.schemas import bus

CID = "c-20261217-0077"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _run(store: Store, clock: Clock, ordinal: int, procedure: str, times: dict) -> None:
    run_id = f"{CID}.A.baseline.{procedure}.ccw.{ordinal:02d}"
    store.plan_run(run_id, CID, "A", "baseline", procedure, "ccw", ordinal)
    clock.t = times["started_at"]
    store.start_run(run_id, 0)
    example = next(m for m in bus.examples() if isinstance(m, bus.RunResult))
    result = msgspec.structs.replace(
        example, robot_id="A", run_id=run_id, t_start_ms=times["t_start_ms"],
        t_end_ms=times["t_end_ms"], requested_unix_s=times["requested"],
        started_unix_s=times["started"], ended_unix_s=times["ended"],
    )  # fmt: skip
    clock.t = times["ended_at"]
    store.complete_run(run_id, bus.encode(result))


@pytest.fixture
def store(tmp_path):
    clock = Clock()
    with Store(tmp_path / "s.sqlite", clock=clock) as st:
        st.create_campaign(CID, "f", {})
        st.add_robot(CID, "A")
        # two linear runs 7.5 s apart in the robot's clock, then a UMBmark run (another
        # procedure: no gap counted to it)
        _run(st, clock, 0, "linear", dict(started_at=100.0, requested=100.004, started=100.010,
             ended=110.0, ended_at=110.080, t_start_ms=1_000, t_end_ms=11_000))  # fmt: skip
        _run(st, clock, 1, "linear", dict(started_at=110.081, requested=110.090, started=110.102,
             ended=120.0, ended_at=120.050, t_start_ms=18_500, t_end_ms=28_000))  # fmt: skip
        _run(st, clock, 0, "umbmark", dict(started_at=120.1, requested=120.2, started=120.3,
             ended=130.0, ended_at=130.1, t_start_ms=90_000, t_end_ms=99_000))  # fmt: skip
        yield st


def test_gaps_and_hops_of_consecutive_runs_of_one_procedure(store) -> None:
    got = campaign_gaps(store, CID)
    assert got["robots"] == 1
    assert got["gap_s"]["n"] == 1
    assert got["gap_s"]["median"] == pytest.approx(7.5)
    assert got["result_hop_ms"]["median"] == pytest.approx(80.0)
    assert got["command_hop_ms"]["median"] == pytest.approx(9.0)
    assert got["start_hop_ms"]["median"] == pytest.approx(12.0)


def test_the_command_prints_the_newest_campaign_as_json(store, capsys) -> None:
    assert main([str(store.path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["campaign"] == CID and out["gap_s"]["median"] == pytest.approx(7.5)
