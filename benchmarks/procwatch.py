"""Watching a process tree from ``/proc``: CPU by kind of thread, peak RSS, the children.

Used by :mod:`benchmarks.bench_campaign` to instrument ``run-fleet`` from outside: the
coordinator, its simulated fleet(s) (``odocal-sim run``, one per shard) and its recording
process, each told apart by its command line.
"""

from __future__ import annotations

import os
import re

_ZENOH = re.compile(r"^(rx|tx|acc|net|app)-\d+$")
_RERUN = re.compile(r"^(file_writer|ChunkBatcher|RecordingStream|tokio-rt-worker|re_)")
_TICK = os.sysconf("SC_CLK_TCK")
#: A child's kind by what its command line runs.
KINDS = (("sim", "simswarm"), ("recording", "recording.child"))


def _read(path: str) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError:
        return ""


def _cpu(stat: str) -> float:
    """utime + stime (s) from a /proc stat line (the comm may contain spaces)."""
    fields = stat.rsplit(")", 1)[-1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK if len(fields) > 12 else 0.0


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task") if os.path.isdir(f"/proc/{pid}/task") else ():
        out += [int(c) for c in _read(f"/proc/{pid}/task/{task}/children").split()]
    return out


def sample_process(pid: int, prev: dict | None = None) -> dict | None:
    """CPU by kind of thread and peak RSS of one live process (``None`` once it is gone).

    With ``prev`` (an earlier sample) the threads are not read again (a fleet of 1,000 agents
    has 2,000 threads): their native CPU is taken from ``prev``, the Python share is the rest.
    """
    status = _read(f"/proc/{pid}/status")
    m = re.search(r"VmHWM:\s+(\d+) kB", status)
    total = _cpu(_read(f"/proc/{pid}/stat"))
    if m is None:
        return None
    kinds = {"zenoh": 0.0, "rerun": 0.0, "other_native": 0.0}
    main_comm = _read(f"/proc/{pid}/comm").strip()
    threads = prev["threads"] if prev else 0
    if prev:
        kinds = {k: prev[f"cpu_{k}_s"] for k in kinds}
    for tid in (
        os.listdir(f"/proc/{pid}/task") if not prev and os.path.isdir(f"/proc/{pid}/task") else ()
    ):
        comm = _read(f"/proc/{pid}/task/{tid}/comm").strip()
        threads += 1
        if comm == main_comm:
            continue
        c = _cpu(_read(f"/proc/{pid}/task/{tid}/stat"))
        kind = "zenoh" if _ZENOH.match(comm) else "rerun" if _RERUN.match(comm) else "other_native"
        kinds[kind] += c
    # Python threads (named like the main thread) and threads that already exited
    kinds["python"] = total - sum(kinds.values())
    return {
        "cpu_s": total,
        **{f"cpu_{k}_s": v for k, v in kinds.items()},
        "peak_rss_mb": int(m.group(1)) / 1024,
        "threads": threads,
    }


def kind_of(pid: int) -> str:
    """``sim``, ``recording`` or ``other``, from the child's command line."""
    cmd = _read(f"/proc/{pid}/cmdline").replace("\0", " ")
    return next((k for k, needle in KINDS if needle in cmd), "other")


class Tree:
    """A process and its children, sampled as they come and go (:meth:`sample`); per kind of
    child the last sample of each (:meth:`summary`: CPU summed, RSS peaks listed)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.root: dict = {}
        self.kids: dict[int, str] = {}
        self.last: dict[int, dict] = {}

    def sample(self, full: bool) -> None:
        self.root = sample_process(self.pid, None if full or not self.root else self.root) or (
            self.root
        )
        if full or not self.kids:
            for kid in _children(self.pid):
                self.kids.setdefault(kid, kind_of(kid))
        for kid in self.kids:
            prev = self.last.get(kid)
            got = sample_process(kid, None if full or not prev else prev)
            if got is not None:
                self.last[kid] = got

    def summary(self, kind: str) -> dict:
        """The children of ``kind``: CPU and threads summed, ``peak_rss_mb`` the largest,
        ``peak_rss_mb_each`` and ``processes``."""
        got = [self.last[k] for k, kd in self.kids.items() if kd == kind and k in self.last]
        if not got:
            return {}
        out = {key: sum(g[key] for g in got) for key in got[0] if key.startswith("cpu_")}
        out["threads"] = sum(g["threads"] for g in got)
        out["peak_rss_mb"] = max(g["peak_rss_mb"] for g in got)
        out["peak_rss_mb_each"] = [g["peak_rss_mb"] for g in got]
        out["processes"] = len(got)
        return out
