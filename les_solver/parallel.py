"""Ranks that share one grid: the z-slab decomposition and its communication.

Every rank owns a contiguous range of z cells (its slab) and the whole horizontal plane, so
the horizontal FFTs stay local. What crosses ranks is small and explicit:

* one-plane halos for the vertical stencils (`below`, `above`, both in one round:
  `exchange`): a centre-to-face stencil at the slab's first face needs the last centre plane
  of the rank below, a face-to-centre stencil at the slab's last centre needs the first face
  plane of the rank above (w's wall face 0 is on the bottom rank, the top face z = lz is not
  stored);
* the transpose of the pressure solve (`to_modes`, `from_modes`): an all-to-all from z-slabs
  to slabs of horizontal modes, so that each rank applies the vertical eigenvectors to whole
  columns;
* sums and maxima over the grid (`sum`, `max`), single levels (`levels`) and whole fields for
  checkpoints (`gather_z`).

`SerialCommunicator` is the one-rank case: every halo is absent (the boundary), every
reduction is the identity, so one rank runs exactly the serial code. `MPICommunicator` wraps
an mpi4py communicator; mpi4py is imported only when one is given. Messages go
through host buffers (a CUDA tensor is copied to the host first); a CUDA-aware MPI could be
handed the device buffers instead (mpi4py accepts objects with `__cuda_array_interface__`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

MIN_CELLS_PER_RANK = 2
"""The fewest z cells a rank may own: the bottom rank's wall face copies the stress of the
face above it and the halos are one plane deep, so two cells keep every stencil local to a
rank and its two neighbours."""


class DecompositionError(ValueError):
    """Ranks that cannot share a grid (too few z cells per rank)."""


def split_cells(nz: int, size: int) -> list[tuple[int, int]]:
    """The z-cell ranges [start, stop) of `size` ranks on `nz` cells, lower ranks lower.

    The remainder of nz / size goes to the lowest ranks, one cell each.

    Raises:
        DecompositionError: when a rank would own fewer than `MIN_CELLS_PER_RANK` cells.
    """
    if size < 1:
        raise ValueError(f"a grid needs at least one rank, got {size}")
    if nz < MIN_CELLS_PER_RANK * size:
        most = max(nz // MIN_CELLS_PER_RANK, 1)
        raise DecompositionError(
            f"grid.nz = {nz} z cells cannot be shared by {size} ranks: the z-slab "
            f"decomposition needs at least {MIN_CELLS_PER_RANK} cells per rank (one-plane "
            f"halos and the wall face); run this grid on at most {most} rank(s), or raise "
            f"grid.nz to at least {MIN_CELLS_PER_RANK * size}"
        )
    return _even_ranges(nz, size)


def _even_ranges(count: int, size: int) -> list[tuple[int, int]]:
    """Contiguous ranges [start, stop) of `count` items for `size` ranks, the remainder of
    count / size one each on the lowest ranks (z cells; horizontal modes, some maybe none)."""
    base, extra = divmod(count, size)
    bounds, start = [], 0
    for rank in range(size):
        stop = start + base + (1 if rank < extra else 0)
        bounds.append((start, stop))
        start = stop
    return bounds


class SerialCommunicator:
    """One rank: no neighbours, no messages; every operation is the identity."""

    rank = 0
    size = 1

    def slab(self, nz: int) -> tuple[int, int]:
        """This rank's z-cell range [start, stop) of `nz` cells."""
        return split_cells(nz, 1)[0]

    def below(self, *fields: Tensor) -> tuple[Tensor | None, ...]:
        """The last z plane of each field on the rank below; None at the wall."""
        return (None,) * len(fields)

    def above(self, *fields: Tensor) -> tuple[Tensor | None, ...]:
        """The first z plane of each field on the rank above; None at the top."""
        return (None,) * len(fields)

    def exchange(
        self, below: Sequence[Tensor], above: Sequence[Tensor]
    ) -> tuple[tuple[Tensor | None, ...], tuple[Tensor | None, ...]]:
        """`below(*below)` and `above(*above)` in one round of messages."""
        return self.below(*below), self.above(*above)

    def sum(self, tensor: Tensor) -> Tensor:
        """The sum over ranks of a tensor of the same shape on every rank."""
        return tensor

    def max(self, tensor: Tensor) -> Tensor:
        """The maximum over ranks."""
        return tensor

    def levels(self, field: Tensor, levels: Sequence[int], start: int) -> Tensor:
        """The planes (L, ...) of `field` at global z levels, on every rank."""
        return torch.stack([field[..., k - start] for k in levels])

    def to_modes(self, columns: Tensor, nz: int) -> Tensor:
        """(L, nz_slab, M) columns of this slab -> (L, nz, M_rank) whole columns of this rank."""
        return columns

    def from_modes(self, columns: Tensor, nz: int, modes: int) -> Tensor:
        """The inverse of `to_modes`: (L, nz, M_rank) -> (L, nz_slab, M) of `modes` M."""
        return columns

    def mode_range(self, count: int) -> tuple[int, int]:
        """The horizontal modes [start, stop) of `count` that this rank solves for."""
        return 0, count

    def gather_z(self, field: Tensor) -> Tensor | None:
        """The global field (..., nz) on rank 0 from every rank's slab (..., nz_slab)."""
        return field

    def bcast(self, value: Any) -> Any:
        """Rank 0's `value` on every rank."""
        return value

    def barrier(self) -> None:
        """Wait for every rank."""


def _host(tensor: Tensor) -> np.ndarray:
    """A C-contiguous host copy (or view, on the CPU) of a tensor, for MPI buffers."""
    return tensor.detach().contiguous().cpu().numpy()


class MPICommunicator:
    """The ranks of an mpi4py communicator, z-slabs in rank order (rank 0 at the wall).

    Args:
        comm: an `mpi4py.MPI.Comm` (e.g. `MPI.COMM_WORLD`).
    """

    def __init__(self, comm: Any) -> None:
        from mpi4py import MPI

        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        self._waitall = MPI.Request.Waitall
        self._down = self.rank - 1 if self.rank > 0 else MPI.PROC_NULL
        self._up = self.rank + 1 if self.rank < self.size - 1 else MPI.PROC_NULL

    def slab(self, nz: int) -> tuple[int, int]:
        return split_cells(nz, self.size)[self.rank]

    def exchange(
        self, below: Sequence[Tensor], above: Sequence[Tensor]
    ) -> tuple[tuple[Tensor | None, ...], tuple[Tensor | None, ...]]:
        # both directions in flight at once: one wait for the neighbours instead of two
        requests, received = [], []
        for tag, (fields, plane, dest, source, edge) in enumerate(
            (
                (below, -1, self._up, self._down, self.rank == 0),
                (above, 0, self._down, self._up, self.rank == self.size - 1),
            )
        ):
            if not fields:
                received.append(((), None, None))
                continue
            send = _host(torch.stack([f[..., plane] for f in fields]))
            recv = np.empty_like(send)
            requests.append(self.comm.Irecv(recv, source=source, tag=tag))
            requests.append(self.comm.Isend(send, dest=dest, tag=tag))
            received.append((fields, recv, edge))
        self._waitall(requests)
        out = []
        for fields, recv, edge in received:
            if not fields or edge:
                out.append((None,) * len(fields))
            else:
                out.append(tuple(torch.from_numpy(recv).to(fields[0].device).unbind(0)))
        return out[0], out[1]

    def below(self, *fields: Tensor) -> tuple[Tensor | None, ...]:
        return self.exchange(fields, ())[0]

    def above(self, *fields: Tensor) -> tuple[Tensor | None, ...]:
        return self.exchange((), fields)[1]

    def _gathered(self, tensor: Tensor) -> Tensor:
        """(size, ...) every rank's tensor, identical on every rank."""
        send = _host(tensor)
        recv = np.empty((self.size, *send.shape), dtype=send.dtype)
        self.comm.Allgather(send, recv)
        return torch.from_numpy(recv).to(tensor.device)

    def sum(self, tensor: Tensor) -> Tensor:
        # summed in rank order from an allgather: the same bits on every rank and in every
        # run, whatever reduction algorithm the MPI library picks
        parts = self._gathered(tensor)
        total = parts[0].clone()
        for part in parts[1:]:
            total.add_(part)
        return total

    def max(self, tensor: Tensor) -> Tensor:
        return self._gathered(tensor).amax(dim=0)

    def levels(self, field: Tensor, levels: Sequence[int], start: int) -> Tensor:
        # each level is filled by its owner and zero elsewhere, so the sum is exact
        stop = start + field.shape[-1]
        planes = torch.zeros((len(levels), *field.shape[:-1]), dtype=field.dtype)
        for i, k in enumerate(levels):
            if start <= k < stop:
                planes[i].copy_(field[..., k - start])
        return self.sum(planes).to(field.device)

    def mode_range(self, count: int) -> tuple[int, int]:
        return _even_ranges(count, self.size)[self.rank]

    def _alltoall(self, blocks: list[Tensor], recv_shapes: list[tuple[int, ...]]) -> list[Tensor]:
        """Send blocks[r] to rank r; receive a block of recv_shapes[r] from each rank r."""
        send = np.concatenate([_host(b).ravel() for b in blocks])
        send_counts = [math.prod(b.shape) for b in blocks]
        recv_counts = [math.prod(s) for s in recv_shapes]
        recv = np.empty(sum(recv_counts), dtype=send.dtype)
        self.comm.Alltoallv(
            [send, (send_counts, np.cumsum([0, *send_counts[:-1]]))],
            [recv, (recv_counts, np.cumsum([0, *recv_counts[:-1]]))],
        )
        device = blocks[0].device
        out, offset = [], 0
        for shape, count in zip(recv_shapes, recv_counts, strict=True):
            out.append(torch.from_numpy(recv[offset : offset + count]).view(shape).to(device))
            offset += count
        return out

    def to_modes(self, columns: Tensor, nz: int) -> Tensor:
        lead, modes = columns.shape[0], columns.shape[-1]
        slabs = split_cells(nz, self.size)
        mode_bounds = _even_ranges(modes, self.size)
        blocks = [columns[..., a:b] for a, b in mode_bounds]
        mine = mode_bounds[self.rank][1] - mode_bounds[self.rank][0]
        shapes = [(lead, b - a, mine) for a, b in slabs]
        return torch.cat(self._alltoall(blocks, shapes), dim=1)

    def from_modes(self, columns: Tensor, nz: int, modes: int) -> Tensor:
        lead = columns.shape[0]
        slabs = split_cells(nz, self.size)
        start, stop = slabs[self.rank]
        blocks = [columns[:, a:b] for a, b in slabs]
        shapes = [(lead, stop - start, b - a) for a, b in _even_ranges(modes, self.size)]
        return torch.cat(self._alltoall(blocks, shapes), dim=2)

    def gather_z(self, field: Tensor) -> Tensor | None:
        # z-outer memory: a slab is one contiguous block of the global field
        parts = self.comm.gather(_host(field.movedim(-1, 0)), root=0)
        if self.rank != 0:
            return None
        return torch.from_numpy(np.concatenate(parts, axis=0)).movedim(0, -1)

    def bcast(self, value: Any) -> Any:
        return self.comm.bcast(value, root=0)

    def barrier(self) -> None:
        self.comm.Barrier()


Communicator = SerialCommunicator | MPICommunicator

SERIAL = SerialCommunicator()


def as_communicator(comm: Any) -> Communicator:
    """The `Communicator` of `comm`: None or a one-rank MPI communicator run serially."""
    if comm is None:
        return SERIAL
    if isinstance(comm, SerialCommunicator | MPICommunicator):
        return comm if comm.size > 1 else SERIAL
    if comm.Get_size() == 1:
        return SERIAL
    return MPICommunicator(comm)
