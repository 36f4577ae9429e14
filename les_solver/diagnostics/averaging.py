"""Accumulators that a run's callback feeds after every step.

`TurbineRecorder` keeps the per-turbine power, thrust and u_d time series and averages them
over the averaging window; `HubSliceAverage` keeps the running mean of the velocity on the
horizontal plane at hub height (linear interpolation between the two nearest levels).

Both own storage that is allocated once and written in place. A run allocates and frees many
multi-megabyte temporaries per step; a small buffer that outlives the step, allocated anew
every step (a list entry per sample, a running sum rebuilt as `sum + plane`), lands among
them in glibc's heap, pins the freed space around it and makes the heap grow with the run's
length (tests/les_turbines/test_memory.py measures the peak RSS against the run's length).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from les_solver.grid import Grid

QUANTITIES = ("power", "thrust", "u_d")
"""The per-turbine quantities a `TurbineRecorder` keeps, in its storage order."""


class TurbineRecorder:
    """Per-turbine time series, (T, B, N) each, and their means after ``t_start``.

    Samples go into a preallocated float64 buffer (T_capacity, 3, B, N) on the values' device
    that doubles when full, so recording allocates nothing per step.

    Args:
        t_start: start of the averaging window [s] (the end of the spin-up).
        capacity: expected number of samples (a hint; the buffer grows past it).
    """

    def __init__(self, t_start: float, capacity: int = 1024) -> None:
        self.t_start = float(t_start)
        self._capacity = max(int(capacity), 16)
        self._times = np.empty(self._capacity, dtype=np.float64)
        self._values: Tensor | None = None
        self.count = 0

    def record(self, t: float, power: Tensor, thrust: Tensor, disc_velocity: Tensor) -> None:
        """Append one sample at time ``t`` [s]: power [W], thrust [N], u_d [m/s], each (B, N)."""
        if self._values is None:
            self._values = torch.empty(
                (self._capacity, len(QUANTITIES), *power.shape),
                dtype=torch.float64,
                device=power.device,
            )
        if self.count == self._values.shape[0]:
            self._grow()
        row = self._values[self.count]
        for i, value in enumerate((power, thrust, disc_velocity)):
            row[i].copy_(value.detach())
        self._times[self.count] = float(t)
        self.count += 1

    def _grow(self) -> None:
        assert self._values is not None
        capacity = 2 * self._values.shape[0]
        values = torch.empty(
            (capacity, *self._values.shape[1:]), dtype=torch.float64, device=self._values.device
        )
        values[: self.count].copy_(self._values[: self.count])
        times = np.empty(capacity, dtype=np.float64)
        times[: self.count] = self._times[: self.count]
        self._values, self._times = values, times

    def state_dict(self) -> dict[str, object]:
        """The samples so far (host tensors), for a resumable checkpoint of the run."""
        values = None if self._values is None else self._values[: self.count].cpu()
        return {
            "t_start": self.t_start,
            "times": torch.from_numpy(self._times[: self.count].copy()),
            "values": values,
        }

    def load_state_dict(self, state: dict[str, object], device: torch.device | str) -> None:
        """Continue from `state_dict()`: the same samples, on `device`, room for more."""
        times = state["times"]
        values = state["values"]
        assert isinstance(times, Tensor)
        self.t_start = float(state["t_start"])  # type: ignore[arg-type]
        self.count = int(times.numel())
        self._capacity = max(self._capacity, 2 * self.count, 16)
        self._times = np.empty(self._capacity, dtype=np.float64)
        self._times[: self.count] = times.numpy()
        self._values = None
        if isinstance(values, Tensor):
            self._values = torch.empty(
                (self._capacity, *values.shape[1:]), dtype=torch.float64, device=device
            )
            self._values[: self.count].copy_(values)

    @property
    def times(self) -> np.ndarray:
        """Sample times [s], (T,)."""
        return self._times[: self.count].copy()

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times (T,), power, thrust, disc_velocity (T, B, N))."""
        if self.count == 0 or self._values is None:
            raise ValueError("TurbineRecorder: no samples recorded")
        values = self._values[: self.count].cpu().numpy()
        return self.times, values[:, 0].copy(), values[:, 1].copy(), values[:, 2].copy()

    def averaging_window(self) -> tuple[np.ndarray, np.ndarray]:
        """(times (T_w,), power (T_w, B, N)) of the samples with ``t > t_start``."""
        times, power, _, _ = self.series()
        window = times > self.t_start
        return times[window], power[window]

    def means(self) -> dict[str, np.ndarray]:
        """Means over the samples with ``t > t_start``: keys power, thrust, u_d, each (B, N)."""
        times, power, thrust, u_d = self.series()
        window = times > self.t_start
        if not window.any():
            raise ValueError(
                f"no samples after the spin-up (t > {self.t_start} s); increase time.average"
            )
        return {
            "power": power[window].mean(axis=0),
            "thrust": thrust[window].mean(axis=0),
            "u_d": u_d[window].mean(axis=0),
            "samples": np.int64(window.sum()),
        }


class HubSliceAverage:
    """Running mean of u, v, w (and of u^2) on the plane z = ``height``.

    The sums are float64, allocated at the first sample and accumulated in place. On z-slabs
    (`les_solver.parallel`) the few levels the plane needs come from the ranks that hold
    them, and every rank keeps the same sums.

    Args:
        grid: the flow's grid (this rank's slab of it).
        height: height of the plane [m], between the first and the last cell centre.
    """

    def __init__(self, grid: Grid, height: float) -> None:
        zc = ((torch.arange(grid.nz, dtype=grid.dtype) + 0.5) * grid.dz).to(torch.float64)
        if not float(zc[0]) <= height <= float(zc[-1]):
            raise ValueError(
                f"hub-slice height {height} m is outside the cell centres "
                f"[{float(zc[0])}, {float(zc[-1])}] m"
            )
        self.grid = grid
        self.height = float(height)
        k = int(
            torch.searchsorted(zc, torch.tensor(height, dtype=torch.float64)).clamp(1, grid.nz - 1)
        )
        self._k0, self._k1 = k - 1, k
        self._weight = (height - float(zc[k - 1])) / grid.dz
        w0, w1 = 1.0 - self._weight, self._weight
        self._centre_levels = ((k - 1, w0), (k, w1))
        # w at z = k dz: the centre k is the mean of the faces k and k + 1
        self._face_levels: tuple[tuple[int, float], ...] = (
            (k - 1, 0.5 * w0),
            (k, 0.5 * (w0 + w1)),
        )
        if k + 1 < grid.nz:
            self._face_levels += ((k + 1, 0.5 * w1),)
        self.count = 0
        # rows: sum u, sum v, sum w, sum u^2; each (B, nx, ny)
        self._sums: Tensor | None = None

    def _plane(self, field: Tensor, at_faces: bool, out: Tensor) -> Tensor:
        """Accumulate the interpolated plane of ``field`` into ``out`` (float64); returns it."""
        levels = self._face_levels if at_faces else self._centre_levels
        planes = self.grid.comm.levels(field, [k for k, _ in levels], self.grid.k_start)
        for plane, (_, weight) in zip(planes, levels, strict=True):
            out.add_(plane, alpha=weight)
        return out

    def add(self, u: Tensor, v: Tensor, w: Tensor) -> None:
        """Add one sample of the fields (B, nx, ny, nz); w lives on the faces."""
        if self._sums is None:
            self._sums = torch.zeros((4, *u.shape[:-1]), dtype=torch.float64, device=u.device)
            self._plane_u = torch.empty(u.shape[:-1], dtype=torch.float64, device=u.device)
        sums, plane_u = self._sums, self._plane_u
        plane_u.zero_()
        self._plane(u, False, plane_u)
        sums[0].add_(plane_u)
        sums[3].addcmul_(plane_u, plane_u)
        self._plane(v, False, sums[1])
        self._plane(w, True, sums[2])
        self.count += 1

    def state_dict(self) -> dict[str, object]:
        """The sums so far (a host tensor; the same on every rank), for a run checkpoint."""
        return {"count": self.count, "sums": None if self._sums is None else self._sums.cpu()}

    def load_state_dict(self, state: dict[str, object], device: torch.device | str) -> None:
        """Continue from `state_dict()`, on `device`."""
        sums = state["sums"]
        self.count = int(state["count"])  # type: ignore[call-overload]
        self._sums = None
        if isinstance(sums, Tensor):
            self._sums = sums.to(device=device, dtype=torch.float64).clone()
            self._plane_u = torch.empty(sums.shape[1:], dtype=torch.float64, device=device)

    def mean(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean (u, v, w) [m/s] on the plane, each (B, nx, ny)."""
        if self._sums is None:
            raise ValueError("HubSliceAverage: no samples added")
        u, v, w = (s.cpu().numpy() / self.count for s in self._sums[:3])
        return u, v, w

    def u_std(self) -> np.ndarray:
        """Standard deviation in time of u [m/s] on the plane, (B, nx, ny) (hub TI = u_std / U)."""
        if self._sums is None:
            raise ValueError("HubSliceAverage: no samples added")
        mean = self._sums[0].cpu().numpy() / self.count
        square = self._sums[3].cpu().numpy() / self.count
        return np.sqrt(np.clip(square - mean * mean, 0.0, None))
