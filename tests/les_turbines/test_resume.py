"""A run that dies goes on from its last checkpoint when started again, and ends as if it
had never stopped: the CLI as a real subprocess, killed with SIGKILL, on a tiny ABL fed by a
precursor with a mirrored inflow member and a CFL-adaptive step (the HF level's features)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "les_solver" / "examples" / "ci_tiny.yaml"

pytestmark = pytest.mark.integration


def command(case: Path, out: Path, cache: Path, *yaws: str) -> list[str]:
    args = [sys.executable, "-m", "les_solver", "run", str(case), "--out", str(out)]
    args += ["--cache", str(cache), "--dtype", "float64"]
    for yaw in yaws:
        args += ["--yaw", yaw]
    return args


def run(args: list[str]) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc


def killed_after_a_checkpoint(args: list[str], out: Path) -> None:
    """Start the run and SIGKILL it once it has written a checkpoint."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stderr=subprocess.DEVNULL)
    latest = out / "checkpoint" / "latest.json"
    try:
        deadline = time.monotonic() + 240
        while not latest.is_file() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert latest.is_file(), "no checkpoint was written"
    assert not (out / "result.json").exists(), "the run ended before it was killed"


@pytest.fixture(scope="module")
def case(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A tiny ABL case (with its precursor computed once) and the precursor cache."""
    folder = tmp_path_factory.mktemp("resume")
    data = yaml.safe_load(TINY.read_text())
    data["physics"] = {"sgs": "smagorinsky"}  # log-law wall, pressure-gradient driven
    data["inflow"] = {
        "kind": "precursor",
        "precursor": {"spinup": 10.0},
        "members": [{"shift": 0.0}, {"shift": 0.0, "mirror": True}],
    }
    data["time"] = {"cfl": 0.5, "spinup": 20.0, "average": 600.0, "block": 100.0}
    data["output"] = {"sample_every": 1, "checkpoint_every": 100.0, "progress_every": 5.0}
    path = folder / "abl.yaml"
    path.write_text(yaml.safe_dump(data))
    cache = folder / "cache"
    run([sys.executable, "-m", "les_solver", "precursor", str(path), "--cache", str(cache),
         "--dtype", "float64"])  # fmt: skip
    return path, cache


def test_a_killed_run_resumes_and_ends_as_if_it_had_never_stopped(case, tmp_path):
    path, cache = case
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    run(command(path, whole, cache, "20,0", "-10,0"))
    assert not (whole / "checkpoint").exists()  # a finished run keeps no checkpoints

    args = command(path, resumed, cache, "20,0", "-10,0")
    killed_after_a_checkpoint(args, resumed)
    proc = run(args)
    assert "resuming from the checkpoint at t = " in proc.stderr
    a = json.loads((whole / "result.json").read_text())
    b = json.loads((resumed / "result.json").read_text())
    assert "resumed" not in a and len(b["resumed"]) == 1 and b["resumed"][0]["t"] > 0
    assert b["steps"] == a["steps"] and b["simulated_time"] == a["simulated_time"]
    for key in ("yaw_sets", "reference", "turbines", "averaging"):
        assert b[key] == a[key], key  # exact: the same floats
    assert (resumed / "power_timeseries.csv").read_text() == (
        whole / "power_timeseries.csv"
    ).read_text()
    with np.load(whole / "hub_slice.npz") as x, np.load(resumed / "hub_slice.npz") as y:
        for name in ("u", "v", "w", "u_std"):
            np.testing.assert_array_equal(x[name], y[name])
    assert not (resumed / "checkpoint").exists()
    assert b["core_seconds"] > 0


def test_a_checkpoint_of_another_run_is_not_continued(case, tmp_path):
    path, cache = case
    out = tmp_path / "o"
    killed_after_a_checkpoint(command(path, out, cache, "20,0"), out)
    proc = run(command(path, out, cache, "25,0"))  # another yaw set into the same folder
    assert "not resuming:" in proc.stderr and "another run" in proc.stderr
    result = json.loads((out / "result.json").read_text())
    assert "resumed" not in result and result["yaw_sets"][0]["yaw"] == [25.0, 0.0]
    # --fresh starts from t = 0 even from a checkpoint of this very run
    killed_after_a_checkpoint(command(path, out, cache, "20,0"), out)
    proc = run([*command(path, out, cache, "20,0"), "--fresh"])
    assert "resuming" not in proc.stderr
    assert "resumed" not in json.loads((out / "result.json").read_text())


@pytest.mark.parametrize("spinup", [10.0, 100.0], ids=["while-recording", "in-the-spin-up"])
def test_a_killed_precursor_resumes_and_records_what_it_would_have(tmp_path, spinup):
    """``les_solver precursor`` killed after a checkpoint (in the spin-up, or while it records
    planes) and asked again goes on from ``<key>.partial/`` and caches the record an
    uninterrupted precursor caches: the same planes, times and initial field."""
    data = yaml.safe_load(TINY.read_text())
    data["physics"] = {"sgs": "smagorinsky"}
    data["inflow"] = {"kind": "precursor", "precursor": {"spinup": spinup}}
    data["time"] = {"cfl": 0.5, "spinup": 20.0, "average": 600.0}
    data["output"] = {"sample_every": 1, "checkpoint_every": 40.0}
    path = tmp_path / "abl.yaml"
    path.write_text(yaml.safe_dump(data))
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    precursor = [sys.executable, "-m", "les_solver", "precursor", str(path), "--dtype", "float64"]
    run([*precursor, "--cache", str(whole)])
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([*precursor, "--cache", str(cut)], cwd=ROOT, env=env,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 240
    while not list(cut.glob("*.partial/checkpoint/latest.json")) and time.monotonic() < deadline:
        assert proc.poll() is None, "the precursor ended before a checkpoint was seen"
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert not list(cut.glob("*.pt")), "the precursor was complete before it was killed"
    (pointer,) = cut.glob("*.partial/checkpoint/latest.json")
    assert (json.loads(pointer.read_text())["t"] < spinup) == (spinup > 40.0)
    done = run([*precursor, "--cache", str(cut)])
    assert "precursor: resuming from t = " in done.stderr
    assert not list(cut.glob("*.partial"))  # gone once the record is complete
    (a,), (b,) = whole.glob("*.pt"), cut.glob("*.pt")
    assert a.name == b.name
    x, y = torch.load(a, weights_only=True), torch.load(b, weights_only=True)
    for name in ("times", "planes", "field"):
        assert torch.equal(x[name], y[name]), name
