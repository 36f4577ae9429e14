"""The same code on a CUDA device (skipped without one)."""

from __future__ import annotations

import pytest
import torch

from les_solver.simulation import Simulation

from .conftest import abl_case


@pytest.mark.gpu
def test_cuda_run_matches_cpu_to_round_off():
    case = abl_case(inflow={"kind": "uniform", "speed": 8.0}, physics={"pressure_gradient": True})
    cpu = Simulation(case, batch=2)
    gpu = Simulation(case, batch=2, device="cuda")
    for _ in range(5):
        cpu.step()
        gpu.step()
    assert gpu.state.u.device.type == "cuda"
    assert torch.allclose(gpu.state.u.cpu(), cpu.state.u, rtol=0, atol=1e-10)
    assert float(gpu.divergence().abs().max()) < 1e-10
