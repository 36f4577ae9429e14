"""Workers killed mid-study, on PostgreSQL + Redis: the study ends as if nothing happened.

The scheduler worker (with beat) and the FLORIS worker are started as a deployment starts
them (``python -m workers --queue Q``, what ``mfbo worker`` becomes), from a working
directory that has no ``var/`` folder, and killed with SIGKILL in the middle of the study.
Their replacements, and the reconcile pass, take over: expired leases go back to the queue,
lost messages are sent again, a study left with nothing in flight is advanced. The same
holds when Redis is restarted empty, and when the workers lose the database for a few
seconds (their tasks retry with back-off).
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
from service.spec import load_spec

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


class Stack:
    """A study's deployment: its environment, its worker processes, their logs."""

    def __init__(self, request, kit, database_url: str, broker_url: str, tmp_path: Path):
        self.prefix = f"fault-{uuid.uuid4().hex[:8]}:"
        self.cwd = tmp_path / "elsewhere"  # no var/ here: beat must make its own folder
        self.cwd.mkdir()
        self.logs = tmp_path / "logs"
        self.logs.mkdir()
        self.env = environment(database_url, broker_url, self.prefix)
        self.started: list[Process] = []
        self.sessions = kit.migrated(database_url)
        self.broker_url = broker_url
        request.addfinalizer(self.close)

    def start(self, queue: str, beat: bool = False) -> Process:
        log = self.logs / f"{queue}-{len(self.started)}.log"
        process = Process(queue, self.env, self.cwd, log, beat)
        self.started.append(process)
        return process

    def succeeded(self, study_id: int) -> int:
        return _succeeded(self.sessions, study_id)

    def close(self) -> None:
        for process in self.started:
            if process.process.poll() is None:
                process.kill()
        try:
            client = redis.Redis.from_url(self.broker_url, socket_timeout=2)
            for key in client.scan_iter(f"{self.prefix}*"):
                client.delete(key)
            client.close()
        except redis.exceptions.ConnectionError:
            pass  # a broker of the test's own, gone with it


def environment(database_url: str, broker_url: str, prefix: str) -> dict[str, str]:
    env = {
        **os.environ,
        "MFBO_DATABASE_URL": database_url,
        "MFBO_BROKER_URL": broker_url,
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
    return env


def long_spec(kit):
    """The tiny study with about 10 BO steps instead of 3: room to kill two workers, a step
    apart, and still be mid-study (with 3 steps the second kill raced the study's end)."""
    data = kit.tiny_spec().model_dump()
    data["optimizer"]["max_evaluations"] = {"gauss": 12, "gch": 8}
    return load_spec(data)


@pytest.fixture(scope="module")
def long_run(kit):
    """run-local's reference of :func:`long_spec`, single-threaded like the workers."""
    import torch

    from service.runner import run_local

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return run_local(long_spec(kit))
    finally:
        torch.set_num_threads(threads)


def start_study(stack: Stack, kit, local_run, spec=None) -> tuple[int, int]:
    """A study of ``spec`` (default ``kit.tiny_spec()``) started and sent; its id and its
    design's size."""
    with stack.sessions.begin() as session:
        study = scheduler.create_study(session, spec if spec is not None else kit.tiny_spec())
        ids = scheduler.start_study(session, study)
        study_id = study.id
    send_evaluations(
        ids, url=stack.env["MFBO_DATABASE_URL"], app=kit.app(stack.broker_url, stack.prefix)
    )
    total = sum(local_run["evaluations"].values())
    assert total >= len(ids) + 3, "the study is too short to fault in its middle"
    return study_id, len(ids)


def finishes_as_run_local(stack: Stack, kit, local_run, study_id: int, workers) -> None:
    """The study completes with exactly run-local's evaluations and best yaw."""
    (study,) = kit.wait(stack.sessions, [study_id], workers, timeout=300).values()
    assert study.status == StudyStatus.COMPLETED, (study.error, workers[0].tail())
    with stack.sessions() as session:
        rows = session.scalars(
            select(Evaluation).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
        ).all()
        assert all(r.status == EvaluationStatus.SUCCEEDED for r in rows)
        kit.assert_same_trajectory(rows, local_run["history"])  # nothing lost, nothing twice
        assert session.get(Study, study_id).best_yaw == pytest.approx(
            local_run["best_yaw_deg"], abs=1e-3
        )


def test_scheduler_and_floris_workers_killed_mid_study(
    request, kit, pg_schema_url, redis_url, long_run, tmp_path
):
    stack = Stack(request, kit, pg_schema_url, redis_url, tmp_path)
    sessions, cwd, start, started = stack.sessions, stack.cwd, stack.start, stack.started
    sched, floris = start("scheduler", beat=True), start("floris")
    study_id, design = start_study(stack, kit, long_run, long_spec(kit))
    total = sum(long_run["evaluations"].values())
    assert total >= design + 6, "the study is too short for two faults a step apart"

    # After the first BO step, kill the scheduler worker; its replacement takes over.
    _wait(lambda: _succeeded(sessions, study_id) >= design + 1, 240, "a BO step", started)
    sched.kill()
    assert (cwd / "var").is_dir()  # beat made the folder of its state file
    start("scheduler", beat=True)
    # A step later, kill the FLORIS worker (maybe holding a claim: its lease expires).
    _wait(lambda: _succeeded(sessions, study_id) >= design + 2, 120, "another step", started)
    floris.kill()
    assert _succeeded(sessions, study_id) < total, "the study ended before the faults"
    start("floris")

    finishes_as_run_local(stack, kit, long_run, study_id, started[2:])


def test_redis_restarted_mid_study_loses_its_messages_not_the_study(
    request, kit, pg_schema_url, local_run, tmp_path
):
    """A broker of the test's own is killed after a BO step and restarted empty (no
    persistence: every message in it is lost); the workers reconnect and reconcile re-sends."""
    from service.supervisor import free_port

    port = free_port("127.0.0.1")
    argv = ["redis-server", "--bind", "127.0.0.1", "--port", str(port), "--save", ""]
    argv += ["--appendonly", "no"]
    brokers = [subprocess.Popen(argv, stdout=subprocess.DEVNULL)]
    request.addfinalizer(lambda: [b.kill() for b in brokers])
    url = f"redis://127.0.0.1:{port}/0"
    _wait(lambda: _pings(url), 30, "redis up", [])
    stack = Stack(request, kit, pg_schema_url, url, tmp_path)
    workers = [stack.start("scheduler", beat=True), stack.start("floris")]
    study_id, design = start_study(stack, kit, local_run)
    _wait(lambda: stack.succeeded(study_id) >= design + 1, 240, "a BO step", workers)
    brokers[0].kill()
    brokers[0].wait()
    time.sleep(2)
    brokers.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL))
    finishes_as_run_local(stack, kit, local_run, study_id, workers)


def _pings(url: str) -> bool:
    try:
        client = redis.Redis.from_url(url, socket_timeout=1)
        return bool(client.ping())
    except redis.exceptions.ConnectionError:
        return False


def test_workers_lose_the_database_for_seconds_and_retry(
    request, kit, pg_schema_url, redis_url, local_run, tmp_path, tcp_relay
):
    """The workers reach PostgreSQL through a TCP relay that is cut for 6 s after a BO step
    (every connection closed, new ones refused): their tasks fail with connection errors
    and retry with back-off; the study completes with run-local's evaluations, once each."""
    relay = tcp_relay(("127.0.0.1", 5432))
    stack = Stack(request, kit, pg_schema_url, redis_url, tmp_path)
    stack.env["MFBO_DATABASE_URL"] = pg_schema_url.replace(
        "127.0.0.1:5432", f"127.0.0.1:{relay.port}"
    )
    workers = [stack.start("scheduler", beat=True), stack.start("floris")]
    study_id, design = start_study(stack, kit, local_run)
    _wait(lambda: stack.succeeded(study_id) >= design + 1, 240, "a BO step", workers)
    relay.cut()
    time.sleep(6)
    relay.restore()
    assert stack.succeeded(study_id) < sum(local_run["evaluations"].values())
    finishes_as_run_local(stack, kit, local_run, study_id, workers)
    logs = "".join(w.log.read_text(errors="replace") for w in workers)
    assert "Retry in" in logs and "OperationalError" in logs, "the cut was not felt"
