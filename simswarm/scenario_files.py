"""The example scenario files shipped with the simulator (``simswarm/scenarios/*.toml``)."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def example_scenarios() -> dict[str, Path]:
    """The example scenario files shipped in ``odocal.simswarm`` (name -> path)."""
    folder = Path(str(files("odocal.simswarm") / "scenarios"))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}
