"""Screenshot a campaign's ``.rrd`` in Rerun's web viewer with headless Chromium.

``python -m odocal.coordinator.recording.screenshot DIR/fleet.rrd --out shot.png --tab all``

1. Writes a blueprint (``.rbl``) with the requested tab active (Floor, Signals, Results).
2. Serves the recording with the ``rerun`` binary, **bound to 127.0.0.1**:
   ``rerun --serve-web --bind 127.0.0.1 --port G --web-viewer-port W FILE.rrd TAB.rbl``.
3. Starts Chromium headless (``--no-sandbox --disable-gpu`` …; WebGL falls back to
   SwiftShader) with ``--remote-debugging-pipe`` and drives it over the DevTools protocol
   (NUL-separated JSON on fds 3/4; stdlib only): open the viewer, wait ``--min-wait`` (12 s:
   the wasm viewer loads in real time, so a virtual-time budget does not help), then until two
   screenshots 3 s apart are identical (settled) or ``--max-wait`` passes; save the PNG.

Needs Debian's ``chromium`` (``apt-get install -y chromium``). Every process it starts is
stopped by pid when it is done.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import fcntl
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

import rerun as rr

from odocal.coordinator.recording.blueprint import build_blueprint
from odocal.coordinator.recording.recorder import APPLICATION_ID
from odocal.coordinator.recording.sinks import (
    free_port,
    rerun_binary,
    start_viewer_server,
    stop_process,
)

TABS = {"floor": 0, "signals": 1, "results": 2}
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--remote-debugging-pipe",
]


class DevTools:
    """A minimal Chrome DevTools Protocol client over ``--remote-debugging-pipe``."""

    def __init__(self, chromium: str, flags: list[str], user_data_dir: Path) -> None:
        to_child_r, self._w = os.pipe()
        self._r, from_child_w = os.pipe()
        hi_r = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10)  # >= 10: no clash with 3 and 4
        hi_w = fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)

        def _fds() -> None:  # in the child: fd 3 = commands in, fd 4 = responses out
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)

        argv = [chromium, *flags, f"--user-data-dir={user_data_dir}", "about:blank"]
        self.proc = subprocess.Popen(  # noqa: PLW1509 (preexec_fn: single-threaded here)
            argv,
            preexec_fn=_fds,
            close_fds=False,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for fd in (to_child_r, from_child_w, hi_r, hi_w):
            os.close(fd)
        self._buf = b""
        self._id = 0

    def call(self, method: str, session: str | None = None, timeout: float = 30.0, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                raise TimeoutError(f"chromium did not answer {method}")
            if select.select([self._r], [], [], left)[0]:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed the DevTools pipe")
                self._buf += chunk

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            self.call("Browser.close", timeout=5)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)


def robots_in(rrd: Path) -> list[str]:
    """Robot ids with entities under ``/fleet/<robot>`` in the recording (sorted)."""
    paths = rr.chunk.RrdReader(rrd).store().schema().entity_paths()
    return sorted({p.split("/")[2] for p in paths if p.startswith("/fleet/") and p.count("/") > 2})


def screenshot(
    rrd: str | Path,
    out: str | Path,
    *,
    tab: str | None = "floor",
    size: tuple[int, int] = (1600, 1000),
    min_wait: float = 12.0,
    max_wait: float = 90.0,
    chromium: str = "chromium",
) -> Path:
    """Serve ``rrd`` on 127.0.0.1, open it in headless Chromium with ``tab`` active, save a PNG.

    ``tab=None`` keeps the recording's own blueprint; otherwise odocal's default blueprint is
    loaded with that tab active and the side panels collapsed.

    Returns the PNG's path. Raises ``RuntimeError`` if the viewer or Chromium do not start.
    """
    rrd, out = Path(rrd).resolve(), Path(out)
    cli = rerun_binary()
    if cli is None:
        raise RuntimeError("the rerun binary was not found (pip install rerun-sdk)")
    with tempfile.TemporaryDirectory(prefix="odocal-shot-") as tmp:
        extra = []
        if tab is not None:
            rbl = Path(tmp) / "tab.rbl"
            bp = build_blueprint(robots_in(rrd), active_tab=TABS[tab], collapse_side_panels=True)
            bp.save(APPLICATION_ID, rbl)
            extra.append(str(rbl))
        gport, wport = free_port("127.0.0.1"), free_port("127.0.0.1")
        server = start_viewer_server(cli, "127.0.0.1", gport, wport, extra=(str(rrd), *extra))
        browser = None
        try:
            grpc = quote(f"rerun+http://127.0.0.1:{gport}/proxy", safe="")
            url = f"http://127.0.0.1:{wport}/?url={grpc}"
            flags = [*CHROMIUM_FLAGS, f"--window-size={size[0]},{size[1]}"]
            browser = DevTools(chromium, flags, Path(tmp) / "chromium")
            target = browser.call("Target.createTarget", url=url)["targetId"]
            session = browser.call("Target.attachToTarget", targetId=target, flatten=True)
            sid = session["sessionId"]
            browser.call(
                "Emulation.setDeviceMetricsOverride",
                sid,
                width=size[0],
                height=size[1],
                deviceScaleFactor=1,
                mobile=False,
            )
            start, last, png = time.monotonic(), None, b""
            time.sleep(min_wait)
            while True:
                png = base64.b64decode(browser.call("Page.captureScreenshot", sid)["data"])
                if png == last or time.monotonic() - start > max_wait:
                    break
                last = png
                time.sleep(3.0)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(png)
            return out
        finally:
            if browser is not None:
                browser.close()
            stop_process(server)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("rrd", type=Path, help="the recording (e.g. OUT/fleet.rrd)")
    p.add_argument("--out", type=Path, default=Path("rerun.png"), help="PNG (default rerun.png)")
    p.add_argument(
        "--tab",
        choices=[*TABS, "all", "own"],
        default="floor",
        help="all: one PNG per tab; own: the recording's own blueprint",
    )
    p.add_argument("--size", default="1600,1000", help="window size W,H (default 1600,1000)")
    p.add_argument("--min-wait", type=float, default=12.0, help="seconds before the 1st shot")
    p.add_argument("--max-wait", type=float, default=90.0, help="give up settling after this")
    p.add_argument("--chromium", default="chromium")
    a = p.parse_args(argv)
    w, h = (int(v) for v in a.size.split(","))
    tabs = list(TABS) if a.tab == "all" else [None if a.tab == "own" else a.tab]
    for tab in tabs:
        out = a.out if len(tabs) == 1 else a.out.with_name(f"{a.out.stem}-{tab}{a.out.suffix}")

        kw = {"size": (w, h), "min_wait": a.min_wait, "max_wait": a.max_wait}
        print(screenshot(a.rrd, out, tab=tab, chromium=a.chromium, **kw))
    return 0


if __name__ == "__main__":
    sys.exit(main())
