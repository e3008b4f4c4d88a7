"""Shared constants and helpers of the integration tests."""

import queue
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
