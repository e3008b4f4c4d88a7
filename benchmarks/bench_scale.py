"""Issue 20's targets in one run: the 100-robot default campaign against its own simulation,
its recording's size, and 1,000 robots on the full default protocol.

Both are :func:`benchmarks.bench_campaign.measure` (``run-fleet --sim N`` in a subprocess,
watched from outside; the module says how):

* 100 robots, the default campaign, ``--rerun save`` (run-fleet's default shards):
  ``wall_s / direct_sim_s`` (target ≤ 2.0; ``direct_sim_s`` is the same runs simulated with
  ``Fleet.run_procedure``, no bus, timed in the same run), ``rrd_mb`` (target ≤ 100) and
  ``calibrated``;
* 1,000 robots, the default campaign (not shortened), the simulated fleet in
  :data:`SHARDS` processes (``--sim-shards``), the results and report written: ``wall_s``
  (target ≤ 900 s), ``calibrated`` (target 1,000), the coordinator's peak RSS (≤ 1.5 GB).

``--quick``: 3 robots, shortened, one shard: a smoke run of the same code path.
"""

from __future__ import annotations

from benchmarks import Figure, benchmark
from benchmarks.bench_campaign import measure

#: Simulator processes for the 1,000-robot campaign (one per core here).
SHARDS = 2


def _figures(r: dict, prm: dict, *, ratio: bool) -> list[Figure]:
    figs = [
        Figure("wall_time", "s", [r["wall_s"]], prm, False),
        Figure("calibrated", "robots", [r.get("calibrated", 0)], prm, True),
        Figure("rrd_size", "MB", [r.get("rrd_mb", 0.0)], prm, False),
        Figure(
            "coordinator_peak_rss",
            "MB",
            [r.get("coordinator", {}).get("peak_rss_mb", 0.0)],
            prm,
            False,
        ),
    ]
    if ratio and r.get("direct_sim_s"):
        figs.append(
            Figure(
                "wall_over_direct_sim",
                "ratio",
                [r["wall_s"] / r["direct_sim_s"]],
                prm,
                False,
                note=f"direct simulation {r['direct_sim_s']:.1f} s in the same run",
            )
        )
    return figs


@benchmark("scale", "issue 20: 100 robots against their own simulation; 1,000 on the full protocol")
def run(quick: bool) -> list[Figure]:
    if quick:
        r = measure(3, short=True)
        return _figures(r, {"robots": 3, "short": True}, ratio=True)
    small = measure(100, short=False)
    big = measure(1000, short=False, parts=False, shards=SHARDS)
    return [
        *_figures(small, {"robots": 100, "rerun": "save", "shards": small["shards"]}, ratio=True),
        *_figures(big, {"robots": 1000, "rerun": "save", "shards": SHARDS}, ratio=False),
    ]
