"""``service.loop.recommend``: the yaw set to use, by the surrogate where runs are noisy.

On the D/8 LES studies' records (bench/records): the SF arm's largest observation (14.85 deg,
+0.363 %) is one noisy run; its neighbours at 15.2-17.1 deg say less, and the surrogate
ranks 15.51 deg first (+0.241 +- 0.091 %). A deterministic (FLORIS) study gets its best
evaluation.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from service import loop
from service.spec import load_spec

RECORDS = Path(__file__).resolve().parents[2] / "bench" / "records"


def _load(name: str):
    document = json.loads((RECORDS / name).read_text())
    study = document["study"]
    records = [loop.Record.of_row(SimpleNamespace(**e)) for e in document["evaluations"]]
    return load_spec(study["spec"]), records, document["engine"]["state"], study["seed"]


def test_a_noisy_study_gets_the_surrogates_pick_not_its_largest_run():
    spec, records, state, seed = _load("study_sf_session10.json")
    pick = loop.recommend(spec, records, state, seed=seed)
    assert pick["method"] == "posterior"
    assert pick["best_observed"]["x"] == pytest.approx([14.855], abs=1e-3)
    assert pick["best_observed"]["efficiency"] == pytest.approx(1.003630, abs=1e-6)
    assert pick["x"] == pytest.approx([15.507], abs=1e-3) and pick["evaluations"] == [6]
    assert pick["yaw_deg"] == pytest.approx([15.507, 0.0], abs=1e-3)
    assert pick["efficiency"] == pytest.approx(1.00241, abs=2e-4)
    assert pick["efficiency_std"] == pytest.approx(0.00091, abs=2e-4)
    assert pick["observed_efficiency"] == pytest.approx(1.003593, abs=1e-6)  # run 6's own


def test_the_point_of_a_repeat_gathers_its_runs():
    """The MF arm's last three runs are at 12.1265 / 12.1263 / 12.1263 deg (repeats under
    the LES's 0.01 deg tolerance): the pick names all three, measured as their mean."""
    spec, records, state, seed = _load("study_mf_session10.json")
    pick = loop.recommend(spec, records, state, seed=seed)
    assert pick["method"] == "posterior" and pick["x"] == pytest.approx([12.126], abs=1e-3)
    assert pick["evaluations"] == [17, 18, 19]
    assert pick["observed_efficiency"] == pytest.approx(1.0020731, abs=1e-7)


def test_a_deterministic_study_gets_its_best_evaluation():
    spec = load_spec(Path(__file__).resolve().parents[2] / "cases" / "two_turbines.yaml")
    records = [
        loop.Record(level=0, x=(0.0,), source="baseline", farm_power=3.0e6, key=1),
        loop.Record(level=0, x=(10.0,), source="initial", farm_power=3.01e6, key=2),
        loop.Record(level=0, x=(20.0,), source="initial", farm_power=3.02e6, key=3),
        loop.Record(level=0, x=(30.0,), source="initial", status="failed", key=4),
    ]
    pick = loop.recommend(spec, records)
    assert pick["method"] == "observed" and pick["x"] == [20.0] and pick["evaluations"] == [3]
    assert pick["efficiency"] == pytest.approx(3.02 / 3.0) and pick["efficiency_std"] is None
    assert loop.recommend(spec, records[1:]) is None  # no baseline yet
