r"""Scenario files: what a simulated fleet is made of, as TOML.

A scenario names a fleet, the datasheet parameters every robot's firmware starts with
(``[nominal]``), the true dimensions of each robot (listed ``[[robot]]`` entries, plus
``generate`` robots drawn from ``[tolerance]``), and the simulator's noise, track, motion and
sensor settings. It is parsed with :mod:`tomllib` and validated by :func:`msgspec.convert` into
frozen Structs; an unknown key, a wrong type or an out-of-range value raises
:class:`ScenarioError` naming the file and the field path (``$.noise.slip_sd``).

Every table but the top-level ``seed`` is optional; ``simswarm/scenarios/*.toml`` are complete
examples (``default.toml`` is the contract's reference shape).

Robots and their truths
-----------------------
:meth:`Scenario.robots` (also :func:`robot_truths`) returns one :class:`RobotTruth` per robot:
the listed robots first, in file order, with their given values; then ``generate`` robots with
ids ``r00, r01, ...``. Generated ids are ``"r"`` followed by the zero-padded index, with
``max(2, len(str(generate - 1)))`` digits: ``r00..r99`` for up to 100 robots, ``r000..r999``
for up to 1000, at most ``r99999`` (``generate <= 100000``), so ids stay within the serial
wire's 8 characters. Every id matches ``[A-Za-z0-9_-]{1,8}`` and all ids are unique (a listed
``"r00"`` clashing with a generated one is rejected).

Generated truths are drawn from a :class:`numpy.random.Generator` (default
:meth:`Scenario.rng` ``(TRUTH_STREAM)``, i.e. seeded from ``seed``), spawned into two child
generators: the first draws a standard-normal matrix :math:`z` of shape ``(generate, 3)``, row
:math:`i` for robot :math:`i`, and

.. math::

    R_{l,i} = \mu_R + \sigma_R z_{i0}, \qquad R_{r,i} = \mu_R + \sigma_R z_{i1}, \qquad
    L_i = \mu_L + \sigma_L z_{i2},

so left and right radii are drawn **independently** from the same radius distribution and a
robot's truth does not change when ``generate`` grows. The second draws per-robot motor gains
:math:`g = 1 + \sigma_g z` (``noise.motor_gain_sd``) for every robot, listed ones included
(unless given), in id order. True counts per revolution are the edition's exact gear-ratio
value (:data:`EDITION_COUNTS_PER_REV`; Standard 358.331), not the rounded nominal, unless a
``[[robot]]`` gives ``counts_per_rev``. Every truth must satisfy the bounds of
:mod:`odocal.schemas.params` (radius 10–25 mm, :math:`|R_l-R_r|\le 3` mm, L 30–60 mm, counts
100–2000); a draw outside them raises :class:`ScenarioError` naming the robot and field.

Top-level keys and their defaults (the Struct field defaults are the one place they live)
-----------------------------------------------------------------------------------------
Top level: ``seed`` (required, integer >= 0), ``fleet`` (``"default"``; key-expression safe
``[A-Za-z0-9_-]``, <= 32 chars), ``generate`` (0; at most 100000), ``edition``
(``"standard"`` | ``"turtle"`` | ``"hyper"``, default standard; sets the true counts per rev),
``description`` (``""``, free text).

A scenario may describe no robot (``reference.toml`` lists the defaults only); what a simulator
is given must have at least one, which :func:`check_runnable` checks (naming ``$.generate``).

Tables: ``[nominal]``, ``[tolerance]``, ``[[robot]]``, ``[noise]``, ``[tracks]``, ``[motion]``
and ``[sensors]``, each one Struct of :mod:`odocal.schemas.scenario_tables`, whose docstring
lists every key with its default and unit; import them from here.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from odocal.schemas import params as P
from odocal.schemas.scenario_tables import (
    ID_PATTERN,
    HalfWheelbaseSpread,
    Motion,
    Noise,
    Nominal,
    Pid,
    RadiusSpread,
    RobotSpec,
    Sensors,
    Tolerance,
    Tracks,
)

__all__ = [
    "EDITION_COUNTS_PER_REV",
    "EDITION_TOP_SPEED_MM_S",
    "Edition",
    "FLEET_PATTERN",
    "HalfWheelbaseSpread",
    "ID_PATTERN",
    "MAX_GENERATE",
    "Motion",
    "Noise",
    "Nominal",
    "Pid",
    "RadiusSpread",
    "RobotSpec",
    "RobotTruth",
    "Scenario",
    "ScenarioError",
    "Sensors",
    "check_runnable",
    "TRUTH_STREAM",
    "Tolerance",
    "Tracks",
    "generated_ids",
    "load_scenario",
    "parse_scenario",
    "robot_truths",
]

Edition = Literal["standard", "turtle", "hyper"]

#: True encoder counts per wheel revolution (12 counts per motor turn × gear ratio).
EDITION_COUNTS_PER_REV: dict[str, float] = {
    "standard": P.STANDARD_COUNTS_PER_REV,  # 358.331
    "turtle": 12 * 75.81,  # 909.72
    "hyper": 12 * 15.25,  # 183.0 (gear ratio uncertain)
}
#: Top wheel speed at full motor command (400), mm/s (Pololu figures).
EDITION_TOP_SPEED_MM_S: dict[str, float] = {"standard": 1500.0, "turtle": 400.0, "hyper": 4000.0}

#: :meth:`Scenario.rng` stream reserved for the robots' true dimensions and motor gains.
TRUTH_STREAM = 0

MAX_GENERATE = 100_000
FLEET_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file and the field path."""


class RobotTruth(msgspec.Struct, frozen=True, kw_only=True):
    """One simulated robot's true body: id, dimensions (mm), counts per rev, motor gains."""

    id: str
    wheel_radius_left_mm: float
    wheel_radius_right_mm: float
    half_wheelbase_mm: float
    counts_per_rev: float
    motor_gain_left: float = 1.0
    motor_gain_right: float = 1.0
    generated: bool = False
    note: str = ""

    def dimensions(self) -> tuple[float, float, float]:
        """``(R_l, R_r, L)`` in millimetres."""
        return (self.wheel_radius_left_mm, self.wheel_radius_right_mm, self.half_wheelbase_mm)

    def params(self) -> P.RobotParams:
        """The true dimensions as a validated :class:`RobotParams` (provenance ``manual``)."""
        return P.RobotParams.build(
            wheel_radius_left_mm=self.wheel_radius_left_mm,
            wheel_radius_right_mm=self.wheel_radius_right_mm,
            half_wheelbase_mm=self.half_wheelbase_mm,
            counts_per_rev=self.counts_per_rev,
            provenance=P.Provenance(source="manual"),
        )


class Scenario(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A parsed scenario file (see the module docstring for every field and default)."""

    seed: Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
    fleet: Annotated[str, msgspec.Meta(pattern=FLEET_PATTERN)] = "default"
    generate: Annotated[int, msgspec.Meta(ge=0, le=MAX_GENERATE)] = 0
    edition: Edition = "standard"
    description: str = ""
    nominal: Nominal = Nominal()
    tolerance: Tolerance = Tolerance()
    listed: tuple[RobotSpec, ...] = msgspec.field(default=(), name="robot")
    noise: Noise = Noise()
    tracks: Tracks = Tracks()
    motion: Motion = Motion()
    sensors: Sensors = Sensors()

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for i, spec in enumerate(self.listed):
            if spec.id in seen:
                raise ValueError(f"duplicate robot id {spec.id!r} - at `$.robot[{i}].id`")
            seen.add(spec.id)
        generated = set(generated_ids(self.generate))
        for i, spec in enumerate(self.listed):
            if spec.id in generated:
                raise ValueError(
                    f"robot id {spec.id!r} clashes with a generated id "
                    f"(generate = {self.generate}) - at `$.robot[{i}].id`"
                )

    @property
    def n_robots(self) -> int:
        """Listed plus generated robots."""
        return len(self.listed) + self.generate

    def robot_ids(self) -> list[str]:
        """Every robot id, listed first, then generated."""
        return [s.id for s in self.listed] + generated_ids(self.generate)

    def rng(self, stream: int) -> np.random.Generator:
        """An independent generator for one use of randomness, seeded from ``seed``.

        ``stream`` :data:`TRUTH_STREAM` (0) is the robots' truths; simulators use others.
        """
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(stream,)))

    def nominal_params(self) -> P.RobotParams:
        """The datasheet :class:`RobotParams` (version 0) every robot's firmware starts with."""
        return P.RobotParams.build(
            wheel_radius_left_mm=self.nominal.wheel_radius_mm,
            wheel_radius_right_mm=self.nominal.wheel_radius_mm,
            half_wheelbase_mm=self.nominal.half_wheelbase_mm,
            counts_per_rev=self.nominal.counts_per_rev,
            version=0,
            provenance=P.Provenance(source="datasheet"),
        )

    @property
    def true_counts_per_rev(self) -> float:
        """The edition's exact counts per wheel revolution (truth unless a robot overrides)."""
        return EDITION_COUNTS_PER_REV[self.edition]

    def robots(self, rng: np.random.Generator | None = None) -> list[RobotTruth]:
        """Per robot its id and true body; see :func:`robot_truths`."""
        return robot_truths(self, rng)

    def replace(self, **changes: object) -> Scenario:
        """A validated copy with top-level fields replaced (Structs or plain TOML-like values).

        ``scenario.replace(noise={"slip_sd": 0.0}, generate=10)``; a table given as a dict
        replaces that whole table (its other fields take their defaults). Use ``robot=`` for the
        listed robots. Raises :class:`ScenarioError` like :func:`parse_scenario`.
        """
        raw = msgspec.to_builtins(self)
        raw.update({k: msgspec.to_builtins(v) for k, v in changes.items()})
        return _convert(raw, "<replace>")


def generated_ids(n: int) -> list[str]:
    """Ids of ``n`` generated robots: ``r`` + index zero-padded to ``max(2, len(str(n-1)))``."""
    width = max(2, len(str(max(n - 1, 0))))
    return [f"r{i:0{width}d}" for i in range(n)]


def robot_truths(scenario: Scenario, rng: np.random.Generator | None = None) -> list[RobotTruth]:
    """True dimensions of every robot: listed ones first, then ``generate`` drawn ones.

    Parameters
    ----------
    scenario
        The parsed scenario.
    rng
        Source of the draws; default ``scenario.rng(TRUTH_STREAM)`` (reproducible from ``seed``).

    Raises
    ------
    ScenarioError
        If a drawn robot falls outside the :mod:`odocal.schemas.params` bounds (names the robot
        and field).
    """
    dims, gains = _draw(scenario, rng)
    listed = scenario.listed
    out: list[RobotTruth] = []
    for k, rid in enumerate(scenario.robot_ids()):
        spec = listed[k] if k < len(listed) else None
        rl, rr, half = spec.dimensions() if spec else dims[k - len(listed)].tolist()
        gl, gr = gains[k].tolist()
        if spec is not None:
            gl = gl if spec.motor_gain_left is None else spec.motor_gain_left
            gr = gr if spec.motor_gain_right is None else spec.motor_gain_right
        out.append(
            RobotTruth(
                id=rid,
                wheel_radius_left_mm=rl,
                wheel_radius_right_mm=rr,
                half_wheelbase_mm=half,
                counts_per_rev=(spec and spec.counts_per_rev) or scenario.true_counts_per_rev,
                motor_gain_left=gl,
                motor_gain_right=gr,
                generated=spec is None,
                note=spec.note if spec else "",
            )
        )
    return out


def _draw(scenario: Scenario, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
    """Generated ``(R_l, R_r, L)`` rows ``(generate, 3)`` and all robots' gains ``(n, 2)``."""
    if rng is None:
        rng = scenario.rng(TRUTH_STREAM)
    dims_rng, gain_rng = rng.spawn(2)
    r, h = scenario.tolerance.wheel_radius_mm, scenario.tolerance.half_wheelbase_mm
    z = dims_rng.standard_normal((scenario.generate, 3))
    dims = np.array([r.mean, r.mean, h.mean]) + np.array([r.sd, r.sd, h.sd]) * z
    gains = 1.0 + scenario.noise.motor_gain_sd * gain_rng.standard_normal((scenario.n_robots, 2))
    _check_drawn(generated_ids(scenario.generate), dims, gains[len(scenario.listed) :])
    return dims, gains


def _check_drawn(ids: Sequence[str], dims: np.ndarray, gains: np.ndarray) -> None:
    """Vectorised bounds check of drawn truths; raise naming the first offending robot."""
    diff = np.abs(dims[:, 1] - dims[:, 0])
    checks = (
        ("wheel_radius_left_mm", "", dims[:, 0], P.RADIUS_MIN_MM, P.RADIUS_MAX_MM),
        ("wheel_radius_right_mm", "", dims[:, 1], P.RADIUS_MIN_MM, P.RADIUS_MAX_MM),
        ("half_wheelbase_mm", "", dims[:, 2], P.HALF_WHEELBASE_MIN_MM, P.HALF_WHEELBASE_MAX_MM),
        ("wheel_radius_right_mm", "|left - right| ", diff, 0.0, P.RADIUS_MAX_DIFF_MM),
        ("motor_gain_left", "", gains[:, 0], 0.5, 1.5),
        ("motor_gain_right", "", gains[:, 1], 0.5, 1.5),
    )
    for field, what, values, lo, hi in checks:
        bad = np.flatnonzero((values < lo) | (values > hi))
        if bad.size:
            i = int(bad[0])
            raise ScenarioError(
                f"generated robot {ids[i]!r}: {field} {what}= {values[i]:.4f} outside "
                f"[{lo}, {hi}] (drawn from [tolerance]; reduce the sd)"
            )


_ROBOT_PATH = re.compile(r"\$\.robot\[(\d+)\]")


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML text.

    Parameters
    ----------
    text
        The TOML document.
    source
        Name used in error messages (usually the file path).

    Raises
    ------
    ScenarioError
        ``"<source>: <what> - at `$.path.to.field`"``; for a ``[[robot]]`` entry the robot's id
        is appended.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: invalid TOML: {exc}") from exc
    return _convert(raw, source)


def _convert(raw: dict, source: str) -> Scenario:
    """Validate a TOML-like mapping into a :class:`Scenario` (including the drawn truths)."""
    try:
        scenario = msgspec.convert(raw, Scenario)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        m = _ROBOT_PATH.search(msg)
        robots = raw.get("robot")
        if m and isinstance(robots, list) and int(m.group(1)) < len(robots):
            entry = robots[int(m.group(1))]
            rid = entry.get("id") if isinstance(entry, dict) else None
            msg += f" (robot id {rid!r})"
        raise ScenarioError(f"{source}: {msg}") from exc
    try:
        _draw(scenario, None)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from exc
    return scenario


def check_runnable(scenario: Scenario, source: str = "<scenario>") -> Scenario:
    """``scenario`` if a simulated fleet can be made of it, else :class:`ScenarioError`.

    Parsing accepts a scenario without robots (a file of defaults); a simulator needs at least
    one: ``generate >= 1`` or a ``[[robot]]`` table. The message names the field, as a parse
    error does: ``"<source>: no robot to simulate ... - at `$.generate`"``.
    """
    if scenario.n_robots == 0:
        raise ScenarioError(
            f"{source}: no robot to simulate: generate = 0 and no [[robot]] table - at "
            "`$.generate` (set generate = N for N drawn robots, or list [[robot]] tables)"
        )
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (see :func:`parse_scenario`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc}") from exc
    return parse_scenario(text, source=str(path))
