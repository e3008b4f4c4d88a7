"""Shared constants and helpers of the integration tests."""

import contextlib
import queue
import socket
import time

#: Two robots' [[robot]] tables (the seed's A and B, representative), for scenario texts.
ROBOTS_AB = """[[robot]]
id = "A"
wheel_radius_left_mm = 16.21
wheel_radius_right_mm = 16.27
half_wheelbase_mm = 42.95
[[robot]]
id = "B"
wheel_radius_left_mm = 16.30
wheel_radius_right_mm = 16.22
half_wheelbase_mm = 42.80
"""

SCENARIO_TWO = 'seed = 11\nfleet = "e2e"\n' + ROBOTS_AB

SHORT = ["--linear-runs", "4", "--umbmark-runs", "2", "--circuit-runs", "3"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0 and released).

    Returns
    -------
    int
        The port the kernel chose.
    """
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(q: queue.Queue, pred, timeout: float = 30.0):
    """The first item of ``q`` that satisfies ``pred``, waiting at most ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        try:
            item = q.get(timeout=left)
        except queue.Empty:
            break
        if pred(item):
            return item
    raise AssertionError("timed out waiting on the bus")


@contextlib.contextmanager
def progress_watcher(endpoint: str, fleet: str = "e2e"):
    """A bystander on ``campaign/<cid>/progress``: a queue of CampaignProgress (it dials the
    coordinator until it is up)."""
    from odocal.agent import zsession
    from odocal.schemas import bus
    from odocal.schemas.keys import Keys

    progress: queue.Queue = queue.Queue()
    watcher = zsession.open_session(zsession.make_config(connect=[endpoint], listen=[]))
    sub = watcher.declare_subscriber(
        Keys(fleet).all_progress(),
        lambda s: progress.put(bus.decode(s.payload.to_bytes(), bus.CampaignProgress)),
    )
    try:
        yield progress
    finally:
        sub.undeclare()
        zsession.close_session(watcher)
