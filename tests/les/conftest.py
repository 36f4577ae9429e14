"""Helpers for the LES core tests: small cases built from plain dictionaries."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch

from les_solver.config import CaseConfig


def make_case(**sections: Any) -> CaseConfig:
    """A CaseConfig from per-section overrides of a tiny periodic slip-wall case."""
    data: dict[str, Any] = {
        "domain": {"lx": 2 * math.pi, "ly": 2 * math.pi, "lz": math.pi},
        "grid": {"nx": 16, "ny": 16, "nz": 16},
        "time": {"dt": 0.01},
        "physics": {"nu": 0.05, "sgs": "none", "bottom": "slip", "pressure_gradient": False},
        "inflow": {"kind": "periodic"},
    }
    for name, value in sections.items():
        data[name] = {**data.get(name, {}), **value} if isinstance(value, dict) else value
    return CaseConfig.from_dict(data)


def abl_case(**sections: Any) -> CaseConfig:
    """A coarse neutral ABL (periodic, Smagorinsky + Mason-Thomson, log-law wall)."""
    data: dict[str, Any] = {
        "domain": {"lx": 1000.0, "ly": 500.0, "lz": 504.0},
        "grid": {"nx": 16, "ny": 8, "nz": 12},
        "time": {"dt": 2.0},
        "inflow": {"kind": "periodic"},
    }
    for name, value in sections.items():
        data[name] = {**data.get(name, {}), **value} if isinstance(value, dict) else value
    return CaseConfig.from_dict(data)


@pytest.fixture(autouse=True)
def _one_thread():
    """Two shared cores: keep each test on one thread (and deterministic)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
