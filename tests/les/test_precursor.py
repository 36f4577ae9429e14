"""The ABL precursor: computed once per key, cached on disk, played back through the fringe."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import les_solver.precursor as precursor
from les_solver.grid import Grid
from les_solver.physics.inflow import PlaneSequence
from les_solver.simulation import Simulation

from .conftest import abl_case


def precursor_case(tmp_path, nx=16, **time):
    return abl_case(
        grid={"nx": nx},
        inflow={"kind": "precursor", "precursor": {"spinup": 20.0, "cache_dir": str(tmp_path)}},
        time={"dt": 2.0, "spinup": 6.0, "average": 6.0, **time},
        turbines=[{"x": 300.0, "y": 250.0, "hub_height": 90.0, "diameter": 126.0}],
    )


@pytest.mark.unit
def test_precursor_is_computed_once_and_reused(tmp_path, monkeypatch):
    case = precursor_case(tmp_path)
    record = precursor.ensure_precursor(case, progress=False)
    path = precursor.precursor_path(case)
    assert path.is_file() and path.parent == tmp_path
    assert record.times.tolist() == pytest.approx([0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0])
    assert record.planes.shape == (7, 3, case.grid.ny, case.grid.nz)
    assert torch.isfinite(record.planes).all()
    # the first plane is the x = 0 plane of the recorded initial field
    assert torch.equal(record.planes[0], record.field[:, 0])

    def must_not_run(*args, **kwargs):
        raise AssertionError("a matching precursor must be loaded, not recomputed")

    monkeypatch.setattr(precursor, "run_precursor", must_not_run)
    again = precursor.ensure_precursor(case, progress=False)
    assert torch.equal(again.planes, record.planes) and again.key == record.key


@pytest.mark.unit
def test_key_follows_inflow_grid_and_dt_only(tmp_path):
    case = precursor_case(tmp_path)
    key = precursor.precursor_key(case)
    assert precursor.precursor_key(precursor_case(tmp_path, dt=1.0)) != key
    assert precursor.precursor_key(abl_case(**{**_sections(case), "grid": {"nz": 16}})) != key
    other_dir = precursor_case(tmp_path / "elsewhere")
    assert precursor.precursor_key(other_dir) == key  # where it is cached is not what it is
    assert precursor.precursor_key(case.replace(turbines=())) == key  # turbines do not matter
    # nor how a turbine run decides to stop averaging
    stopping = dataclasses.replace(case.time, target_se=0.01, loss_sigma=2.0)
    assert precursor.precursor_key(case.replace(time=stopping)) == key


@pytest.mark.unit
def test_key_follows_the_dtype_and_a_float32_precursor_does_not_feed_a_float64_run(tmp_path):
    case = precursor_case(tmp_path)
    key64 = precursor.precursor_key(case, dtype=torch.float64)
    key32 = precursor.precursor_key(case, dtype=torch.float32)
    assert key32 != key64
    assert precursor.precursor_key(case) == key64  # float64 unless told
    single = precursor.ensure_precursor(case, dtype=torch.float32, progress=False)
    assert single.planes.dtype == torch.float32 and single.key == key32
    assert precursor.precursor_path(case, dtype=torch.float32).is_file()
    assert not precursor.precursor_path(case, dtype=torch.float64).is_file()
    double = precursor.ensure_precursor(case, dtype=torch.float64, progress=False)
    assert double.planes.dtype == torch.float64 and double.key == key64
    assert sorted(p.name for p in tmp_path.glob("*.pt")) == sorted([f"{key32}.pt", f"{key64}.pt"])


def _sections(case):
    data = case.to_dict()
    data.pop("output")
    return data


@pytest.mark.unit
def test_plane_sequence_interpolates_and_repeats():
    grid = Grid(nx=4, ny=2, nz=3, lx=1.0, ly=1.0, lz=1.0)
    times = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    planes = torch.arange(3.0, dtype=torch.float64).view(3, 1, 1, 1).expand(3, 3, 2, 3)
    seq = PlaneSequence(times, planes, grid)
    assert float(seq(1.0)[0].mean()) == pytest.approx(1.0)
    assert float(seq(0.25)[1].mean()) == pytest.approx(0.25)
    assert float(seq(2.5)[2].mean()) == pytest.approx(0.5)  # past the end: from the start
    assert seq(0.5)[0].shape == (1, 1, 2, 3)
    with pytest.raises(ValueError, match="rerun the precursor"):
        PlaneSequence(times, planes, Grid(nx=4, ny=4, nz=3, lx=1.0, ly=1.0, lz=1.0))


@pytest.mark.unit
def test_turbine_run_starts_from_the_precursor_and_relaxes_toward_its_planes(tmp_path):
    case = precursor_case(tmp_path, nx=48)  # the fringe must span several resolved modes
    record = precursor.ensure_precursor(case, progress=False)
    sim = Simulation(case)
    assert torch.allclose(sim.state.u[0], record.field[0], atol=1e-10)
    fringe = sim.forcings[-1]
    assert fringe.target is sim.inflow_target
    in_fringe = sim.grid.x > 0.9 * case.domain.lx

    def fringe_error() -> float:
        target = sim.inflow_target(sim.t)[0][0, 0]  # (ny, nz) recorded u at time t
        return float((sim.state.u[0, in_fringe] - target).abs().mean())

    before = fringe_error()
    fx = fringe(sim.state, sim.t)[0]
    assert float(fx[0, ~(sim.grid.x >= case.inflow.fringe_start * case.domain.lx)].abs().max()) == 0
    sim.run(12.0)
    assert fringe_error() < 0.7 * before


@pytest.mark.unit
def test_a_computed_precursor_reports_its_progress_to_status(tmp_path):
    case = precursor_case(tmp_path)
    case = case.replace(output=dataclasses.replace(case.output, progress_every=1e-9))
    reports: list[dict] = []
    precursor.ensure_precursor(case, progress=False, status=reports.append)
    assert reports and all(r["phase"] == "precursor" for r in reports)
    t_end = 20.0 + 12.0  # its spin-up, then the turbine run's spin-up + averaging
    assert all(r["t_end"] == t_end for r in reports)
    times = [r["t"] for r in reports]
    assert times == sorted(times) and times[-1] == pytest.approx(t_end)
    assert reports[-1]["fraction"] == pytest.approx(1.0) and reports[-1]["eta_s"] == 0.0
    reports.clear()
    precursor.ensure_precursor(case, progress=False, status=reports.append)
    assert reports == []  # found in the cache: nothing computed, nothing to report
