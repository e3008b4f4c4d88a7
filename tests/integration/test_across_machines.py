"""Across machines: the coordinator as the Zenoh router in one network namespace, a robot's
agent (with its simulated robot) in another, joined by a veth pair — what crosses the network
really crosses one. Skipped, with the reason, where namespaces cannot be made."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from tests_support import SCENARIO_TWO

SHORT = ["--linear-runs", "2", "--umbmark-runs", "1", "--circuit-runs", "2", "--no-post"]


def _sh(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    """Namespaces ``lab`` (10.77.<k>.1) and ``pi`` (10.77.<k>.2) joined by a veth pair."""
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (ip) is not installed")
    k = os.getpid() % 200 + 20
    lab, pi = f"odolab{k}", f"odopi{k}"
    probe = _sh("ip", "netns", "add", lab)
    if probe.returncode != 0:
        pytest.skip(f"cannot create network namespaces here: {probe.stderr.strip()}")
    try:
        steps = [
            ("ip", "netns", "add", pi),
            ("ip", "link", "add", f"vl{k}", "type", "veth", "peer", "name", f"vp{k}"),
            ("ip", "link", "set", f"vl{k}", "netns", lab),
            ("ip", "link", "set", f"vp{k}", "netns", pi),
            ("ip", "-n", lab, "addr", "add", f"10.77.{k}.1/24", "dev", f"vl{k}"),
            ("ip", "-n", pi, "addr", "add", f"10.77.{k}.2/24", "dev", f"vp{k}"),
            ("ip", "-n", lab, "link", "set", f"vl{k}", "up"),
            ("ip", "-n", pi, "link", "set", f"vp{k}", "up"),
            ("ip", "-n", lab, "link", "set", "lo", "up"),
            ("ip", "-n", pi, "link", "set", "lo", "up"),
        ]
        for step in steps:
            r = _sh(*step)
            if r.returncode != 0:
                pytest.skip(f"cannot set up the veth pair ({' '.join(step)}): {r.stderr.strip()}")
        yield lab, pi, f"10.77.{k}.1"
    finally:
        _sh("ip", "netns", "del", pi)
        _sh("ip", "netns", "del", lab)


@pytest.mark.timeout(300)
def test_agent_on_another_host_is_calibrated_through_the_router(two_hosts, tmp_path):
    lab, pi, lab_ip = two_hosts
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO_TWO)
    out = tmp_path / "out"
    coordinator = subprocess.Popen(
        ["ip", "netns", "exec", lab, sys.executable, "-m", "odocal.coordinator.cli", "run-fleet"]
        + ["--robots", "A", "--fleet", "e2e", "--mode", "router", "--listen", f"tcp/{lab_ip}:7447"]
        + ["--unattended", "--quiet", "--rerun", "off", "--out", str(out), "--discovery-timeout"]
        + ["60", *SHORT],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    robot = subprocess.Popen(
        ["ip", "netns", "exec", pi, sys.executable, "-m", "odocal.simswarm.cli", "run"]
        + [str(scenario), "--robots", "A", "--fleet", "e2e", "--mode", "peer"]
        + ["--connect", f"tcp/{lab_ip}:7447"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        log, _ = coordinator.communicate(timeout=280)
    finally:
        for p in (robot, coordinator):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert coordinator.returncode == 0, log
    results = json.loads((out / "results.json").read_text())
    assert results["robots"]["A"]["status"] == "calibrated"
    assert results["robots"]["A"]["applied"]["version"] >= 1


def test_run_fleet_without_robots_says_how_to_start_agents(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "odocal.coordinator.cli", "run-fleet", "--discovery-timeout", "1"]
        + ["--listen", "tcp/127.0.0.1:0", "--quiet", "--rerun", "off", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 3
    assert "odocal-agent --port /dev/ttyACM0" in proc.stderr and "--sim" in proc.stderr
