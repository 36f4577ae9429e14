"""The LES evaluator's launcher path (command template, detached run, harvest), in-process."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from service.evaluators import get_evaluator, les
from service.settings import get_settings

pytestmark = pytest.mark.integration

HERE = Path(__file__).resolve().parent
STAND_IN = HERE / "stand_in_les.py"


@pytest.fixture
def les_env(monkeypatch, tmp_path):
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("MFBO_LES_CASE_DIR", str(HERE))  # the stand-in's cases are the registry
    monkeypatch.setenv(
        "MFBO_LES_COMMAND", f"{{python}} {STAND_IN} run {{case}} --yaw={{yaw}} --out {{out}}"
    )
    get_settings.cache_clear()
    yield tmp_path
    get_settings.cache_clear()


def spec_with_case(kit, case: str, **options):
    data = kit.tiny_spec().model_dump()
    data["fidelities"][1] = {
        "name": "les",
        "evaluator": "les",
        "case": Path(case).stem,
        "initial_points": 3,
        "options": options,
    }
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
    spec = type(kit.tiny_spec()).model_validate(data)
    return spec, spec.fidelity("les")


def wait_for(run_dir: str, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = les.harvest(run_dir)
        if result is not None:
            return result
        time.sleep(0.05)
    raise AssertionError(f"no result in {run_dir} after {timeout} s")


def test_registered_and_blocking_evaluate_matches_the_stand_in(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml")
    evaluator = get_evaluator("les")
    assert isinstance(evaluator, les.LESEvaluator)
    yaw_sets = np.array([[-25.0, 0.0], [10.0, 0.0]])  # a negative first angle on purpose
    results = evaluator.evaluate(spec, fidelity, yaw_sets)
    import importlib.util

    module_spec = importlib.util.spec_from_file_location("stand_in_les", STAND_IN)
    stand_in = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(stand_in)
    for result, yaw in zip(results, yaw_sets, strict=True):
        assert result.turbine_powers == pytest.approx(stand_in.powers(list(yaw)), rel=1e-12)
        assert result.farm_power == pytest.approx(sum(result.turbine_powers))
        assert Path(result.extra["run_dir"], "case.yaml").is_file()


def test_launch_returns_at_once_and_harvest_waits(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml")  # sleeps 0.2 s
    handle = les.launch(spec, fidelity, [20.0, 0.0], les_env / "runs" / "one")
    # a launch that waited for its run would find the result here (no clock involved)
    assert les.harvest(handle["run_dir"]) is None and les.is_alive(handle) is True
    assert wait_for(handle["run_dir"]).farm_power > 0
    assert "--yaw=20.0,0.0" in handle["command"]
    with pytest.raises(les.LESRunFailed, match="already exists"):
        les.launch(spec, fidelity, [20.0, 0.0], handle["run_dir"])


def test_a_failed_run_reports_its_exit_code_and_stderr(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_failing_case.yaml")
    handle = les.launch(spec, fidelity, [5.0, 0.0], les_env / "runs" / "bad")
    deadline = time.monotonic() + 30
    while les.is_alive(handle) and time.monotonic() < deadline:
        time.sleep(0.05)
    with pytest.raises(les.LESRunFailed, match=r"exited with code 3(.|\n)*CFL exceeded"):
        les.harvest(handle["run_dir"])


def test_a_killed_run_is_seen_dead(kit, les_env, monkeypatch):
    monkeypatch.setenv("MFBO_LES_COMMAND", "sleep 30 # {python} {case} {yaw} {out}")
    get_settings.cache_clear()
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml")
    handle = les.launch(spec, fidelity, [5.0, 0.0], les_env / "runs" / "killed")
    assert les.is_alive(handle) is True
    os.killpg(handle["pid"], signal.SIGKILL)  # the run's whole session, shell included
    deadline = time.monotonic() + 10
    while les.is_alive(handle) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert les.is_alive(handle) is False
    assert les.harvest(handle["run_dir"]) is None  # no result, no exit code: the task fails it
    assert les.is_alive({**handle, "host": "another-host"}) is None


def test_spec_problems_are_reported_per_field(kit, les_env):
    evaluator = get_evaluator("les")
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml", ranks=4)
    assert evaluator.check_fidelity(spec, fidelity) == []
    bad = fidelity.model_copy(update={"case": None, "options": {"ranks": 0, "nodes": 2}})
    problems = dict(evaluator.check_fidelity(spec, bad))
    assert set(problems) == {"case", "options.ranks", "options.nodes"}
    assert "integer from 1 to 1024" in problems["options.ranks"]


def test_runs_of_a_case_share_one_precursor_cache(tmp_path, monkeypatch):
    """Each run works in its own folder: a relative precursor cache (the case files' default)
    is made absolute in the run's copy, so every run of the case reuses one precursor."""
    import yaml

    monkeypatch.setenv("MFBO_LES_PRECURSOR_DIR", str(tmp_path / "shared"))
    get_settings.cache_clear()
    try:
        root = Path(__file__).resolve().parents[2]
        case = root / "les_solver" / "examples" / "two_turbines_coarse.yaml"
        copies = [tmp_path / f"run{i}.yaml" for i in range(2)]
        for copy in copies:
            les._copy_case(case, copy)
        caches = [yaml.safe_load(c.read_text())["inflow"]["precursor"]["cache_dir"] for c in copies]
        assert caches == [str(tmp_path / "shared")] * 2
        original = yaml.safe_load(case.read_text())
        copied = yaml.safe_load(copies[0].read_text())
        copied["inflow"]["precursor"].pop("cache_dir")
        original["inflow"].setdefault("precursor", {}).pop("cache_dir", None)
        assert copied == original  # nothing else changed
        uniform = root / "les_solver" / "examples" / "disc_uniform.yaml"
        les._copy_case(uniform, tmp_path / "disc.yaml")  # no precursor: copied as it is
        assert (tmp_path / "disc.yaml").read_text() == uniform.read_text()
    finally:
        get_settings.cache_clear()
