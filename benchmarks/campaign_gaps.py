"""Where a campaign's time between runs went, read back from its store.

For every robot, consecutive runs of one phase and procedure give

* the **gap** in the robot's own clock: the next run's ``t_start_ms`` minus the previous run's
  ``t_end_ms`` (simulated seconds the robot stood while its simulator stepped the others);
* the wall-time **hops** of the round trip between them, all on the host clock:
  ``result``: the agent's ``ended_unix_s`` → the store's ``ended_at`` (the coordinator
  received, checked and stored the result); ``command``: the store's ``started_at`` of the
  next run → the agent's ``requested_unix_s`` (the run command reached the agent); ``start``:
  ``requested_unix_s`` → ``started_unix_s`` (the robot accepted and started).

A campaign whose gaps are long spends simulator time on robots that wait
(``notes/scale-1000.md``, session 8). ``python -m benchmarks.campaign_gaps STORE [CAMPAIGN]``
prints the figures as JSON (median, mean, p90; gaps in s, hops in ms).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from odocal.coordinator.store import Store
from odocal.schemas import bus


def _summary(values: list[float], scale: float = 1.0) -> dict[str, float | int]:
    if not values:
        return {"n": 0}
    v = sorted(x * scale for x in values)
    return {
        "n": len(v),
        "median": statistics.median(v),
        "mean": statistics.fmean(v),
        "p90": v[min(len(v) - 1, int(0.9 * len(v)))],
    }


def campaign_gaps(store: Store, campaign_id: str) -> dict:
    """The gaps (s, robot clock) and wall hops (ms) between consecutive completed runs of
    one phase and procedure of each robot of ``campaign_id`` (module docstring)."""
    by_robot: dict[str, list[tuple]] = {}
    for row in store.runs(campaign_id):
        if row.status != "completed" or row.result is None:
            continue
        res = bus.decode(row.result, bus.RunResult)
        by_robot.setdefault(row.robot_id, []).append((res.t_start_ms, row, res))
    gaps, result_hop, command_hop, start_hop = [], [], [], []
    for runs in by_robot.values():
        runs.sort(key=lambda r: r[0])
        for (_, row_a, a), (_, row_b, b) in zip(runs, runs[1:], strict=False):
            if (row_a.phase, row_a.procedure) != (row_b.phase, row_b.procedure):
                continue
            gaps.append((b.t_start_ms - a.t_end_ms) / 1000.0)
            result_hop.append(row_a.ended_at - a.ended_unix_s)
            command_hop.append(b.requested_unix_s - row_b.started_at)
            start_hop.append(b.started_unix_s - b.requested_unix_s)
    return {
        "campaign": campaign_id,
        "robots": len(by_robot),
        "gap_s": _summary(gaps),
        "result_hop_ms": _summary(result_hop, 1000.0),
        "command_hop_ms": _summary(command_hop, 1000.0),
        "start_hop_ms": _summary(start_hop, 1000.0),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("store", type=Path, help="a campaign store (OUT/odocal.sqlite)")
    p.add_argument("campaign", nargs="?", help="campaign id (default: the newest)")
    a = p.parse_args(argv)
    with Store(a.store) as store:
        ids = [c["id"] for c in store.campaigns()]
        if not ids:
            print(f"{a.store}: no campaign", file=sys.stderr)
            return 1
        print(json.dumps(campaign_gaps(store, a.campaign or ids[-1]), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
