"""``evaluate.launch`` starts a detached run and returns; ``evaluate.harvest`` collects them.

For evaluators whose runs take minutes to hours (``Runs.LAUNCH``, e.g. the LES): no task
holds a broker message while one runs. ``launch`` claims the evaluation, starts the run
through the evaluator (the LES: the settings' command template) and stores the run's handle;
the periodic ``harvest`` pass (Celery beat, one per launch queue) records results and
failures through the same idempotent path as everyone else, and renews the leases of runs
still alive.
"""

from __future__ import annotations

import logging
import uuid
from typing import Any

from sqlalchemy import func, select

from service import evaluations
from service.db import session_scope
from service.dispatch import Task, send_advance, send_evaluations
from service.evaluators import Runs, get_evaluator, routes
from service.models import Evaluation, EvaluationStatus
from service.settings import get_settings
from service.spec import parsed_spec
from workers.base import RETRY_POLICY, TRANSIENT_ERRORS, worker_name
from workers.celery_app import celery_app

log = logging.getLogger(__name__)


@celery_app.task(
    name=Task.EVALUATE_LAUNCH.value,
    **RETRY_POLICY,
)
def launch(evaluation_id: int) -> dict[str, Any] | None:
    """Claim an evaluation, and up to the evaluator's batch size of the study's other queued
    evaluations of its fidelity, and start one run of them all in a fresh folder; return at
    once.

    At most the fidelity's ``max_in_flight`` evaluations of a study run at once; a launch
    beyond that leaves its evaluation queued, and the harvest of a finished run sends it
    again. Each evaluation keeps the run's handle with its ``index`` in the batch.

    An evaluation whose run died comes back queued with that run's handle: its new run takes
    the dead run's other evaluations first and in their order, and starts from the dead run's
    last checkpoint (the evaluator's ``launch(..., previous=)``), so that what it had computed
    is not computed again.

    Returns:
        The run's handle (``run_dir``, ``pid``, ``host``, ``command``, ``evaluations``), or
        None when the evaluation was not claimable (already taken, finished, its study not
        running, or its fidelity at ``max_in_flight``).
    """
    settings = get_settings()
    worker = worker_name()
    with session_scope() as session:
        queued = session.get(Evaluation, evaluation_id)
        if queued is None:
            return None
        spec = parsed_spec(queued.study.spec)
        fidelity = spec.fidelity(queued.fidelity)
        evaluator = get_evaluator(queued.evaluator)
        # the handle of its attempt before (a failure keeps it; a claim clears it): the run
        # that died, whose checkpoint and batch the new run takes over where it can
        before = dict(queued.handle or {}) if queued.status == EvaluationStatus.QUEUED else {}
        row = evaluations.claim(
            session,
            evaluation_id,
            worker,
            lease_s=settings.les_lease_s,
            max_running=fidelity.max_in_flight,  # the rest waits; harvest sends it later
        )
        if row is None:
            return None
        study_id = row.study_id
        claimed = [(evaluation_id, list(row.yaw))]
        room = min(
            evaluator.batch_size(fidelity) - 1,
            fidelity.max_in_flight - _running(session, study_id, fidelity.name),
        )
        # the dead run's other evaluations first, so that the batch can be the same again
        for companion in (int(i) for i in before.get("evaluations", [])):
            if room <= 0:
                break
            if companion == evaluation_id:
                continue
            again = evaluations.claim(session, companion, worker, lease_s=settings.les_lease_s)
            if again is not None:
                claimed.append((again.id, list(again.yaw)))
                room -= 1
        if room > 0:  # the study's other queued evaluations of this fidelity join the run
            more, _ = evaluations.claim_batch(
                session, study_id, fidelity.name, worker, limit=room, lease_s=settings.les_lease_s
            )
            claimed += [(r.id, list(r.yaw)) for r in more]
        order = {int(i): k for k, i in enumerate(before.get("evaluations", []))}
        claimed.sort(key=lambda item: order.get(item[0], len(order)))  # the dead run's order
        run_dir = (
            settings.les_run_dir
            / f"study-{study_id}"
            / f"evaluation-{evaluation_id}-attempt-{row.attempts}-{uuid.uuid4().hex[:8]}"
        )
    ids = [i for i, _ in claimed]
    previous = before.get("run_dir")
    try:
        handle = evaluator.launch(
            spec, fidelity, [yaw for _, yaw in claimed], run_dir, previous=previous
        )
    except Exception as exc:
        # A missing case file stays missing; an OS error starting the process may pass.
        retry = not isinstance(exc, evaluator.permanent_errors)
        for claimed_id in ids:
            _fail(claimed_id, study_id, worker, f"launch failed: {exc}", retry=retry)
        return None
    handle = {**handle, "evaluations": ids}
    with session_scope() as session:
        for index, claimed_id in enumerate(ids):
            evaluations.heartbeat(
                session,
                claimed_id,
                worker,
                lease_s=settings.les_lease_s,
                handle={**handle, "index": index},
            )
    log.info("evaluations %s launched as one run: %s", ids, handle.get("command"))
    return handle


def _running(session: Any, study_id: int, fidelity: str) -> int:
    return session.scalar(
        select(func.count())
        .select_from(Evaluation)
        .where(
            Evaluation.study_id == study_id,
            Evaluation.fidelity == fidelity,
            Evaluation.status == EvaluationStatus.RUNNING,
        )
    )


def _fail(evaluation_id: int, study_id: int, worker: str, error: str, retry: bool = True) -> None:
    with session_scope() as session:
        row = evaluations.record_failure(session, evaluation_id, worker, error, retry=retry)
        requeued = row.status == EvaluationStatus.QUEUED
    log.warning("evaluation %s failed (%s): %s", evaluation_id, row.status, error)
    if requeued:
        send_evaluations([evaluation_id])
    else:
        send_advance(study_id)


def _harvest_one(
    evaluator: Any, evaluation_id: int, study_id: int, worker: str, handle: dict[str, Any]
) -> str:
    run_dir, index = handle["run_dir"], int(handle.get("index", 0))
    try:
        result = evaluator.harvest(run_dir, index)
        if result is None and evaluator.stop_if_overdue(handle):
            result = evaluator.harvest(run_dir, index)  # raises: stopped for its time limit
        if result is None and evaluator.is_alive(handle) is False:
            result = evaluator.harvest(run_dir, index)  # it may have finished since the first look
            if result is None:
                raise evaluator.run_failed(
                    f"process {handle.get('pid')} in {run_dir} is gone without a result"
                )
    except evaluator.run_failed as exc:
        _fail(evaluation_id, study_id, worker, str(exc))
        return "failed"
    if result is None:
        if evaluator.is_alive(handle):
            report = getattr(evaluator, "progress", None)
            with session_scope() as session:
                evaluations.heartbeat(
                    session,
                    evaluation_id,
                    worker,
                    lease_s=get_settings().les_lease_s,
                    progress=report(handle) if report else None,
                )
            return "running"
        return "elsewhere"  # launched on another host: that host's harvest looks after it
    with session_scope() as session:
        evaluations.record_evaluator_result(session, evaluation_id, worker, result)
    send_advance(study_id)
    return "succeeded"


@celery_app.task(name=Task.EVALUATE_HARVEST.value, autoretry_for=TRANSIENT_ERRORS, max_retries=3)
def harvest() -> dict[str, str]:
    """Look at every running launched evaluation's run once.

    Returns:
        ``{evaluation id: "succeeded" | "failed" | "running" | "elsewhere"}``.
    """
    launched = [r.name for r in routes() if r.runs == Runs.LAUNCH]
    with session_scope() as session:
        rows = session.execute(
            select(
                Evaluation.id,
                Evaluation.study_id,
                Evaluation.worker,
                Evaluation.handle,
                Evaluation.evaluator,
            )
            .where(
                Evaluation.evaluator.in_(launched),
                Evaluation.status == EvaluationStatus.RUNNING,
            )
            .order_by(Evaluation.id)
        ).all()
    outcome: dict[str, str] = {}
    for row in rows:
        if not row.handle or not row.worker:  # claimed, not yet launched
            continue
        try:
            outcome[str(row.id)] = _harvest_one(
                get_evaluator(row.evaluator), row.id, row.study_id, row.worker, row.handle
            )
        except evaluations.EvaluationError as exc:  # finished or taken over meanwhile
            log.info("harvest: %s", exc)
    finished = {  # a run that ended, well or not, frees its slot for the queued ones
        (row.study_id, row.evaluator)
        for row in rows
        if outcome.get(str(row.id)) in ("succeeded", "failed")
    }
    for study_id, evaluator in sorted(finished):
        _send_waiting(study_id, evaluator)
    return outcome


def _send_waiting(study_id: int, evaluator: str) -> None:
    """A run slot came free: send the study's evaluations that wait for one."""
    with session_scope(read_only=True) as session:
        waiting = session.scalars(
            select(Evaluation.id).where(
                Evaluation.study_id == study_id,
                Evaluation.evaluator == evaluator,
                Evaluation.status == EvaluationStatus.QUEUED,
            )
        ).all()
    send_evaluations(list(waiting))
