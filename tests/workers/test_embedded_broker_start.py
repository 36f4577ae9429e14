"""Processes that start together on a brand-new embedded broker file all get their messages in.

Each round starts several real processes at once on a fresh SQLite broker file; each publishes
one task the way the API does after a commit (from a worker thread, a process's first publish).
Before the fix, one in a few rounds lost a message: a concurrent first INSERT of the queue's
row failed on its UNIQUE name, kombu retried on a channel it had closed, and the message
waited for the reconcile pass (the first ``make demo`` on a fresh clone sat 60 s at 0
evaluations).
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
PUBLISH = """
import threading, traceback
from workers.celery_app import celery_app as app
failed = []
def go():
    try:
        app.send_task("study.advance", args=[1])
    except Exception:
        failed.append(traceback.format_exc())
t = threading.Thread(target=go)
t.start()
t.join()
print("FAIL" if failed else "OK")
print("".join(failed))
"""
PROCESSES = 4
ROUNDS = 10


def test_concurrent_first_publishes_on_a_new_broker_file(tmp_path: Path) -> None:
    for round_ in range(ROUNDS):
        broker = tmp_path / f"broker-{round_}.sqlite3"
        env = {**os.environ, "MFBO_BROKER_URL": f"sqla+sqlite:///{broker}"}
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", PUBLISH],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for _ in range(PROCESSES)
        ]
        outputs = [p.communicate(timeout=120)[0] for p in procs]
        failures = [out for out in outputs if not out.lstrip().startswith("OK")]
        assert not failures, f"round {round_}: {failures[0][-3000:]}"
        with sqlite3.connect(broker) as db:
            (queues,) = db.execute(
                "SELECT count(*) FROM kombu_queue WHERE name = 'scheduler'"
            ).fetchone()
            (messages,) = db.execute("SELECT count(*) FROM kombu_message").fetchone()
        assert queues == 1
        assert messages == PROCESSES, f"round {round_}: {messages} of {PROCESSES} messages"
