"""Entity-path layout of a campaign's Rerun recording and its default blueprint.

Paths (millimetres, seconds; the floor is drawn y up)::

    tracks/<kind>/<n>                      printed track placed on the floor (static transform)
    tracks/<kind>/<n>/{outline,centreline,ticks,marks,label}
    fleet/<robot>/pose                     current pose (Points2D) + heading (Arrows2D), over time
    fleet/<robot>/runs/<run_id>            the run: its true trajectory (simulation) and its
                                           odometry, the two strips of one LineStrips2D (label,
                                           on hover: robot, run, phase, procedure, ...), and
                                           where the ticks were detected (Points2D)
    fleet/<robot>/signals/sensors          line-sensor readings DN1..DN5 (Scalars, 5 per row)
    fleet/<robot>/signals/sensors/threshold, .../edges   detection threshold, rising edges used
    fleet/<robot>/signals/wheel_speed      wheel speeds left, right (mm/s)
    fleet/<robot>/signals/counts           cumulative encoder counts left, right
    results/umbmark/<phase>/<robot>/<dir>  UMBmark end points [x, y] (mm), ``.../cg`` centre of
                                           gravity
    results/linear/<phase>                 mean linear error per robot (BarChart), ``table``
    results/dimensions                     measured R_l, R_r, L per robot and estimator (Markdown)
    results/outliers, results/statistics, results/summary   Markdown

Timelines: ``sim_time`` (duration, seconds since the campaign's start — simulated time in
simulation, the coordinator's clock on real robots) and ``run`` (sequence: the run id; on the
runs and the pose only — the series are on ``sim_time``). Every series ends each run with one
NaN row (drawn as a gap, so runs are not joined). What of each run is kept: :mod:`.decimate`.

The blueprint has three tabs: **Floor** (one 2D view of ``tracks/**`` and ``fleet/**``),
**Signals** (per robot: line sensors with threshold and edges, wheel speeds, encoder counts, in
a window that follows the time cursor) and **Results** (UMBmark before/after, linear errors
before/after, dimensions, statistics, outliers). Rerun's entity filters accept only a trailing
``/**``, so the per-robot Signals views are listed explicitly for the first robots.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "sim_time"
RUN_TIMELINE = "run"
PHASES = ("baseline", "calibrated")
Entities = list[tuple[str, list[Any]]]
SIGNAL_GROUPS = (
    ("sensors", "line sensors DN1..DN5, threshold, rising edges"),
    ("wheel_speed", "wheel speeds (mm/s)"),
    ("counts", "encoder counts"),
)


def robot_path(robot: str) -> str:
    """``fleet/<robot>``."""
    return f"fleet/{robot}"


def run_path(robot: str, run_id: int | str) -> str:
    """``fleet/<robot>/runs/<run_id>``."""
    return f"fleet/{robot}/runs/{run_id}"


def signals_path(robot: str, group: str) -> str:
    """``fleet/<robot>/signals/<group>`` with group ``sensors``, ``wheel_speed`` or ``counts``."""
    return f"fleet/{robot}/signals/{group}"


def track_path(name: str) -> str:
    """``tracks/<kind>/<n>`` for a track named ``<kind>/<n>``."""
    return f"tracks/{name}"


def robot_colour(index: int) -> tuple[int, int, int]:
    """A distinct colour per robot index (golden-ratio hue steps, HSV with s 0.65, v 0.95)."""
    h = (0.61803398875 * index + 0.05) % 1.0
    i, f = int(h * 6), h * 6 - int(h * 6)
    v, s = 0.95, 0.65
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i % 6]
    return (int(255 * rgb[0]), int(255 * rgb[1]), int(255 * rgb[2]))


def _signals(robots: Sequence[str], window_s: float) -> rrb.Container | rrb.View:
    window = rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
        end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.5),
    )
    if not robots:
        return rrb.TimeSeriesView(origin="fleet", name="Signals (all robots)", time_ranges=window)
    tabs = []
    for robot in robots:
        views = [
            rrb.TimeSeriesView(
                origin=signals_path(robot, group),
                name=f"{robot}: {text}",
                time_ranges=window,
                plot_legend=rrb.PlotLegend(visible=True),
            )
            for group, text in SIGNAL_GROUPS
        ]
        tabs.append(rrb.Vertical(*views, row_shares=[2, 1, 1], name=robot))
    return rrb.Tabs(*tabs, name="Signals")


def _results() -> rrb.Container:
    umb = [
        rrb.Spatial2DView(
            origin="results/umbmark",
            contents=[f"+ results/umbmark/{phase}/**"],
            name=f"UMBmark {phase} (mm): ● CW ■ CCW, large = centre of gravity",
        )
        for phase in PHASES
    ]
    linear = rrb.BarChartView(
        origin="results/linear",
        name="Mean linear error per robot (mm): baseline left, calibrated right",
        plot_legend=rrb.PlotLegend(visible=True),
    )
    docs = [
        rrb.TextDocumentView(origin=f"results/{name}", contents=f"results/{name}", name=title)
        for name, title in (
            ("summary", "Summary"),
            ("dimensions", "Measured dimensions"),
            ("statistics", "Statistics"),
            ("outliers", "Outliers"),
        )
    ]
    table = rrb.TextDocumentView(
        origin="results/linear/table", contents="results/linear/table", name="Linear errors"
    )
    return rrb.Vertical(
        rrb.Horizontal(*umb, linear, column_shares=[1, 1, 1]),
        rrb.Horizontal(docs[0], docs[1], docs[2], rrb.Tabs(docs[3], table)),
        row_shares=[3, 2],
        name="Results",
    )


#: Styles of what the runs log without them (each component of a run's entity costs about
#: 650 bytes of the file per run; the tracks and the pose marker set their own).
FLOOR_DEFAULTS = [
    rr.LineStrips2D.from_fields(radii=-1.0, draw_order=20.0, show_labels=False),
    rr.Points2D.from_fields(radii=-4.0, draw_order=25.0),
]


def build_blueprint(
    robots: Sequence[str] = (),
    *,
    max_signal_robots: int = 6,
    window_s: float = 20.0,
    active_tab: int = 0,
    collapse_side_panels: bool = False,
) -> rrb.Blueprint:
    """The default blueprint: tabs Floor | Signals | Results.

    Parameters
    ----------
    robots
        Robots known so far; the Signals tab gets one sub-tab for each of the first
        ``max_signal_robots`` (others can be added in the viewer).
    window_s
        Width of the Signals views' time window, ending at the time cursor.
    active_tab
        0 Floor, 1 Signals, 2 Results.
    collapse_side_panels
        Collapse the blueprint, selection and time panels (for screenshots).
    """
    floor = rrb.Spatial2DView(
        origin="/",
        contents=["+ tracks/**", "+ fleet/**"],
        name="Floor",
        defaults=FLOOR_DEFAULTS,
    )
    signals = _signals(list(robots)[:max_signal_robots], window_s)
    state = "collapsed" if collapse_side_panels else None
    panels = [rrb.TimePanel(timeline=TIMELINE, state=state)]
    if collapse_side_panels:
        panels += [rrb.BlueprintPanel(state=state), rrb.SelectionPanel(state=state)]
    if isinstance(signals, rrb.View):
        signals = rrb.Vertical(signals, name="Signals")
    return rrb.Blueprint(
        rrb.Tabs(floor, signals, _results(), active_tab=active_tab),
        *panels,
    )
