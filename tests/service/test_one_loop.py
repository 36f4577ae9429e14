"""The scheduler and ``run_local`` are one loop: the same proposals, bit for bit.

On a 9-dimensional study (the case where two loops with their own summing and state
handling drifted apart by up to 16.8 deg), driven in-process on both backends.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from service import evaluations as ev
from service import scheduler
from service.api.views import export_json
from service.db import get_sessionmaker, upgrade_database
from service.evaluators import Runs, get_evaluator, register_evaluator
from service.models import Evaluation, Study, SurrogateSnapshot
from service.runner import run_local
from service.scheduler.planning import load_records
from service.schemas.transfer import StudyDocument
from service.spec import load_spec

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


def evaluate_queued(sessions, spec, study_id: int) -> None:
    """Act as the workers once: evaluate everything queued, fidelity by fidelity, with the
    fidelity's evaluator, and record the results."""
    for fidelity in spec.fidelities:
        with sessions.begin() as session:
            rows, _ = ev.claim_batch(session, study_id, fidelity.name, "w")
            ids, yaws = [r.id for r in rows], np.array([r.yaw for r in rows])
        if ids:
            results = get_evaluator(fidelity.evaluator).evaluate(spec, fidelity, yaws)
            with sessions.begin() as session:
                for eid, result in zip(ids, results, strict=True):
                    ev.record_evaluator_result(session, eid, "w", result)


def drive(sessions, spec, study_id: int, steps: int | None = None) -> None:
    """Act as the workers: evaluate everything queued, fidelity by fidelity, with the
    fidelity's evaluator, then take a step; until the study takes no more, or for ``steps``
    steps (each of which must propose something)."""
    taken = 0
    while steps is None or taken < steps:
        evaluate_queued(sessions, spec, study_id)
        with sessions.begin() as session:
            proposed = scheduler.advance(session, study_id)
        taken += 1
        if not proposed:
            assert steps is None, f"step {taken} of {steps} proposed nothing"
            return


def through_the_service(sessions, spec) -> tuple[int, list[tuple], float]:
    """Run ``spec`` through the scheduler: the study's id, its evaluations as ``(x, source,
    farm power)`` in id order, and its best efficiency."""
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        scheduler.start_study(session, study)
        study_id = study.id
    drive(sessions, spec, study_id)
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id).all()
        got = [(list(r.x), str(r.source), r.farm_power) for r in rows]
        return study_id, got, session.get(Study, study_id).best_efficiency


@pytest.mark.parametrize("strategy", ["gp", "wake_sweep"])
def test_service_and_run_local_make_the_same_proposals(sessions, strategy):
    """The GP strategy, and the wake sweep (which reads every turbine's power from the
    stored rows)."""
    spec = nine_dimensional_spec(strategy)
    local = run_local(spec)
    _, got, best = through_the_service(sessions, spec)
    assert best == local["best_efficiency"]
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
    _, got, best = through_the_service(sessions, spec)
    assert best == local["best_efficiency"]
    assert len(got) == FARM_BUDGET and len(got[0][0]) == 80
    assert got == [(h["x"], h["source"], h["y"]) for h in local["history"]]
    assert local["gain_percent"] > 10  # the sweep is well under way: a real trajectory


@register_evaluator("test_paired_se", runs=Runs.BATCH, queue="floris")
class FlorisWithPairedSE:
    """FLORIS, reporting a standard error per yaw set in ``extra`` as the LES does: a paired
    ``gain_se`` that grows with the yaw (0 at zero yaw, the reference), and an unpaired
    ``farm_power_se`` that the loop must not use while ``gain_se`` is there."""

    name = "test_paired_se"

    def evaluate(self, spec, fidelity, yaw_sets):
        results = get_evaluator("floris").evaluate(spec, fidelity, yaw_sets)
        return [
            replace(
                r,
                extra={
                    **r.extra,
                    "gain_se": 3e4 * math.sin(math.radians(float(np.abs(yaw).max()))) / 3,
                    "farm_power_se": 1e5,
                },
            )
            for r, yaw in zip(results, np.atleast_2d(yaw_sets), strict=True)
        ]

    def check_fidelity(self, spec, fidelity):
        return get_evaluator("floris").check_fidelity(spec, fidelity)


def test_known_noise_takes_the_same_steps(sessions):
    """Gauss -> a GCH that reports a paired standard error: the scheduler reads each one back
    from its row's ``extra`` and proposes run-local's points, bit for bit; and the noise
    reached the engine on both paths (without it the study goes elsewhere)."""
    data = load_spec(Path(__file__).resolve().parents[2] / "cases" / "two_turbines_mf.yaml")
    data = data.model_dump()
    data["fidelities"][1]["evaluator"] = "test_paired_se"
    data["optimizer"]["max_evaluations"] = {"gauss": 10, "gch": 7}
    spec = load_spec(data)
    local = run_local(spec)
    study_id, got, _ = through_the_service(sessions, spec)
    with sessions.begin() as session:
        records = load_records(session, study_id)
    want = [(h["x"], h["source"], h["y"]) for h in local["history"]]
    assert got == want  # exact: the same floats, not approximately
    assert [r.noise for r in records] == [h["noise"] for h in local["history"]]
    les = [h for h in local["history"] if h["level"] == 1]
    assert all(h["noise"] is not None for h in les) and any(h["noise"] > 0 for h in les)
    data["fidelities"][1]["evaluator"] = "floris"
    plain = run_local(load_spec(data))
    assert [h["x"] for h in plain["history"]] != [h["x"] for h in local["history"]]


def test_an_exported_study_goes_on_where_it_is_imported(sessions, tmp_path):
    """A study exported half-way (the step just written, its proposals still queued) and
    imported into another database (a SQLite file; from PostgreSQL too, in that run) goes on
    as the original does: the same points and powers after the import, bit for bit, and the
    same known noise. Gauss -> a GCH that reports a paired SE, as the LES does."""
    data = load_spec(Path(__file__).resolve().parents[2] / "cases" / "two_turbines_mf.yaml")
    data = data.model_dump()
    data["fidelities"][1]["evaluator"] = "test_paired_se"
    data["optimizer"]["max_evaluations"] = {"gauss": 10, "gch": 7}
    spec = load_spec(data)
    original_id, whole, best = through_the_service(sessions, spec)

    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        scheduler.start_study(session, study)
        study_id = study.id
    drive(sessions, spec, study_id, steps=3)  # its third step's proposals stay queued
    with sessions.begin() as session:
        study = session.get(Study, study_id)
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id)
        last = (
            session.query(SurrogateSnapshot)
            .filter_by(study_id=study_id)
            .order_by(SurrogateSnapshot.iteration.desc())
            .first()
        )
        text = export_json(study, rows.all(), last)
    document = StudyDocument.model_validate(json.loads(text))
    assert {e.status for e in document.evaluations} == {"succeeded", "queued"}
    assert document.engine is not None and document.engine.iteration == 3

    elsewhere = f"sqlite:///{tmp_path / 'elsewhere.sqlite3'}"
    upgrade_database(elsewhere)
    other = get_sessionmaker(elsewhere)
    with other.begin() as session:
        imported = scheduler.import_study(session, document, owner="alice")
        assert imported.status == "paused" and imported.owner == "alice"
        assert scheduler.advance(session, imported.id) == []  # paused: nothing proposed
        scheduler.resume_study(session, imported.id)
        imported_id = imported.id
    drive(other, spec, imported_id)
    with other.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=imported_id).order_by(Evaluation.id)
        got = [(list(r.x), str(r.source), r.farm_power) for r in rows.all()]
        assert session.get(Study, imported_id).best_efficiency == best
        noise = [r.noise for r in load_records(session, imported_id)]
    assert len(got) == len(whole) == 17
    assert got == whole  # exact: the same floats, not approximately
    with sessions.begin() as session:
        assert noise == [r.noise for r in load_records(session, original_id)]
