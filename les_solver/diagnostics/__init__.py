"""Run-time diagnostics: turbine time series and time-averaged hub-height slices."""

from __future__ import annotations

from les_solver.diagnostics.averaging import HubSliceAverage, TurbineRecorder

__all__ = ["HubSliceAverage", "TurbineRecorder"]
