"""Study spec: validation errors name their path; shipped cases load and round-trip."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from service.spec import SpecError, StudySpec, load_spec

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
CASES = sorted((ROOT / "cases").glob("*.yaml"))

GOOD = {
    "name": "two-turbines-mf",
    "seed": 0,
    "farm": {"turbine": "nrel_5MW", "layout_x": [0.0, 882.0], "layout_y": [0.0, 0.0]},
    "inflow": {"wind_speed": 8.2, "wind_direction": 270.0, "turbulence_intensity": 0.086},
    "controls": {"turbines": [0], "yaw_bound": 40.0},
    "fidelities": [
        {"name": "gauss", "evaluator": "floris", "wake_model": "gauss", "initial_points": 6},
        {"name": "gch", "evaluator": "floris", "wake_model": "gch", "initial_points": 3},
    ],
    "optimizer": {
        "beta": 1.0,
        "gamma": [8.0],
        "tolerance_deg": 0.5,
        "max_evaluations": {"gauss": 200, "gch": 40},
    },
}


def problems_of(data) -> dict[str, str]:
    with pytest.raises(SpecError) as info:
        load_spec(data)
    return dict(info.value.problems)


def modified(**paths):
    """GOOD with dotted paths replaced, e.g. modified(**{"controls.yaw_bound": 95})."""
    data = copy.deepcopy(GOOD)
    for path, value in paths.items():
        node = data
        *parents, last = path.split(".")
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return data


def test_issue_example_loads_and_maps_to_problem():
    spec = load_spec(yaml.safe_dump(GOOD))
    assert spec.n_turbines == 2 and spec.dim == 1
    assert spec.highest.name == "gch" and spec.fidelity("gauss").wake_model == "gauss"
    problem = spec.to_problem()
    assert problem.lower == (-40.0,) and problem.upper == (40.0,)
    assert [f.name for f in problem.fidelities] == ["gauss", "gch"]
    assert problem.betas() == (8.0, 1.0)
    assert problem.fidelities[1].max_evaluations == 40 and problem.seed == 0
    assert spec.to_problem(seed=7).seed == 7
    # the finishing phase after lambda: on by default, lambda / 10
    assert problem.finish_evaluations == 30 and problem.finish_beta == 1.0
    assert problem.finish_tolerance == pytest.approx(0.05)
    off = load_spec(modified(**{"optimizer.finish": {"evaluations": 0}})).to_problem()
    assert off.finish_evaluations == 0
    tuned = modified(**{"optimizer.finish": {"evaluations": 5, "beta": 0.0, "tolerance_deg": 0.2}})
    problem = load_spec(tuned).to_problem()
    assert (problem.finish_evaluations, problem.finish_beta) == (5, 0.0)
    assert problem.finish_tolerance == 0.2


def test_full_yaw_places_controlled_angles():
    spec = load_spec(
        modified(**{"farm.layout_x": [0.0, 882.0, 1764.0], "farm.layout_y": [0.0, 0.0, 0.0]})
        | {"controls": {"turbines": [2, 0], "yaw_bound": 30.0}}
    )
    np.testing.assert_array_equal(spec.full_yaw([5.0, -3.0]), [-3.0, 0.0, 5.0])
    np.testing.assert_array_equal(spec.full_yaw([[1.0, 2.0]] * 2), [[2.0, 0.0, 1.0]] * 2)
    with pytest.raises(ValueError, match="d = 2"):
        spec.full_yaw([1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    ("change", "path", "words"),
    [
        ({"controls.yaw_bound": 95.0}, "controls.yaw_bound", "less than or equal to 90"),
        ({"controls.yaw_bound": 0.0}, "controls.yaw_bound", "greater than 0"),
        ({"fidelities.0.wake_model": "curl"}, "fidelities[0].wake_model", "unknown FLORIS wake"),
        ({"farm.turbine": "vestas_v999"}, "farm.turbine", "unknown turbine"),
        ({"fidelities.1.evaluator": "rans"}, "fidelities[1].evaluator", "unknown evaluator"),
        ({"farm.layout_x": []}, "farm.layout_x", "at least 1"),
        ({"farm.layout_y": [0.0, 0.0, 0.0]}, "farm.layout_y", "layout_x has 2"),
        ({"farm.layout_x": [10.0, 10.5]}, "farm.layout_x[1]", "duplicates turbine 0"),
        ({"controls.turbines": [2]}, "controls.turbines[0]", "out of range"),
        ({"controls.turbines": [0, 0]}, "controls.turbines[1]", "listed twice"),
        ({"inflow.wind_speed": float("nan")}, "inflow.wind_speed", "finite"),
        ({"farm.layout_y": [0.0, float("inf")]}, "farm.layout_y[1]", "finite"),
        ({"optimizer.gamma": [8.0, 2.0]}, "optimizer.gamma", "expected 1"),
        ({"fidelities.1.name": "gauss"}, "fidelities[1].name", "duplicate fidelity name"),
        ({"optimizer.max_evaluations": {"les": 3}}, "optimizer.max_evaluations.les", "no fidelity"),
        ({"optimizer.mode": "parallel"}, "optimizer.mode", "sequential"),
        ({"fidelities.0.initial_points": 0}, "fidelities[0].initial_points", "at least 1"),
        ({"fidelities.0.case": "x.yaml"}, "fidelities[0].case", "only LES"),
        (
            {"optimizer.finish": {"evaluations": -1}},
            "optimizer.finish.evaluations",
            "greater than or equal to 0",
        ),
        (
            {"optimizer.finish": {"beta": -0.5}},
            "optimizer.finish.beta",
            "greater than or equal to 0",
        ),
        (
            {"optimizer.finish": {"tolerance_deg": 0.0}},
            "optimizer.finish.tolerance_deg",
            "greater than 0",
        ),
    ],
)
def test_each_error_names_its_path(change, path, words):
    problems = problems_of(modified(**change))
    assert path in problems, problems
    assert words in problems[path]


def test_unknown_keys_are_reported_with_their_path():
    data = copy.deepcopy(GOOD)
    data["optimiser"] = {}
    data["fidelities"][0]["wake"] = "gauss"
    problems = problems_of(data)
    assert "unknown key" in problems["optimiser"]
    assert "unknown key" in problems["fidelities[0].wake"]


def test_every_problem_is_reported_at_once():
    data = modified(**{"controls.yaw_bound": 120.0, "inflow.turbulence_intensity": -1.0})
    data["fidelities"][1]["wake_model"] = "nope"
    data["optimizer"]["gamma"] = []
    problems = problems_of(data)
    # Field errors in two sub-models, plus a nested evaluator error in a third.
    assert {"controls.yaw_bound", "inflow.turbulence_intensity"} <= set(problems)
    data = modified(**{"controls.turbines": [5]})
    data["fidelities"][1]["wake_model"] = "nope"
    data["optimizer"]["gamma"] = []
    problems = problems_of(data)
    assert {"controls.turbines[0]", "fidelities[1].wake_model", "optimizer.gamma"} <= set(problems)


def test_message_text_names_path_and_source(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(modified(**{"controls.yaw_bound": 95.0})))
    with pytest.raises(SpecError) as info:
        load_spec(bad)
    text = str(info.value)
    assert "controls.yaw_bound" in text and str(bad) in text
    assert info.value.to_list()[0]["path"] == "controls.yaw_bound"
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "missing.yaml")
    with pytest.raises(SpecError, match="mapping"):
        load_spec("[1, 2]\n")


@pytest.mark.parametrize(
    ("case", "words"),
    [
        ("/etc/shadow", "should match pattern"),  # a path is never accepted
        ("../../etc/passwd", "should match pattern"),
        ("no_such_case", "unknown LES case 'no_such_case'; the case registry has ["),
    ],
)
def test_an_les_case_is_an_id_of_the_server_registry(case, words):
    data = copy.deepcopy(GOOD)
    data["fidelities"][1] = {"name": "les", "evaluator": "les", "case": case}
    data["optimizer"]["max_evaluations"] = {"les": 5}
    with pytest.raises(SpecError) as info:
        load_spec(data)
    (message,) = [m for p, m in info.value.problems if p == "fidelities[1].case"]
    assert words in message
    assert "/etc" not in message.split("registry")[-1]  # nothing of the worker's files


def test_a_registry_case_validates_and_resolves_inside_the_registry():
    from service.evaluators.les import case_file

    data = copy.deepcopy(GOOD)
    data["fidelities"][1] = {"name": "les", "evaluator": "les", "case": "ci_tiny"}
    data["optimizer"]["max_evaluations"] = {"les": 5}
    spec = load_spec(data)
    path = case_file(spec.highest.case)
    assert path is not None and path.name == "ci_tiny.yaml"
    assert path.parent == (ROOT / "les_solver" / "examples").resolve()


def test_yaml_anchors_and_aliases_are_refused_before_expanding():
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
    with pytest.raises(SpecError, match="anchors and aliases are not accepted"):
        load_spec("name: x\n" + bomb)


def test_spec_is_frozen():
    spec = load_spec(GOOD)
    with pytest.raises(Exception, match="frozen"):
        spec.seed = 3


@pytest.mark.parametrize("case", CASES, ids=lambda p: p.name)
def test_shipped_cases_load_and_round_trip(case):
    spec = load_spec(case)
    again = load_spec(spec.to_yaml())
    assert again == spec
    assert StudySpec.model_validate_json(spec.model_dump_json()) == spec
    problem = spec.to_problem()
    assert problem.dim == spec.dim and len(problem.fidelities) == len(spec.fidelities)


def test_shipped_cases_have_paper_settings():
    by_name = {p.stem: load_spec(p) for p in CASES}
    expected = {
        "two_turbines",
        "two_turbines_mf",
        "two_turbines_mf_jensen",
        "two_turbines_les",
        "horns_rev_row",
        "horns_rev_row_mf",
        "horns_rev",
        "horns_rev_mf",
    }
    assert expected <= set(by_name)
    for spec in by_name.values():
        if spec.highest.evaluator == "les":  # the inflow its LES level simulates: below
            continue
        assert spec.inflow.wind_speed == 8.2 and spec.inflow.turbulence_intensity == 0.086
        assert spec.inflow.wind_direction == 270.0 and spec.controls.yaw_bound == 40.0
        assert np.allclose(np.diff(sorted(set(spec.farm.layout_x))), 7 * 126.0)
    assert by_name["horns_rev"].n_turbines == 80 and by_name["horns_rev_row"].dim == 10
    row = by_name["horns_rev_row"]
    assert row.highest.initial_points == 100 and row.optimizer.beta == 4.0
    assert row.optimizer.tolerance_deg == 1.0
    row_mf = by_name["horns_rev_row_mf"]
    assert [f.initial_points for f in row_mf.fidelities] == [100, 12]
    assert row_mf.optimizer.beta == 0.5 and row_mf.optimizer.gamma == [8.0]
    assert row_mf.optimizer.tolerance_deg == 2.0
    mf = by_name["two_turbines_mf"]
    assert [f.wake_model for f in mf.fidelities] == ["gauss", "gch"]
    assert [f.initial_points for f in mf.fidelities] == [6, 3] and mf.optimizer.gamma == [8.0]
    assert by_name["two_turbines_mf_jensen"].fidelities[0].wake_model == "jensen"
    les = by_name["two_turbines_les"]
    assert les.highest.evaluator == "les"
    # its FLORIS level models the flow of its LES level: the precursor's measured hub speed and
    # TI (the paper's 8.2 m/s and 8.6 % move GCH's optimum by 4.5 deg from the LES's)
    measured = json.loads((ROOT / "bench" / "records" / "inflow_d8_session17.json").read_text())
    assert les.highest.case == "two_turbines_d8"
    assert les.inflow.wind_speed == round(measured["results"]["u_hub_mean"], 3)
    assert les.inflow.turbulence_intensity == round(measured["results"]["hub_ti"], 4)
    assert les.inflow.wind_direction == 270.0 and les.controls.yaw_bound == 40.0
