"""Options several ``odocal-coordinator`` commands share, spelled once."""

from __future__ import annotations

import argparse
from pathlib import Path

from odocal.commandline import complete_path
from odocal.coordinator.store import Store

#: Where every command writes and reads by default.
DEFAULT_OUT = "odocal-out"


def store_arg(p: argparse.ArgumentParser) -> None:
    """``--store FILE`` (default ``odocal-out/odocal.sqlite``)."""
    store = p.add_argument(
        "--store",
        metavar="FILE",
        default=str(Path(DEFAULT_OUT) / "odocal.sqlite"),
        help="the campaign store (default: %(default)s)",
    )
    complete_path(store)


def out_dir_arg(p, help: str, default: str | None = None) -> None:
    """``--out-dir DIR`` (dest ``out``); ``--out``, its old spelling, still works, unlisted."""
    complete_path(
        p.add_argument("--out-dir", dest="out", metavar="DIR", default=default, help=help), "dir"
    )
    p.add_argument("--out", dest="out", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def fleet_arg(p) -> None:
    """``--fleet NAME``."""
    p.add_argument("--fleet", default="default", help="fleet name (default: %(default)s)")


def open_store(path: str) -> Store:
    """An existing store (a missing one is a :class:`~odocal.coordinator.store.StoreError`)."""
    return Store.existing(path)
