"""Files a run writes: `result.json` (atomically, last), `progress.json`, `status.json`,
`hub_slice.npz`, `power_timeseries.csv`."""

from __future__ import annotations

from les_solver.io.results import (
    PROGRESS_FILE,
    RESULT_FILE,
    SLICE_FILE,
    STATUS_FILE,
    TIMESERIES_FILE,
    read_result,
    write_hub_slice,
    write_json_atomic,
    write_power_timeseries,
)

__all__ = [
    "PROGRESS_FILE",
    "RESULT_FILE",
    "SLICE_FILE",
    "STATUS_FILE",
    "TIMESERIES_FILE",
    "read_result",
    "write_hub_slice",
    "write_json_atomic",
    "write_power_timeseries",
]
