"""Batch members taken from their mirror image (`les_solver.symmetry`) instead of simulated."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from les_solver.cli import run_case
from les_solver.config import CaseConfig
from les_solver.io import SLICE_FILE, TIMESERIES_FILE
from les_solver.physics.turbines import ActuatorDiscs
from les_solver.simulation import Simulation
from les_solver.symmetry import batch_plan, mirror_turbines
from tests.les_turbines.test_members import abl_run_case

MIRRORED = [{"shift": 0.0}, {"mirror": True}]


def _with_turbines(case: CaseConfig, turbines: list[dict]) -> CaseConfig:
    data = case.to_dict()
    data["turbines"] = turbines
    return CaseConfig.from_dict(data)


@pytest.mark.unit
def test_plan_reuses_mirror_images_and_repeats():
    case = abl_run_case("unused", MIRRORED)
    sets = [[0.0, 0.0], [20.0, 0.0], [-20.0, 0.0], [10.0, 0.0], [20.0, 0.0]]
    plan = batch_plan(case, sets)
    # simulated: (0, m0), (20, m0), (20, m1), (10, m0), (10, m1)
    assert plan.yaw == [[0.0, 0.0], [20.0, 0.0], [20.0, 0.0], [10.0, 0.0], [10.0, 0.0]]
    assert plan.member == [0, 0, 1, 0, 1]
    assert plan.listed == 10 and plan.simulated == 5
    # (0, m1) is (0, m0) reflected; (-20, m0) is (20, m1) reflected, (-20, m1) is (20, m0);
    # the repeated +20 set is the first one, not reflected
    assert plan.source == [0, 0, 1, 2, 2, 1, 3, 4, 1, 2]
    assert plan.mirrored == [False, True, False, False, True, True, False, False, False, False]
    assert plan.turbines == [0, 1]
    without = batch_plan(case, sets, reuse=False)
    assert without.simulated == without.listed == 10 and not any(without.mirrored)


@pytest.mark.unit
def test_plan_maps_turbines_onto_their_mirror_partners():
    case = _with_turbines(
        abl_run_case("unused", MIRRORED),
        [{"x": 300.0, "y": 400.0}, {"x": 300.0, "y": 600.0}, {"x": 700.0, "y": 500.0}],
    )
    plan = batch_plan(case, [[10.0, -4.0, 2.0], [4.0, -10.0, -2.0]])
    assert plan.turbines == [1, 0, 2] == mirror_turbines(case)
    assert plan.simulated == 2 and plan.source[2:] == [1, 0] and plan.mirrored[2:] == [True] * 2
    # series: turbine i of a reflected member takes turbine pi(i) of its source
    series = np.arange(2 * 3, dtype=float).reshape(1, 2, 3)
    listed = plan.expand(series)
    np.testing.assert_array_equal(listed[0, 2], series[0, 1, [1, 0, 2]])
    np.testing.assert_array_equal(listed[0, 0], series[0, 0])


@pytest.mark.unit
def test_no_reuse_without_the_symmetry():
    sets = [[20.0, 0.0], [-20.0, 0.0]]
    off_axis = _with_turbines(
        abl_run_case("unused", MIRRORED), [{"x": 300.0, "y": 450.0}, {"x": 700.0, "y": 500.0}]
    )
    one_member = abl_run_case("unused", [{"shift": 0.0}])
    shifted = abl_run_case("unused", [{"shift": 0.0}, {"shift": 250.0, "mirror": True}])
    for case in (off_axis, one_member, shifted):
        plan = batch_plan(case, sets)
        assert plan.simulated == plan.listed and not any(plan.mirrored)
        assert mirror_turbines(case) is None  # what result.json tells the service
    # a member (shift c, mirror) pairs with (shift -c, not mirrored)
    paired = abl_run_case("unused", [{"shift": 250.0}, {"shift": 750.0, "mirror": True}])
    assert batch_plan(paired, sets).simulated == 2


@pytest.mark.validation
def test_run_with_reuse_matches_the_run_that_simulates_every_member(tmp_path):
    """+20 / -20 deg on mirrored members: 3 of 6 batch members simulated, the same answers."""
    case = abl_run_case(tmp_path / "cache", MIRRORED, shift=187.5)
    sets = [[20.0, 0.0], [-20.0, 0.0]]
    results = {}
    for reuse in (True, False):
        out = tmp_path / f"reuse-{reuse}"
        results[reuse] = run_case(case, sets, out, dtype=torch.float64, reuse_mirrors=reuse)
        lines = (out / TIMESERIES_FILE).read_text().splitlines()
        results[reuse]["series"] = (lines[0], np.loadtxt(lines[1:], delimiter=","))
        with np.load(out / SLICE_FILE) as hub:
            results[reuse]["slice"] = {k: hub[k] for k in ("u", "v", "w", "u_std")}
    reused, full = results[True], results[False]
    assert (reused["batch"], reused["simulated_batch"]) == (6, 3)
    assert (full["batch"], full["simulated_batch"]) == (6, 6)
    for a, b in zip(reused["yaw_sets"], full["yaw_sets"], strict=True):
        assert a["yaw"] == b["yaw"]
        assert a["farm_power"] == pytest.approx(b["farm_power"], rel=1e-9)
        assert a["gain"] == pytest.approx(b["gain"], rel=1e-6, abs=1e-9 * a["farm_power"])
        for ga, gb in zip(a["member_gain_relative"], b["member_gain_relative"], strict=True):
            assert ga == pytest.approx(gb, abs=1e-9)
        for ta, tb in zip(a["turbines"], b["turbines"], strict=True):
            assert ta["power"] == pytest.approx(tb["power"], rel=1e-9)
            assert ta["thrust"] == pytest.approx(tb["thrust"], rel=1e-9)
    # the yaw set really changes the flow: +20 on the two members differ
    gains = reused["yaw_sets"][0]["member_gain_relative"]
    assert abs(gains[0] - gains[1]) > 1e-6
    assert reused["series"][0] == full["series"][0]  # every batch member's columns
    np.testing.assert_allclose(reused["series"][1], full["series"][1], rtol=1e-8)
    for key in ("u", "v", "w", "u_std"):
        np.testing.assert_allclose(
            reused["slice"][key], full["slice"][key], rtol=0, atol=1e-8 * 8.0, err_msg=key
        )
    # both runs tell the service that -20 deg answers for +20 deg, the turbines as they are
    assert reused["mirror_turbines"] == full["mirror_turbines"] == [0, 1]
    text = json.dumps({k: v for k, v in reused.items() if k not in ("series", "slice")})
    assert "simulated_batch" in text


@pytest.mark.validation
def test_restart_keeps_the_member_of_every_flow(tmp_path):
    case = abl_run_case(tmp_path / "cache", MIRRORED)
    yaw = [[0.0, 0.0], [20.0, 0.0], [20.0, 0.0]]
    index = [0, 0, 1]

    def build() -> tuple[Simulation, ActuatorDiscs]:
        discs = ActuatorDiscs(case.turbines, _grid(case), yaw_deg=yaw)
        return Simulation(case, [discs], batch=3, member_index=index), discs

    straight, discs = build()
    for _ in range(4):
        straight.step()
    first, _ = build()
    for _ in range(2):
        first.step()
    first.checkpoint(tmp_path / "ck.pt")
    again_discs = ActuatorDiscs(case.turbines, _grid(case), yaw_deg=yaw)
    again = Simulation.restart(tmp_path / "ck.pt", [again_discs])
    assert again.member_index == index
    for _ in range(2):
        again.step()
    torch.testing.assert_close(again.state.u, straight.state.u, rtol=0, atol=0)
    torch.testing.assert_close(again_discs.power, discs.power, rtol=0, atol=0)
    # the two members of the +20 set see different inflow
    assert abs(float(discs.power[1, 0] - discs.power[2, 0])) > 1e-6 * float(discs.power[1, 0])
    with pytest.raises(ValueError, match="member_index has 2 entries"):
        Simulation(case, [], batch=3, member_index=[0, 1])


def _grid(case: CaseConfig):
    from les_solver.simulation import grid_from_config

    return grid_from_config(case, dtype=torch.float64)
