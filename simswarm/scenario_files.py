"""The example scenario files shipped with the simulator (``simswarm/scenarios/*.toml``), and
the one ``--scenario`` option every ``odocal-sim`` command takes them by."""

from __future__ import annotations

import argparse
from importlib.resources import files
from pathlib import Path


def example_scenarios() -> dict[str, Path]:
    """The example scenario files shipped in ``odocal.simswarm`` (name -> path)."""
    folder = Path(str(files("odocal.simswarm") / "scenarios"))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def add_scenario_argument(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--scenario NAME|FILE`` (dest ``scenario``); a bare ``SCENARIO`` positional, the old
    spelling of ``pty`` and ``run``, still works, unlisted. Without ``default`` the caller
    checks that one was given (``args.scenario is None``)."""
    names = ", ".join(example_scenarios())
    parser.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        default=default,
        help=f"a scenario file or a packaged scenario's name ({names}; odocal-sim scenarios "
        "describes them)" + (" (default: %(default)s)" if default else ""),
    )
    parser.add_argument("scenario", nargs="?", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
