"""Accumulators that a run's callback feeds after every step.

`TurbineRecorder` keeps the per-turbine power, thrust and u_d time series and averages them
over the averaging window; `HubSliceAverage` keeps the running mean of the velocity on the
horizontal plane at hub height (linear interpolation between the two nearest levels).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from les_solver.grid import Grid


class TurbineRecorder:
    """Per-turbine time series, (T, B, N) each, and their means after ``t_start``.

    Args:
        t_start: start of the averaging window [s] (the end of the spin-up).
    """

    def __init__(self, t_start: float) -> None:
        self.t_start = float(t_start)
        self.times: list[float] = []
        self._power: list[np.ndarray] = []
        self._thrust: list[np.ndarray] = []
        self._disc_velocity: list[np.ndarray] = []

    def record(self, t: float, power: Tensor, thrust: Tensor, disc_velocity: Tensor) -> None:
        """Append one sample at time ``t`` [s]: power [W], thrust [N], u_d [m/s], each (B, N)."""
        self.times.append(float(t))
        for store, value in (
            (self._power, power),
            (self._thrust, thrust),
            (self._disc_velocity, disc_velocity),
        ):
            store.append(value.detach().to("cpu", torch.float64).numpy().copy())

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times (T,), power, thrust, disc_velocity (T, B, N))."""
        if not self.times:
            raise ValueError("TurbineRecorder: no samples recorded")
        return (
            np.asarray(self.times),
            np.stack(self._power),
            np.stack(self._thrust),
            np.stack(self._disc_velocity),
        )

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
    """Running mean of u, v, w on the plane z = ``height``.

    Args:
        grid: the flow's grid.
        height: height of the plane [m], inside (zc[0], zc[-1]).
    """

    def __init__(self, grid: Grid, height: float) -> None:
        zc = grid.zc.to("cpu", torch.float64)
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
        self.count = 0
        self._sums: list[Tensor] | None = None
        self._u_squares: Tensor | None = None

    def _plane(self, field: Tensor, at_faces: bool) -> Tensor:
        if at_faces:  # w at z = k dz: average the faces around each centre first
            top = torch.cat([field[..., 1:], torch.zeros_like(field[..., :1])], dim=-1)
            field = 0.5 * (field + top)
        return (1.0 - self._weight) * field[..., self._k0] + self._weight * field[..., self._k1]

    def add(self, u: Tensor, v: Tensor, w: Tensor) -> None:
        """Add one sample of the fields (B, nx, ny, nz); w lives on the faces."""
        planes = [self._plane(u, False), self._plane(v, False), self._plane(w, True)]
        planes = [p.detach().to(torch.float64) for p in planes]
        if self._sums is None:
            self._sums = planes
            self._u_squares = planes[0] * planes[0]
        else:
            self._sums = [s + p for s, p in zip(self._sums, planes, strict=True)]
            self._u_squares = self._u_squares + planes[0] * planes[0]
        self.count += 1

    def mean(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean (u, v, w) [m/s] on the plane, each (B, nx, ny)."""
        if self._sums is None:
            raise ValueError("HubSliceAverage: no samples added")
        u, v, w = (s.cpu().numpy() / self.count for s in self._sums)
        return u, v, w

    def u_std(self) -> np.ndarray:
        """Standard deviation in time of u [m/s] on the plane, (B, nx, ny) (hub TI = u_std / U)."""
        if self._sums is None or self._u_squares is None:
            raise ValueError("HubSliceAverage: no samples added")
        mean = self._sums[0].cpu().numpy() / self.count
        square = self._u_squares.cpu().numpy() / self.count
        return np.sqrt(np.clip(square - mean * mean, 0.0, None))
