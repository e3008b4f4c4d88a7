"""What every odocal command line shares: ``--log-level``, ``--version``, one-line errors.

``odocal-agent``, ``odocal-coordinator`` and ``odocal-sim`` build their parsers with
:func:`command_parser`, so all three

* take ``--log-level LEVEL`` (``debug``, ``info``, ``warning``, ``error``, in any case:
  ``DEBUG`` and ``Info`` work too) before or after a subcommand:
  ``odocal-coordinator --log-level debug status`` and ``odocal-coordinator status --log-level
  debug`` mean the same (every subcommand's parser is a :class:`CommandParser`, whose own
  ``--log-level`` leaves the program's default alone unless given);
* print ``PROG VERSION`` on ``--version`` (:data:`odocal.__version__`);
* print a shell completion script on ``--print-completion SHELL`` (bash, zsh, tcsh; ``--help``
  lists every shell the installed shtab supports). The script is generated from the parser
  itself, so it never goes stale, and completing costs the shell nothing: no Python runs at
  each TAB. :func:`complete_path` marks an option that takes a file or a directory;
* report a usage error in one line, ``PROG: error: WHAT (see PROG --help)``, exit status 2;
* log to stderr with one format, and route Python warnings (a library's ``RuntimeWarning``,
  say) into that log as records of the ``py.warnings`` logger (:func:`configure_logging`),
  never as bare ``file:line: Warning`` text.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
from typing import NoReturn

from odocal import __version__

LEVELS = ("debug", "info", "warning", "error")
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def log_level(text: str) -> str:
    """``--log-level``'s type: one of :data:`LEVELS`, whatever the case."""
    level = text.strip().lower()
    if level not in LEVELS:
        raise argparse.ArgumentTypeError(
            f"unknown level {text!r}: choose {', '.join(LEVELS)} (any case)"
        )
    return level


class CommandParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` with one-line errors and ``--log-level``.

    The option's default is :data:`argparse.SUPPRESS`: on a subcommand's parser a level given
    there overrides the program's, and none leaves it (the program's default is set on the
    top parser by :func:`command_parser`). Subparsers are of this class too
    (``add_subparsers`` makes parsers of the parent's class), so ``--log-level`` is accepted
    after any subcommand, nested ones included.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.add_argument(
            "--log-level",
            type=log_level,
            default=argparse.SUPPRESS,
            metavar="LEVEL",
            help=f"logging level: {', '.join(LEVELS)} (any case; before or after a subcommand)",
        )

    def error(self, message: str) -> NoReturn:
        """Exit 2 with one line: ``PROG: error: MESSAGE (see PROG --help)``."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def command_parser(prog: str, description: str, *, default_level: str) -> CommandParser:
    """The top parser of one program: ``--log-level`` (default ``default_level``), ``--version``."""
    parser = CommandParser(prog=prog, description=description)
    parser.set_defaults(log_level=log_level(default_level))
    parser.add_argument(
        "--version", action="version", version=f"{prog} {__version__}", help="print the version"
    )
    import shtab  # the completion script generator (a small pure-Python dependency)

    shtab.add_argument_to(
        parser,
        "--print-completion",
        help="print a shell completion script and exit, e.g. "
        f"`{prog} --print-completion bash > ~/.local/share/bash-completion/completions/{prog}`",
    )
    return parser


def complete_path(action: argparse.Action, kind: str = "file") -> argparse.Action:
    """Mark ``action`` (what ``add_argument`` returned) as taking a ``file`` or a ``dir``, for
    the completion script; returns it."""
    import shtab

    action.complete = shtab.DIRECTORY if kind == "dir" else shtab.FILE  # type: ignore[attr-defined]
    return action


def configure_logging(level: str) -> None:
    """Log records of ``level`` and above to stderr (:data:`LOG_FORMAT`), Python warnings among
    them (``py.warnings``, at ``WARNING``)."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT, stream=sys.stderr)
    logging.captureWarnings(True)


def settle_gc(young: int = 20_000) -> None:
    """For a long-running process once it is set up: everything alive now (modules, sessions,
    the simulated fleet: ~10^5 objects that live as long as the process) frozen out of the
    collector's sight, and the youngest generation collected every ``young`` allocations
    rather than CPython's 700. What such a process then allocates is short-lived messages and
    samples (a few thousand alive at a time), which no longer cost a walk of everything else:
    the recording process's collector took ~3/4 less CPU at 100 robots."""
    gc.freeze()
    gc.set_threshold(young, 10, 10)
