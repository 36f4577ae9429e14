"""Every example case in les_solver/examples/ is a valid case (unknown keys are refused)."""

from __future__ import annotations

from pathlib import Path

import pytest

from les_solver.config import CaseConfig

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "les_solver" / "examples").glob("*.yaml"))


@pytest.mark.unit
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_case_is_valid(path):
    config = CaseConfig.from_yaml(path)
    assert config.grid.nx % 2 == 0 and config.grid.ny % 2 == 0
    if config.inflow.kind == "precursor":  # the ABL cases hold at least two turbines
        assert len(config.turbines) >= 2


@pytest.mark.unit
def test_there_are_examples():
    assert len(EXAMPLES) >= 7
