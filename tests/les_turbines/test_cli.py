"""The LES command line and its files, run as a real subprocess on the CI-sized case."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from les_solver.cli import main

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "les_solver" / "examples" / "ci_tiny.yaml"

pytestmark = pytest.mark.integration


def les(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "les_solver", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def write_case(tmp_path: Path, **changes) -> Path:
    case = yaml.safe_load(TINY.read_text())
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        case[section][key] = value
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(case))
    return path


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("tiny") / "out"
    proc = les("run", str(TINY), "--yaw", "20,0", "--out", str(out))
    return out, proc


def test_run_writes_result_slice_and_timeseries(tiny_run):
    out, proc = tiny_run
    assert proc.returncode == 0, proc.stderr
    assert "steps/s" in proc.stderr and "ETA" in proc.stderr
    result = json.loads((out / "result.json").read_text())
    for key in ("wall_time", "core_seconds", "cells", "steps", "dt", "version", "case_hash"):
        assert key in result, key
    assert result["cells"] == 24 * 8 * 8
    assert result["steps"] == 20 and result["dt"] == pytest.approx(2.0)
    turbines = result["turbines"]
    assert [t["yaw"] for t in turbines] == [20.0, 0.0]
    for t in turbines:
        assert t["power"] > 0 and t["thrust"] > 0 and 0 < t["u_d"] < 8.0
        # P = F u_d holds sample by sample; averaged, only up to the correlation of F and u_d
        assert t["power"] == pytest.approx(t["thrust"] * t["u_d"], rel=0.02)
    assert result["farm_power"] == pytest.approx(sum(t["power"] for t in turbines))
    with np.load(out / "hub_slice.npz") as data:
        # the requested set and the zero-yaw reference the run adds to its batch
        assert data["u"].shape == (2, 24, 8) and data["x"].shape == (24,)
        np.testing.assert_array_equal(data["yaw_deg"], [[20.0, 0.0], [0.0, 0.0]])
        assert float(data["z"]) == pytest.approx(252.0)
        assert np.isfinite(data["u"]).all() and 0 < data["u"].mean() < 9
        assert data["u_std"].shape == data["u"].shape and (data["u_std"] >= 0).all()
    with open(out / "power_timeseries.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 20
    assert set(rows[0]) >= {"t", "set0_power_0", "set1_power_1", "set0_thrust_0", "set1_u_d_1"}
    averaged = [float(r["set0_power_0"]) for r in rows if float(r["t"]) > 20.0]
    assert np.mean(averaged) == pytest.approx(turbines[0]["power"], rel=1e-9)
    assert not list(out.glob(".*tmp"))  # the atomic write left no temporary file


def test_yawed_turbine_makes_less_power_and_batched_sets_match(tiny_run, tmp_path):
    out, _ = tiny_run
    single = json.loads((out / "result.json").read_text())
    proc = les("run", str(TINY), "--yaw", "0,0", "--yaw", "20,0", "--out", str(tmp_path / "b"))
    assert proc.returncode == 0, proc.stderr
    batched = json.loads((tmp_path / "b" / "result.json").read_text())
    assert len(batched["yaw_sets"]) == 2
    unyawed, yawed = (s["turbines"][0]["power"] for s in batched["yaw_sets"])
    # (ci_tiny's D/2 grid is too coarse for the cos^p law; test_disc_validation checks it)
    assert yawed < unyawed
    # the 20,0 member of the batch is the same run as the single one
    assert batched["yaw_sets"][1]["turbines"][0]["power"] == pytest.approx(
        single["turbines"][0]["power"], rel=1e-10
    )


def test_bad_cases_exit_2_with_a_message(tmp_path, capsys):
    out = str(tmp_path / "o")
    bad = write_case(tmp_path, grid__nq=4)
    proc = les("run", str(bad), "--out", out)  # once through the real entry point
    assert proc.returncode == 2
    assert "grid.nq" in proc.stderr and "unknown key" in proc.stderr
    for args, message in (
        (["run", str(TINY), "--yaw", "10", "--out", out], "one angle per turbine"),
        (["run", str(TINY), "--yaw", "10,abc", "--out", out], "comma-separated"),
        (["run", str(TINY), "--yaw", "95,0", "--out", out], "within (-90, 90)"),
        (["run", str(tmp_path / "missing.yaml"), "--out", out], "does not exist"),
        (["precursor", str(TINY)], "inflow.kind"),
        (["run", str(TINY)], "--out"),
    ):
        assert main(args) == 2, args
        assert message in capsys.readouterr().err, args
    assert not (tmp_path / "o" / "result.json").exists()


def test_cfl_violation_exits_3_without_a_result(tmp_path):
    case = write_case(tmp_path, time__dt=40.0)
    proc = les("run", str(case), "--out", str(tmp_path / "o"))
    assert proc.returncode == 3, proc.stderr
    assert "CFL" in proc.stderr
    assert not (tmp_path / "o" / "result.json").exists()


def test_precursor_is_computed_once_and_reused_by_run(tmp_path, capsys):
    case = yaml.safe_load(TINY.read_text())
    case["physics"] = {"sgs": "smagorinsky"}  # log-law wall, pressure-gradient driven ABL
    case["inflow"] = {"kind": "precursor", "precursor": {"spinup": 10.0}}
    path = tmp_path / "abl.yaml"
    path.write_text(yaml.safe_dump(case))
    cache = tmp_path / "cache"
    assert main(["precursor", str(path), "--cache", str(cache)]) == 0
    assert "computed" in capsys.readouterr().err
    (record,) = cache.glob("*.pt")
    stamp = record.stat().st_mtime_ns
    assert main(["precursor", str(path), "--cache", str(cache)]) == 0
    assert "found in the cache" in capsys.readouterr().err
    out = tmp_path / "o"
    assert main(["run", str(path), "--yaw", "0,0", "--out", str(out), "--cache", str(cache)]) == 0
    assert "precursor: t =" not in capsys.readouterr().err  # loaded, not recomputed
    assert record.stat().st_mtime_ns == stamp and len(list(cache.glob("*.pt"))) == 1
    result = json.loads((out / "result.json").read_text())
    assert all(t["power"] > 0 for t in result["turbines"])


def test_status_json_says_where_the_run_is(tiny_run):
    out, proc = tiny_run
    assert proc.returncode == 0, proc.stderr
    status = json.loads((out / "status.json").read_text())
    result = json.loads((out / "result.json").read_text())
    assert status["phase"] == "averaging" and status["fraction"] == pytest.approx(1.0)
    assert status["t"] == pytest.approx(result["simulated_time"])
    assert status["steps"] == result["steps"] and status["steps_per_s"] > 0
    assert status["eta_s"] == pytest.approx(0.0, abs=1e-9)
    assert status["eta_is_upper_bound"] is False  # ci_tiny has no SE target
    assert status["updated_at"] > 0


def test_negative_first_angle_is_a_yaw_not_an_option(tiny_run, tmp_path):
    out, _ = tiny_run
    positive = json.loads((out / "result.json").read_text())
    proc = les("run", str(TINY), "--yaw", "-20,0", "--out", str(tmp_path / "neg"))
    assert proc.returncode == 0, proc.stderr
    negative = json.loads((tmp_path / "neg" / "result.json").read_text())
    assert negative["turbines"][0]["yaw"] == -20.0
    # a disc in a uniform inflow: the sign of the yaw changes its power only through the
    # grid's small asymmetry about the disc (measured: 1e-5 relative)
    assert negative["turbines"][0]["power"] == pytest.approx(
        positive["turbines"][0]["power"], rel=1e-4
    )


def test_result_pairs_every_yaw_set_with_a_zero_yaw_reference(tmp_path):
    out = tmp_path / "o"
    args = ["run", str(TINY), "--yaw", "20,0", "--yaw", "-10,0", "--yaw", "5,5", "--out"]
    assert main([*args, str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    # one entry per requested set, in the order given; the reference is extra
    assert [s["yaw"] for s in result["yaw_sets"]] == [[20.0, 0.0], [-10.0, 0.0], [5.0, 5.0]]
    assert result["reference"]["yaw"] == [0.0, 0.0] and result["reference_index"] is None
    assert result["reference"]["gain"] == 0.0 and result["batch"] == 4
    p0 = result["reference"]["farm_power"]
    for entry in result["yaw_sets"]:
        assert entry["gain"] == pytest.approx(entry["farm_power"] - p0, rel=1e-9, abs=1e-6)
        assert entry["gain_relative"] == pytest.approx(entry["gain"] / p0)
        assert not entry["is_reference"] and entry["members"] == 1
    assert result["yaw_sets"][0]["gain"] < 0  # yawing the front disc of a uniform inflow
    # 20 s of averaging is less than two 300 s blocks: no standard error yet
    assert result["yaw_sets"][0]["gain_se"] is None and result["averaging"]["blocks"] == 0
    assert result["precursor_key"] is None and result["peak_rss_mb"] > 0
    # a requested zero set is the reference itself
    zero_out = str(tmp_path / "z")
    assert main(["run", str(TINY), "--yaw", "10,0", "--yaw", "0,0", "--out", zero_out]) == 0
    zero = json.loads((tmp_path / "z" / "result.json").read_text())
    assert zero["reference_index"] == 1 and zero["batch"] == 2
    assert zero["yaw_sets"][1]["is_reference"] and zero["yaw_sets"][1]["gain_se"] == 0.0


@pytest.mark.parametrize(
    ("target", "stopped", "t_end"), [(1.0, "target", 60.0), (1e-15, "cap", 220.0)]
)
def test_averaging_stops_at_the_target_se_or_at_the_cap(tmp_path, target, stopped, t_end):
    case = write_case(
        tmp_path,
        time__average=200.0,
        time__block=20.0,
        time__min_blocks=2,
        time__target_se=target,
    )
    out = tmp_path / "o"
    assert main(["run", str(case), "--yaw", "20,0", "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    averaging = result["averaging"]
    assert averaging["stopped"] == stopped
    assert result["simulated_time"] == pytest.approx(t_end)
    assert averaging["blocks"] == round((t_end - 20.0) / 20.0)
    se = result["yaw_sets"][0]["gain_se_relative"]
    assert se is not None and se > 0
    assert (se <= target) == (stopped == "target")
    assert (out / "progress.json").is_file()


def test_a_set_clearly_below_zero_yaw_stops_the_averaging_before_its_se_target(tmp_path):
    # 40 deg on the first disc loses about a quarter of its power: far more than two SEs
    # below zero yaw after two blocks, though its SE stays above an unreachable target
    common = dict(time__average=200.0, time__block=20.0, time__min_blocks=2)
    runs = {}
    for name, sigma in (("loss", 2.0), ("target", None)):
        case = write_case(tmp_path, time__target_se=1e-15, time__loss_sigma=sigma, **common)
        out = tmp_path / name
        assert main(["run", str(case), "--yaw", "40,0", "--yaw", "0,0", "--out", str(out)]) == 0
        runs[name] = json.loads((out / "result.json").read_text())
        status = json.loads((out / "status.json").read_text())  # the last block check's
        assert status["blocks"] == runs[name]["averaging"]["blocks"]
        assert status["target_se"] == 1e-15 and status["eta_is_upper_bound"] is True
        worst = runs[name]["averaging"]["worst_gain_se_relative"]
        assert status["worst_gain_se_relative"] == pytest.approx(worst)
    loss, target = runs["loss"], runs["target"]
    assert loss["averaging"]["stopped"] == "target"
    assert loss["averaging"]["converged_by_loss"] == [0]
    assert loss["simulated_time"] == pytest.approx(60.0)  # 20 s spin-up + the 2 blocks
    gain, se = loss["yaw_sets"][0]["gain_relative"], loss["yaw_sets"][0]["gain_se_relative"]
    assert gain + 2.0 * se < 0 and se > 1e-15
    assert target["averaging"]["stopped"] == "cap"
    assert target["averaging"]["converged_by_loss"] == []
    assert target["simulated_time"] == pytest.approx(220.0)


def test_loss_sigma_without_a_target_is_refused(tmp_path):
    case = write_case(tmp_path, time__loss_sigma=2.0)
    proc = les("run", str(case), "--yaw", "20,0", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "time.loss_sigma" in proc.stderr and "target_se" in proc.stderr


def test_a_status_file_that_cannot_be_written_does_not_stop_the_run(tmp_path, capsys):
    from les_solver.cli import Progress

    progress = Progress(10.0, 100.0, 1.0, status_path=tmp_path / "gone" / "status.json")
    progress(50.0, 25, force=True)  # the folder does not exist: the write fails
    assert "could not write status.json" in capsys.readouterr().err


def test_paired_powers_compare_runs_that_averaged_for_different_times(tmp_path):
    """Two runs of one case, one stopped at its SE target after the minimum blocks and one at
    the cap: their zero-yaw references' raw means differ (different windows of a changing
    flow), their powers over the window both covered, and so every paired power, do not."""
    common = dict(time__average=200.0, time__block=20.0, time__min_blocks=2)
    results = {}
    for target in (1.0, 1e-15):
        (tmp_path / str(target)).mkdir()
        case = write_case(tmp_path / str(target), **common, time__target_se=target)
        out = tmp_path / str(target) / "o"
        assert main(["run", str(case), "--yaw", "20,0", "--out", str(out)]) == 0
        results[target] = json.loads((out / "result.json").read_text())
    short, long = results[1.0], results[1e-15]
    assert (short["averaging"]["stopped"], long["averaging"]["stopped"]) == ("target", "cap")
    assert short["averaging"]["common_window"] == long["averaging"]["common_window"]
    assert short["averaging"]["common_window"]["end"] == pytest.approx(20.0 + 2 * 20.0)
    raw = [r["reference"]["farm_power"] for r in (short, long)]
    assert abs(raw[0] - raw[1]) > 1e-4 * raw[0]  # the windows differ
    paired = [r["reference"]["farm_power_paired"] for r in (short, long)]
    assert paired[0] == pytest.approx(paired[1], rel=1e-12)
    for r in (short, long):
        entry = r["yaw_sets"][0]
        p = r["averaging"]["common_window"]["farm_power"]
        assert entry["farm_power_paired"] == pytest.approx(p * (1 + entry["gain_relative"]))
        assert sum(t["power_paired"] for t in entry["turbines"]) == pytest.approx(
            entry["farm_power_paired"], rel=1e-12
        )
