"""The scheduler and ``run_local`` are one loop: the same proposals, bit for bit.

On a 9-dimensional study (the case where two loops with their own summing and state
handling drifted apart by up to 16.8 deg), driven in-process on both backends.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service import evaluations as ev
from service import scheduler
from service.evaluators import get_evaluator
from service.models import Evaluation, Study
from service.runner import run_local
from service.spec import load_spec, parsed_spec

pytestmark = pytest.mark.integration

ROW = Path(__file__).resolve().parents[2] / "cases" / "horns_rev_row.yaml"
ITERATIONS = 4


def nine_dimensional_spec(strategy: str = "gp"):
    data = load_spec(ROW).model_dump()
    data["controls"]["turbines"] = list(range(9))
    data["fidelities"][0]["initial_points"] = 12
    data["optimizer"]["max_evaluations"] = {"gch": 13 + ITERATIONS}
    data["optimizer"]["strategy"] = strategy
    return load_spec(data)


def drive(sessions, study_id: int) -> None:
    """Act as the workers: evaluate everything queued with FLORIS, then take a step."""
    while True:
        with sessions.begin() as session:
            spec = parsed_spec(session.get(Study, study_id).spec)
            rows, _ = ev.claim_batch(session, study_id, "gch", "w")
            ids, yaws = [r.id for r in rows], np.array([r.yaw for r in rows])
        if ids:
            results = get_evaluator("floris").evaluate(spec, spec.fidelities[0], yaws)
            with sessions.begin() as session:
                for eid, result in zip(ids, results, strict=True):
                    ev.record_result(session, eid, "w", result.turbine_powers)
        with sessions.begin() as session:
            if not scheduler.advance(session, study_id):
                return


@pytest.mark.parametrize("strategy", ["gp", "wake_sweep"])
def test_service_and_run_local_make_the_same_proposals(sessions, strategy):
    """The GP strategy, and the wake sweep (which reads every turbine's power from the
    stored rows)."""
    spec = nine_dimensional_spec(strategy)
    local = run_local(spec)
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        scheduler.start_study(session, study)
        study_id = study.id
    drive(sessions, study_id)
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id).all()
        got = [(list(r.x), str(r.source), r.farm_power) for r in rows]
        study = session.get(Study, study_id)
        assert study.best_efficiency == local["best_efficiency"]
    want = [(h["x"], h["source"], h["y"]) for h in local["history"]]
    assert len(got) == len(want) == 13 + ITERATIONS
    assert got == want  # exact: the same floats, not approximately


FARM = Path(__file__).resolve().parents[2] / "cases" / "horns_rev.yaml"
FARM_BUDGET = 80


def test_the_80_turbine_farm_takes_the_same_steps(sessions):
    """The whole Horns Rev farm (80 yaws, the wake sweep that ``auto`` picks), its first
    80 evaluations: the same points and powers, bit for bit, through the scheduler."""
    data = load_spec(FARM).model_dump()
    data["fidelities"][0]["initial_points"] = 0
    data["optimizer"]["max_evaluations"] = {"gch": FARM_BUDGET}
    spec = load_spec(data)
    local = run_local(spec)
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        scheduler.start_study(session, study)
        study_id = study.id
    drive(sessions, study_id)
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id).all()
        got = [(list(r.x), str(r.source), r.farm_power) for r in rows]
        assert session.get(Study, study_id).best_efficiency == local["best_efficiency"]
    assert len(got) == FARM_BUDGET and len(rows[0].x) == 80
    assert got == [(h["x"], h["source"], h["y"]) for h in local["history"]]
    assert local["gain_percent"] > 10  # the sweep is well under way: a real trajectory
