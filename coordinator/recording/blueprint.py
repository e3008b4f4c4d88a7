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
#: The firmware's tick rule (``firmware/odocal3pi/src/config.h``: ``TICK_RISE``,
#: ``TICK_FALL``; ``simswarm.firmware.FirmwareConfig`` threshold 500, hysteresis 100): a tick
#: is a rising edge of DN1 or DN5 (calibrated, 0..1000, every 10 ms control period) through
#: ``TICK_RISE``; that sensor is re-armed once it reads at or below ``TICK_FALL``.
TICK_RISE = 500.0
TICK_FALL = 400.0
#: Which of DN1..DN5 the tick rule watches, and which steer the line following.
TICK_SENSORS = (True, False, False, False, True)
LINE_SENSORS = (False, True, True, True, False)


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


def _sensor_view(robot: str, which: str, window: rrb.VisibleTimeRange) -> rrb.TimeSeriesView:
    """One robot's line sensors: ``which`` = ``"tick"`` (DN1, DN5 with the firmware's tick
    levels and the rising edges used) or ``"line"`` (DN2..DN4, the line following)."""
    sens = signals_path(robot, "sensors")
    tick = which == "tick"
    visible = rr.SeriesLines.from_fields(visible_series=TICK_SENSORS if tick else LINE_SENSORS)
    name = (
        f"{robot}: tick sensors DN1, DN5 (tick at ≥ {TICK_RISE:.0f}, re-armed at ≤ {TICK_FALL:.0f})"
        if tick
        else f"{robot}: line sensors DN2, DN3, DN4 (line following)"
    )
    return rrb.TimeSeriesView(
        origin=sens,
        contents=[f"+ {sens}", f"+ {sens}/threshold", f"+ {sens}/edges"] if tick else [sens],
        name=name,
        time_ranges=window,
        overrides={sens: visible},
        axis_y=rrb.ScalarAxis(range=(-20.0, 1020.0), zoom_lock=False),
        plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop, visible=True),
    )


def _window(window_s: float, at_s: float | None) -> rrb.VisibleTimeRange:
    """The Signals views' time range: the ``window_s`` before the time cursor, or (``at_s``)
    the ``window_s`` centred on that time."""
    if at_s is None:
        start = rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s)
        end = rrb.TimeRangeBoundary.cursor_relative(seconds=0.5)
    else:
        start = rrb.TimeRangeBoundary.absolute(seconds=at_s - window_s / 2)
        end = rrb.TimeRangeBoundary.absolute(seconds=at_s + window_s / 2)
    return rrb.VisibleTimeRange(TIMELINE, start=start, end=end)


def _signals(
    robots: Sequence[str], window: rrb.VisibleTimeRange, speed_mm_s: float
) -> rrb.Container | rrb.View:
    if not robots:
        return rrb.TimeSeriesView(origin="fleet", name="Signals (all robots)", time_ranges=window)
    tabs = []
    for robot in robots:
        legend = rrb.PlotLegend(rrb.Corner2D.LeftTop, visible=True)
        wheels, counts = (
            rrb.TimeSeriesView(
                origin=signals_path(robot, group),
                name=f"{robot}: {text}",
                time_ranges=window,
                plot_legend=legend,
                axis_y=axis,
            )
            for (group, text), axis in zip(
                SIGNAL_GROUPS[1:],
                (rrb.ScalarAxis(range=(-speed_mm_s, speed_mm_s), zoom_lock=False), None),
                strict=True,
            )
        )
        views = [_sensor_view(robot, "tick", window), _sensor_view(robot, "line", window)]
        lower = rrb.Horizontal(wheels, counts, column_shares=[1, 1])
        tabs.append(rrb.Vertical(*views, lower, row_shares=[3, 2, 2], name=robot))
    return rrb.Tabs(*tabs, name="Signals")


#: The linear-error chart's frame (``results_view.CHART_W`` × ``CHART_H``, y up) with its
#: labels, in the view's y-down space.
LINEAR_BOUNDS = rrb.VisualBounds2D(x_range=(-24.0, 106.0), y_range=(-84.0, 16.0))


def _results() -> rrb.Container:
    umb = [
        rrb.Spatial2DView(
            origin="results/umbmark",
            contents=[f"+ results/umbmark/{phase}/**"],
            name=f"UMBmark {title} (mm)",
        )
        for phase, title in zip(PHASES, ("before", "after"), strict=True)
    ]
    linear = rrb.Spatial2DView(
        origin="results",  # not results/linear: its y flip would be the view's own space
        contents=["+ results/linear/**", "- results/linear/table"],
        name="Mean linear error (mm)",
        visual_bounds=LINEAR_BOUNDS,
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
    rr.Points2D.from_fields(radii=-4.0, draw_order=25.0, show_labels=False),
]
#: Floor bounds ``(x_min, y_min, x_max, y_max)`` in mm (y up), as :func:`floor_bounds` pads.
Extent = tuple[float, float, float, float]


def floor_bounds(extent: Extent, margin: float = 0.08) -> rrb.VisualBounds2D:
    """What the Floor view shows: ``extent`` (floor mm, y up) padded by ``margin`` of its
    larger side. The view's space is y down (the floor's flip sits at ``tracks``, ``fleet``,
    ``legend``), so its y range is the extent's negated."""
    x0, y0, x1, y1 = extent
    pad = margin * max(x1 - x0, y1 - y0)
    return rrb.VisualBounds2D(x_range=(x0 - pad, x1 + pad), y_range=(-y1 - pad, -y0 + pad))


def build_blueprint(
    robots: Sequence[str] = (),
    *,
    max_signal_robots: int = 6,
    window_s: float = 20.0,
    active_tab: int = 0,
    collapse_side_panels: bool = False,
    floor_extent: Extent | None = None,
    signals_at_s: float | None = None,
    wheel_speed_mm_s: float = 100.0,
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
    floor_extent
        The tracks and the legend on the floor (:func:`~.entities.floor_extent`); the Floor
        view opens on it (:func:`floor_bounds`) instead of the viewer's guess.
    signals_at_s
        Show the Signals ``window_s`` centred on this time (``sim_time``, s) instead of
        following the time cursor (screenshots: a stretch with ticks).
    wheel_speed_mm_s
        The wheel-speed axis spans ± this (a fixed range, so that it is labelled).
    """
    floor = rrb.Spatial2DView(
        origin="/",
        contents=["+ tracks/**", "+ fleet/**", "+ legend/**"],
        name="Floor",
        defaults=FLOOR_DEFAULTS,
        visual_bounds=None if floor_extent is None else floor_bounds(floor_extent),
    )
    window = _window(window_s, signals_at_s)
    signals = _signals(list(robots)[:max_signal_robots], window, wheel_speed_mm_s)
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
