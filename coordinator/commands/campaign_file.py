"""A campaign file: everything ``run-fleet`` (and ``plan``) takes, in one TOML file a lab keeps.

Every key is a ``run-fleet`` option without its ``--`` (``linear-runs = 10``, ``hands-off =
true``, ``connect = ["tcp/10.0.0.2:7447"]``), so ``run-fleet --help`` documents the file; a
few take TOML's own shapes: ``robots`` a list of ids (``plan``: or a count), ``tracks`` and
``fleet-spread`` tables (``tracks = {circuit = 2, square = 1, strip = 1}``). A key not in the
file keeps the option's default; an option given on the command line overrides the file
(``run-fleet --campaign lab.toml --speed 50``). Paths are relative to the current directory,
as on the command line.

:class:`CampaignFile` is the one definition: its bounds check the file and, the same way,
the effective options (file and command line together), and an error names the key
(``lab.toml: speed: Expected `int` >= 10, got 5``, ``--speed: ...``).
``--save-campaign FILE`` writes the effective options (every key) in this format.
"""

from __future__ import annotations

import argparse
import json
import re
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from odocal.coordinator.campaign.plan import EstimatorName, parse_fleet_spread
from odocal.schemas.serial_messages import RobotId

Count = Annotated[int, msgspec.Meta(ge=0, le=100)]
Seconds = Annotated[float, msgspec.Meta(ge=0.0, le=86400.0)]
Port = Annotated[int, msgspec.Meta(ge=0, le=65535)]


class FleetSpread(msgspec.Struct, frozen=True, forbid_unknown_fields=True, rename="kebab"):
    radius: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.06
    half_wheelbase: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.15


class Tracks(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """``tracks = {circuit = 2, square = 1, strip = 1}``: a kind left out is unlimited."""

    circuit: Annotated[int, msgspec.Meta(ge=1, le=1000)] | None = None
    square: Annotated[int, msgspec.Meta(ge=1, le=1000)] | None = None
    strip: Annotated[int, msgspec.Meta(ge=1, le=1000)] | None = None
    station: Annotated[int, msgspec.Meta(ge=1, le=1000)] | None = None


class CampaignFile(
    msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, rename="kebab",
    omit_defaults=True,
):  # fmt: skip
    """The file's keys (``None``: not given); the bounds are the campaign's and the bus's."""

    # robots (a fleet name is a bus key chunk)
    fleet: Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] | None = None
    robots: list[RobotId] | Annotated[int, msgspec.Meta(ge=1, le=1000)] | None = None
    expect: Annotated[int, msgspec.Meta(ge=1, le=1000)] | None = None
    max_robots: Annotated[int, msgspec.Meta(ge=1, le=100000)] | None = None
    discovery_timeout: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] | None = None
    sim: str | None = None
    # the campaign
    linear_runs: Count | None = None
    umbmark_runs: Count | None = None
    umbmark_laps: Annotated[int, msgspec.Meta(ge=1, le=10)] | None = None
    circuit_runs: Annotated[int, msgspec.Meta(ge=1, le=100)] | None = None
    speed: Annotated[int, msgspec.Meta(ge=10, le=1000)] | None = None
    telemetry_ms: Annotated[int, msgspec.Meta(ge=0, le=60000)] | None = None
    max_attempts: Annotated[int, msgspec.Meta(ge=1, le=100)] | None = None
    run_timeout: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] | None = None
    estimator: EstimatorName | None = None
    tracks: Tracks | None = None
    no_post: bool | None = None
    hands_off: bool | None = None
    station_approach: Annotated[int, msgspec.Meta(ge=100, le=2000)] | None = None
    track_scale: Annotated[float, msgspec.Meta(ge=0.9, le=1.1)] | None = None
    track_scale_sd: Annotated[float, msgspec.Meta(ge=0.0, le=0.1)] | None = None
    fleet_spread: FleetSpread | None = None
    no_button: bool | None = None
    unattended: bool | None = None
    # adaptive (campaign/adaptive_options.py checks the cross-field rules)
    adaptive: bool | None = None
    target_se: str | None = None
    alpha: Annotated[float, msgspec.Meta(gt=0.0, lt=0.5)] | None = None
    adaptive_budget: Annotated[float, msgspec.Meta(gt=0.0, le=86400.0)] | None = None
    post_budget: Annotated[float, msgspec.Meta(gt=0.0, le=86400.0)] | None = None
    umbmark_sides: str | None = None
    # the lab's times (plan, and run-fleet's ETA)
    people: Annotated[int, msgspec.Meta(ge=1, le=100)] | None = None
    place_s: Seconds | None = None
    measure_s: Seconds | None = None
    # outputs
    out_dir: str | None = None
    store: str | None = None
    quiet: bool | None = None
    rerun: Literal["save", "serve", "connect", "off"] | None = None
    rerun_path: str | None = None
    rerun_url: str | None = None
    rerun_bind: str | None = None
    rerun_port: Port | None = None
    rerun_web_port: Port | None = None
    # zenoh
    mode: Literal["peer", "client", "router"] | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    config: str | None = None
    cfg: list[str] | None = None


#: Sections of a written file: (comment, keys in file spelling).
SECTIONS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("robots", ("fleet", "robots", "expect", "max-robots", "discovery-timeout", "sim")),
    ("the campaign (run-fleet --help says what each key means)", (
        "linear-runs", "umbmark-runs", "umbmark-laps", "circuit-runs", "speed", "telemetry-ms",
        "max-attempts", "run-timeout", "estimator", "no-post", "hands-off", "station-approach",
        "track-scale", "track-scale-sd", "no-button", "unattended", "tracks", "fleet-spread",
        "adaptive", "target-se", "alpha", "adaptive-budget", "post-budget", "umbmark-sides")),
    ("the lab's times, s (plan, and run-fleet's ETA)", ("people", "place-s", "measure-s")),
    ("outputs", ("out-dir", "store", "quiet", "rerun", "rerun-path", "rerun-url", "rerun-bind",
                 "rerun-port", "rerun-web-port")),
    ("zenoh", ("mode", "connect", "listen", "config", "cfg")),
)  # fmt: skip
#: Options whose parser action appends (a file's list is replaced, not extended, by the flag).
APPENDED = ("connect", "listen", "cfg")
#: The option a field is (``dest``), where it is not the field's name.
DEST = {"out_dir": "out"}


class CampaignFileError(ValueError):
    """A campaign file or the effective options out of bounds; the message names the key."""


def _fields() -> tuple[str, ...]:
    return CampaignFile.__struct_fields__


def load(path: str | Path) -> CampaignFile:
    """Read and validate a campaign file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignFileError(f"{p}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignFileError(f"{p}: not TOML: {exc}") from None
    try:
        return msgspec.convert(data, CampaignFile)
    except msgspec.ValidationError as exc:
        raise CampaignFileError(f"{p}: {_named(str(exc))}") from None


def _named(message: str) -> str:
    """msgspec's ``Expected `int | null` >= 10 - at `$.speed``` as ``speed: Expected `int` >=
    10``."""
    what, sep, where = message.partition(" - at ")
    what = what.replace(" | null", "")
    found = re.search(r"`\$\.([^`]*)`", where)
    return f"{found.group(1)}: {what}" if sep and found else what


def to_options(cf: CampaignFile) -> dict[str, object]:
    """The file's keys as parser values (``dest`` → value: robots as ``a,b``, tracks as
    ``circuit=2,…``, as the command line spells them)."""
    out: dict[str, object] = {}
    for name in _fields():
        value = getattr(cf, name)
        if value is None:
            continue
        if name == "robots":
            value = ",".join(value) if isinstance(value, list) else str(value)
        elif name == "tracks":
            kinds = msgspec.to_builtins(value)
            value = ",".join(f"{k}={n}" for k, n in kinds.items())
        elif name == "fleet_spread":
            value = f"radius={value.radius},half_wheelbase={value.half_wheelbase}"
        elif name == "rerun_path":
            value = Path(value)
        out[DEST.get(name, name)] = value
    return out


def from_options(args: argparse.Namespace) -> CampaignFile:
    """The effective options as a :class:`CampaignFile` (checked against its bounds)."""
    from odocal.coordinator.campaign.plan import parse_tracks

    data: dict[str, object] = {}
    for name in _fields():
        value = getattr(args, DEST.get(name, name), None)
        if value is None:
            continue
        if name == "robots":
            value = [r for r in str(value).split(",") if r]
            value = int(value[0]) if len(value) == 1 and value[0].isdigit() else value
        elif name == "tracks":
            value = parse_tracks(value)
        elif name == "fleet_spread":
            r, hw = parse_fleet_spread(value)
            value = {"radius": r, "half-wheelbase": hw}
        elif isinstance(value, Path):
            value = str(value)
        data[name.replace("_", "-")] = value
    try:
        return msgspec.convert(data, CampaignFile)
    except msgspec.ValidationError as exc:
        raise CampaignFileError(f"--{_named(str(exc))}") from None


def resolve(
    args: argparse.Namespace,
    parse_with: Callable[[dict], argparse.Namespace],
    *,
    counts: bool = False,
) -> argparse.Namespace:
    """``args`` with the campaign file (``args.campaign``) under the command line's options.

    ``parse_with(defaults)`` parses the same command line with ``defaults`` set on the
    command's parser: with a marker for every key it tells which options the command line gave
    (an appended option's marker is ``None``, so its list is the command line's alone).
    ``counts``: ``robots`` may be a count (``plan``), not only ids.
    """
    path = getattr(args, "campaign", None)
    if not path:
        from_options(args)  # the bounds apply to the command line alone too
        return args
    cf = load(path)
    if isinstance(cf.robots, int) and not counts:
        raise CampaignFileError(
            f"{path}: robots: {cf.robots} is a count, for plan; run-fleet takes robot ids "
            f'(robots = ["r01", "r02"]) or expect = {cf.robots}'
        )
    options = to_options(cf)
    unset = object()
    markers = {d: (None if d in APPENDED else unset) for d in options}
    probe = parse_with(markers)
    for dest, value in options.items():
        if getattr(probe, dest, unset) in (None, unset):
            setattr(args, dest, value)
    from_options(args)
    return args


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(value, Sequence):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def dumps(cf: CampaignFile, header: str = "") -> str:
    """The file's text: one commented section per group of keys."""
    data = msgspec.to_builtins(cf)
    lines = [f"# {line}" for line in header.splitlines()]
    for title, keys in SECTIONS:
        present = [k for k in keys if k in data]
        if present:
            lines += ["", f"# {title}"]
            lines += [f"{k} = {_toml_value(data[k])}" for k in present]
    return "\n".join(lines).lstrip("\n") + "\n"


def save(args: argparse.Namespace, path: str | Path, program: str) -> Path:
    """Write the effective options (every key) to ``path``."""
    cf = from_options(args)
    p = Path(path)
    header = (
        f"odocal campaign file, written by {program}: use it with\n"
        f"    odocal-coordinator run-fleet --campaign {p.name}   (or plan --campaign {p.name})\n"
        "Every key is a run-fleet option without its --; an option on the command line wins."
    )
    p.write_text(dumps(cf, header), encoding="utf-8")
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--campaign FILE`` and ``--save-campaign FILE``."""
    from odocal.commandline import complete_path

    g = p.add_argument_group("campaign file")
    complete_path(g.add_argument(
        "--campaign", metavar="FILE",
        help="read the options from this TOML file (every key an option without its --); "
        "options given here override it",
    ))  # fmt: skip
    complete_path(g.add_argument(
        "--save-campaign", metavar="FILE",
        help="write the effective options (the file's and these) to this TOML file",
    ))  # fmt: skip
