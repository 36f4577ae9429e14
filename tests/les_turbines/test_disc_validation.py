"""Laminar actuator disc against momentum theory, through the CLI's run (CI-sized, D/6).

The bench `bench/les_disc_validation.py` repeats this at D/8 - D/10 with longer runs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from les_solver.cli import run_case
from les_solver.config import CaseConfig
from les_solver.physics.turbines import momentum_theory_power_coefficient

CASE = Path(__file__).resolve().parents[2] / "les_solver" / "examples" / "disc_uniform.yaml"
YAWS = [0.0, 10.0, 20.0, 30.0]

pytestmark = pytest.mark.validation


@pytest.fixture(scope="module")
def disc_result(tmp_path_factory) -> dict:
    torch.set_num_threads(1)
    config = CaseConfig.from_yaml(CASE)
    out = tmp_path_factory.mktemp("disc")
    run_case(config, [[y] for y in YAWS], out, dtype=torch.float32)
    result = json.loads((out / "result.json").read_text())
    rho, speed, diameter = config.physics.rho, config.inflow.speed, config.turbines[0].diameter
    result["reference_power"] = 0.5 * rho * math.pi * diameter**2 / 4 * speed**3
    return result


def test_power_coefficient_matches_momentum_theory(disc_result):
    theory = momentum_theory_power_coefficient(4.0 / 3.0)
    assert theory == pytest.approx(0.5625)
    cp = disc_result["yaw_sets"][0]["turbines"][0]["power"] / disc_result["reference_power"]
    assert cp == pytest.approx(theory, rel=0.05)
    # and momentum theory's disc velocity (1 - a) U with a = 1/4, to the same accuracy
    u_d = disc_result["yaw_sets"][0]["turbines"][0]["u_d"]
    assert u_d == pytest.approx(0.75 * 8.0, rel=0.02)


def test_power_falls_with_yaw_as_cos_p_with_p_near_1_8(disc_result):
    powers = [s["turbines"][0]["power"] for s in disc_result["yaw_sets"]]
    assert [s["yaw"][0] for s in disc_result["yaw_sets"]] == YAWS
    ratios = [p / powers[0] for p in powers]
    assert all(a > b for a, b in zip(ratios, ratios[1:], strict=False))
    logs = [
        (math.log(math.cos(math.radians(y))), math.log(r))
        for y, r in zip(YAWS, ratios, strict=True)
    ][1:]
    p = sum(x * y for x, y in logs) / sum(x * x for x, _ in logs)
    assert 1.5 <= p <= 2.2, f"cos^p exponent {p:.3f}"
