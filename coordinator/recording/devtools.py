"""A minimal Chrome DevTools Protocol client over ``--remote-debugging-pipe`` (stdlib only).

Chromium reads NUL-separated JSON commands on fd 3 and writes its replies and events on fd 4;
:class:`DevTools` starts it with both pipes and offers :meth:`DevTools.call` (one command, its
reply) and :meth:`DevTools.evaluate` (a JavaScript expression's value). Used by
:mod:`.screenshot`.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import subprocess
import time
from pathlib import Path
from typing import Any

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
    """Chromium driven over its DevTools pipe.

    Parameters
    ----------
    chromium
        The browser binary (Debian's ``chromium``).
    flags
        Command-line flags (:data:`CHROMIUM_FLAGS` and a window size).
    user_data_dir
        A fresh profile directory.
    """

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

    def call(
        self, method: str, session: str | None = None, timeout: float = 120.0, **params: Any
    ) -> dict:
        """Send one command and return its result (events in between are skipped).

        Raises ``RuntimeError`` on an error reply or a closed pipe, ``TimeoutError`` if no
        reply comes within ``timeout`` seconds (SwiftShader on a busy 2-core machine can take
        tens of seconds for one screenshot, hence the generous default).
        """
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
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
                raise TimeoutError(f"chromium did not answer {method} within {timeout:.0f} s")
            if select.select([self._r], [], [], left)[0]:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed the DevTools pipe")
                self._buf += chunk

    def evaluate(self, session: str, expression: str, timeout: float = 120.0) -> Any:
        """The value of a JavaScript expression in the page (``None`` if it threw)."""
        reply = self.call(
            "Runtime.evaluate", session, timeout, expression=expression, returnByValue=True
        )
        if "exceptionDetails" in reply:
            return None
        return reply.get("result", {}).get("value")

    def close(self) -> None:
        """Close the browser (kill it after 10 s) and the pipes."""
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            self.call("Browser.close", timeout=5)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)
