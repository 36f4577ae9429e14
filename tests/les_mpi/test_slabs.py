"""The z-slab split and its refusal, without launching ranks."""

from __future__ import annotations

import math

import pytest

from les_solver.config import CaseConfig
from les_solver.grid import Grid
from les_solver.parallel import MIN_CELLS_PER_RANK, DecompositionError, split_cells
from les_solver.simulation import grid_from_config

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(("nz", "size"), [(8, 1), (8, 2), (8, 4), (40, 3), (41, 4), (7, 3)])
def test_slabs_cover_the_column_once_and_differ_by_at_most_one_cell(nz, size):
    bounds = split_cells(nz, size)
    assert bounds[0][0] == 0 and bounds[-1][1] == nz
    assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:], strict=False))
    cells = [b - a for a, b in bounds]
    assert min(cells) >= MIN_CELLS_PER_RANK and max(cells) - min(cells) <= 1
    assert cells == sorted(cells, reverse=True)  # the remainder goes to the lowest ranks


def test_too_many_ranks_for_the_cells_are_refused_with_what_to_change():
    with pytest.raises(DecompositionError) as error:
        split_cells(8, 5)
    message = str(error.value)
    assert "grid.nz = 8 z cells cannot be shared by 5 ranks" in message
    assert "at most 4 rank(s)" in message and "grid.nz to at least 10" in message


class FakeRanks:
    """What the grid asks of an mpi4py communicator before any message."""

    def __init__(self, size: int, rank: int) -> None:
        self.size, self.rank = size, rank

    def Get_size(self) -> int:  # noqa: N802 - mpi4py's name
        return self.size

    def Get_rank(self) -> int:  # noqa: N802
        return self.rank


def test_a_rank_grid_is_its_slab_of_the_whole_grid():
    whole = Grid(nx=4, ny=4, nz=9, lx=1.0, ly=1.0, lz=math.pi)
    pieces = [
        Grid(nx=4, ny=4, nz=9, lx=1.0, ly=1.0, lz=math.pi, comm=FakeRanks(2, r)) for r in (0, 1)
    ]
    assert [p.shape for p in pieces] == [(4, 4, 5), (4, 4, 4)]
    assert pieces[0].is_bottom and not pieces[0].is_top and pieces[1].is_top
    assert (pieces[0].nz, pieces[0].cells) == (whole.nz, whole.cells)
    assert [float(z) for p in pieces for z in p.zc] == [float(z) for z in whole.zc]
    assert [float(z) for p in pieces for z in p.zf] == [float(z) for z in whole.zf]


def test_grid_from_config_refuses_thin_slabs():
    case = CaseConfig.from_dict(
        {
            "domain": {"lx": 1.0, "ly": 1.0, "lz": 1.0},
            "grid": {"nx": 4, "ny": 4, "nz": 6},
            "time": {"dt": 0.1},
        }
    )
    with pytest.raises(DecompositionError, match="cannot be shared by 4 ranks"):
        grid_from_config(case, comm=FakeRanks(4, 0))


def test_cuda_ranks_of_a_node_take_its_gpus_round_robin():
    from les_solver.cli import rank_device

    assert [rank_device("cuda", r, 4) for r in range(5)] == [
        "cuda:0",
        "cuda:1",
        "cuda:2",
        "cuda:3",
        "cuda:0",
    ]
    assert rank_device("cuda", 3, 1) == "cuda"
    assert rank_device("cuda:2", 0, 4) == "cuda:2" and rank_device("cpu", 1, 4) == "cpu"
