"""Output files and diagnostics accumulators."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from les_solver.diagnostics import HubSliceAverage, TurbineRecorder
from les_solver.grid import Grid
from les_solver.io import write_json_atomic

pytestmark = pytest.mark.unit


def test_json_is_written_atomically_and_refuses_nan(tmp_path):
    path = write_json_atomic(tmp_path / "result.json", {"turbines": [{"power": 1.5e6}]})
    assert json.loads(path.read_text()) == {"turbines": [{"power": 1.5e6}]}
    with pytest.raises(ValueError, match=r"result.turbines\[0\].power"):
        write_json_atomic(tmp_path / "result.json", {"turbines": [{"power": math.nan}]})
    assert json.loads(path.read_text())["turbines"][0]["power"] == 1.5e6  # old file intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_hub_slice_interpolates_linearly_and_averages():
    g = Grid(nx=8, ny=4, nz=10, lx=80.0, ly=40.0, lz=100.0)
    avg = HubSliceAverage(g, 42.0)
    z = g.zc.view(1, 1, 1, -1)
    zf = g.zf.view(1, 1, 1, -1)
    for scale in (1.0, 3.0):
        u = (scale * z).expand(2, 8, 4, 10)
        avg.add(u, 2 * u, (scale * zf).expand(2, 8, 4, 10))
    u, v, w = avg.mean()
    assert u.shape == (2, 8, 4)
    np.testing.assert_allclose(u, 2.0 * 42.0)
    np.testing.assert_allclose(v, 4.0 * 42.0)
    np.testing.assert_allclose(w, 2.0 * 42.0)
    np.testing.assert_allclose(avg.u_std(), 42.0)  # u = 42 and 126: std 42
    with pytest.raises(ValueError, match="outside"):
        HubSliceAverage(g, 150.0)


def test_recorder_averages_after_the_spinup():
    rec = TurbineRecorder(t_start=2.0)
    for t in range(1, 6):
        value = torch.full((1, 2), float(t))
        rec.record(float(t), value, 2 * value, 3 * value)
    means = rec.means()
    np.testing.assert_allclose(means["power"], [[4.0, 4.0]])
    np.testing.assert_allclose(means["u_d"], [[12.0, 12.0]])
    assert int(means["samples"]) == 3
    late = TurbineRecorder(t_start=10.0)
    late.record(1.0, value, value, value)
    with pytest.raises(ValueError, match="increase time.average"):
        late.means()
