"""The three command lines agree: every option and positional explained, one spelling per
meaning, ``--log-level`` in any case before or after a subcommand, ``--version``, one-line
usage errors (:mod:`odocal.commandline`)."""

from __future__ import annotations

import argparse
import logging
import warnings

import pytest

import odocal
from odocal import commandline
from odocal.agent import cli as agent_cli
from odocal.coordinator import cli as coordinator_cli
from odocal.simswarm import cli as sim_cli

PARSERS = {
    "odocal-agent": agent_cli.build_parser,
    "odocal-coordinator": coordinator_cli.build_parser,
    "odocal-sim": sim_cli.build_parser,
}


def _walk(parser: argparse.ArgumentParser, path: str):
    """(command path, action) of every argument of ``parser`` and of its subcommands.

    argparse has no public list of a parser's arguments: this reads ``_actions``, in a test.
    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{path} {name}")
        else:
            yield path, action


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_every_option_and_positional_says_what_it_is(prog: str) -> None:
    missing = [
        f"{path}: {'/'.join(a.option_strings) or a.dest}"
        for path, a in _walk(PARSERS[prog](), prog)
        if not isinstance(a, argparse._HelpAction) and not (a.help and a.help.strip())
    ]
    assert not missing, missing


def test_one_spelling_for_one_meaning_across_the_commands() -> None:
    """An output file is ``--output/-o FILE``, an output directory ``--out-dir DIR``, the store
    ``--store FILE``, a scenario ``--scenario NAME|FILE`` (old spellings: hidden aliases)."""
    seen: dict[str, set[str]] = {}
    for prog, build in PARSERS.items():
        for _path, a in _walk(build(), prog):
            if a.help == argparse.SUPPRESS or not a.option_strings:
                continue
            for opt in a.option_strings:
                seen.setdefault(opt, set()).add(f"{a.metavar or a.dest}")
    assert seen["--output"] == {"FILE"} and seen["-o"] == {"FILE"}
    assert seen["--out-dir"] == {"DIR"} and "--out" not in seen
    assert seen["--store"] == {"FILE"}
    assert seen["--scenario"] == {"NAME|FILE"}
    assert seen["--log-level"] == {"LEVEL"}


@pytest.mark.parametrize(
    ("prog", "argv", "level"),
    [
        ("odocal-agent", ["--port", "x", "--log-level", "DEBUG"], "debug"),
        ("odocal-agent", ["--port", "x"], "info"),
        ("odocal-coordinator", ["status"], "warning"),
        ("odocal-coordinator", ["--log-level", "Info", "status"], "info"),
        ("odocal-coordinator", ["status", "--log-level", "ERROR"], "error"),
        ("odocal-coordinator", ["params", "export", "A", "--log-level", "debug"], "debug"),
        ("odocal-coordinator", ["run-fleet", "--sim", "3", "--log-level", "INFO"], "info"),
        ("odocal-sim", ["run", "--scenario", "default", "--log-level", "WARNING"], "warning"),
        ("odocal-sim", ["--log-level", "debug", "pty", "--scenario", "default"], "debug"),
        ("odocal-sim", ["scenarios"], "info"),
    ],
)
def test_log_levels_in_any_case_before_or_after_the_subcommand(prog, argv, level) -> None:
    assert PARSERS[prog]().parse_args(argv).log_level == level


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_version_and_a_bad_level_is_a_one_line_error(prog: str, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        PARSERS[prog]().parse_args(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out == f"{prog} {odocal.__version__}\n"
    with pytest.raises(SystemExit) as done:
        PARSERS[prog]().parse_args(["--log-level", "verbose"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: argument --log-level")
    assert "unknown level 'verbose'" in err and f"(see {prog} --help)" in err


def test_python_warnings_become_log_records(caplog) -> None:
    # a CLI run in this process before may have left logging's capture on with another
    # showwarning in place (pytest restores it per test): start from capture off
    logging.captureWarnings(False)
    commandline.configure_logging("warning")
    try:
        with caplog.at_level("WARNING", logger="py.warnings"):
            warnings.warn("a library's complaint", RuntimeWarning, stacklevel=1)
        assert [r.name for r in caplog.records] == ["py.warnings"]
        assert "a library's complaint" in caplog.records[0].getMessage()
    finally:
        logging.captureWarnings(False)
