"""``run-fleet --adaptive``'s options: targets, error rate, budgets, squares (README: defaults).

The defaults are :class:`~odocal.coordinator.campaign.plan.CampaignConfig`'s; the README says
why each is what it is.
"""

from __future__ import annotations

import argparse
from typing import Any, Protocol

from odocal.coordinator.campaign.plan import CampaignConfig


def parse_target_se(text: str) -> tuple[float | None, float | None]:
    """``"radius=0.003,half_wheelbase=0.022"`` (mm) → (0.003, 0.022); ``"study"`` or a key
    left out → ``None``: the precision the fixed protocol (study mode) would give that robot.

    Raises
    ------
    ValueError
        On an unknown key or a value outside (0, 1] mm, naming it.
    """
    values: dict[str, float | None] = {"radius": None, "half_wheelbase": None}
    for part in filter(None, (p.strip() for p in text.split(","))):
        if part == "study":
            continue
        key, sep, value = (t.strip() for t in part.partition("="))
        if not sep or key not in values:
            raise ValueError(
                f"--target-se: expected study or radius=MM,half_wheelbase=MM, got {part!r}"
            )
        try:
            mm = float(value)
        except ValueError:
            raise ValueError(f"--target-se: {key} must be a number, got {value!r}") from None
        if not 0.0 < mm <= 1.0:
            raise ValueError(f"--target-se: {key} must be in (0, 1] mm, got {mm}")
        values[key] = mm
    return values["radius"], values["half_wheelbase"]


def parse_sides(text: str) -> tuple[int, ...]:
    """``"500,200"`` → (500, 200): the UMBmark squares' sides the design may choose (mm, each
    100–5000, the bus's bounds)."""
    try:
        sides = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ValueError(f"--umbmark-sides: expected mm,mm,..., got {text!r}") from None
    if not sides or any(not 100 <= s <= 5000 for s in sides):
        raise ValueError(f"--umbmark-sides: each side must be 100–5000 mm, got {text!r}")
    return sides


class Options(Protocol):
    """What the options are added to: a parser or one of its argument groups."""

    def add_argument(self, *args: Any, **kwargs: Any) -> Any: ...


def add_arguments(c: Options) -> None:
    """The adaptive options, in ``run-fleet``'s campaign group."""
    d = CampaignConfig()
    c.add_argument(
        "--adaptive",
        action="store_true",
        help="choose each robot's runs by the expected reduction of its estimate's variance per "
        "second of driving, stop at the targets, prove the improvement with a sequential test "
        "(attended tracks; the default is the seed's fixed protocol)",
    )
    c.add_argument(
        "--target-se",
        metavar="study|radius=MM,half_wheelbase=MM",
        help="adaptive: standard errors to reach (statistical part); default study: for each "
        "robot, what the fixed protocol would give it under the noise the fleet has measured",
    )
    c.add_argument(
        "--alpha",
        type=float,
        default=d.adaptive_alpha,
        help="adaptive: the sequential test's false-claim rate per robot (default %(default)s)",
    )
    c.add_argument(
        "--adaptive-budget",
        type=float,
        default=d.adaptive_budget_s,
        metavar="S",
        help="adaptive: robot seconds of calibration driving at most (default %(default)s)",
    )
    c.add_argument(
        "--post-budget",
        type=float,
        default=d.adaptive_post_budget_s,
        metavar="S",
        help="adaptive: robot seconds of driving for the before/after test at most: post runs"
        " and any baseline block for it (default %(default)s)",
    )
    c.add_argument(
        "--umbmark-sides",
        metavar="MM,MM",
        help="adaptive: UMBmark square sides to choose from (default "
        f"{','.join(str(s) for s in d.adaptive_sides_mm)}; the print is only the start mark)",
    )


def config_fields(args: argparse.Namespace) -> dict:
    """The :class:`CampaignConfig` fields of the adaptive options (ValueError on bad ones)."""
    if not 0.0 < args.alpha < 0.5:
        raise ValueError(f"--alpha must be in (0, 0.5), got {args.alpha}")
    if args.adaptive and args.hands_off:
        raise ValueError(
            "--adaptive runs on the attended tracks (circuit, strip, square); it does not "
            "combine with --hands-off (notes/adaptive.md says what that would take)"
        )
    radius, half_wheelbase = parse_target_se(args.target_se or "")
    sides = (
        parse_sides(args.umbmark_sides)
        if args.umbmark_sides
        else CampaignConfig().adaptive_sides_mm
    )
    return {
        "adaptive": bool(args.adaptive),
        "target_se_radius_mm": radius,
        "target_se_half_wheelbase_mm": half_wheelbase,
        "adaptive_alpha": float(args.alpha),
        "adaptive_budget_s": float(args.adaptive_budget),
        "adaptive_post_budget_s": float(args.post_budget),
        "adaptive_sides_mm": sides,
    }
