"""bench/les_early_stop.py replays the solver's stopping rule exactly on a run's record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from les_solver.cli import main
from tests.les_turbines.benches import load_bench

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "les_solver" / "examples" / "ci_tiny.yaml"

pytestmark = pytest.mark.integration


def bench():
    return load_bench("les_early_stop")


def run(tmp_path: Path, name: str, **time) -> Path:
    case = yaml.safe_load(TINY.read_text())
    # CFL steps: samples do not land on the block boundaries, as in the HF runs
    case["time"].pop("dt")
    case["time"].update(cfl=0.3, average=200.0, block=20.0, min_blocks=2, **time)
    out = tmp_path / name
    out.mkdir()
    (out / "case.yaml").write_text(yaml.safe_dump(case))
    yaws = ["--yaw", "40,0", "--yaw", "10,0"]
    assert main(["run", str(out / "case.yaml"), *yaws, "--out", str(out)]) == 0
    return out


def test_the_replay_stops_where_a_run_with_the_rule_stops(tmp_path):
    without = run(tmp_path, "without", target_se=0.002)
    with_rule = run(tmp_path, "with", target_se=0.002, loss_sigma=2.0)
    row = bench().run_one(without, None, [2.0])
    real = json.loads((with_rule / "result.json").read_text())
    replayed = row["loss_sigma_2"]
    assert replayed["stopped"] == real["averaging"]["stopped"] == "target"
    assert replayed["converged_by_loss"] == real["averaging"]["converged_by_loss"] == [0]
    assert replayed["simulated_time"] == pytest.approx(real["simulated_time"], rel=1e-5)
    for k, entry in enumerate(real["yaw_sets"]):
        # the record's CSV keeps 9 significant digits
        assert replayed["gain_percent"][k] == pytest.approx(100 * entry["gain_relative"], rel=1e-6)
        se = 100 * entry["gain_se_relative"]
        assert replayed["gain_se_percent"][k] == pytest.approx(se, rel=1e-5)
    # the baseline rule, replayed on the run made with it, is that run
    full = json.loads((without / "result.json").read_text())
    assert row["baseline"]["stopped"] == full["averaging"]["stopped"] == "cap"
    assert row["baseline"]["simulated_time"] == pytest.approx(full["simulated_time"], rel=1e-5)
    se = 100 * full["yaw_sets"][0]["gain_se_relative"]
    assert row["baseline"]["gain_se_percent"][0] == pytest.approx(se, rel=1e-5)
    assert row["loss_sigma_2"]["core_seconds"] < row["baseline"]["core_seconds"]
