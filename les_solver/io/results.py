"""Writing and reading a run's output files.

The service's LES worker harvests `result.json` (docs/architecture.md section 6). It is
written last and atomically (a temporary file in the same directory, then `os.replace`), so a
watcher that sees the file sees all of it, and sees the other files complete beside it.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

RESULT_FILE = "result.json"
PROGRESS_FILE = "progress.json"
"""result.json's content so far, rewritten after every averaging block (not for harvesting)."""
STATUS_FILE = "status.json"
"""The run's phase and time left, rewritten with every progress line (what the service shows
of a running evaluation)."""
SLICE_FILE = "hub_slice.npz"
TIMESERIES_FILE = "power_timeseries.csv"


def _finite(value: Any, where: str) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"result field {where} is {value}; refusing to write a non-finite result")
    if isinstance(value, Mapping):
        return {k: _finite(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def write_json_atomic(path: str | Path, data: Mapping[str, Any]) -> Path:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename.

    Args:
        path: destination file; its directory must exist.
        data: JSON-serialisable mapping; non-finite floats are refused (JSON has none).

    Returns:
        The path written.
    """
    path = Path(path)
    text = json.dumps(_finite(dict(data), "result"), indent=2, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_result(directory: str | Path) -> dict[str, Any]:
    """Read ``DIR/result.json`` (raises FileNotFoundError while the run is not finished)."""
    return json.loads((Path(directory) / RESULT_FILE).read_text())


def write_hub_slice(
    path: str | Path,
    *,
    x: np.ndarray,
    y: np.ndarray,
    z: float,
    u: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    yaw_deg: np.ndarray,
    u_std: np.ndarray | None = None,
) -> Path:
    """Save the time-averaged hub-height velocity slice.

    Args:
        path: the ``.npz`` file to write.
        x: streamwise coordinates [m], (nx,).
        y: spanwise coordinates [m], (ny,).
        z: height of the slice [m] (the mean hub height).
        u, v, w: mean velocities [m/s] on the slice, (B, nx, ny).
        yaw_deg: yaw angles [deg] of each yaw set, (B, N).
        u_std: standard deviation in time of u [m/s] on the slice, (B, nx, ny), if known.
    """
    path = Path(path)
    extra = {} if u_std is None else {"u_std": u_std}
    with open(path, "wb") as handle:
        np.savez(handle, x=x, y=y, z=np.float64(z), u=u, v=v, w=w, yaw_deg=yaw_deg, **extra)
    return path


def write_power_timeseries(
    path: str | Path,
    times: Sequence[float],
    power: np.ndarray,
    thrust: np.ndarray,
    disc_velocity: np.ndarray,
    *,
    members: int = 1,
) -> Path:
    """Write one row per sample: time, then power [W], thrust [N] and u_d [m/s] per turbine.

    Args:
        path: the ``.csv`` file to write.
        times: sample times [s], (T,).
        power, thrust, disc_velocity: (T, B, N) samples, B = K yaw sets x M inflow members
            (batch index k M + m). Columns are named ``power_{i}`` for turbine i when B = 1,
            ``set{k}_power_{i}`` with one member and ``set{k}_member{m}_power_{i}`` with more.
        members: M.
    """
    path = Path(path)
    power = np.asarray(power)
    n_batch, n_turbines = power.shape[1], power.shape[2]

    def name(quantity: str, b: int, i: int) -> str:
        if n_batch == 1:
            return f"{quantity}_{i}"
        k, m = divmod(b, members)
        return f"set{k}_{quantity}_{i}" if members == 1 else f"set{k}_member{m}_{quantity}_{i}"

    columns = [
        (name(q, b, i), arr[:, b, i])
        for q, arr in (("power", power), ("thrust", thrust), ("u_d", disc_velocity))
        for b in range(n_batch)
        for i in range(n_turbines)
    ]
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t", *[c for c, _ in columns]])
        for k, t in enumerate(times):
            writer.writerow([f"{t:.6g}", *[f"{float(values[k]):.9g}" for _, values in columns]])
    return path
