"""The study spec hands the farm's geometry to the engine (``StudySpec.to_problem``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.engine import Engine
from service.spec import load_spec

pytestmark = pytest.mark.unit

CASES = Path(__file__).resolve().parents[2] / "cases"


def test_to_problem_passes_layout_controls_wind_and_rotor():
    spec = load_spec(CASES / "horns_rev.yaml")
    problem = spec.to_problem()
    assert len(problem.layout) == 80 and problem.layout[11] == (882.0, 882.0)
    assert problem.controlled == tuple(range(80))
    assert problem.wind_direction == 270.0
    assert problem.rotor_diameter == pytest.approx(126.0, abs=0.2)
    assert Engine(problem).strategy == "wake_sweep"


def test_a_row_of_ten_keeps_the_gp_and_a_partly_controlled_farm_maps_its_turbines():
    row = load_spec(CASES / "horns_rev_row.yaml")
    assert Engine(row.to_problem()).strategy == "gp"
    data = row.model_dump()
    data["controls"]["turbines"] = [2, 5, 7]
    data["inflow"]["wind_direction"] = 250.0
    problem = load_spec(data).to_problem()
    assert problem.controlled == (2, 5, 7) and problem.dim == 3
    assert problem.wind_direction == 250.0 and len(problem.layout) == 10
