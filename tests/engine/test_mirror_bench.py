"""The harness of ``bench/mirror_kernel.py`` on its smallest case (two turbines, one seed)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.integration


def _bench():
    path = Path(__file__).resolve().parents[2] / "bench" / "mirror_kernel.py"
    spec = importlib.util.spec_from_file_location("mirror_kernel_bench", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_mirror_bench_compares_both_arms_on_a_noisy_row():
    bench = _bench()
    yaw = np.array([17.0, 0.0])
    assert bench._draw(yaw) == bench._draw(-yaw) != bench._draw(yaw + 0.5)  # one realisation
    bench.NOISE[0] = 0.002
    bench._register()
    try:
        out = bench.run_case("row2", [0], verbose=False)
    finally:
        bench.NOISE[0] = 0.0
    assert out["asymmetry_rel"] < 1e-12 and out["optimum_gain_pct"] > 5.0
    auto, off = out["seeds"]["0"]["auto"], out["seeds"]["0"]["off"]
    assert auto["evaluations"] < off["evaluations"]
    for arm in (auto, off):  # the noise-free gain of the pick, within 2 % of the optimum's
        assert arm["best_gain_pct"] == pytest.approx(out["optimum_gain_pct"], rel=0.02)
    assert out["evaluations_ratio"] == auto["evaluations"] / off["evaluations"]
