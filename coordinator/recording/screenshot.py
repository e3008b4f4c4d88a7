"""Screenshot a campaign's ``.rrd`` in Rerun's web viewer with headless Chromium.

``python -m odocal.coordinator.recording.screenshot DIR/fleet.rrd --out shot.png --tab all``

1. Writes a blueprint (``.rbl``) with the requested tab active (Floor, Signals, Results), the
   side panels collapsed, the Floor view on the recording's tracks and legend, the Signals on
   the 20 s with most of the first robot's ticks (:func:`signals_focus`), and a copy
   of the recording's data without its own blueprints (which would otherwise race it).
2. Serves the recording with the ``rerun`` binary, **bound to 127.0.0.1**:
   ``rerun --serve-web --bind 127.0.0.1 --port G --web-viewer-port W FILE.rrd TAB.rbl``.
3. Starts Chromium headless (``--no-sandbox --disable-gpu`` …; WebGL falls back to
   SwiftShader) and drives it over the DevTools protocol (:mod:`.devtools`).
4. **Waits for the data, not for a timer**: every ``--poll`` seconds it asks the viewer for
   the recording it holds (the page's ``window._handle.save_recording()``, the web viewer's own
   export of its store, read back with ``rr.chunk.RrdReader``) and compares it with the file:
   the viewer is loaded when it holds every entity of the file with at least the file's rows
   (:func:`inventory`). Only then does it screenshot, until two shots in a row are identical
   (the frame is drawn: fonts, labels, plot layout), and saves the PNG. ``--max-wait`` (300 s)
   bounds the whole wait; past it, it fails and says how much of the data had arrived.

Needs Debian's ``chromium`` (``apt-get install -y chromium``). Every process it starts is
stopped by pid when it is done.
"""

from __future__ import annotations

import argparse
import base64
import math
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from urllib.parse import quote

import numpy as np
import rerun as rr

from odocal.coordinator.recording.blueprint import Extent, build_blueprint
from odocal.coordinator.recording.devtools import CHROMIUM_FLAGS, DevTools
from odocal.coordinator.recording.recorder import APPLICATION_ID
from odocal.coordinator.recording.sinks import (
    free_port,
    rerun_binary,
    start_viewer_server,
    stop_process,
)

TABS = {"floor": 0, "signals": 1, "results": 2}
#: The viewer's store as RRD bytes, base64 (``null`` before a recording is active).
SAVE_JS = """(() => {
  const h = window._handle;
  if (!h) return null;
  let b;
  try { b = h.save_recording(); } catch (e) { return null; }
  let s = "";
  for (let i = 0; i < b.length; i += 0x8000)
    s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
  return btoa(s);
})()"""


def inventory(store) -> Counter[str]:
    """Rows per entity of a chunk store: temporal rows, plus one for any static data."""
    out: Counter[str] = Counter()
    static: set[str] = set()
    for chunk in store.stream().to_chunks():
        if chunk.is_static:
            static.add(chunk.entity_path)
        else:
            out[chunk.entity_path] += chunk.num_rows
    for path in static:
        out[path] += 1
    return out


def missing_rows(want: Counter[str], have: Counter[str]) -> int:
    """Rows of ``want`` that ``have`` lacks (0: every entity there with all its rows)."""
    return sum(max(n - have.get(p, 0), 0) for p, n in want.items())


def robots_in(store) -> list[str]:
    """Robot ids with entities under ``/fleet/<robot>`` in the recording (sorted)."""
    paths = store.schema().entity_paths()
    return sorted({p.split("/")[2] for p in paths if p.startswith("/fleet/") and p.count("/") > 2})


def _static_column(store, path: str, column: str) -> list:
    for chunk in store.stream().filter(content=path).to_chunks():
        rb = chunk.to_record_batch()
        if chunk.is_static and column in rb.schema.names and rb.num_rows:
            return rb.column(column)[rb.num_rows - 1].as_py() or []
    return []


def floor_extent_in(store) -> Extent | None:
    """The floor extent (mm, y up) of the tracks' outlines and labels and the legend, read
    back from the recording; ``None`` if it has no tracks."""
    pts = []
    for path in store.schema().entity_paths():
        parts = path.strip("/").split("/")
        if parts[0] == "tracks" and len(parts) == 4:
            base = "/" + "/".join(parts[:3])
            (t,) = _static_column(store, base, "Transform3D:translation") or [[0.0, 0.0, 0.0]]
            rot = _static_column(store, base, "Transform3D:rotation_axis_angle")
            psi = float(rot[0]["angle"]) * (1.0 if rot[0]["axis"][2] >= 0 else -1.0) if rot else 0.0
            c, s = math.cos(psi), math.sin(psi)
            local = [
                p for strip in _static_column(store, path, "LineStrips2D:strips") for p in strip
            ]
            local += _static_column(store, path, "Points2D:positions")
            if local:
                xy = np.asarray(local, float) @ np.array([[c, s], [-s, c]]) + t[:2]
                pts.append(xy)
        elif parts[0] == "legend" and len(parts) >= 2:
            local = [
                p for strip in _static_column(store, path, "LineStrips2D:strips") for p in strip
            ]
            local += _static_column(store, path, "Points2D:positions")
            if local:
                pts.append(np.asarray(local, float))
    if not pts:
        return None
    a = np.vstack(pts)
    return (*a.min(axis=0).tolist(), *(a.max(axis=0) + [0.0, 40.0]).tolist())


def _times(store, path: str) -> tuple[np.ndarray, list]:
    """``sim_time`` (s) and the scalars of a series entity's temporal rows."""
    t, v = [], []
    for chunk in store.stream().filter(content=path).to_chunks():
        rb = chunk.to_record_batch()
        if not chunk.is_static and "sim_time" in rb.schema.names:
            t.append(rb.column("sim_time").to_numpy().astype("timedelta64[ns]").astype(float))
            v += rb.column("Scalars:scalars").to_pylist()
    return (np.concatenate(t) / 1e9 if t else np.zeros(0)), v


def signals_focus(store, robot: str, window_s: float = 20.0) -> tuple[float | None, float]:
    """Where the Signals screenshot looks: the centre of the ``window_s`` holding most of
    ``robot``'s ticks (``None``: no ticks), and a wheel-speed axis span (mm/s, a multiple of
    50 above the largest speed)."""
    edges = np.sort(_times(store, f"/fleet/{robot}/signals/sensors/edges")[0])
    at = None
    if len(edges):
        n = np.searchsorted(edges, edges + 0.8 * window_s) - np.arange(len(edges))
        i = int(np.argmax(n))
        at = float((edges[i] + edges[i + n[i] - 1]) / 2.0)
    _, speeds = _times(store, f"/fleet/{robot}/signals/wheel_speed")
    flat = np.array([x for row in speeds if row for x in row], float)
    top = float(np.nanmax(np.abs(flat))) if flat.size and np.isfinite(flat).any() else 80.0
    return at, 50.0 * math.ceil(1.1 * top / 50.0)


def _viewer_inventory(browser: DevTools, sid: str, tmp: Path) -> Counter[str] | None:
    data = browser.evaluate(sid, SAVE_JS)
    if not data:
        return None
    probe = tmp / "viewer.rrd"
    probe.write_bytes(base64.b64decode(data))
    try:
        return inventory(rr.chunk.RrdReader(probe).store())
    except Exception:  # noqa: BLE001 - a partial export: not loaded yet
        return None


def wait_for_data(
    browser: DevTools, sid: str, want: Counter[str], tmp: Path, *, deadline: float, poll: float
) -> int:
    """Poll the viewer until it holds every row of ``want``; return the polls it took.

    Raises ``TimeoutError`` at ``deadline`` (monotonic), saying how many rows had arrived.
    """
    total, polls, have = sum(want.values()), 0, None
    while True:
        polls += 1
        have = _viewer_inventory(browser, sid, tmp)
        if have is not None and missing_rows(want, have) == 0:
            return polls
        if time.monotonic() > deadline:
            got = 0 if have is None else total - missing_rows(want, have)
            raise TimeoutError(f"the viewer holds {got} of the recording's {total} rows")
        time.sleep(poll)  # the viewer loads on its own; this only paces the polls


def settled_png(
    browser: DevTools, sid: str, *, deadline: float, poll: float, max_shots: int = 8
) -> bytes:
    """Screenshots until two in a row are identical (the frame is fully drawn)."""
    last = b""
    for _ in range(max_shots):
        png = base64.b64decode(browser.call("Page.captureScreenshot", sid)["data"])
        if png == last or time.monotonic() > deadline:
            return png
        last = png
        time.sleep(poll)
    return last


def screenshot(
    rrd: str | Path,
    out: str | Path,
    *,
    tab: str | None = "floor",
    size: tuple[int, int] = (1600, 1000),
    max_wait: float = 300.0,
    poll: float = 2.0,
    chromium: str = "chromium",
) -> Path:
    """Serve ``rrd`` on 127.0.0.1, open it in headless Chromium with ``tab`` active, wait until
    the viewer holds all of its data and the frame is drawn, save a PNG.

    ``tab=None`` keeps the recording's own blueprint; otherwise odocal's default blueprint is
    loaded with that tab active and the side panels collapsed.

    Returns the PNG's path. Raises ``RuntimeError`` if the viewer or Chromium do not start,
    ``TimeoutError`` if the data has not loaded within ``max_wait`` seconds.
    """
    rrd, out = Path(rrd).resolve(), Path(out)
    cli = rerun_binary()
    if cli is None:
        raise RuntimeError("the rerun binary was not found (pip install rerun-sdk)")
    store = rr.chunk.RrdReader(rrd).store()
    want = inventory(store)
    with tempfile.TemporaryDirectory(prefix="odocal-shot-") as tmp:
        extra, data = [], rrd
        if tab is not None:  # the data alone: the file's own blueprints would race this one
            (entry,) = rr.chunk.RrdReader(rrd).recordings()[:1]
            data = Path(tmp) / "data.rrd"
            store.write_rrd(
                data, application_id=entry.application_id, recording_id=entry.recording_id
            )
            rbl = Path(tmp) / "tab.rbl"
            robots = robots_in(store)
            at, speed = signals_focus(store, robots[0]) if robots else (None, 100.0)
            bp = build_blueprint(
                robots,
                active_tab=TABS[tab],
                collapse_side_panels=True,
                floor_extent=floor_extent_in(store),
                signals_at_s=at,
                wheel_speed_mm_s=speed,
            )
            bp.save(APPLICATION_ID, rbl)
            extra.append(str(rbl))
        gport, wport = free_port("127.0.0.1"), free_port("127.0.0.1")
        server = start_viewer_server(cli, "127.0.0.1", gport, wport, extra=(str(data), *extra))
        browser = None
        try:
            grpc = quote(f"rerun+http://127.0.0.1:{gport}/proxy", safe="")
            url = f"http://127.0.0.1:{wport}/?url={grpc}"
            flags = [*CHROMIUM_FLAGS, f"--window-size={size[0]},{size[1]}"]
            browser = DevTools(chromium, flags, Path(tmp) / "chromium")
            target = browser.call("Target.createTarget", url=url)["targetId"]
            sid = browser.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            browser.call("Emulation.setDeviceMetricsOverride", sid, width=size[0],
                         height=size[1], deviceScaleFactor=1, mobile=False)  # fmt: skip
            deadline = time.monotonic() + max_wait
            wait_for_data(browser, sid, want, Path(tmp), deadline=deadline, poll=poll)
            png = settled_png(browser, sid, deadline=deadline, poll=poll)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(png)
            return out
        finally:
            if browser is not None:
                browser.close()
            stop_process(server)


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module's docstring."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("rrd", type=Path, help="the recording (e.g. OUT/fleet.rrd)")
    p.add_argument("--out", type=Path, default=Path("rerun.png"), help="PNG (default rerun.png)")
    p.add_argument(
        "--tab",
        choices=[*TABS, "all", "own"],
        default="floor",
        help="all: one PNG per tab (OUT-floor.png, ...); own: the recording's own blueprint",
    )
    p.add_argument("--size", default="1600,1000", help="window size W,H (default 1600,1000)")
    p.add_argument("--max-wait", type=float, default=300.0,
                   help="fail if the data has not loaded after this (s, default 300)")  # fmt: skip
    p.add_argument("--poll", type=float, default=2.0, help="s between two looks (default 2)")
    p.add_argument("--chromium", default="chromium")
    a = p.parse_args(argv)
    w, h = (int(v) for v in a.size.split(","))
    tabs = list(TABS) if a.tab == "all" else [None if a.tab == "own" else a.tab]
    for tab in tabs:
        out = a.out if len(tabs) == 1 else a.out.with_name(f"{a.out.stem}-{tab}{a.out.suffix}")
        kw = {"size": (w, h), "max_wait": a.max_wait, "poll": a.poll}
        print(screenshot(a.rrd, out, tab=tab, chromium=a.chromium, **kw))
    return 0


if __name__ == "__main__":
    sys.exit(main())
