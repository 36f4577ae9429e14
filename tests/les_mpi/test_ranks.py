"""1, 2 and 4 ranks under a real mpirun give one run's numbers, restarts cross rank counts.

Every comparison is against the one-rank run (the serial code path), at 1e-12 relative in
float64: the decomposition only reorders sums (the discs' u_d, the pressure's matrix
products), so anything beyond round-off is a halo, transpose or ownership bug.
"""

from __future__ import annotations

import csv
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

from tests.les_mpi.conftest import MPIRUN, _environment

ROOT = Path(__file__).resolve().parents[2]
DRIVER = str(ROOT / "tests" / "les_mpi" / "mpi_driver.py")
TINY = ROOT / "les_solver" / "examples" / "ci_tiny.yaml"
TOLERANCE = 1e-12

pytestmark = [pytest.mark.mpi, pytest.mark.integration]

# A neutral ABL with two discs fed by a precursor: log-law wall sampled in cell 2, which on 4
# ranks of 2 cells lies on rank 1 and has to reach the bottom rank.
ABL_CASE = {
    "domain": {"lx": 1008.0, "ly": 504.0, "lz": 504.0},
    "grid": {"nx": 16, "ny": 8, "nz": 8},
    "time": {"dt": 2.0, "spinup": 10.0, "average": 10.0},
    "inflow": {"kind": "precursor", "precursor": {"spinup": 20.0}},
    "turbines": [
        {"x": 252.0, "y": 252.0, "hub_height": 126.0, "diameter": 126.0},
        {"x": 630.0, "y": 252.0, "hub_height": 126.0, "diameter": 126.0},
    ],
}
STEPS, CHECKPOINT = 8, 4
YAW = ["--yaw", "20,0", "--yaw", "0,0"]


def relative(a: torch.Tensor | np.ndarray, b: torch.Tensor | np.ndarray) -> float:
    a, b = torch.as_tensor(a), torch.as_tensor(b)
    assert a.shape == b.shape
    return float((a - b).abs().max() / b.abs().max())


def assert_same_run(out: Path, reference: Path, powers_from: int = 0) -> None:
    """Final fields and the discs' powers of `out` equal `reference`'s to round-off."""
    final = torch.load(out / "final.pt", weights_only=True)
    expected = torch.load(reference / "final.pt", weights_only=True)
    assert (final["steps"], final["t"]) == (expected["steps"], expected["t"])
    for key in ("uh", "vh", "wh"):
        assert relative(final[key], expected[key]) < TOLERANCE, key
    for ours, theirs in zip(final["forcings"], expected["forcings"], strict=True):
        if ours is not None:
            assert relative(ours["filtered"], theirs["filtered"]) < TOLERANCE
    powers = np.load(out / "powers.npy")
    expected_powers = np.load(reference / "powers.npy")[powers_from:]
    if expected_powers.size:
        assert relative(powers, expected_powers) < TOLERANCE


def driver(ranks_run, ranks: int, case: Path, out: Path, *extra: str) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    done = ranks_run(ranks, [DRIVER, str(case), "--out", str(out), *extra])
    assert done.returncode == 0, done.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def abl(tmp_path_factory, ranks_run) -> dict[str, object]:
    """The ABL case run on 2 ranks (computing its precursor), then on 1 and 4 (reusing it)."""
    base = tmp_path_factory.mktemp("abl")
    case = base / "case.yaml"
    case.write_text(yaml.safe_dump(ABL_CASE))
    cache = base / "cache"
    common = ["--steps", str(STEPS), "--cache", str(cache), *YAW]
    runs = {2: driver(ranks_run, 2, case, base / "r2", *common, "--checkpoint-at", str(CHECKPOINT))}
    (record,) = cache.iterdir()
    stamp = record.stat().st_mtime_ns
    for ranks in (1, 4):
        runs[ranks] = driver(ranks_run, ranks, case, base / f"r{ranks}", *common)
    return {"case": case, "cache": cache, "runs": runs, "record": record, "stamp": stamp}


def test_turbines_and_precursor_inflow_agree_on_1_2_4_ranks(abl):
    runs = abl["runs"]
    reference = torch.load(runs[1] / "final.pt", weights_only=True)
    assert reference["steps"] == STEPS and reference["uh"].abs().max() > 0
    powers = np.load(runs[1] / "powers.npy")
    assert powers.shape == (STEPS, 2, 2) and (powers > 1e5).all()
    for ranks in (2, 4):
        assert_same_run(runs[ranks], runs[1])


def test_precursor_is_computed_once_and_reused_by_every_rank_count(abl):
    assert list(abl["cache"].iterdir()) == [abl["record"]]
    assert abl["record"].stat().st_mtime_ns == abl["stamp"]


def test_precursor_on_2_ranks_matches_1_rank(abl, tmp_path, ranks_run):
    done = ranks_run(
        1,
        ["-m", "les_solver", "precursor", str(abl["case"]), "--cache", str(tmp_path)],
    )
    assert done.returncode == 0, done.stderr[-4000:]
    (serial,) = tmp_path.iterdir()
    assert serial.name == abl["record"].name  # the key does not depend on the ranks
    ours = torch.load(abl["record"], weights_only=True)
    theirs = torch.load(serial, weights_only=True)
    assert torch.equal(ours["times"], theirs["times"]) and len(ours["times"]) > 5
    for key in ("planes", "field"):
        assert relative(ours[key], theirs[key]) < TOLERANCE, key


@pytest.mark.parametrize("ranks", [1, 4])
def test_restart_of_a_2_rank_checkpoint_on_other_rank_counts(abl, tmp_path, ranks_run, ranks):
    runs = abl["runs"]
    checkpoint = runs[2] / f"step_{CHECKPOINT}.pt"
    out = driver(
        ranks_run,
        ranks,
        abl["case"],
        tmp_path,
        "--steps",
        str(STEPS),
        "--cache",
        str(abl["cache"]),
        *YAW,
        "--restart",
        str(checkpoint),
    )
    assert np.load(out / "powers.npy").shape[0] == STEPS - CHECKPOINT
    assert_same_run(out, runs[2], powers_from=CHECKPOINT)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, ranks_run) -> dict[int, Path]:
    base = tmp_path_factory.mktemp("tiny")
    return {n: driver(ranks_run, n, TINY, base / f"r{n}", "--steps", "6", *YAW) for n in (1, 2, 4)}


def test_ci_tiny_agrees_on_1_2_4_ranks(tiny):
    for ranks in (2, 4):
        assert_same_run(tiny[ranks], tiny[1])


def _les_run(ranks_run, ranks: int, case: Path, out: Path):
    return ranks_run(ranks, ["-m", "les_solver", "run", str(case), *YAW, "--out", str(out)])


def test_cli_under_mpirun_writes_the_one_rank_results(tmp_path, ranks_run):
    outputs = {}
    for ranks in (1, 2):
        out = tmp_path / f"r{ranks}"
        done = _les_run(ranks_run, ranks, TINY, out)
        assert done.returncode == 0, done.stderr[-4000:]
        assert done.stderr.count("les_solver: done:") == 1  # rank 0 alone logs
        outputs[ranks] = out
    serial, parallel = (json.loads((outputs[n] / "result.json").read_text()) for n in (1, 2))
    assert (serial["ranks"], parallel["ranks"]) == (1, 2)
    for ours, theirs in zip(parallel["yaw_sets"], serial["yaw_sets"], strict=True):
        assert ours["farm_power"] == pytest.approx(theirs["farm_power"], rel=TOLERANCE)
        for a, b in zip(ours["turbines"], theirs["turbines"], strict=True):
            assert a["power"] == pytest.approx(b["power"], rel=TOLERANCE)
            assert a["u_d"] == pytest.approx(b["u_d"], rel=TOLERANCE)
    rows = [
        np.array([[float(x) for x in row] for row in list(csv.reader(f))[1:]])
        for f in ((outputs[n] / "power_timeseries.csv").open() for n in (2, 1))
    ]
    assert rows[1].shape[0] == serial["steps"]
    assert relative(rows[0], rows[1]) < TOLERANCE
    slices = [np.load(outputs[n] / "hub_slice.npz") for n in (2, 1)]
    for key in ("u", "v", "w"):
        assert relative(slices[0][key], slices[1][key]) < TOLERANCE, key
    # u_std = sqrt(<u^2> - <u>^2) cancels: its round-off is that of <u^2>
    variances = [s["u_std"] ** 2 for s in slices]
    mean_square = float((slices[1]["u"] ** 2).max())
    assert float(np.abs(variances[0] - variances[1]).max()) < TOLERANCE * mean_square
    assert float(variances[1].max()) > 0


def test_ranks_that_cannot_share_the_grid_are_refused(tmp_path, ranks_run):
    case = yaml.safe_load(TINY.read_text())
    case["grid"]["nz"] = 4
    path = tmp_path / "thin.yaml"
    path.write_text(yaml.safe_dump(case))
    done = _les_run(ranks_run, 3, path, tmp_path / "out")
    assert done.returncode != 0
    message = (
        "grid.nz = 4 z cells cannot be shared by 3 ranks: the z-slab decomposition needs at "
        "least 2 cells per rank"
    )
    assert done.stderr.count(message) == 1, done.stderr[-3000:]
    assert "run this grid on at most 2 rank(s)" in done.stderr
    assert not (tmp_path / "out" / "result.json").exists()


def test_a_run_killed_on_2_ranks_resumes_on_1(tmp_path, ranks_run):
    """The CLI under ``mpirun -n 2`` writes a checkpoint and is killed (the whole process
    group, with SIGKILL); started again on one rank with the same --out it goes on from the
    checkpoint and ends with the uninterrupted one-rank run's powers and fields."""
    case = yaml.safe_load(TINY.read_text())
    case["time"] = {"dt": 2.0, "spinup": 20.0, "average": 800.0}
    case["output"] = {"sample_every": 1, "checkpoint_every": 40.0, "progress_every": 5.0}
    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump(case))
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    done = _les_run(ranks_run, 1, path, whole)
    assert done.returncode == 0, done.stderr[-4000:]
    command = [str(MPIRUN), "--oversubscribe", "-n", "2", sys.executable, "-m", "les_solver"]
    command += ["run", str(path), *YAW, "--out", str(resumed)]
    proc = subprocess.Popen(
        command, cwd=ROOT, env=_environment(), stderr=subprocess.DEVNULL, start_new_session=True
    )
    latest = resumed / "checkpoint" / "latest.json"
    deadline = time.monotonic() + 120
    while not latest.is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert latest.is_file() and not (resumed / "result.json").exists()
    done = _les_run(ranks_run, 1, path, resumed)
    assert done.returncode == 0, done.stderr[-4000:]
    assert "resuming from the checkpoint" in done.stderr
    serial, again = (json.loads((out / "result.json").read_text()) for out in (whole, resumed))
    assert again["resumed"][0]["steps"] > 0 and again["steps"] == serial["steps"]
    for ours, theirs in zip(again["yaw_sets"], serial["yaw_sets"], strict=True):
        assert ours["farm_power"] == pytest.approx(theirs["farm_power"], rel=TOLERANCE)
    slices = [np.load(out / "hub_slice.npz") for out in (resumed, whole)]
    for key in ("u", "v", "w"):
        assert relative(slices[0][key], slices[1][key]) < TOLERANCE, key


def test_a_precursor_killed_on_2_ranks_resumes_on_1(tmp_path, ranks_run):
    """The precursor's planes so far are gathered into its checkpoint from both slabs, and one
    rank goes on from them: the record is the one-rank precursor's (1e-12)."""
    case = {**ABL_CASE, "time": {"dt": 2.0, "spinup": 10.0, "average": 800.0}}
    case["output"] = {"sample_every": 1, "checkpoint_every": 40.0}
    path = tmp_path / "abl.yaml"
    path.write_text(yaml.safe_dump(case))
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    done = ranks_run(1, ["-m", "les_solver", "precursor", str(path), "--cache", str(whole)])
    assert done.returncode == 0, done.stderr[-4000:]
    command = [str(MPIRUN), "--oversubscribe", "-n", "2", sys.executable, "-m", "les_solver"]
    command += ["precursor", str(path), "--cache", str(cut)]
    proc = subprocess.Popen(
        command, cwd=ROOT, env=_environment(), stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + 120
    while not list(cut.glob("*.partial/checkpoint/latest.json")) and time.monotonic() < deadline:
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert not list(cut.glob("*.pt")), "the precursor was complete before it was killed"
    done = ranks_run(1, ["-m", "les_solver", "precursor", str(path), "--cache", str(cut)])
    assert done.returncode == 0, done.stderr[-4000:]
    assert "precursor: resuming from t = " in done.stderr
    (a,), (b,) = whole.glob("*.pt"), cut.glob("*.pt")
    x, y = torch.load(a, weights_only=True), torch.load(b, weights_only=True)
    assert torch.equal(x["times"], y["times"])
    for name in ("planes", "field"):
        assert relative(x[name], y[name]) < TOLERANCE, name
