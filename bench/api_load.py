"""Dashboard-like load: concurrent pollers while studies run through real workers.

Starts the stack (server, scheduler and FLORIS workers) on the embedded default or on
PostgreSQL + Redis, submits ``--studies`` two-turbine Gauss -> GCH studies, and runs
``--pollers`` threads for ``--seconds``, each polling like the dashboard every
``--period`` s: one study's summary and its new evaluations (``?after=N``), in turns with the
study list. Reports the latency percentiles, the errors (any non-2xx), the polls made and
the evaluations the studies finished meanwhile, with a bare ``GET /healthz`` on the idle
server as the baseline.

    .venv/bin/python bench/api_load.py [--backend embedded|pg-redis] [--pollers 50]
        [--studies 5] [--seconds 60] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, report  # noqa: E402

POSTGRES_URL = os.environ.get(
    "MFBO_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REDIS_URL = os.environ.get("MFBO_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _environment(backend: str, state: Path) -> tuple[dict[str, str], str]:
    env = {
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
        "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
        "OMP_NUM_THREADS": "1",
    }
    if backend == "embedded":
        url = f"sqlite:///{state / 'mfbo.sqlite3'}"
        env.update(MFBO_DATABASE_URL=url, MFBO_BROKER_URL=f"sqla+sqlite:///{state / 'b.sqlite3'}")
        return env, url
    from sqlalchemy import create_engine, text

    schema = f"load_{uuid.uuid4().hex[:10]}"
    with create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT").connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = f"{POSTGRES_URL}?options=-csearch_path%3D{schema}"
    env.update(
        MFBO_DATABASE_URL=url, MFBO_BROKER_URL=REDIS_URL, MFBO_BROKER_KEY_PREFIX=f"{schema}:"
    )
    return env, url


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=("embedded", "pg-redis"), default="embedded")
    parser.add_argument("--pollers", type=int, default=50)
    parser.add_argument("--studies", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--period", type=float, default=2.0, help="each poller's period [s]")
    add_json_arg(parser)
    args = parser.parse_args()
    import yaml

    from service.auth import create_key
    from service.db import session_scope
    from service.supervisor import Cluster, free_port

    state = Path(tempfile.mkdtemp(prefix="mfbo-load-"))
    env, database_url = _environment(args.backend, state)
    spec = yaml.safe_load((ROOT / "cases" / "two_turbines_mf.yaml").read_text())
    with Cluster(
        "127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state, queues=("floris", "scheduler")
    ) as cluster:
        with session_scope(database_url) as session:
            _, key = create_key(session, scope="user", owner="load")
        api = httpx.Client(
            base_url=cluster.url + "/api/v1", headers={"Authorization": f"Bearer {key}"}
        )
        idle = []
        for _ in range(50):
            started = time.perf_counter()
            api.get("/healthz")
            idle.append(time.perf_counter() - started)
        ids = [
            api.post("/studies", json={**spec, "seed": i}).json()["id"] for i in range(args.studies)
        ]
        latencies: list[float] = []
        errors: list[str] = []
        lock = threading.Lock()
        stop = time.monotonic() + args.seconds

        def poller(n: int) -> None:
            client = httpx.Client(base_url=api.base_url, headers=api.headers, timeout=30)
            study, after, turn = ids[n % len(ids)], 0, 0
            while time.monotonic() < stop:
                paths = [f"/studies/{study}", f"/studies/{study}/evaluations?after={after}"]
                if turn % 5 == 0:
                    paths.append("/studies")
                for path in paths:
                    started = time.perf_counter()
                    try:
                        response = client.get(path)
                        ok = response.status_code < 300
                    except httpx.HTTPError as exc:
                        response, ok = None, False
                        with lock:
                            errors.append(f"{path}: {exc}")
                    elapsed = time.perf_counter() - started
                    with lock:
                        latencies.append(elapsed)
                        if response is not None and not ok:
                            errors.append(f"{path}: HTTP {response.status_code}")
                    if ok and "evaluations" in path and response.json():
                        after = response.json()[-1]["id"]
                turn += 1
                time.sleep(args.period)
            client.close()

        threads = [threading.Thread(target=poller, args=(n,)) for n in range(args.pollers)]
        done_before = sum(len(api.get(f"/studies/{i}/evaluations").json()) for i in ids)
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        rows = [api.get(f"/studies/{i}").json() for i in ids]
        done_after = sum(f["succeeded"] for row in rows for f in row["fidelities"])
        api.close()
    results: dict[str, Any] = {
        "backend": args.backend,
        "pollers": args.pollers,
        "studies": args.studies,
        "seconds": args.seconds,
        "requests": len(latencies),
        "errors": len(errors),
        "error_examples": errors[:5],
        "p50_ms": 1e3 * statistics.median(latencies),
        "p99_ms": 1e3 * _percentile(latencies, 0.99),
        "max_ms": 1e3 * max(latencies),
        "baseline_idle_healthz_median_ms": 1e3 * statistics.median(idle),
        "evaluations_created_at_start": done_before,
        "evaluations_succeeded_at_end": done_after,
        "studies_status": [row["status"] for row in rows],
    }
    report(results, args.json, title="API under dashboard-like polling while studies run")


if __name__ == "__main__":
    main()
