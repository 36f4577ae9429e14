"""bench/les_gpu.py on the CPU at a tiny grid: every path a GPU run takes, in seconds.

The CUDA graph variant runs emulated here (the capture's bookkeeping around eager kernels,
with the host state frozen as a replay has it), so its fields must equal eager's exactly.
"""

from __future__ import annotations

import json
import math
import statistics
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import les_gpu  # noqa: E402

pytestmark = pytest.mark.unit

TINY = ["--device", "cpu", "--grid", "34", "14", "8", "--windows", "2", "--steps", "2"]
CELLS = 34 * 14 * 8


def run(tmp_path: Path, *extra: str) -> dict:
    path = tmp_path / "gpu.json"
    assert les_gpu.main([*TINY, *extra, "--json", str(path)]) == 0
    payload = json.loads(path.read_text())
    assert payload["results"]["complete"] is True
    return payload["results"]


def check_measured(entry: dict, batch: int) -> None:
    """A real measurement: finite, positive, and the rate is what the windows give."""
    assert entry["error"] is None, entry["error"]
    assert len(entry["windows_s"]) == 2 and all(w > 0 for w in entry["windows_s"])
    seconds = statistics.median(entry["windows_s"]) / entry["steps_per_window"]
    assert entry["s_per_step"] == pytest.approx(seconds, rel=1e-12)
    rate = entry["cell_steps_per_s"]
    assert math.isfinite(rate) and rate == pytest.approx(CELLS * batch / seconds, rel=1e-12)
    assert math.isfinite(entry["speedup_vs_eager"]) and entry["speedup_vs_eager"] > 0
    assert 0 < entry["cfl"] < 1.5


def test_throughput_variants_and_projection_at_batch_1_and_2(tmp_path):
    results = run(tmp_path, "--batches", "1", "2", "--variants", "eager", "graphs")
    assert results["device"]["device"] == "cpu" and results["device"]["torch"]
    assert results["case"]["cells"] == CELLS and results["dtype"] == "float32"
    for key, batch in (("turbines_b1", 1), ("turbines_b2", 2), ("precursor_b1", 1)):
        for variant in ("eager", "graphs"):
            check_measured(results[key][variant], batch)
        # same kernels in the same order: only a bookkeeping error could make them differ
        assert results[key]["graphs"]["rel_diff_vs_eager"] == 0.0
    # what a replay must carry over: the state, the running CFL maximum, the discs' filter
    carried = set(results["turbines_b2"]["graphs"]["carried"])
    assert {"_uh", "_vh", "_wh", "_physical", "_peak_rate", "_filtered"} <= carried
    assert "_filtered" not in results["precursor_b1"]["graphs"]["carried"]
    b1, b2 = results["turbines_b1"]["eager"], results["turbines_b2"]["eager"]
    assert b1["target_cell_steps_per_s"] == 5e7 and b1["meets_target"] is False
    assert b2["target_cell_steps_per_s"] is None
    solution = results["time_to_solution"]
    # the paper's case: 14 400 s precursor spin-up + 8 400 s recorded, 8 400 s turbine run
    assert (solution["precursor_steps"], solution["turbine_steps"]) == (114000, 42000)
    eager = solution["variants"]["eager"]
    expected = 114000 * results["precursor_b1"]["eager"]["s_per_step"] + 42000 * b1["s_per_step"]
    assert eager["projected_s"] == pytest.approx(expected, rel=1e-12)
    assert "graphs" in solution["variants"]


def test_a_failing_variant_is_reported_and_the_full_run_goes_end_to_end(tmp_path, monkeypatch):
    def no_compiler(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(torch, "compile", no_compiler)
    results = run(
        tmp_path,
        *("--batches", "1", "--variants", "eager", "compile", "--full", "--time-scale", "0.001"),
        *("--out", str(tmp_path / "full")),
    )
    for key in ("turbines_b1", "precursor_b1"):
        check_measured(results[key]["eager"], 1)
        assert results[key]["compile"] == {"error": "RuntimeError: no compiler here"}
    assert list(results["time_to_solution"]["variants"]) == ["eager"]
    full = results["full"]
    assert "error" not in full, full
    assert full["steps"] == results["time_to_solution"]["turbine_steps"] == 42
    assert 0 < full["precursor_wall_s"] < full["total_wall_s"]
    assert math.isfinite(full["farm_power_w"]) and full["farm_power_w"] > 0
    assert (tmp_path / "full" / "run" / "result.json").is_file()


@pytest.mark.slow
def test_the_compiled_step_matches_eager_at_batch_2(tmp_path):
    # batch > 1 is where tracing the vertical stencils' out= views failed (kept eager now)
    results = run(tmp_path, "--batches", "2", "--variants", "eager", "compile")
    for key, batch in (("turbines_b2", 2), ("precursor_b1", 1)):
        check_measured(results[key]["compile"], batch)
        assert results[key]["compile"]["rel_diff_vs_eager"] < 1e-5
