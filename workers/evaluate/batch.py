"""``evaluate.batch``: every queued evaluation of a study and fidelity, in one evaluator call.

For evaluators that run in a worker process (``Runs.BATCH``, e.g. FLORIS, where one call
evaluates hundreds of yaw sets in the time of one).
"""

from __future__ import annotations

import logging

import numpy as np

from service import evaluations
from service.db import session_scope
from service.dispatch import Task, send_advance, send_evaluations
from service.evaluators import EvaluatorUnavailable, get_evaluator
from service.models import EvaluationStatus
from service.spec import parsed_spec
from workers.base import RETRY_POLICY, worker_name
from workers.celery_app import celery_app

log = logging.getLogger(__name__)


@celery_app.task(
    name=Task.EVALUATE_BATCH.value,
    **RETRY_POLICY,
)
def evaluate(study_id: int, fidelity: str) -> int:
    """Claim every claimable evaluation of ``study_id`` at ``fidelity``, run them in one
    evaluator call, record the results, then ask for the study's next step.

    The claims are committed before the evaluator runs (others see them running), and the results
    after it; a message for a batch that another worker took finds nothing. Both are
    single conditional statements, so they run in ``autocommit`` sessions (on PostgreSQL no
    ``BEGIN``/``COMMIT`` round trips; ``service.db.get_sessionmaker``).

    Returns:
        How many evaluations succeeded.
    """
    worker = worker_name()
    with session_scope(autocommit=True) as session:
        rows, spec_json = evaluations.claim_batch(session, study_id, fidelity, worker)
        if not rows:
            return 0
        spec = parsed_spec(spec_json)
        ids = [row.id for row in rows]
        yaw_sets = np.array([row.yaw for row in rows], dtype=float)
    n_turbines = yaw_sets.shape[1]
    fid = spec.fidelity(fidelity)
    try:
        results = get_evaluator(fid.evaluator).evaluate(spec, fid, yaw_sets)
        if len(results) != len(ids):
            raise RuntimeError(f"{len(results)} results for {len(ids)} yaw sets")
    except Exception as exc:
        # A missing evaluator will be missing next time too; anything else may pass.
        retry = not isinstance(exc, EvaluatorUnavailable)
        _fail(study_id, ids, worker, f"{type(exc).__name__}: {exc}", retry=retry)
        return 0
    succeeded = 0
    with session_scope(autocommit=True) as session:  # each result is one UPDATE
        for evaluation_id, result in zip(ids, results, strict=True):
            try:
                evaluations.record_evaluator_result(
                    session, evaluation_id, worker, result, n_turbines=n_turbines, load=False
                )
                succeeded += 1
            except evaluations.InvalidResult as exc:
                evaluations.record_failure(session, evaluation_id, worker, str(exc), retry=False)
            except evaluations.EvaluationError as exc:  # lease lost: its new holder reports
                log.warning("%s", exc)
    send_advance(study_id)
    return succeeded


def _fail(study_id: int, ids: list[int], worker: str, error: str, retry: bool) -> None:
    """Record a failed batch: re-send what is re-queued; a final failure fails the study."""
    requeued = []
    with session_scope() as session:
        for evaluation_id in ids:
            try:
                row = evaluations.record_failure(session, evaluation_id, worker, error, retry=retry)
            except evaluations.EvaluationError as exc:
                log.warning("%s", exc)
                continue
            if row.status == EvaluationStatus.QUEUED:
                requeued.append(evaluation_id)
    log.error("batch %s of study %s failed: %s", ids, study_id, error)
    send_evaluations(requeued)
    if len(requeued) < len(ids):
        send_advance(study_id)
