"""odocal's performance harness: a small registry of benchmarks, one JSON file out.

A benchmark is a function registered with :func:`benchmark` in a module
``benchmarks/bench_<name>.py``; :func:`discover` imports every such module. The function takes
``quick`` (a smoke run that keeps the whole suite under a minute) and returns a list of
:class:`Figure` s, each with the values of its repeats; the harness summarises them (median,
min, max) and writes one JSON document with a description of the machine::

    {"schema": "odocal.benchmarks/1", "created": "...", "quick": false,
     "machine": {"platform": ..., "cpu_count": ..., "cpu_model": ..., "python": ...,
                 "numpy": ...},
     "benchmarks": {"sim": {"description": "...", "seconds": 12.3,
                            "figures": [{"name": ..., "unit": ..., "params": {...},
                                         "median": ..., "min": ..., "max": ...,
                                         "values": [...]}]}}}

Add a benchmark::

    # benchmarks/bench_bus.py
    from benchmarks import Figure, benchmark

    @benchmark("bus", "Zenoh telemetry throughput")
    def run(quick: bool) -> list[Figure]:
        ...
        return [Figure("messages_per_second", "msg/s", values, params={"robots": 10})]
"""

from __future__ import annotations

import datetime as _dt
import importlib
import os
import pkgutil
import platform
import statistics
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

SCHEMA = "odocal.benchmarks/1"


@dataclass
class Figure:
    """One measured quantity: its repeats' ``values`` in ``unit``, for ``params``."""

    name: str
    unit: str
    values: list[float]
    params: dict[str, object] = field(default_factory=dict)
    higher_is_better: bool = True
    note: str = ""

    def summary(self) -> dict[str, object]:
        v = [float(x) for x in self.values]
        return {
            "name": self.name,
            "unit": self.unit,
            "params": self.params,
            "median": statistics.median(v) if v else None,
            "min": min(v) if v else None,
            "max": max(v) if v else None,
            "values": v,
            "higher_is_better": self.higher_is_better,
            **({"note": self.note} if self.note else {}),
        }


@dataclass
class Benchmark:
    name: str
    description: str
    fn: Callable[[bool], list[Figure]]


REGISTRY: dict[str, Benchmark] = {}


def benchmark(name: str, description: str) -> Callable:
    """Register ``fn(quick: bool) -> list[Figure]`` under ``name``."""

    def deco(fn: Callable[[bool], list[Figure]]) -> Callable[[bool], list[Figure]]:
        REGISTRY[name] = Benchmark(name, description, fn)
        return fn

    return deco


def discover() -> dict[str, Benchmark]:
    """Import every ``benchmarks/bench_*.py`` module (they register themselves)."""
    for mod in pkgutil.iter_modules(__path__):
        if mod.name.startswith("bench_"):
            importlib.import_module(f"{__name__}.{mod.name}")
    return REGISTRY


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine() -> dict[str, object]:
    """Where the numbers were measured."""
    import numpy

    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": numpy.__version__,
        "load_average": load,
    }


class UnknownBenchmark(KeyError):
    """A name no registered benchmark has."""


def run(names: list[str] | None = None, quick: bool = False, log=print) -> dict[str, object]:
    """Run the named (default: all) benchmarks; returns the JSON-ready document. A benchmark
    that raises is recorded with its ``error`` (and logged) and the others still run: one
    broken benchmark does not lose an hour of the others' figures."""
    reg = discover()
    unknown = set(names or ()) - set(reg)
    if unknown:
        raise UnknownBenchmark(f"unknown benchmark(s) {sorted(unknown)}; known: {sorted(reg)}")
    doc: dict[str, object] = {
        "schema": SCHEMA,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "quick": quick,
        "machine": machine(),
        "benchmarks": {},
    }
    for name in names or sorted(reg):
        b = reg[name]
        log(f"[{name}] {b.description}")
        t0 = time.perf_counter()
        entry: dict[str, object] = {"description": b.description}
        doc["benchmarks"][name] = entry  # type: ignore[index]
        try:
            figures = b.fn(quick)
        except Exception as exc:  # noqa: BLE001 - recorded, the other benchmarks still run
            log(f"  FAILED: {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            figures, entry["error"] = [], f"{type(exc).__name__}: {exc}"
        entry["seconds"] = round(time.perf_counter() - t0, 3)
        entry["figures"] = [f.summary() for f in figures]
        for f in figures:
            s = f.summary()
            log(f"  {f.name} {f.params}: median {s['median']:.4g} {f.unit} "
                f"(min {s['min']:.4g}, max {s['max']:.4g})")  # fmt: skip
    return doc
