"""bench/les_run_pair.py: two runs on one precursor, their gains differenced block by block."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tests.les_turbines.benches import load_bench

P0 = 3.0e6  # zero-yaw farm power [W]


def write_run(
    path: Path,
    gain: float,
    inflow: np.ndarray,
    noise: np.ndarray,
    digest: str,
    yaw: tuple[float, float] = (15.0, 0.0),
) -> Path:
    """A finished run with one yaw set (15, 0) and its zero-yaw reference (the last set)."""
    path.mkdir(parents=True)
    times = np.arange(1, len(inflow) + 1, dtype=float)
    reference = P0 * (1.0 + 0.05 * inflow)  # the inflow moves every set's power
    yawed = reference + P0 * (gain + 0.02 * inflow + noise)
    header = ["t"]
    columns = []
    for k, farm in enumerate((yawed, reference)):
        for m in range(2):
            for i, share in enumerate((0.65, 0.35)):
                header.append(f"set{k}_member{m}_power_{i}")
                columns.append(share * farm)
    with open(path / "power_timeseries.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(np.column_stack([times, *columns]).tolist())
    result = {
        "precursor_digest": digest,
        "spinup": 100.0,
        "averaging": {"block": 50.0, "time": float(times[-1] - 100.0)},
        "reference": {"farm_power": P0},
        "reference_index": None,
        "yaw_sets": [{"yaw": list(yaw)}],
    }
    (path / "result.json").write_text(json.dumps(result))
    return path


def shared_inflow(rng: np.random.Generator, n: int) -> np.ndarray:
    """A slow, strongly correlated inflow signal (a smoothed random walk, unit scale)."""
    walk = np.convolve(rng.standard_normal(n + 200), np.ones(200) / 200.0, mode="valid")[:n]
    return walk / walk.std()


def test_the_difference_of_two_runs_on_one_inflow_is_paired_block_by_block(tmp_path):
    bench = load_bench("les_run_pair")
    rng = np.random.default_rng(3)
    inflow = shared_inflow(rng, 1100)
    a = write_run(tmp_path / "a", 0.004, inflow, 1e-4 * rng.standard_normal(1100), "d1")
    b = write_run(tmp_path / "b", 0.010, inflow, 1e-4 * rng.standard_normal(1100), "d1")
    figures = bench.main([str(a), str(b), "--labels", "low", "high"])
    (row,) = figures["sets"]
    assert figures["blocks_compared"] == 20
    assert row["difference_percent"] == pytest.approx(0.6, abs=0.01)
    # the inflow's part of each gain's error cancels in the difference
    assert row["difference_se_percent"] < 0.05 * row["unpaired_se_percent"]
    assert row["block_correlation"] > 0.99
    assert row["low_p2_ratio"] == pytest.approx(row["low_p1_ratio"], rel=1e-9)


def test_runs_on_different_precursors_are_refused(tmp_path):
    bench = load_bench("les_run_pair")
    rng = np.random.default_rng(4)
    inflow = shared_inflow(rng, 600)
    a = write_run(tmp_path / "a", 0.004, inflow, np.zeros(600), "d1")
    b = write_run(tmp_path / "b", 0.004, inflow, np.zeros(600), "d2")
    with pytest.raises(SystemExit, match="different precursors"):
        bench.main([str(a), str(b)])


def test_two_picks_at_different_yaw_are_paired_with_pair(tmp_path):
    """Two studies' picks (one-set runs at 12 and 17 deg on one precursor): no shared yaw
    set, so nothing to compare by default; ``--pair 0 0`` differences them block by block."""
    bench = load_bench("les_run_pair")
    rng = np.random.default_rng(5)
    inflow = shared_inflow(rng, 1100)
    a = write_run(tmp_path / "a", 0.008, inflow, 1e-4 * rng.standard_normal(1100), "d1", (12, 0))
    b = write_run(tmp_path / "b", 0.011, inflow, 1e-4 * rng.standard_normal(1100), "d1", (17, 0))
    assert bench.main([str(a), str(b)])["sets"] == []
    (row,) = bench.main([str(a), str(b), "--pair", "0", "0"])["sets"]
    assert row["yaw"] == [[12, 0], [17, 0]]
    assert row["difference_percent"] == pytest.approx(0.3, abs=0.01)
    assert row["difference_se_percent"] < 0.05 * row["unpaired_se_percent"]
    with pytest.raises(SystemExit, match="set 1 is not among"):
        bench.main([str(a), str(b), "--pair", "0", "1"])
