"""Fixtures of the worker tests: real Celery worker processes on real brokers and databases."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.orm import Session, sessionmaker

from service.db import dispose_engines, get_sessionmaker, upgrade_database
from service.dispatch import create_celery_app
from service.models import Study
from service.runner import run_local
from service.settings import Settings
from service.spec import load_spec

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
CASE = ROOT / "cases" / "two_turbines_mf.yaml"
STAND_IN = HERE / "stand_in_les.py"
STAND_IN_COMMAND = f"mpirun -n {{ranks}} {{python}} {STAND_IN} run {{case}} {{yaws}} --out {{out}}"
CELERY = Path(sys.executable).with_name("celery")


def tiny_spec(**changes: Any) -> Any:
    """The shipped two-turbine Gauss -> GCH case with a budget of a few BO steps."""
    data = load_spec(CASE).model_dump()
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "gch": 5}
    data.update(changes)
    return load_spec(data)


@pytest.fixture(scope="session")
def local_run() -> dict[str, Any]:
    """The in-process reference run of :func:`tiny_spec`, single-threaded like the workers.

    (torch's intra-op threads change round-off; on a loaded machine a different round-off in a
    hyperparameter fit was seen to move a later proposal, so both sides use one thread.)
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return run_local(tiny_spec())
    finally:
        torch.set_num_threads(threads)


@pytest.fixture
def pg_schema_url(postgres_url: str) -> Iterator[str]:
    """URL of an empty PostgreSQL schema of its own (dropped after the test)."""
    schema = f"w_{uuid.uuid4().hex[:12]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        yield f"{postgres_url}?options=-csearch_path%3D{schema}"
    finally:
        dispose_engines()
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


class Worker:
    """A ``celery worker`` subprocess with the service's settings in its environment."""

    def __init__(self, env: dict[str, str], queues: str, log: Path, beat: bool) -> None:
        argv = [
            str(CELERY), "-A", "workers.celery_app", "worker", "-Q", queues, "--pool", "solo",
            "--without-gossip", "--without-mingle", "--without-heartbeat", "-l", "INFO",
        ]  # fmt: skip
        if beat:
            argv.append("-B")
        self.log = log
        self._log_file = log.open("w")
        # Its own process group: `-B` runs beat in a child process that must go with it.
        self.process = subprocess.Popen(
            argv,
            cwd=ROOT,
            env=env,
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def tail(self, chars: int = 4000) -> str:
        return self.log.read_text(errors="replace")[-chars:]

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGQUIT)  # cold shutdown: the test is over
            try:
                self.process.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        try:  # whatever the worker left behind in its group (the beat child)
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._log_file.close()


@pytest.fixture
def start_worker(tmp_path: Path) -> Iterator[Callable[..., Worker]]:
    """``start_worker(database_url, broker_url, queues, beat=False, **settings)``."""
    started: list[Worker] = []

    def start(database_url: str, broker_url: str, queues: str, beat: bool = False, **extra: str):
        env = {
            **os.environ,
            "MFBO_DATABASE_URL": database_url,
            "MFBO_BROKER_URL": broker_url,
            "MFBO_LES_RUN_DIR": str(tmp_path / "les_runs"),
            "MFBO_LES_COMMAND": STAND_IN_COMMAND,
            "MFBO_LES_CASE_DIR": str(HERE),
            "MFBO_BEAT_SCHEDULE_PATH": str(tmp_path / "celerybeat-schedule"),
            "OMP_NUM_THREADS": "1",
            "OMPI_ALLOW_RUN_AS_ROOT": "1",
            "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
            **{f"MFBO_{k.upper()}": v for k, v in extra.items()},
        }
        env.pop("DATABASE_URL", None)
        env.pop("BROKER_URL", None)
        worker = Worker(env, queues, tmp_path / f"worker-{len(started)}.log", beat)
        started.append(worker)
        return worker

    yield start
    for worker in started:
        worker.stop()


def sender_app(broker_url: str, key_prefix: str = ""):
    """A Celery app of the test process that sends to ``broker_url``."""
    return create_celery_app(Settings(broker_url=broker_url, broker_key_prefix=key_prefix))


def assert_same_trajectory(rows: Any, history: list[dict[str, Any]]) -> None:
    """The study's evaluations follow run_local's: same fidelities and sources in the same
    order, the same points up to the engine's round-off.

    The engine is not bitwise reproducible across processes: two fresh run_local processes on
    the same spec and seed were seen to propose 10.885472 and 10.885483 deg at the same step.
    Everything the scheduler feeds it is exact (ids, JSON floats), so 1e-3 deg is allowed.
    """
    got = [(r.fidelity, str(r.source)) for r in rows]
    assert got == [(h["fidelity"], h["source"]) for h in history]
    for row, h in zip(rows, history, strict=True):
        assert row.x == pytest.approx(h["x"], abs=1e-3), (row.id, row.x, h["x"])


def purge(app: Any) -> int:
    """Delete every message waiting in the service's queues (what a broker loss would do)."""
    from service.dispatch import queues

    with app.connection_for_write() as connection:
        channel = connection.default_channel
        total = 0
        for queue in queues():
            channel.queue_declare(queue, passive=False, durable=True, auto_delete=False)
            total += channel.queue_purge(queue) or 0
        return total


def wait_until_final(
    sessions: sessionmaker[Session], study_ids: list[int], workers: list[Worker], timeout: float
) -> dict[int, Study]:
    """Poll the database until every study is completed, failed or cancelled."""
    deadline = time.monotonic() + timeout
    while True:
        with sessions() as session:
            studies = {i: session.get(Study, i) for i in study_ids}
            if all(s.status.is_final for s in studies.values()):
                return studies
        dead = [w for w in workers if w.process.poll() is not None]
        if dead or time.monotonic() > deadline:
            states = {i: str(s.status) for i, s in studies.items()}
            pytest.fail(
                f"studies {states} not finished ({'worker died' if dead else 'timeout'}); "
                f"worker log:\n{workers[0].tail()}"
            )
        time.sleep(0.5)


def migrated(url: str) -> sessionmaker[Session]:
    upgrade_database(url)
    return get_sessionmaker(url)


@pytest.fixture(scope="session")
def kit() -> Any:
    """The helpers above, for the test modules (conftest modules are not importable)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        tiny_spec=tiny_spec,
        CASE=CASE,
        app=sender_app,
        purge=purge,
        assert_same_trajectory=assert_same_trajectory,
        wait=wait_until_final,
        migrated=migrated,
        stand_in_dir=HERE,
        stand_in_command=STAND_IN_COMMAND,
    )
