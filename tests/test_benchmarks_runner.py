"""``python -m benchmarks``'s runner: one broken benchmark is recorded and the others still run;
an unknown name is a usage error (a benchmark's own KeyError is not one)."""

from __future__ import annotations

import pytest

import benchmarks


@pytest.fixture
def two_benchmarks():
    names = ("_test_breaks", "_test_works")

    @benchmarks.benchmark(names[0], "raises a KeyError of its own")
    def _breaks(quick: bool) -> list[benchmarks.Figure]:
        return [benchmarks.Figure("x", "s", [{}["source"]])]

    @benchmarks.benchmark(names[1], "measures one figure")
    def _works(quick: bool) -> list[benchmarks.Figure]:
        return [benchmarks.Figure("answer", "1", [42.0])]

    yield names
    for name in names:
        benchmarks.REGISTRY.pop(name, None)


def test_a_failing_benchmark_is_recorded_and_the_others_run(two_benchmarks) -> None:
    logged: list[str] = []
    doc = benchmarks.run(list(two_benchmarks), quick=True, log=logged.append)
    broken, works = (doc["benchmarks"][n] for n in two_benchmarks)
    assert broken["error"] == "KeyError: 'source'" and broken["figures"] == []
    assert works["figures"][0]["median"] == 42.0 and "error" not in works
    assert any("FAILED: KeyError" in line for line in logged)


def test_an_unknown_name_is_refused_before_anything_runs() -> None:
    with pytest.raises(benchmarks.UnknownBenchmark, match="unknown benchmark"):
        benchmarks.run(["_no_such_benchmark"], quick=True, log=lambda s: None)
