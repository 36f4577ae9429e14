"""Writing one scheduler step: the one write path in its two forms, side by side.

A step's write is a version-guarded UPDATE of the study, an INSERT of its new evaluation and
an INSERT of its surrogate snapshot (``service.scheduler.persistence.apply_step``). On
PostgreSQL it is sent as one statement (data-modifying CTEs) in an ``autocommit`` session,
which is how the scheduler task writes; the baseline is the same write as three statements
in a transaction (``BEGIN`` ... ``COMMIT``: five round trips). On SQLite only the three
statements exist (in-process, no round trips). Interleaved, medians over ``--steps`` writes
on a fresh study each, with a bare ``SELECT 1`` as the round-trip baseline.

    .venv/bin/python bench/step_write.py [--steps 300] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, report  # noqa: E402

POSTGRES_URL = os.environ.get(
    "MFBO_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
SPEC = {
    "name": "step-write",
    "farm": {"layout_x": [0.0, 882.0], "layout_y": [0.0, 0.0]},
    "controls": {"turbines": [0]},
    "fidelities": [{"name": "ext", "evaluator": "external", "initial_points": 1}],
}


def _study(url: str) -> int:
    from service import scheduler
    from service.db import session_scope
    from service.spec import load_spec

    with session_scope(url) as session:
        study = scheduler.create_study(session, load_spec(SPEC))
        scheduler.start_study(session, study)
        return study.id


def _step(url: str, study_id: int, iteration: int) -> Any:
    from sqlalchemy import select

    from service.db import session_scope
    from service.engine.records import Candidate
    from service.models import Study
    from service.scheduler import Step
    from service.scheduler.persistence import evaluation_row
    from service.spec import load_spec

    with session_scope(url, read_only=True) as session:
        version = session.scalar(select(Study.version).where(Study.id == study_id))
    candidate = Candidate(x=(0.1 * (iteration % 400) - 20.0,), fidelity=0)
    best = {"baseline_power": 3.6e6, "best_yaw": [12.5, 0.0], "best_efficiency": 1.0067}
    snapshot = {
        "iteration": iteration,
        "state": {"version": 1, "model": {"lengthscale": [0.31], "noise": 1e-6}},
        "best_yaw": [12.5, 0.0],
        "best_power": 3.62e6,
        "best_efficiency": 1.0067,
        "counts": {"ext": iteration},
        "engine_seconds": 0.1,
    }
    row = evaluation_row(study_id, load_spec(SPEC), candidate)
    return Step(study_id, version, best=best, rows=(row,), snapshot=snapshot)


def _time_write(url: str, study_id: int, iteration: int, one_statement: bool) -> float:
    from service.db import session_scope
    from service.scheduler import apply_step

    step = _step(url, study_id, iteration)
    started = time.perf_counter()
    with session_scope(url, autocommit=one_statement) as session:
        (new_id,) = apply_step(session, step, one_statement=one_statement)
    return time.perf_counter() - started


def _round_trip(url: str) -> float:
    from sqlalchemy import text

    from service.db import session_scope

    started = time.perf_counter()
    with session_scope(url, read_only=True) as session:
        session.execute(text("SELECT 1"))
    return time.perf_counter() - started


def measure(url: str, forms: dict[str, bool], steps: int) -> dict[str, Any]:
    from service.db import upgrade_database

    upgrade_database(url)
    studies = {name: _study(url) for name in forms}
    times: dict[str, list[float]] = {name: [] for name in forms}
    trips = []
    for i in range(1, steps + 1):
        for name, one in forms.items():  # interleaved: the machine's load hits every form
            times[name].append(_time_write(url, studies[name], i, one))
        trips.append(_round_trip(url))
    out: dict[str, Any] = {
        f"{name}_median_ms": 1e3 * statistics.median(ts) for name, ts in times.items()
    }
    out.update(
        {f"{name}_p90_ms": 1e3 * sorted(ts)[int(0.9 * len(ts))] for name, ts in times.items()}
    )
    out["select_1_median_ms"] = 1e3 * statistics.median(trips)
    out["steps"] = steps
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    add_json_arg(parser)
    args = parser.parse_args()
    from sqlalchemy import create_engine, text

    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        results["sqlite"] = measure(
            f"sqlite:///{tmp}/bench.sqlite3", {"three_statements": False}, args.steps
        )
    schema = f"bench_{uuid.uuid4().hex[:10]}"
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        url = f"{POSTGRES_URL}?options=-csearch_path%3D{schema}"
        pg = measure(url, {"three_statements": False, "one_statement": True}, args.steps)
        pg["saved_ms"] = pg["three_statements_median_ms"] - pg["one_statement_median_ms"]
        pg["speedup"] = pg["three_statements_median_ms"] / pg["one_statement_median_ms"]
        results["postgresql"] = pg
    finally:
        from service.db import dispose_engines

        dispose_engines()
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()
    for backend, figures in results.items():
        print(f"{backend}:")
        for key, value in figures.items():
            print(
                f"  {key:<34} {value:10.3f}" if isinstance(value, float) else f"  {key:<34} {value}"
            )
    report(results, args.json, title="one scheduler step's write: one statement vs three")


if __name__ == "__main__":
    main()
