"""bench/les_pick_remeasure.py: two studies' picks in one batch, paired against each other."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from tests.les_turbines.benches import load_bench

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "les_solver" / "examples" / "ci_tiny.yaml"

pytestmark = pytest.mark.integration


def bench():
    return load_bench("les_pick_remeasure")


def export(tmp_path: Path, name: str, yaw: list[float], gain: float) -> Path:
    """The parts of a study export the bench reads."""
    document = {
        "format": "mfbo-study",
        "version": 1,
        "study": {
            "name": name,
            "spec": {"fidelities": [{"name": "gch"}, {"name": "les"}]},
            "best": {"x": yaw[:1], "yaw_deg": yaw},
            "gain_percent": gain,
        },
        "evaluations": [
            {"fidelity": "les", "status": "succeeded", "attempts": 1, "core_seconds": 7200.0},
            {"fidelity": "les", "status": "failed", "attempts": 2, "core_seconds": 3600.0},
            {"fidelity": "gch", "status": "succeeded", "attempts": 1, "core_seconds": 0.1},
        ],
    }
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(document))
    return path


def test_the_picks_are_measured_in_one_batch_and_paired_against_each_other(tmp_path):
    case = yaml.safe_load(TINY.read_text())
    case["time"].pop("dt")
    case["time"].update(cfl=0.3, average=120.0, block=20.0, min_blocks=2)
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(case))
    mf, sf = export(tmp_path, "mf", [12.0, 0.0], 0.2), export(tmp_path, "sf", [25.0, 0.0], 0.4)
    out = tmp_path / "run"
    results = bench().main(
        [
            *(f"mf={mf}", f"sf={sf}", "--case", str(path), "--out", str(out)),
            *("--cache", str(tmp_path), "--pick", "observed"),
        ]
    )
    solver = json.loads((out / "result.json").read_text())
    assert [s["yaw"] for s in solver["yaw_sets"]] == [[12.0, 0.0], [25.0, 0.0]]
    picks = results["picks"]
    assert picks["mf"]["les_runs"] == 2 and picks["mf"]["les_attempts"] == 3
    assert picks["mf"]["les_core_hours"] == 3.0
    for name, entry in zip(("mf", "sf"), solver["yaw_sets"], strict=True):
        # the bench's pairing from the time series is the solver's own (to the CSV's digits)
        assert picks[name]["gain_percent"] == pytest.approx(100 * entry["gain_relative"], 1e-6)
        assert picks[name]["gain_se_percent"] == pytest.approx(
            100 * entry["gain_se_relative"], 1e-6
        )
    pair = results["pairs"]["mf-sf"]
    difference = picks["mf"]["gain_percent"] - picks["sf"]["gain_percent"]
    assert abs(difference) > 0.1  # 12 and 25 deg do differ on this case
    assert pair["gain_percent"] == pytest.approx(difference, rel=1e-9)
    assert pair["se_percent"] >= 0.0
    if picks["sf"]["gain_percent"] > 0:
        assert results["mf_over_sf_gain"] == pytest.approx(
            picks["mf"]["gain_percent"] / picks["sf"]["gain_percent"]
        )
    else:  # no ratio against a loss
        assert "mf_over_sf_gain" not in results
    assert results["averaged_s"] == pytest.approx(120.0, abs=5.0)  # to a CFL step
    assert results["stopped"] == "cap"


def test_the_default_pick_is_the_studys_recommendation():
    """On the D/8 SF record: the recommended yaw set (the surrogate's pick, 15.51 deg), not
    its largest observation (14.85 deg), unless ``--pick observed``."""
    document = json.loads((ROOT / "bench" / "records" / "study_sf_session10.json").read_text())
    module = bench()
    recommended, observed = module.pick(document), module.pick(document, "observed")
    assert recommended["pick"] == "recommended" and observed["pick"] == "observed"
    assert recommended["yaw_deg"] == pytest.approx([15.507, 0.0], abs=1e-3)
    assert recommended["reported_gain_percent"] == pytest.approx(0.241, abs=0.02)
    assert observed["yaw_deg"] == pytest.approx([14.855, 0.0], abs=1e-3)
    assert observed["reported_gain_percent"] == document["study"]["gain_percent"]


def test_member_groups_and_a_shorter_window_of_a_finished_run(tmp_path):
    """``--groups`` and ``--until`` on a run folder (written here: 2 picks and the reference
    on 4 members, 2 turbines, 1 s samples): each group's gains are those of its members
    alone, and ``until`` keeps the samples up to that time."""
    import numpy as np

    from les_solver.diagnostics.gains import paired_gains

    rng = np.random.default_rng(0)
    times = np.arange(0.0, 400.0, 1.0)
    power = 1e6 + 1e4 * rng.standard_normal((times.size, 3, 4, 2))
    power[:, 0, 2:, :] += 2e4  # pick 0 gains on members 2 and 3 only
    run = tmp_path / "run"
    run.mkdir()
    header = ["t"] + [
        f"set{k}_member{m}_power_{i}" for k in range(3) for m in range(4) for i in (0, 1)
    ]
    rows = [[t, *power[j].reshape(-1)] for j, t in enumerate(times)]
    (run / "power_timeseries.csv").write_text(
        "\n".join(",".join(map(str, r)) for r in [header, *rows]) + "\n"
    )
    (run / "result.json").write_text(
        json.dumps({"yaw_sets": [{}, {}], "reference_index": 2, "averaging": {"time": 300.0}})
    )
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump({"time": {"spinup": 100.0, "block": 50.0}}))
    picks = {"a": {}, "b": {}}
    out = bench().measure(picks, run, case, groups=[[0, 1], [2, 3]], until=299.0)
    assert out["members"] == 4 and out["stopped"] == "until" and out["averaged_s"] == 199.0
    keep = times <= 299.0
    for group, name in (([0, 1], "0,1"), ([2, 3], "2,3")):
        want = paired_gains(
            times[keep], power[keep][:, :, group, :], reference=2, t_start=100.0, block=50.0
        )
        p0 = float(want.farm_power[2])
        got = out["groups"][name]["picks"]["a"]
        assert got["gain_percent"] == pytest.approx(100 * want.gain[0] / p0, rel=1e-9)
        assert got["gain_se_percent"] == pytest.approx(100 * want.gain_se[0] / p0, rel=1e-9)
    shifted = out["groups"]["2,3"]["pairs"]["a-b"]["gain_percent"]  # 2 % of farm power
    assert shifted == pytest.approx(2.0, abs=0.3)
    assert abs(out["groups"]["0,1"]["pairs"]["a-b"]["gain_percent"]) < 0.3
    assert out["pairs"]["a-b"]["gain_percent"] == pytest.approx(1.0, abs=0.2)  # all four
    with pytest.raises(SystemExit, match="members 0..3"):
        bench().measure(picks, run, case, groups=[[4]])
