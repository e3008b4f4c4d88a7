"""Ground truth of a simulated fleet (:mod:`odocal.simswarm.truth`), without stepping one."""

from __future__ import annotations

import numpy as np

from odocal.simswarm.truth import SerialRunTruth, TruthRecorder


def recorder(n: int = 2, batch: int = 4) -> tuple[TruthRecorder, list[SerialRunTruth]]:
    rec = TruthRecorder(n, lambda i: f"R{i}", every=5, batch=batch)
    got: list[SerialRunTruth] = []
    rec.on_batch = got.append
    return rec, got


def sample(rec: TruthRecorder, t_ms: int, tracks=(0, 1)) -> None:
    n = len(rec.run)
    poses = np.full((n, 3), float(t_ms))
    rec.sample(t_ms, poses, np.asarray(tracks, np.intp))


def test_samples_only_while_someone_listens_and_runs() -> None:
    rec, _ = recorder()
    assert not rec.due(5)  # nobody runs
    rec.run_started(1, 9)
    assert rec.due(5) and not rec.due(6)  # every 5 steps
    rec.on_batch = None
    assert not rec.due(5)


def test_one_batch_per_robot_and_run_per_block() -> None:
    rec, got = recorder(batch=4)
    rec.run_started(0, 3)
    sample(rec, 50)
    sample(rec, 100)
    rec.run_ended(0)
    rec.run_started(0, 4)
    rec.run_started(1, 7)
    sample(rec, 150)
    assert got == []
    sample(rec, 200)  # the block is full
    assert [(b.robot_id, b.run_id, b.t_ms) for b in got] == [
        ("R0", 3, [50, 100]),
        ("R0", 4, [150, 200]),
        ("R1", 7, [150, 200]),
    ]
    assert got[2].track == "linear" and got[0].x_mm == [50.0, 100.0]


def test_flush_emits_a_robots_samples_once() -> None:
    rec, got = recorder(batch=10)
    rec.run_started(0, 1)
    rec.run_started(1, 2)
    sample(rec, 50)
    rec.flush(0)
    rec.flush(0)
    assert [(b.robot_id, b.t_ms) for b in got] == [("R0", [50])]
    for t in range(100, 550, 50):
        sample(rec, t)  # fills the block
    r0 = [b for b in got if b.robot_id == "R0"]
    assert [t for b in r0 for t in b.t_ms] == list(range(50, 550, 50))
