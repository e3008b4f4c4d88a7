"""What the views explain, read back from real recordings: the Floor legend and bounds, the
firmware's own tick rule on the Signals, robot ids on the Results (issue #19, item 7)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from test_campaign_view import RESULT, _tel
from test_rerun_log import ROBOTS, _log_campaign

from odocal.coordinator.recording.blueprint import (
    LINE_SENSORS,
    TICK_FALL,
    TICK_RISE,
    TICK_SENSORS,
    robot_colour,
)
from odocal.coordinator.recording.campaign_view import CampaignRerun
from odocal.coordinator.recording.decimate import FULL_RATE
from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.replay import default_tracks
from odocal.coordinator.recording.screenshot import (
    floor_extent_in,
    inventory,
    missing_rows,
    robots_in,
    screenshot,
    signals_focus,
)
from odocal.coordinator.recording.sinks import SinkSpec
from odocal.schemas import bus
from odocal.simswarm.firmware import FirmwareConfig

CONFIG_H = Path(__file__).parents[3] / "firmware/odocal3pi/src/config.h"


def _blueprint(path: Path) -> dict[str, dict[str, object]]:
    """The blueprints of a recording (each send is one; their views have their own ids):
    ``{entity: {component: value}}``."""
    reader = rr.chunk.RrdReader(path)
    out: dict[str, dict[str, object]] = {}
    chunks = [c for bp in reader.blueprints() for c in reader.store(store=bp).stream().to_chunks()]
    for chunk in chunks:
        rb = chunk.to_record_batch()
        comps = out.setdefault(chunk.entity_path, {})
        for name in rb.schema.names:
            if ":" in name and rb.num_rows:
                comps[name] = rb.column(name)[rb.num_rows - 1].as_py()
    return out


def _component(bp: dict, name: str) -> list[tuple[str, object]]:
    return [(p, c[name]) for p, c in bp.items() if name in c]


def _static(store, path: str, column: str):
    for chunk in store.stream().filter(content=path).to_chunks():
        rb = chunk.to_record_batch()
        if chunk.is_static and column in rb.schema.names:
            return rb.column(column)[0].as_py()
    raise AssertionError(f"{path} has no static {column}")


def _series(store, path: str) -> tuple[np.ndarray, np.ndarray]:
    chunks = [c for c in store.stream().filter(content=path).to_chunks() if not c.is_static]
    rb = pa.Table.from_batches([c.to_record_batch() for c in chunks])
    t = rb.column("sim_time").to_numpy().astype("timedelta64[ns]").astype(float) / 1e9
    return t, np.array(rb.column("Scalars:scalars").to_pylist(), float)


def test_the_tick_levels_are_the_firmwares_own():
    """TICK_RISE / TICK_FALL of config.h, and the simulated firmware's threshold/hysteresis."""
    text = CONFIG_H.read_text()
    rise = float(re.search(r"TICK_RISE\s*=\s*(\d+)", text).group(1))
    fall = float(re.search(r"TICK_FALL\s*=\s*(\d+)", text).group(1))
    assert (TICK_RISE, TICK_FALL) == (rise, fall) == (500.0, 400.0)
    cfg = FirmwareConfig()
    assert (cfg.threshold, cfg.threshold - cfg.hysteresis) == (rise, fall)
    # the rule watches the outer sensors (config.h: "rising edge of DN1/DN5")
    assert "rising edge of DN1/DN5 through TICK_RISE" in text
    assert TICK_SENSORS == (True, False, False, False, True)
    assert tuple(not s for s in TICK_SENSORS) == LINE_SENSORS


def test_signals_show_the_firmware_rule_on_dn1_and_dn5(tmp_path):
    """A run drawn from the bus (the live path): its threshold entity holds both levels of the
    rule, the edges sit at the rise level, and the tick view shows only DN1 and DN5."""
    path = tmp_path / "f.rrd"
    rec = FleetRecorder("c-sig", SinkSpec("save", path=path), strict=True, decimation=FULL_RATE)
    view = CampaignRerun(rec, default_tracks())
    view.on_telemetry(_tel(RESULT.run_id, 900, 30))
    view.on_result(RESULT)
    view.finish({"robots": {}})
    store = rr.chunk.RrdReader(path).store()
    _, levels = _series(store, "/fleet/A/signals/sensors/threshold")
    np.testing.assert_array_equal(levels[~np.isnan(levels).all(axis=1)], [[500.0, 400.0]] * 2)
    names = _static(store, "/fleet/A/signals/sensors/threshold", "SeriesLines:names")
    assert names == ["tick at ≥ 500", "re-armed at ≤ 400"]
    t_edges, at = _series(store, "/fleet/A/signals/sensors/edges")
    np.testing.assert_allclose(t_edges, [k.t_ms / 1000 for k in RESULT.ticks])
    assert (at == TICK_RISE).all()
    bp = _blueprint(path)
    shown = {
        tuple(v)
        for p, v in _component(bp, "SeriesLines:visible_series")
        if "/overrides/fleet/A/signals/sensors/" in p
    }
    assert shown == {TICK_SENSORS, LINE_SENSORS}
    titles = [v[0] for _, v in _component(bp, "ViewBlueprint:display_name")]
    assert "A: tick sensors DN1, DN5 (tick at ≥ 500, re-armed at ≤ 400)" in titles
    assert any(v == [[-20.0, 1020.0]] for _, v in _component(bp, "ScalarAxis:range"))
    assert any(v == [[-100.0, 100.0]] for _, v in _component(bp, "ScalarAxis:range"))


def _campaign(tmp_path) -> tuple[Path, list[dict]]:
    path = tmp_path / "c.rrd"
    rec = FleetRecorder("c-test", SinkSpec("save", path=path), strict=True, robots=ROBOTS)
    runs = _log_campaign(rec, np.random.default_rng(3))
    rec.close()
    return path, runs


def test_floor_has_a_legend_and_opens_on_every_track(tmp_path):
    path, _ = _campaign(tmp_path)
    store = rr.chunk.RrdReader(path).store()
    assert _static(store, "/legend/robots", "Points2D:class_ids") == [0, 1, 2]
    assert _static(store, "/legend/robots", "Points2D:show_labels") == [True]
    labels = [_static(store, f"/legend/key{k}", "Points2D:labels") for k in (0, 1)]
    assert labels == [["odometry"], ["truth (paler)"]]
    assert _static(store, "/legend/tick", "Points2D:labels") == ["tick crossing"]
    # the robots' markers and the tick crossings carry no labels (they piled up on the floor)
    assert _static(store, "/fleet/A/pose", "Points2D:show_labels") == [False]
    assert _static(store, "/fleet/A/pose", "Arrows2D:show_labels") == [False]
    bp = _blueprint(path)
    (bounds,) = [
        v
        for p, v in _component(bp, "VisualBounds2D:range")
        if bp[p.rsplit("/", 1)[0]]["ViewBlueprint:display_name"] == ["Floor"]
    ]
    x0, y0, x1, y1 = floor_extent_in(store)  # every track, its label and the legend
    (b,) = bounds
    assert b["x_range"][0] < x0 and b["x_range"][1] > x1
    assert b["y_range"][0] < -y1 and b["y_range"][1] > -y0  # the view's space is y down
    outline = np.array(_static(store, "/tracks/umbmark/0/outline", "LineStrips2D:strips")[0])
    (t,) = _static(store, "/tracks/umbmark/0", "Transform3D:translation")
    assert (outline + t[:2]).max(axis=0)[0] < b["x_range"][1]  # the square is not cut off
    defaults = [v for p, v in _component(bp, "Points2D:show_labels") if "defaults" in p.lower()]
    assert defaults == [[False]]


def test_results_bars_are_named_by_robot_id(tmp_path):
    path, _ = _campaign(tmp_path)
    store = rr.chunk.RrdReader(path).store()
    assert _static(store, "/results/linear/robots", "Points2D:labels") == list(ROBOTS)
    centres = np.array(_static(store, "/results/linear/baseline", "Boxes2D:centers"))
    halves = np.array(_static(store, "/results/linear/baseline", "Boxes2D:half_sizes"))
    values = np.array(
        [float(v) for v in _static(store, "/results/linear/baseline/values", "Points2D:labels")]
    )
    scale = 2 * halves[:, 1] / np.abs(values)  # one mm scale for every bar
    np.testing.assert_allclose(scale, scale.mean(), rtol=0.02)
    zero = centres[:, 1] - np.sign(values) * halves[:, 1]  # every bar starts on the zero line
    np.testing.assert_allclose(zero, zero[0], atol=1e-3)
    assert (centres[:, 0] == np.sort(centres[:, 0])).all()  # robots A, B, C left to right
    grid = _static(store, "/results/linear/grid/labels", "Points2D:labels")
    assert "0 mm" in grid and all(g.endswith(" mm") for g in grid)
    legend = [_static(store, f"/results/linear/legend/{ph}/text", "Points2D:labels")
              for ph in ("baseline", "calibrated")]  # fmt: skip
    assert legend == [["before"], ["after"]]
    titles = {v[0] for _, v in _component(_blueprint(path), "ViewBlueprint:display_name")}
    assert {"Mean linear error (mm)", "UMBmark before (mm)", "UMBmark after (mm)"} <= titles
    assert not any("/results/" in str(t) for t in titles)


def test_the_screenshot_knows_when_the_viewer_holds_the_data(tmp_path):
    """The wait's signal without a browser: a store's inventory against itself rewritten
    (what the viewer exports) is complete, against a part of it is not."""
    path, runs = _campaign(tmp_path)
    store = rr.chunk.RrdReader(path).store()
    want = inventory(store)
    (entry,) = rr.chunk.RrdReader(path).recordings()
    copy = tmp_path / "copy.rrd"
    store.write_rrd(copy, application_id=entry.application_id, recording_id=entry.recording_id)
    assert missing_rows(want, inventory(rr.chunk.RrdReader(copy).store())) == 0
    partial = inventory(store)
    partial.pop("/fleet/B/signals/sensors")
    partial["/fleet/A/pose"] -= 5
    assert missing_rows(want, partial) == want["/fleet/B/signals/sensors"] + 5
    assert robots_in(store) == list(ROBOTS)
    at, speed = signals_focus(store, "A")
    edges = [e for r in runs if r["robot"] == "A" and r["edge_times"] is not None
             for e in r["edge_times"]]  # fmt: skip
    assert min(edges) <= at <= max(edges) and speed >= 300.0


def test_bus_example_has_ticks():
    assert RESULT.ticks and isinstance(RESULT, bus.RunResult)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_the_screenshot_shows_the_data_once_loaded(tmp_path):
    """Headless Chromium on a real recording: the PNG is taken once the viewer holds the data,
    so every robot's colour is drawn on the Floor (an empty view has none of them)."""
    from PIL import Image

    path, _ = _campaign(tmp_path)
    png = screenshot(path, tmp_path / "floor.png", tab="floor", size=(1000, 640))
    pixels = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3).astype(int)
    for i in range(len(ROBOTS)):
        near = np.abs(pixels - robot_colour(i)).max(axis=1) <= 12
        assert near.sum() > 50, f"robot {ROBOTS[i]}'s colour is not on the Floor"
