"""FleetRecorder: a synthetic campaign saved to .rrd and read back (strict mode on)."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr

from odocal.coordinator.estimation.fleet import RobotDimensions
from odocal.coordinator.recording.decimate import FULL_RATE
from odocal.coordinator.recording.recorder import FleetRecorder, recording_id_for
from odocal.coordinator.recording.sinks import (
    RerunSinkError,
    SinkSpec,
    add_rerun_arguments,
    free_port,
    sink_from_args,
)
from odocal.coordinator.results.document import fleet_section
from odocal.schemas.tracks import Circuit, LinearStrip, UMBmarkSquare

ROBOTS = ("A", "B", "C")
PROCS = ("circuit", "linear", "umbmark")
RERUN_CLI = Path(sys.executable).with_name("rerun")


def _path_along(track, n: int) -> np.ndarray:
    """(n, 3) poses evenly spaced along a track's centreline (heading from the tangent)."""
    line = track.centreline()[0]
    seg = np.r_[0.0, np.cumsum(np.hypot(*np.diff(line, axis=0).T))]
    s = np.linspace(0.0, seg[-1], n)
    xy = np.c_[np.interp(s, seg, line[:, 0]), np.interp(s, seg, line[:, 1])]
    d = np.gradient(xy, axis=0)
    return np.c_[xy, np.unwrap(np.arctan2(d[:, 1], d[:, 0]))]


def synthetic_campaign(rng: np.random.Generator) -> list[dict]:
    """Runs for 3 robots x 3 procedures, different sample counts; times on one clock."""
    tracks = {"circuit": Circuit(), "linear": LinearStrip(), "umbmark": UMBmarkSquare()}
    runs, t0, run_id = [], 0.0, 100
    for k, robot in enumerate(ROBOTS):
        for j, proc in enumerate(PROCS):
            n = 40 + 7 * k + 5 * j
            t = t0 + 0.02 * np.arange(n)
            odom = _path_along(tracks[proc], n) + rng.normal(0, [1.0, 1.0, 0.01], (n, 3))
            wheel = rng.normal(300.0, 5.0, (n, 2))
            runs.append(
                dict(
                    robot=robot,
                    run_id=run_id,
                    phase="baseline",
                    procedure=proc,
                    direction="ccw",
                    t_s=t,
                    odom_xyth=odom,
                    truth_xyth=_path_along(tracks[proc], 2 * n),
                    sensors=rng.uniform(0, 1000, (n, 5)),
                    threshold=500.0,
                    edge_times=None if proc == "umbmark" else t[[5, n // 2]],
                    ticks_xy=tracks[proc].ticks("ccw").centre,
                    wheel_speeds=wheel,
                    counts=np.cumsum(np.round(wheel * 0.02 / 0.28), axis=0),
                )
            )
            t0, run_id = t[-1] + 1.0, run_id + 1
    return runs


def synthetic_results(rng: np.random.Generator) -> dict:
    est = {
        p: {"value": v, "se": 0.01, "ci95": [v - 0.02, v + 0.02]}
        for p, v in (
            ("wheel_radius_left_mm", 16.2),
            ("wheel_radius_right_mm", 16.27),
            ("half_wheelbase_mm", 42.9),
        )
    }

    def umb(s: float) -> dict:
        return {
            "cw": rng.normal([s, -s, 1], 2, (5, 3)).tolist(),
            "ccw": rng.normal([-s, -s, -1], 2, (5, 3)).tolist(),
            "e_max_syst_mm": float(np.hypot(s, s)),
        }

    robots = {
        r: {
            "status": "calibrated",
            "estimates": {"seed": est, "joint": est},
            "applied": {**{p: e["value"] for p, e in est.items()}, "version": 2},
            "truth": {p: e["value"] for p, e in est.items()},
            "phases": {
                "baseline": {"linear_error_mm": rng.normal(-7, 1, 10).tolist(), "umbmark": umb(30)},
                "calibrated": {"linear_error_mm": rng.normal(0, 1, 10).tolist(), "umbmark": umb(3)},
            },
            "tests": {"linear_abs_error": {"test": "paired t, one-tailed", "n": 10, "p": 4e-4}},
        }
        for r in ROBOTS
    }
    return {
        "schema": "odocal.CampaignResults/1",
        "campaign": "c-test",
        "fleet_name": "default",
        "robots": robots,
        "fleet": {"name": "default", **fleet_section(FLEET, {})},
    }


FLEET = {
    "A": RobotDimensions(values=(16.20, 16.26, 42.85), se=(0.004, 0.004, 0.025)),
    "B": RobotDimensions(values=(16.24, 16.22, 42.87), se=(0.004, 0.004, 0.025)),
    "C": RobotDimensions(values=(16.26, 16.25, 43.60), se=(0.004, 0.004, 0.025)),  # levered
}


def _log_campaign(rec: FleetRecorder, rng: np.random.Generator) -> list[dict]:
    rec.log_tracks([Circuit(), LinearStrip(), UMBmarkSquare()])
    runs = synthetic_campaign(rng)
    for run in runs:
        rec.log_run(**run)
    rec.log_results(synthetic_results(rng))
    return runs


def _strips(store, path: str) -> list[np.ndarray]:
    """The strips of the one row logged at ``path`` (a run: truth first, odometry last)."""
    chunks = store.stream().filter(content=path).to_chunks()
    rows = [c.to_record_batch() for c in chunks if not c.is_static]
    col = [rb.column("LineStrips2D:strips") for rb in rows]
    assert len(col) == 1 and len(col[0]) == 1, path  # one row: the whole run
    return [np.array(s) for s in col[0][0].as_py()]


def _series(store, path: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and values (rows, k) of a Scalars entity."""
    chunks = [c for c in store.stream().filter(content=path).to_chunks() if not c.is_static]
    tb = pa.Table.from_batches([c.to_record_batch() for c in chunks])
    t = tb.column("sim_time").to_numpy().astype("timedelta64[ns]").astype(float) / 1e9
    v = np.array(tb.column("Scalars:scalars").to_pylist(), float)
    return t, v


def _rows(store, path: str) -> int:
    chunks = store.stream().filter(content=path).to_chunks()
    return sum(c.num_rows for c in chunks if not c.is_static)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    out = tmp_path_factory.mktemp("rerun")
    path = out / "fleet.rrd"
    rec = FleetRecorder(
        "c-test", SinkSpec("save", path=path), strict=True, robots=ROBOTS, decimation=FULL_RATE
    )
    runs = _log_campaign(rec, np.random.default_rng(7))
    rec.close()
    rec.close()  # idempotent
    return path, runs


def test_every_robot_has_its_trajectories_at_full_rate(saved):
    path, runs = saved
    reader = rr.chunk.RrdReader(path)
    (entry,) = reader.recordings()
    assert entry.recording_id == recording_id_for("c-test")
    store = reader.store()
    for run in runs:
        base = f"/fleet/{run['robot']}/runs/{run['run_id']}"
        truth, odom = _strips(store, base)
        assert len(odom) == len(run["t_s"]) and len(truth) == len(run["truth_xyth"])
        chunk = store.stream().filter(content=base).to_chunks()[0].to_record_batch()
        has_ticks = "Points2D:positions" in chunk.schema.names
        assert has_ticks == (run["procedure"] != "umbmark")  # no ticks there
    for robot in ROBOTS:
        mine = [r for r in runs if r["robot"] == robot]
        n_total, n_runs = sum(len(r["t_s"]) for r in mine), len(mine)
        assert _rows(store, f"/fleet/{robot}/pose") == n_total
        # series: every sample plus one NaN per run (the gap between runs), k scalars a row
        for group, k in (("sensors", 5), ("wheel_speed", 2), ("counts", 2)):
            t, v = _series(store, f"/fleet/{robot}/signals/{group}")
            assert v.shape == (n_total + n_runs, k) and np.isnan(v).all(axis=1).sum() == n_runs
        t, v = _series(store, f"/fleet/{robot}/signals/sensors")
        first = mine[0]
        np.testing.assert_allclose(v[: len(first["t_s"])], first["sensors"])
        assert _rows(store, f"/fleet/{robot}/signals/sensors/threshold") == 3 * n_runs
        assert _rows(store, f"/fleet/{robot}/signals/sensors/edges") == 2 * (n_runs - 1)


def test_by_default_what_no_one_sees_is_thinned_and_the_crossings_kept(tmp_path):
    """A long straight run: its strips keep their ends and stay within 0.25 mm of every
    sample; the line sensors keep every sample within 1 s of a rising edge and every fifth
    elsewhere; wheel speeds and counts every tenth; the pose marker every tenth."""
    n = 900
    t = 0.1 * np.arange(n)
    x = 70.0 * t
    odom = np.c_[x, 0.1 * np.sin(x / 50.0), np.zeros(n)]  # a 0.1 mm wobble: within tolerance
    arc = np.linspace(0, np.pi, 2 * n)
    truth = np.c_[150 * np.cos(arc), 150 * np.sin(arc), arc]  # curved: needs its points
    edges = np.array([20.05, 60.05])
    rng = np.random.default_rng(4)
    sensors = rng.uniform(0, 400, (n, 5))
    path = tmp_path / "f.rrd"
    with FleetRecorder("c-dec", SinkSpec("save", path=path), strict=True) as rec:
        rec.log_run(
            "A", 7, phase="baseline", procedure="linear", t_s=t, odom_xyth=odom,
            truth_xyth=truth, sensors=sensors, threshold=500.0, edge_times=edges,
            wheel_speeds=rng.normal(70, 1, (n, 2)), counts=np.cumsum(np.ones((n, 2)), axis=0),
        )  # fmt: skip
    store = rr.chunk.RrdReader(path).store()
    tr, od = _strips(store, "/fleet/A/runs/7")
    assert len(od) < 40 and 20 < len(tr) < len(truth) / 4
    for kept, full in ((od, odom), (tr, truth)):
        np.testing.assert_allclose(kept[[0, -1]], full[[0, -1], :2], atol=1e-3)
        seg = np.searchsorted(kept[:, 0] if kept is od else -kept[:, 0],
                              full[:, 0] if kept is od else -full[:, 0])  # fmt: skip
        a, b = kept[np.clip(seg - 1, 0, len(kept) - 1)], kept[np.clip(seg, 0, len(kept) - 1)]
        d, rel = b - a, full[:, :2] - a
        dist = np.abs(rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0]) / np.maximum(
            np.hypot(d[:, 0], d[:, 1]), 1e-9
        )
        assert dist.max() <= 0.25 + 1e-6
    ts, v = _series(store, "/fleet/A/signals/sensors")
    ts, v = ts[:-1], v[:-1]  # the run's closing NaN row
    near = np.abs(t[:, None] - edges[None, :]).min(axis=1) <= 1.0
    expected = near | (np.arange(n) % 5 == 0)
    expected[[0, -1]] = True
    np.testing.assert_allclose(ts, t[expected], atol=1e-6)
    np.testing.assert_allclose(v, sensors[expected])
    for group in ("wheel_speed", "counts"):
        assert _series(store, f"/fleet/A/signals/{group}")[1].shape == (n // 10 + 2, 2)
    assert _rows(store, "/fleet/A/pose") == n // 10 + 1


def test_pose_is_on_the_floor_placement(saved):
    path, runs = saved
    store = rr.chunk.RrdReader(path).store()
    run = runs[0]  # robot A, circuit/0: laid out first, so placed with its bbox at x = 0
    chunks = store.stream().filter(content=f"/fleet/{run['robot']}/pose").to_chunks()
    rb = pa.Table.from_batches([c.to_record_batch() for c in chunks if not c.is_static])
    t = rb.column("sim_time").to_numpy().astype("timedelta64[ns]").astype(float) / 1e9
    pos = np.array([p[0] for p in rb.column("Points2D:positions").to_pylist()])
    first = pos[np.argmin(np.abs(t - run["t_s"][0]))]
    x0, y0 = Circuit().bbox()[:2]
    np.testing.assert_allclose(first, run["odom_xyth"][0, :2] - [x0, y0], atol=1e-3)


def test_results_tracks_and_blueprint_exist(saved):
    path, _ = saved
    reader = rr.chunk.RrdReader(path)
    paths = set(reader.store().schema().entity_paths())
    expected = {"/results/dimensions", "/results/statistics", "/results/outliers"}
    expected |= {"/results/summary", "/results/linear/baseline", "/results/linear/calibrated"}
    expected |= {"/results/linear/table", "/tracks/circuit/0/outline", "/tracks/linear/0/ticks"}
    for phase in ("baseline", "calibrated"):
        for robot in ROBOTS:
            for d in ("cw", "ccw"):
                expected |= {f"/results/umbmark/{phase}/{robot}/{d}"}
                expected |= {f"/results/umbmark/{phase}/{robot}/{d}/cg"}
    assert expected <= paths, sorted(expected - paths)
    store = reader.store()

    def text(path: str) -> str:
        rb = store.stream().filter(content=path).to_chunks()[0].to_record_batch()
        return str(rb.column("TextDocument:text")[0])

    assert "- C: L = 43.600 mm (fleet median 42.870" in text("/results/outliers")
    assert "| L | 42.860 |" in text("/results/outliers")
    assert "3 robots: outliers judged" in text("/results/outliers")
    assert "Fleet `default`, 3 robots" in text("/results/summary")
    assert "paired t, one-tailed" in text("/results/statistics")
    assert "| p (Holm, robot) | q (BH, fleet) |" in text("/results/statistics")
    assert "CW/CCW separation after (mm) [95 % CI] |" in text("/results/statistics")
    assert "| A | joint | 16.200 ± 0.010 [16.180, 16.220]" in text("/results/dimensions")
    (bp,) = reader.blueprints()
    bp_paths = reader.store(store=bp).schema().entity_paths()
    assert any("view" in p for p in bp_paths) and any("container" in p for p in bp_paths)


@pytest.mark.skipif(not RERUN_CLI.exists(), reason="rerun CLI not in the venv")
def test_rrd_verify(saved):
    path, _ = saved
    res = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True)
    assert res.returncode == 0, res.stderr.decode()[-2000:]


def test_off_creates_nothing(tmp_path):
    rec = FleetRecorder("c-off", SinkSpec("off"), strict=True)
    assert not rec.enabled and rec.path is None
    _log_campaign(rec, np.random.default_rng(1))
    rec.close()
    assert list(tmp_path.iterdir()) == []


def test_bad_shapes_are_refused(tmp_path):
    with FleetRecorder("c-bad", SinkSpec("save", path=tmp_path / "f.rrd"), strict=True) as rec:
        t = np.arange(10.0)
        with pytest.raises(ValueError, match="sensors"):
            rec.log_run(
                "A", 1, phase="baseline", procedure="linear", t_s=t,
                odom_xyth=np.zeros((10, 3)), sensors=np.zeros((10, 4)),
            )  # fmt: skip
        with pytest.raises(ValueError, match="odom_xyth"):
            rec.log_run("A", 1, phase="baseline", procedure="linear", t_s=t, odom_xyth=np.zeros(9))


def test_cli_arguments(tmp_path):
    parser = add_rerun_arguments(argparse.ArgumentParser())
    spec = sink_from_args(parser.parse_args([]), tmp_path)
    assert spec.kind == "save" and spec.path == tmp_path / "fleet.rrd"
    assert sink_from_args(parser.parse_args(["--rerun", "off"]), tmp_path).kind == "off"
    args = parser.parse_args(["--rerun", "connect", "--rerun-url", "rerun+http://h:1/proxy"])
    spec = sink_from_args(args, None)
    assert spec.kind == "connect" and spec.url == "rerun+http://h:1/proxy" and spec.path is None
    assert sink_from_args(parser.parse_args(["--rerun", "serve"]), None).bind == "127.0.0.1"
    with pytest.raises(SystemExit):
        parser.parse_args(["--rerun", "spawn"])


def test_connect_without_a_viewer_fails_fast(tmp_path):
    url = f"rerun+http://127.0.0.1:{free_port('127.0.0.1')}/proxy"
    with pytest.raises(RerunSinkError, match="nothing is listening"):
        FleetRecorder("c-x", SinkSpec("connect", url=url, path=tmp_path / "f.rrd"))


def _listening_addresses(ports: set[int]) -> set[str]:
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, port = local.split(":")
            if state == "0A" and int(port, 16) in ports:
                out.add(addr)
    return out


@pytest.mark.skipif(not RERUN_CLI.exists(), reason="rerun CLI not in the venv")
def test_serve_binds_loopback_and_still_saves(tmp_path):
    spec = SinkSpec("serve", path=tmp_path / "fleet.rrd", grpc_port=0, web_port=0)
    rec = FleetRecorder("c-serve", spec, strict=True)
    try:
        ports = {int(rec.grpc_url.rsplit(":", 1)[1].split("/")[0])}
        ports.add(int(rec.viewer_url.split(":")[2].split("/")[0]))
        assert _listening_addresses(ports) == {"0100007F"}  # 127.0.0.1 only, both sockets
        _log_campaign(rec, np.random.default_rng(3))
    finally:
        rec.close()
    with pytest.raises(ProcessLookupError):  # the child is gone (terminated and reaped)
        os.kill(rec.server_pid, 0)
    assert "/results/statistics" in rr.chunk.RrdReader(spec.path).store().schema().entity_paths()


SIGTERM_CHILD = """
import os, signal, sys, numpy as np
from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.sinks import SinkSpec
rec = FleetRecorder("c-term", SinkSpec("save", path=sys.argv[1]))
t = np.arange(500) * 0.01
rec.log_run("A", 1, phase="baseline", procedure="linear", t_s=t, odom_xyth=np.zeros((500, 3)))
os.kill(os.getpid(), signal.SIGTERM)
signal.pause()
"""


def test_sigterm_still_writes_the_footer(tmp_path):
    path = tmp_path / "fleet.rrd"
    res = subprocess.run([sys.executable, "-c", SIGTERM_CHILD, str(path)], timeout=60)
    assert res.returncode == 143
    store = rr.chunk.RrdReader(path).store()  # needs the footer (manifest)
    assert _rows(store, "/fleet/A/pose") == 51  # every tenth pose and the last (the default)


def test_same_campaign_same_recording():
    assert recording_id_for("c-1") == recording_id_for("c-1") != recording_id_for("c-2")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian chromium not installed")
def test_screenshot_shows_the_floor(saved, tmp_path):
    import matplotlib.image as mpimg

    from odocal.coordinator.recording.screenshot import screenshot

    png = screenshot(saved[0], tmp_path / "floor.png", tab="floor")
    im = mpimg.imread(png)[..., :3]
    assert im.shape == (1000, 1600, 3)
    yellow = (im[..., 0] > 0.9) & (im[..., 1] > 0.7) & (im[..., 2] < 0.35)
    assert yellow.sum() > 200  # the ticks of the printed tracks are drawn (yellow)


def test_from_telemetry_recovers_speeds_and_units():
    from odocal.coordinator.recording.entities import from_telemetry
    from odocal.schemas.params import STANDARD_COUNTS_PER_REV as C

    t_ms = np.arange(0, 2000, 100)
    v = np.array([150.0, 180.0])  # mm/s, left/right, constant
    r = np.array([16.1, 15.9])
    counts = np.round(np.outer(t_ms / 1000, v / (2 * np.pi * r / C)) * 1000) / 1000
    rows = np.c_[t_ms, counts, t_ms * 70, -t_ms * 5, t_ms * 100, np.full((len(t_ms), 5), 400)]
    a = from_telemetry(rows, t0_s=12.0, wheel_radius_mm=tuple(r))
    np.testing.assert_allclose(a["t_s"], 12.0 + t_ms / 1000)
    np.testing.assert_allclose(a["odom_xyth"][:, 0], t_ms * 0.07)
    np.testing.assert_allclose(a["odom_xyth"][:, 2], t_ms * 1e-4)
    np.testing.assert_allclose(a["wheel_speeds"], np.tile(v, (len(t_ms), 1)), rtol=1e-4)
    assert a["sensors"].shape == (len(t_ms), 5)


def test_ticks_default_to_odometry_at_the_edges(tmp_path):
    path = tmp_path / "f.rrd"
    t = np.arange(100) * 0.1
    odom = np.c_[t * 100.0, np.zeros(100), np.zeros(100)]  # 100 mm/s along x
    with FleetRecorder("c-t", SinkSpec("save", path=path), strict=True) as rec:
        rec.log_run(
            "A", 1, phase="baseline", procedure="linear", t_s=t, odom_xyth=odom,
            edge_times=[1.55, 6.05], world_from_track=[10.0, 20.0, 0.0],
        )  # fmt: skip
    store = rr.chunk.RrdReader(path).store()
    rb = store.stream().filter(content="/fleet/A/runs/1").to_chunks()[0].to_record_batch()
    pts = np.array(rb.column("Points2D:positions")[0].as_py())
    np.testing.assert_allclose(pts, [[165.0, 20.0], [615.0, 20.0]], atol=1e-4)


CONNECT_CHILD = """
import sys, numpy as np
from odocal.coordinator.recording.recorder import FleetRecorder
from odocal.coordinator.recording.sinks import SinkSpec
url, robot, run_id = sys.argv[1], sys.argv[2], int(sys.argv[3])
rec = FleetRecorder("c-shared", SinkSpec("connect", url=url))
t = np.arange(80) * 0.1
rec.log_run(robot, run_id, phase="baseline", procedure="linear", t_s=t, odom_xyth=np.zeros((80, 3)))
rec.close()
"""


@pytest.mark.skipif(not RERUN_CLI.exists(), reason="rerun CLI not in the venv")
def test_two_processes_connect_into_one_recording(tmp_path):
    from odocal.coordinator.recording.sinks import is_listening, rerun_binary, stop_process

    port, recv = free_port("127.0.0.1"), tmp_path / "received.rrd"
    cmd = [rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)]
    server = subprocess.Popen(
        [*cmd, "--save", str(recv)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        for line in server.stdout:  # its log says when the socket is up
            if "Listening for gRPC" in line:
                break
        assert is_listening("127.0.0.1", port)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        children = [
            subprocess.Popen([sys.executable, "-c", CONNECT_CHILD, url, robot, str(k)])
            for k, robot in ((1, "A"), (2, "B"))
        ]
        assert [c.wait(timeout=60) for c in children] == [0, 0]
    finally:
        stop_process(server)
    with pytest.warns(Warning, match="no footer"):  # a streamed file: read it as a stream
        reader = rr.chunk.RrdReader(recv)
    (entry,) = reader.recordings()
    assert entry.recording_id == recording_id_for("c-shared")
    paths = {c.entity_path for c in reader.stream().to_chunks()}
    assert {"/fleet/A/runs/1", "/fleet/B/runs/2"} <= paths
