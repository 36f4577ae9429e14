"""Workers killed mid-study, on PostgreSQL + Redis: the study ends as if nothing happened.

The scheduler worker (with beat) and the FLORIS worker are started as a deployment starts
them (``python -m workers --queue Q``, what ``mfbo worker`` becomes), from a working
directory that has no ``var/`` folder, and killed with SIGKILL in the middle of the study.
Their replacements, and the reconcile pass, take over: expired leases go back to the queue,
lost messages are sent again, a study left with nothing in flight is advanced.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
import redis
from sqlalchemy import func, select

from service import scheduler
from service.dispatch import send_evaluations
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


class Process:
    """``python -m workers --queue Q`` in its own process group, from ``cwd``."""

    def __init__(self, queue: str, env: dict[str, str], cwd: Path, log: Path, beat: bool) -> None:
        argv = [sys.executable, "-m", "workers", "--queue", queue, *(["--beat"] if beat else [])]
        self.log = log
        self._out = log.open("w")
        self.process = subprocess.Popen(
            argv, cwd=cwd, env=env, stdout=self._out, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip

    def kill(self) -> None:
        """SIGKILL the worker and everything it started (beat's child): a machine lost."""
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait(timeout=30)
        self._out.close()

    def tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


def _succeeded(sessions, study_id: int) -> int:
    with sessions() as session:
        return session.scalar(
            select(func.count())
            .select_from(Evaluation)
            .where(Evaluation.study_id == study_id, Evaluation.status == EvaluationStatus.SUCCEEDED)
        )


def _wait(condition, timeout: float, what: str, processes) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(
                f"{what} within {timeout} s; logs:\n" + "\n".join(p.tail() for p in processes)
            )
        time.sleep(0.2)


def test_scheduler_and_floris_workers_killed_mid_study(
    request, kit, pg_schema_url, redis_url, local_run, tmp_path
):
    prefix = f"fault-{uuid.uuid4().hex[:8]}:"

    def forget_queues() -> None:
        client = redis.Redis.from_url(redis_url)
        for key in client.scan_iter(f"{prefix}*"):
            client.delete(key)
        client.close()

    request.addfinalizer(forget_queues)
    cwd = tmp_path / "elsewhere"  # no var/ here: beat must make its own folder
    cwd.mkdir()
    env = {
        **os.environ,
        "MFBO_DATABASE_URL": pg_schema_url,
        "MFBO_BROKER_URL": redis_url,
        "MFBO_BROKER_KEY_PREFIX": prefix,
        "MFBO_LEASE_S": "4",
        "MFBO_HEARTBEAT_S": "1",
        "MFBO_REQUEUE_AFTER_S": "3",
        "MFBO_RECONCILE_INTERVAL_S": "1",
        "PYTHONPATH": str(ROOT),
        "OMP_NUM_THREADS": "1",
    }
    for name in ("DATABASE_URL", "BROKER_URL", "MFBO_BEAT_SCHEDULE_PATH"):
        env.pop(name, None)
    sessions = kit.migrated(pg_schema_url)
    logs = tmp_path / "logs"
    logs.mkdir()
    started: list[Process] = []

    def start(queue: str, beat: bool = False) -> Process:
        process = Process(queue, env, cwd, logs / f"{queue}-{len(started)}.log", beat)
        started.append(process)
        return process

    request.addfinalizer(lambda: [p.kill() for p in started if p.process.poll() is None])
    sched, floris = start("scheduler", beat=True), start("floris")
    with sessions.begin() as session:
        study = scheduler.create_study(session, kit.tiny_spec())
        ids = scheduler.start_study(session, study)
        study_id = study.id
    send_evaluations(ids, url=pg_schema_url, app=kit.app(redis_url, prefix))
    total = sum(local_run["evaluations"].values())
    assert total >= len(ids) + 3, "the study is too short to fault in its middle"

    # After the first BO step, kill the scheduler worker; its replacement takes over.
    _wait(lambda: _succeeded(sessions, study_id) >= len(ids) + 1, 240, "a BO step", started)
    sched.kill()
    assert (cwd / "var").is_dir()  # beat made the folder of its state file
    start("scheduler", beat=True)
    # A step later, kill the FLORIS worker (maybe holding a claim: its lease expires).
    _wait(lambda: _succeeded(sessions, study_id) >= len(ids) + 2, 120, "another step", started)
    floris.kill()
    assert _succeeded(sessions, study_id) < total, "the study ended before the faults"
    start("floris")

    (study,) = kit.wait(sessions, [study_id], started[2:], timeout=300).values()
    assert study.status == StudyStatus.COMPLETED, (study.error, started[2].tail())
    with sessions() as session:
        rows = session.scalars(
            select(Evaluation).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
        ).all()
        assert all(r.status == EvaluationStatus.SUCCEEDED for r in rows)
        kit.assert_same_trajectory(rows, local_run["history"])  # nothing lost, nothing twice
        assert session.get(Study, study_id).best_yaw == pytest.approx(
            local_run["best_yaw_deg"], abs=1e-3
        )
