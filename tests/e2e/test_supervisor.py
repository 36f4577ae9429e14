"""``mfbo up``'s supervisor killed outright: its server and workers stop with it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]

SUPERVISOR = """
import json, sys, time
from pathlib import Path
from service.supervisor import Cluster, free_port

state = Path(sys.argv[1])
env = {
    "MFBO_DATABASE_URL": f"sqlite:///{state / 'mfbo.sqlite3'}",
    "MFBO_BROKER_URL": f"sqla+sqlite:///{state / 'broker.sqlite3'}",
    "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
    "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
}
cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state / "logs",
                  queues=["scheduler"])
cluster.start()
print(json.dumps([p.pid for p in cluster.processes]), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie nobody has reaped yet has stopped)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG)")
def test_children_stop_when_the_supervisor_is_killed(tmp_path):
    supervisor = subprocess.Popen(
        [sys.executable, "-c", SUPERVISOR, str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    children: list[int] = []
    try:
        line = supervisor.stdout.readline()
        children = json.loads(line)
        assert len(children) == 2 and all(_alive(pid) for pid in children)
        supervisor.send_signal(signal.SIGKILL)  # no stop(), no atexit: the kernel's signal only
        supervisor.wait(timeout=10)
        deadline = time.monotonic() + 60
        while any(_alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = [pid for pid in children if _alive(pid)]
        assert not left, f"still running after the supervisor was killed: {left}"
    finally:
        supervisor.kill()
        for pid in children:
            if _alive(pid):
                os.killpg(pid, signal.SIGKILL)
