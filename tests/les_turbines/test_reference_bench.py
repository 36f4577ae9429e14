"""bench/les_reference_cache.py: a yaw set with the stored reference against the batch's own."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from tests.les_turbines.benches import load_bench

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.integration


def bench():
    return load_bench("les_reference_cache")


def test_the_stored_reference_stands_in_for_the_batchs_own(tmp_path):
    """A coarse ABL behind a precursor, two turbines on the mirror line, adaptive dt: the
    three runs, the stored reference built once (by the zero-yaw run) and reused."""
    case = {
        "domain": {"lx": 1000.0, "ly": 1000.0, "lz": 504.0},
        "grid": {"nx": 32, "ny": 32, "nz": 12},
        "time": {"cfl": 0.4, "spinup": 30.0, "average": 60.0, "block": 15.0, "min_blocks": 2},
        "inflow": {
            "kind": "precursor",
            "precursor": {"spinup": 60.0, "cache_dir": str(tmp_path / "cache")},
            "members": [{"shift": 0.0}, {"shift": 0.0, "mirror": True}],
        },
        "turbines": [{"x": 300.0, "y": 500.0}, {"x": 700.0, "y": 500.0}],
    }
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(case))
    out = tmp_path / "runs"
    results = bench().main(
        [
            "--case",
            str(path),
            "--yaw",
            "20,0",
            "--out",
            str(out),
            "--cache",
            str(tmp_path / "cache"),
            "--runs",
            "4",
            "--json",
            str(tmp_path / "r.json"),
        ]
    )
    runs = results["runs"]
    assert [runs[n]["simulated_batch"] for n in ("batch", "stored_reference", "cached")] == [
        3,
        0,
        2,
    ]
    assert runs["stored_reference"]["reference_run"]["built_by_this_run"] is True
    assert runs["cached"]["reference_run"]["built_by_this_run"] is False
    assert runs["batch"]["reference_run"] == {"source": "batch"}
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 1  # one precursor for all three
    assert runs["batch"]["blocks"] == runs["cached"]["blocks"] == 4
    # the same set on the same inflow, the reference from elsewhere: the same gain to the
    # chaos between runs (adaptive dt: the runs take other steps)
    assert abs(results["gain_cached_minus_batch_percent"]) < 0.5
    assert abs(runs["batch"]["gain_percent"]) > 0.5  # 20 deg changes the power
    agreement = results["reference_agreement"]
    assert agreement["blocks"] == 4 and agreement["rms_block_difference_percent"] < 0.5
    per_set = results["per_yaw_set"]
    assert per_set["cached_with_share_of_reference_core_min"] > per_set["cached_core_min"] > 0
    assert (tmp_path / "r.json").is_file()
