"""Two API processes under concurrent results: each stored once, one proposal per event.

``mfbo serve --workers 2`` on PostgreSQL + Redis; 20 results of an external fidelity are
posted at once from 20 threads (one of them twice), which sends 20 ``study.advance``
messages. Only then is a scheduler worker started: the 20 steps it takes, all planned on
the same finished design, make exactly one proposal (a sequential study).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis
import yaml

from service.supervisor import Cluster, free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
API = "/api/v1"
DESIGN = 19  # plus the zero-yaw baseline: 20 evaluations


def _powers(yaw: list[float]) -> list[float]:
    return [5.0e6 * math.cos(math.radians(yaw[0])) ** 1.88, 2.0e6 + 1.0e4 * abs(yaw[0])]


@pytest.fixture
def two_api_processes(tmp_path, scratch_stack, new_key):
    database_url = scratch_stack["database_url"]
    env = {**scratch_stack["env"], "MFBO_LOCAL_KEY_PATH": str(tmp_path / "api-key")}
    cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=tmp_path, queues=())
    cluster.commands[0] += ["--workers", "2"]
    with cluster:
        yield {
            "url": cluster.url + API,
            "env": {**os.environ, **env},
            "user": new_key(database_url, "user", "alice"),
            "worker": new_key(database_url, "worker", "alice"),
            "database_url": database_url,
        }


def test_concurrent_results_through_two_api_processes(two_api_processes, tmp_path) -> None:
    api = two_api_processes
    user = {"Authorization": f"Bearer {api['user']}"}
    worker = {"Authorization": f"Bearer {api['worker']}"}
    spec: dict[str, Any] = {
        "name": "concurrent",
        "farm": {"layout_x": [0.0, 882.0], "layout_y": [0.0, 0.0]},
        "controls": {"turbines": [0]},
        "fidelities": [{"name": "ext", "evaluator": "external", "initial_points": DESIGN}],
        "optimizer": {"max_evaluations": {"ext": 40}},
    }
    study = httpx.post(api["url"] + "/studies", json=spec, headers=user, timeout=60).json()
    sid = study["id"]
    claims = []
    for i in range(DESIGN + 1):
        body = {"fidelity": "ext", "worker": f"node-{i}", "lease_s": 300}
        claims.append(
            httpx.post(f"{api['url']}/studies/{sid}/claims", json=body, headers=worker, timeout=60)
        )
    assert [c.status_code for c in claims] == [201] * (DESIGN + 1)
    nothing = httpx.post(
        f"{api['url']}/studies/{sid}/claims", json={"fidelity": "ext", "worker": "x"},
        headers=worker, timeout=60,
    )  # fmt: skip
    assert nothing.status_code == 204
    evaluations = [c.json() for c in claims]
    posts = [(e, i) for i, e in enumerate(evaluations)] + [(evaluations[0], 0)]  # one twice

    def post(item: tuple[dict[str, Any], int]) -> int:
        evaluation, i = item
        body = {"worker": f"node-{i}", "turbine_powers": _powers(evaluation["yaw_deg"])}
        path = f"{api['url']}/evaluations/{evaluation['id']}/result"
        return httpx.post(path, json=body, headers=worker, timeout=60).status_code

    with ThreadPoolExecutor(max_workers=len(posts)) as pool:
        codes = sorted(pool.map(post, posts))
    assert codes == [200] * (DESIGN + 1) + [409]  # the second post of one result is refused

    # Now the scheduler worker takes the 20 queued study.advance messages.
    log = (tmp_path / "scheduler.log").open("w")
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "workers", "--queue", "scheduler"],
        cwd=tmp_path, env=api["env"], stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        queue = f"{api['env']['MFBO_BROKER_KEY_PREFIX']}scheduler"
        broker = redis.Redis.from_url(api["env"]["MFBO_BROKER_URL"])
        while True:  # until the worker has taken every message and finished its step
            rows = httpx.get(f"{api['url']}/studies/{sid}/evaluations", headers=user).json()
            if len(rows) > DESIGN + 1 and broker.llen(queue) == 0:
                time.sleep(3)  # a step still running would write now
                break
            assert time.monotonic() < deadline, (tmp_path / "scheduler.log").read_text()[-3000:]
            time.sleep(0.5)
        broker.close()
        rows = httpx.get(f"{api['url']}/studies/{sid}/evaluations", headers=user).json()
    finally:
        scheduler.kill()
        scheduler.wait()
        log.close()
    stored = [r for r in rows if r["status"] == "succeeded"]
    assert len(stored) == DESIGN + 1 and all(r["attempts"] == 1 for r in stored)
    proposed = [r for r in rows if r["source"] == "acquisition"]
    assert len(proposed) == 1, proposed  # 20 events on one state: one proposal
    assert proposed[0]["status"] == "queued"


def test_api_server_killed_and_restarted_mid_study(tmp_path, scratch_stack, new_key):
    """An external evaluator serves a study's high fidelity through the API; the API server
    is SIGKILLed mid-study and started again on the same port. The evaluator's client waits
    through the gap (it retries refused connections), and the study completes with every
    evaluation stored once."""
    import signal

    from service.supervisor import _wait_for_server

    database_url = scratch_stack["database_url"]
    env = {
        **os.environ,
        **scratch_stack["env"],
        "MFBO_LEASE_S": "20",
        "MFBO_HEARTBEAT_S": "2",
        "OMP_NUM_THREADS": "1",
    }
    port = free_port("127.0.0.1")
    url = f"http://127.0.0.1:{port}"
    logs = []

    def process(*argv: str) -> subprocess.Popen:
        log = (tmp_path / f"{argv[0].rsplit('/', 1)[-1]}-{len(logs)}.log").open("w")
        logs.append(log)
        return subprocess.Popen(
            [sys.executable, *argv], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip

    serve = ("-m", "service", "serve", "--port", str(port))
    started = [process(*serve), process("-m", "workers", "--queue", "scheduler", "--beat")]
    started.append(process("-m", "workers", "--queue", "floris"))
    try:
        _wait_for_server(url, started, 120)
        user = new_key(database_url, "user", "ops")
        spec = yaml.safe_load((ROOT / "cases" / "two_turbines_mf.yaml").read_text())
        spec["fidelities"][1] = {"name": "gch", "evaluator": "external", "initial_points": 2}
        spec["optimizer"]["max_evaluations"] = {"gauss": 10, "gch": 6}
        headers = {"Authorization": f"Bearer {user}"}
        study = httpx.post(f"{url}{API}/studies", json=spec, headers=headers, timeout=60).json()
        env["MFBO_API_KEY"] = new_key(database_url, "worker", "ops")
        evaluator = process(
            str(ROOT / "examples" / "external_evaluator.py"), "--study", str(study["id"]),
            "--fidelity", "gch", "--worker", "w1", "--lease", "20", "--poll", "0.2",
            "--url", url,
        )  # fmt: skip
        started.append(evaluator)

        def gch_done() -> int:
            rows = httpx.get(f"{url}{API}/studies/{study['id']}/evaluations", headers=headers)
            return sum(r["fidelity"] == "gch" and r["status"] == "succeeded" for r in rows.json())

        deadline = time.monotonic() + 240
        while gch_done() < 2:
            assert time.monotonic() < deadline and evaluator.poll() is None, logs[-1].name
            time.sleep(0.3)
        os.killpg(started[0].pid, signal.SIGKILL)  # the API server, mid-study
        started[0].wait()
        time.sleep(1.5)
        started[0] = process(*serve)
        assert evaluator.wait(timeout=300) == 0, (tmp_path / logs[-2].name).read_text()[-3000:]
        final = httpx.get(f"{url}{API}/studies/{study['id']}", headers=headers).json()
        rows = httpx.get(f"{url}{API}/studies/{study['id']}/evaluations", headers=headers).json()
    finally:
        for proc in started:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        for log in logs:
            log.close()
    assert final["status"] == "completed", final
    gch = [r for r in rows if r["fidelity"] == "gch"]
    assert len(gch) == 6 and all(r["status"] == "succeeded" for r in gch)
    assert final["best"] is not None and final["gain_percent"] is not None
