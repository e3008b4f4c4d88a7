"""A run's samples packed for the store and read back: exact, compact, bounded."""

from __future__ import annotations

import numpy as np
import pytest

from odocal.coordinator.recording.run_data import MAX_SAMPLES, RunData, RunDataError, unpack
from odocal.schemas import bus

RESULT = next(m for m in bus.examples() if isinstance(m, bus.RunResult))


def _batches(rng: np.random.Generator, n: int, per: int = 50) -> list[bus.TelemetryBatch]:
    """Telemetry as an agent sends it: fixed-point wire values over 1000 (µm -> mm)."""
    t = 2**32 - 1_000 + 100 * np.arange(n)  # robot time past the u32 wrap: unwrapped, > 2**32
    counts = np.cumsum(rng.integers(0, 30, (n, 2)), axis=0) - 40_000
    xy_um = np.cumsum(rng.integers(-800, 800, (n, 3)), axis=0)
    sensors = rng.integers(0, 1001, (n, 5))
    return [
        bus.TelemetryBatch(
            robot_id="A",
            run_id=RESULT.run_id,
            batch_seq=k,
            t_ms=t[s].tolist(),
            counts_left=counts[s, 0].tolist(),
            counts_right=counts[s, 1].tolist(),
            x_mm=(xy_um[s, 0] / 1000).tolist(),
            y_mm=(xy_um[s, 1] / 1000).tolist(),
            theta_rad=(xy_um[s, 2] / 1e6).tolist(),
            sensors=sensors[s].tolist(),
        )  # fmt: skip
        for k, s in enumerate(slice(i, i + per) for i in range(0, n, per))
    ]


def _truth(rng: np.random.Generator, m: int) -> list[bus.TruthBatch]:
    xyth = np.cumsum(rng.normal(0, 1.0, (m, 3)), axis=0)
    return [bus.TruthBatch(robot_id="A", run_id=RESULT.run_id, batch_seq=0, track="circuit",
                           t_ms=(50 * np.arange(m)).tolist(), x_mm=xyth[:, 0].tolist(),
                           y_mm=xyth[:, 1].tolist(), theta_rad=xyth[:, 2].tolist())]  # fmt: skip


def test_the_robots_own_samples_come_back_exactly_in_time_order() -> None:
    rng = np.random.default_rng(1)
    batches = _batches(rng, 700)
    shuffled = [batches[2], batches[0], *batches[3:], batches[1]]  # batches may arrive unordered
    data = RunData.from_batches(RESULT, shuffled, _truth(rng, 1500))
    assert data is not None and data.n == 700 and data.stride == 1
    assert np.all(np.diff(data.t_ms) == 100) and data.t_ms[-1] > 2**32
    back = unpack(data.pack())
    for name in ("t_ms", "counts", "odom", "sensors", "truth_t_ms"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name), err_msg=name)
    err = np.abs(back.truth_xyth - data.truth_xyth).max(axis=0)
    assert np.all(err <= [5e-4, 5e-4, 5e-7])  # truth to the µm and µrad
    assert (back.robot_id, back.run_id, back.serial_run_id, back.truth_track) == (
        "A", RESULT.run_id, RESULT.serial_run_id, "circuit")  # fmt: skip
    # compact even for noise (real runs are smoother): under a third of the int64 columns
    assert len(data.pack()) < 8 * (11 * 700 + 4 * 1500) / 3, len(data.pack())


def test_a_long_run_is_thinned_to_the_bound() -> None:
    rng = np.random.default_rng(2)
    data = RunData.from_batches(RESULT, _batches(rng, 2 * MAX_SAMPLES + 10, per=5000))
    assert data is not None and data.stride == 3 and data.n == (2 * MAX_SAMPLES + 10 + 2) // 3
    assert np.all(np.diff(data.t_ms) == 300)
    assert unpack(data.pack()).n == data.n


def test_no_telemetry_no_data() -> None:
    assert RunData.from_batches(RESULT, []) is None


@pytest.mark.parametrize(
    "body", [b"", b"ORD1", b"XXXX" + b"\x00" * 20, b"ORD1" + b"garbage", b"ORD1\x78\x9c\x03\x00"]
)
def test_a_body_that_is_not_a_packed_run_is_refused(body: bytes) -> None:
    with pytest.raises(RunDataError):
        unpack(body)


def test_a_decompression_bomb_is_refused() -> None:
    import zlib

    bomb = b"ORD1" + zlib.compress(b"\x00" * (50 << 20), 9)
    assert len(bomb) < 100_000
    with pytest.raises(RunDataError, match="too large"):
        unpack(bomb)
