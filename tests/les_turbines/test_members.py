"""Inflow members (spanwise shifts, mirror images) and the shifted-periodic precursor."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import les_solver.precursor as precursor
from les_solver.config import CaseConfig, InflowMemberConfig
from les_solver.grid import Grid
from les_solver.physics.base import FlowState
from les_solver.physics.inflow import InflowMembers, ShiftedPeriodicFringe
from les_solver.physics.turbines import ActuatorDiscs
from les_solver.simulation import Simulation

GRID = Grid(nx=16, ny=8, nz=12, lx=1000.0, ly=500.0, lz=504.0, dtype=torch.float64)


def abl_run_case(tmp_path, members, shift=0.0) -> CaseConfig:
    """A coarse ABL behind a (shifted-)periodic precursor, two turbines at y = ly / 2.

    The span is wide enough that the discs' kernel boxes (R + 5 sigma) stay inside it: a box
    clipped to the whole span is not symmetric about the disc.
    """
    return CaseConfig.from_dict(
        {
            "domain": {"lx": 1000.0, "ly": 1000.0, "lz": 504.0},
            "grid": {"nx": 32, "ny": 32, "nz": 12},
            "time": {"dt": 2.0, "spinup": 10.0, "average": 10.0},
            "inflow": {
                "kind": "precursor",
                "precursor": {"spinup": 40.0, "cache_dir": str(tmp_path), "shift": shift},
                "members": members,
            },
            "turbines": [{"x": 300.0, "y": 500.0}, {"x": 700.0, "y": 500.0}],
        }
    )


@pytest.mark.unit
def test_members_shift_and_mirror_the_span():
    y = torch.arange(GRID.ny, dtype=torch.float64)
    plane = torch.stack([y, 10 + y, 20 + y])[:, :, None].expand(3, GRID.ny, 2)  # (3, ny, nz)
    members = InflowMembers(
        GRID,
        [
            InflowMemberConfig(),
            InflowMemberConfig(shift=2 * GRID.dy),
            InflowMemberConfig(mirror=True),
            InflowMemberConfig(shift=GRID.dy, mirror=True),
        ],
    )
    out = members.apply(plane, y_dim=1)  # (M, 3, ny, nz)
    assert out.shape == (4, 3, GRID.ny, 2) and not members.identity
    torch.testing.assert_close(out[0], plane)
    torch.testing.assert_close(out[1, 0, :, 0], torch.roll(y, 2))  # moved toward +y
    mirrored = (-torch.arange(GRID.ny)) % GRID.ny  # y -> ly - y
    torch.testing.assert_close(out[2, 0, :, 0], y[mirrored])
    torch.testing.assert_close(out[2, 1, :, 0], -(10 + y[mirrored]))  # v changes sign
    torch.testing.assert_close(out[2, 2, :, 0], 20 + y[mirrored])
    torch.testing.assert_close(out[3, 0, :, 0], torch.roll(y[mirrored], 1))
    assert InflowMembers(GRID, [InflowMemberConfig(shift=GRID.ly)]).identity


@pytest.mark.unit
def test_shifted_periodic_fringe_relaxes_toward_the_shifted_upstream_plane():
    case = CaseConfig.from_dict(
        {
            "domain": {"lx": 1000.0, "ly": 500.0, "lz": 504.0},
            "grid": {"nx": 16, "ny": 8, "nz": 12},
            "time": {"dt": 2.0},
            "inflow": {"kind": "periodic", "shift": 3 * 62.5},
        }
    )
    fringe = ShiftedPeriodicFringe(GRID, case.inflow)
    assert fringe.cells == 3 and fringe.source == int(0.85 * 16) - 1
    x = GRID.x.view(1, -1, 1, 1)
    y = GRID.y.view(1, 1, -1, 1)
    u = (8.0 + torch.sin(2 * torch.pi * y / GRID.ly) + 0.1 * x / GRID.lx).expand(1, *GRID.shape)
    zero = torch.zeros_like(u)
    fx, fy, fz = fringe(FlowState(u=u, v=zero, w=zero, grid=GRID, t=0.0), 0.0)
    upstream = u[:, fringe.source : fringe.source + 1]
    expected = fringe.rate * (torch.roll(upstream, 3, dims=2) - u)
    torch.testing.assert_close(fx, expected)
    assert float(fx[:, : int(0.85 * 16)].abs().max()) == 0.0  # nothing outside the fringe
    assert float(fy.abs().max()) == 0.0 and float(fz.abs().max()) == 0.0
    # the shifted precursor is another precursor: its own cache key
    plain = abl_run_case("unused", [{"shift": 0.0}])
    shifted = abl_run_case("unused", [{"shift": 0.0}], shift=187.5)
    assert precursor.precursor_key(plain) != precursor.precursor_key(shifted)
    assert precursor.precursor_case(shifted).inflow.shift == 187.5
    # the members do not change the precursor
    more = abl_run_case("unused", [{"shift": 0.0}, {"mirror": True}], shift=187.5)
    assert precursor.precursor_key(more) == precursor.precursor_key(shifted)


@pytest.mark.validation
def test_mirrored_inflow_and_mirrored_yaw_give_the_mirrored_flow(tmp_path):
    """Exact symmetry: member (mirror, -theta) is the mirror image of member (as recorded, +theta).

    The layout is symmetric about y = ly / 2, so the mirrored layout is the layout itself.
    """
    case = abl_run_case(tmp_path, [{"shift": 0.0}, {"mirror": True}], shift=187.5)
    grid = Grid(nx=32, ny=32, nz=12, lx=1000.0, ly=1000.0, lz=504.0, dtype=torch.float64)
    yaw = [[20.0, 0.0], [20.0, 0.0], [-20.0, 0.0], [-20.0, 0.0]]  # b = k M + m
    discs = ActuatorDiscs(case.turbines, grid, yaw_deg=yaw)
    sim = Simulation(case, [discs], dtype=torch.float64, batch=4)
    for _ in range(8):
        sim.step()
    power = discs.power
    assert float(power.min()) > 0
    mirror = (-torch.arange(grid.ny)) % grid.ny
    # +20 on the recorded inflow == -20 on the mirrored one, and the other way round
    torch.testing.assert_close(power[0], power[3], rtol=1e-9, atol=0.0)
    torch.testing.assert_close(power[1], power[2], rtol=1e-9, atol=0.0)
    state = sim.state
    for a, b in ((0, 3), (1, 2)):
        torch.testing.assert_close(state.u[a], state.u[b][:, mirror], rtol=0, atol=1e-9)
        torch.testing.assert_close(state.v[a], -state.v[b][:, mirror], rtol=0, atol=1e-9)
        torch.testing.assert_close(state.w[a], state.w[b][:, mirror], rtol=0, atol=1e-9)
    # and the symmetry is not trivial: the same yaw on the two members differs
    assert abs(float(power[0, 0] - power[1, 0])) > 1e-6 * float(power[0, 0])
    assert dataclasses.asdict(case.inflow.members[1]) == {"shift": 0.0, "mirror": True}
