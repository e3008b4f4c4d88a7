"""py-spy on a campaign: where the Python time of each process goes (``bench_campaign
--profile``), by the innermost project frame of each GIL-holding sample."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import Figure

SHORT_ARGS = ["--linear-runs", "2", "--umbmark-runs", "1", "--circuit-runs", "1", "--no-post"]
RAW_LOG = Path(tempfile.gettempdir()) / "odocal-bench-campaign.jsonl"


#: Category of a sample: the first frame from the leaf whose file matches (order matters).
_SIM = (
    "fleet|physics|sensors|firmware|firmware_host|procedures|eeprom|control_loop|serial_ports"
    "|operator|truth|world|ink|detection|encoders|streams"
)
_AGENT = "link|bridge|assembly|runs|params_sync|commands|endpoints|refusals"
#: Which process a sample is from, by its command line (the recording's first: it is
#: ``odocal.coordinator.recording.child``).
_WHO = (("recording", "recording.child"), ("sim", "simswarm"), ("coordinator", "coordinator"))
CATEGORIES: list[tuple[str, re.Pattern]] = [
    (name, re.compile(rx))
    for name, rx in (
        ("simulation", rf"simswarm/({_SIM})\.py"),
        ("sim virtual clock + serial", r"simswarm/(transport|protocol_sim|sim_url)\.py"),
        ("sim truth + measure publishing", r"simswarm/busfleet\.py"),
        ("serial framing", r"schemas/serial_(protocol|messages)\.py"),
        ("agent", rf"agent/({_AGENT})\.py"),
        (
            "bus client + codec",
            r"agent/(busclient|zsession)\.py|schemas/(bus|bus_messages|keys)\.py|zenoh",
        ),
        ("store", r"coordinator/store/|sqlite3"),
        ("rerun logging", r"coordinator/recording/|rerun_sdk|/rerun/"),
        (
            "statistics (results.json)",
            r"coordinator/estimation/(statistics|fleet|separation|print_check)\.py",
        ),
        ("estimation", r"coordinator/estimation/"),
        ("report", r"coordinator/results/|matplotlib"),
        ("coordinator bus", r"coordinator/fleet_bus\.py"),
        ("scheduler", r"coordinator/campaign/|coordinator/(app|cli|sim_process)\.py"),
    )
]


def py_spy() -> str | None:
    """The py-spy executable beside this Python, or on PATH (``None`` if not installed)."""
    import shutil

    beside = Path(sys.executable).parent / "py-spy"
    return str(beside) if beside.exists() else shutil.which("py-spy")


def classify(raw: str | Path) -> dict[str, dict]:
    """py-spy ``--format raw`` samples → per process: samples per category and top leaves."""
    from collections import Counter

    procs: dict[str, dict] = {}
    for line in Path(raw).read_text(errors="replace").splitlines():
        if not line.strip():
            continue
        stack, _, count = line.rpartition(" ")
        frames = stack.split(";")
        # --subprocesses nests a child's samples under its parent's "process PID:cmdline" frame
        root = next((f for f in reversed(frames) if f.startswith("process ")), frames[0])
        who = next((k for k, needle in _WHO if needle in root), root)
        d = procs.setdefault(who, {"samples": 0, "categories": Counter(), "leaves": Counter()})
        n = int(count)
        d["samples"] += n
        cat = "other"
        for fr in reversed(frames):
            hit = next((c for c, rx in CATEGORIES if rx.search(fr)), None)
            if hit:
                cat = hit
                break
        d["categories"][cat] += n
        d["leaves"][frames[-1]] += n
    out = {}
    for who, d in procs.items():
        tot = max(1, d["samples"])
        out[who] = {
            "samples": d["samples"],
            "share": {k: v / tot for k, v in d["categories"].most_common()},
            "top_leaves": [(k, v / tot) for k, v in d["leaves"].most_common(12)],
        }
    return out


def profile_campaign(n: int, short: bool = True, rate: int = 20, keep: str | None = None) -> dict:
    """One campaign under ``py-spy record --subprocesses --gil`` (GIL-holding samples only: in
    a GIL-bound process that is where its time goes); returns :func:`classify` of it."""
    exe = py_spy()
    if exe is None:
        return {"skipped": "py-spy not installed (pip install py-spy)"}
    tmp = Path(tempfile.mkdtemp(prefix="bench-profile-") if keep is None else keep)
    raw = tmp / "profile.txt"
    cmd = [exe, "record", "--subprocesses", "--gil", "--nonblocking", "--rate", str(rate),
           "--format", "raw", "-o", str(raw), "--", sys.executable, "-m",
           "odocal.coordinator.cli", "run-fleet", "--sim", str(n), "--quiet", "--out",
           str(tmp / "out"), *(SHORT_ARGS if short else [])]  # fmt: skip
    t0 = time.perf_counter()
    with open(tmp / "py-spy.log", "w") as log:
        subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False)
    wall = time.perf_counter() - t0
    if not raw.exists():
        return {"skipped": f"py-spy wrote nothing (see {tmp / 'py-spy.log'})"}
    return {"robots": n, "short": short, "rate_hz": rate, "wall_s": wall, "raw": str(raw),
            **classify(raw)}  # fmt: skip


def profile_cached(n: int, short: bool) -> dict:
    """:func:`profile_campaign`, logged to :data:`RAW_LOG` and reused like :func:`measure`."""
    if os.environ.get("ODOCAL_BENCH_REUSE", "") not in ("", "0") and RAW_LOG.exists():
        for line in reversed(RAW_LOG.read_text().splitlines()):
            d = json.loads(line)
            if d.get("profile") and (d["robots"], d["short"]) == (n, short):
                if d.get("raw") and Path(d["raw"]).exists():  # classified again, as now
                    d.update(classify(d["raw"]))
                return d
    prof = {"profile": True, **profile_campaign(n, short)}
    if "skipped" not in prof:
        with RAW_LOG.open("a") as f:
            f.write(json.dumps(prof) + "\n")
    return prof


def profile_figures(prof: dict) -> list[Figure]:
    """Each process's GIL time by category, as fractions (none if py-spy is missing)."""
    figs = []
    for who in ("coordinator", "sim", "recording"):
        if who not in prof:
            continue
        prm = {"robots": prof["robots"], "campaign": "short" if prof["short"] else "default"}
        for cat, share in prof[who]["share"].items():
            figs.append(
                Figure(
                    "python_time_share",
                    "fraction",
                    [share],
                    {**prm, "process": who, "category": cat},
                    False,
                    note=f"py-spy --gil, {prof[who]['samples']} samples at {prof['rate_hz']} Hz",
                )
            )
    return figs
