"""A run's peak memory does not grow with its length (issue 12).

Each run is a real `python -m les_solver run` subprocess; its peak resident set size comes from
`os.wait4`, so the test process's own memory does not enter. The grid is large enough that its
per-step temporaries (0.6 MB per field at 5 yaw sets) leave glibc's small-allocation range:
before the accumulators were preallocated, the run with 4x the averaging peaked 22 % higher.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.integration

CASE = {
    "domain": {"lx": 2142.0, "ly": 882.0, "lz": 500.0},
    "grid": {"nx": 64, "ny": 32, "nz": 16},
    "time": {"dt": 2.0, "spinup": 4.0, "average": 40.0},
    "physics": {"sgs": "smagorinsky", "z0": 0.05},
    "inflow": {"kind": "uniform", "speed": 8.0},
    "turbines": [{"x": 378.0, "y": 441.0}, {"x": 1260.0, "y": 441.0}],
    "output": {"progress_every": 60.0},
}


def peak_rss_mb(tmp_path: Path, average: float, yaw_sets: int) -> float:
    """Peak RSS [MB] of one batched float32 run with `average` seconds of averaging."""
    case = {**CASE, "time": {**CASE["time"], "average": average}}
    path = tmp_path / f"case_{average:g}.yaml"
    path.write_text(yaml.safe_dump(case))
    args = [sys.executable, "-m", "les_solver", "run", str(path), "--dtype", "float32"]
    args += ["--out", str(tmp_path / f"out_{average:g}")]
    for _ in range(yaw_sets):
        args += ["--yaw", "0,0"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    _, status, usage = os.wait4(proc.pid, 0)
    stderr = proc.stderr.read().decode() if proc.stderr else ""
    assert os.waitstatus_to_exitcode(status) == 0, stderr
    return usage.ru_maxrss / 1024.0  # kB on Linux


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="ru_maxrss in kB is Linux's")
def test_peak_rss_does_not_grow_with_the_averaging_time(tmp_path):
    short = peak_rss_mb(tmp_path, 40.0, yaw_sets=5)  # 20 averaging steps
    long = peak_rss_mb(tmp_path, 160.0, yaw_sets=5)  # 80 averaging steps
    assert abs(long - short) / short < 0.05, f"peak RSS {short:.0f} MB short, {long:.0f} MB long"
