"""Orchestration overhead per evaluation: API, database and broker, without model fitting or FLORIS.

For each backend (the embedded default: SQLite + kombu's SQLAlchemy transport on SQLite; and
production: PostgreSQL + Redis) it starts the real stack (``mfbo serve`` plus a scheduler and
a FLORIS worker, as subprocesses) on a fresh database and measures two paths.

1. The ask/tell path (the headline figure). Studies whose fidelity is ``external`` are run by
   this script as a trivial evaluator (cos^1.88 powers, no FLORIS): every evaluation is one
   ``POST .../claims`` and one ``POST .../result`` (commit, then ``study.advance`` published),
   and after a study's last result the advance crosses the broker to the scheduler worker,
   which stops the study on its budget (no model fit) and commits; that hop is timed by
   watching the study's status in the database every 2 ms. Overhead per evaluation = median
   claim + median result + median hop. Also reported: the same hop when the broker was
   quiet for 3 s before the last result (the embedded broker polls every 20 ms once quiet
   for 2 s, every 2 ms while busy), the CPU time the server and workers spend per evaluation
   (robust on a shared machine), and two baselines measured in the same run: a bare
   ``GET /healthz`` and one bare INSERT + COMMIT on the same database.
2. The worker path (BO steps of a sequential Gauss -> GCH study run by the FLORIS and
   scheduler workers): the wall time from one result to the next, read from the evaluations'
   timestamps, minus the engine's time (``should_stop`` + ``best`` + ``suggest``, as the
   scheduler recorded it in the step's snapshot) and minus the FLORIS time the evaluator
   recorded. The remainder is two broker hops, the database work and the commits of one BO
   step. The engine's work is also replayed in this process on the same observations and
   warm-start state (least of three): a check that the service proposed what the engine
   proposes, and a second, more conservative remainder (the engine's jitter lands in it).
   ``--no-full-steps`` skips this path.

The target is a median under 20 ms per evaluation.

    .venv/bin/python bench/orchestration_overhead.py [--backends embedded pg-redis] [--runs N]
        [--no-full-steps] [--json OUT]

``--runs N`` starts N fresh stacks per backend, interleaved, and reports the median over the
runs (each run's headline is printed too): on a shared machine one run can be far off.

Needs PostgreSQL and Redis on 127.0.0.1 for ``pg-redis`` (``MFBO_TEST_POSTGRES_URL`` /
``MFBO_TEST_REDIS_URL`` override the URLs).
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

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, limit_threads, report  # noqa: E402

POSTGRES_URL = os.environ.get(
    "MFBO_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REDIS_URL = os.environ.get("MFBO_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")
TARGET_MS = 20.0


def bench_spec(lf_budget: int, hf_budget: int) -> dict[str, Any]:
    """The shipped two-turbine MF case, sequential, with the given evaluation budgets."""
    spec = yaml.safe_load((ROOT / "cases" / "two_turbines_mf.yaml").read_text())
    spec["name"] = "orchestration-bench"
    spec["fidelities"][0]["initial_points"] = 4
    spec["fidelities"][1]["initial_points"] = 2
    spec["optimizer"]["mode"] = "sequential"
    spec["optimizer"]["max_evaluations"] = {"gauss": lf_budget, "gch": hf_budget}
    spec["optimizer"]["tolerance_deg"] = 1e-3  # run to the budget: a fixed number of steps
    return spec


class Backend:
    """A database + broker pair for the stack, created fresh and removed afterwards."""

    def __init__(self, name: str, state: Path) -> None:
        self.name = name
        self.state = state
        self.schema: str | None = None
        self.key_prefix = ""
        if name == "embedded":
            self.database_url = f"sqlite:///{state / 'mfbo.sqlite3'}"
            self.broker_url = f"sqla+sqlite:///{state / 'broker.sqlite3'}"
        elif name == "pg-redis":
            self.schema = f"bench_{uuid.uuid4().hex[:10]}"
            self._admin("CREATE SCHEMA")
            sep = "&" if "?" in POSTGRES_URL else "?"
            self.database_url = f"{POSTGRES_URL}{sep}options=-csearch_path%3D{self.schema}"
            self.broker_url = REDIS_URL
            self.key_prefix = f"{self.schema}:"  # Redis may be shared: keys of our own
        else:
            raise SystemExit(f"unknown backend {name!r}: expected embedded or pg-redis")

    def _admin(self, verb: str) -> None:
        from sqlalchemy import create_engine, text

        engine = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
        suffix = " CASCADE" if verb == "DROP SCHEMA" else ""
        with engine.connect() as connection:
            connection.execute(text(f'{verb} "{self.schema}"{suffix}'))
        engine.dispose()

    def env(self) -> dict[str, str]:
        return {
            "MFBO_DATABASE_URL": self.database_url,
            "MFBO_BROKER_URL": self.broker_url,
            "MFBO_BROKER_KEY_PREFIX": self.key_prefix,
            "MFBO_BEAT_SCHEDULE_PATH": str(self.state / "celerybeat-schedule"),
            "MFBO_LES_RUN_DIR": str(self.state / "les_runs"),
            "MFBO_LOCAL_KEY_PATH": str(self.state / "api-key"),
            "OMP_NUM_THREADS": "1",
        }

    def close(self) -> None:
        if self.schema is not None:
            import redis

            self._admin("DROP SCHEMA")
            broker = redis.Redis.from_url(self.broker_url)
            for key in broker.scan_iter(match=f"{self.key_prefix}*"):
                broker.delete(key)
            broker.close()


def replay_engine_seconds(
    database_url: str, study_id: int
) -> tuple[dict[int, float], dict[int, float]]:
    """The engine's time in every scheduling step of a finished sequential study, twice: as
    the scheduler recorded it (``surrogate_snapshots.engine_seconds``, measured around the
    same calls in the step itself), and replayed here on the same observations and
    warm-start state (least of three; the replay also checks that it proposes the same
    points).

    Returns:
        ``(recorded, replayed)``: ``{evaluation id: seconds}`` for every acquisition (the
        step that proposed it); ``replayed`` also has ``{0: seconds}`` for the final step
        that decided to stop (it writes no snapshot).
    """
    from sqlalchemy import create_engine, select
    from sqlalchemy.orm import Session

    from service.engine.suggest import Engine, Observation
    from service.models import Evaluation, EvaluationSource, Study, SurrogateSnapshot
    from service.spec import StudySpec

    engine_db = create_engine(database_url)
    with Session(engine_db) as session:
        study = session.get(Study, study_id)
        spec = StudySpec.model_validate(study.spec)
        rows = list(
            session.scalars(
                select(Evaluation).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
            )
        )
        snapshots = list(
            session.scalars(
                select(SurrogateSnapshot)
                .where(SurrogateSnapshot.study_id == study_id)
                .order_by(SurrogateSnapshot.iteration)
            )
        )
        seed = study.seed
    engine_db.dispose()

    def observations(before_id: int | None) -> list[Observation]:
        return [
            Observation(x=tuple(r.x), fidelity=r.fidelity_index, y=r.farm_power, source=r.source)
            for r in rows
            if before_id is None or r.id < before_id
        ]

    acquisitions = [r for r in rows if r.source == EvaluationSource.ACQUISITION]
    states = [None] + [s.state for s in snapshots]
    seconds: dict[int, float] = {}
    for step, row in enumerate([*acquisitions, None]):
        obs = observations(row.id if row is not None else None)
        timings = []
        for _ in range(3):  # the least contended of three replays: a conservative subtraction
            engine = Engine(spec.to_problem(seed=seed))
            if states[step] is not None:
                engine.load_state_dict(states[step])
            start = time.perf_counter()
            decision = engine.should_stop(obs, [])
            candidate = engine.suggest(obs, [], k=1)[0] if row is not None else None
            engine.best(obs)
            timings.append(time.perf_counter() - start)
        if row is not None:
            assert candidate.fidelity == row.fidelity_index and all(
                abs(a - b) < 1e-4 for a, b in zip(candidate.x, row.x, strict=True)
            ), f"replay of step {step} proposed {candidate}, the service proposed {row.x}"
        else:
            assert decision.stop, "replay of the final step did not stop"
        seconds[row.id if row is not None else 0] = min(timings)
    recorded = {
        row.id: snapshot.engine_seconds
        for row, snapshot in zip(acquisitions, snapshots, strict=True)
    }
    return recorded, seconds


EXTERNAL_DESIGN = 8  # design points per ask/tell study (plus the baseline)


def external_spec(index: int) -> dict[str, Any]:
    """A study whose only fidelity is external: 8 design points + the baseline, budget 9.

    Its last result makes the scheduler stop the study on its budget, a step in which the
    engine fits nothing; so the time until the study is completed is broker + database.
    """
    spec = yaml.safe_load((ROOT / "cases" / "two_turbines_mf.yaml").read_text())
    spec["name"] = f"ask-tell-bench-{index}"
    spec["seed"] = index
    spec["fidelities"] = [
        {"name": "ext", "evaluator": "external", "initial_points": EXTERNAL_DESIGN}
    ]
    spec["optimizer"] = {"max_evaluations": {"ext": EXTERNAL_DESIGN + 1}, "mode": "sequential"}
    return spec


def trivial_powers(yaw_deg: list[float]) -> list[float]:
    """A stand-in evaluator that costs nothing: cos^1.88 of each turbine's yaw [W]."""
    import math

    return [5e6 * math.cos(math.radians(y)) ** 1.88 for y in yaw_deg]


def bare_commit_ms(database_url: str, repeats: int = 30) -> float:
    """Baseline: median time of one tiny write transaction (INSERT + COMMIT) [ms].

    Through the service's own engine (same SQLite pragmas), on a scratch table: the floor
    that every durable state change of an evaluation pays (mostly the disk's fsync).
    """
    from sqlalchemy import text

    from service.db import get_engine

    engine = get_engine(database_url)
    with engine.begin() as connection:
        connection.execute(text("CREATE TABLE IF NOT EXISTS bench_commit (v INTEGER)"))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        with engine.begin() as connection:
            connection.execute(text("INSERT INTO bench_commit (v) VALUES (:v)"), {"v": i})
        times.append(1e3 * (time.perf_counter() - start))
    with engine.begin() as connection:
        connection.execute(text("DROP TABLE bench_commit"))
    return statistics.median(times)


def tree_cpu_seconds(root_pids: list[int]) -> float:
    """CPU time (user + system) used so far by these processes and all their descendants [s].

    CPU time, unlike wall time, hardly depends on what else the machine is running, so it is
    the robust figure on a shared machine.
    """
    parent: dict[int, int] = {}
    times: dict[int, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # exited meanwhile
        pid = int(entry.name)
        parent[pid] = int(fields[1])
        times[pid] = (int(fields[11]) + int(fields[12])) / tick
    wanted = set(root_pids)
    changed = True
    while changed:
        children = {pid for pid, ppid in parent.items() if ppid in wanted} - wanted
        changed = bool(children)
        wanted |= children
    return sum(times.get(pid, 0.0) for pid in wanted)


QUIET_S = 3.0  # longer than the embedded broker's ACTIVE_S (2 s)


def _wait_completed(db: Any, study_id: int) -> float:
    """Watch a study's status every 2 ms until it is completed; the time it took [ms]."""
    from sqlalchemy import text

    done = time.perf_counter()
    with db.connect() as connection:
        while (
            connection.execute(
                text("SELECT status FROM studies WHERE id = :id"), {"id": study_id}
            ).scalar_one()
            != "completed"
        ):
            connection.rollback()
            time.sleep(0.002)
            if time.perf_counter() - done > 60:
                raise SystemExit(f"study {study_id} did not complete after its budget")
    return 1e3 * (time.perf_counter() - done)


def ask_tell_path(
    client: Any, database_url: str, repeats: int, pids: list[int], quiet_repeats: int = 5
) -> dict[str, Any]:
    """Per evaluation: claim + result over REST, then the advance it triggers (broker + DB).

    Each repeat is one external study of 9 evaluations, claimed and reported one by one
    (request times measured here); after its last result the study's completion is watched
    in the database every 2 ms. ``pids`` are the stack's processes, for their CPU time.
    """
    from sqlalchemy import create_engine

    db = create_engine(database_url)
    claim_ms, result_ms, advance_ms = [], [], []
    # Baseline: what the idle stack burns (the embedded broker polls), and a bare request.
    idle_start, idle_cpu = time.perf_counter(), tree_cpu_seconds(pids)
    time.sleep(3.0)
    idle_rate = (tree_cpu_seconds(pids) - idle_cpu) / (time.perf_counter() - idle_start)
    health_ms = []
    for _ in range(20):
        t0 = time.perf_counter()
        client.health()
        health_ms.append(1e3 * (time.perf_counter() - t0))
    busy_start, busy_cpu = time.perf_counter(), tree_cpu_seconds(pids)
    for index in range(repeats):
        study = client.submit(external_spec(index))
        for _ in range(EXTERNAL_DESIGN + 1):
            t0 = time.perf_counter()
            evaluation = client.claim(study["id"], "ext", "bench", lease_s=60)
            t1 = time.perf_counter()
            if evaluation is None:
                raise SystemExit(f"study {study['id']}: nothing to claim before its budget")
            client.result(evaluation["id"], "bench", trivial_powers(evaluation["yaw_deg"]))
            t2 = time.perf_counter()
            claim_ms.append(1e3 * (t1 - t0))
            result_ms.append(1e3 * (t2 - t1))
        advance_ms.append(_wait_completed(db, study["id"]))
    busy_s = time.perf_counter() - busy_start
    cpu_s = tree_cpu_seconds(pids) - busy_cpu
    # The same hop when the broker has been quiet for QUIET_S before the last result (as it
    # is between the results of slow external evaluators): the embedded broker then polls
    # at its idle interval. Reported beside the headline figure, not in it.
    quiet_ms = []
    for index in range(repeats, repeats + quiet_repeats):
        study = client.submit(external_spec(index))
        for step in range(EXTERNAL_DESIGN + 1):
            evaluation = client.claim(study["id"], "ext", "bench", lease_s=60)
            if step == EXTERNAL_DESIGN:
                time.sleep(QUIET_S)
            client.result(evaluation["id"], "bench", trivial_powers(evaluation["yaw_deg"]))
        quiet_ms.append(_wait_completed(db, study["id"]))
    db.dispose()
    n_evaluations = (EXTERNAL_DESIGN + 1) * repeats
    median_claim, median_result = statistics.median(claim_ms), statistics.median(result_ms)
    median_hop = statistics.median(advance_ms)
    return {
        "repeats": repeats,
        "evaluations": n_evaluations,
        "baseline_healthz_ms": statistics.median(health_ms),
        "cpu_ms_per_evaluation": 1e3 * cpu_s / n_evaluations,
        "idle_cpu_ms_per_s": 1e3 * idle_rate,
        "cpu_ms_per_evaluation_minus_idle": 1e3 * (cpu_s - idle_rate * busy_s) / n_evaluations,
        "median_claim_ms": median_claim,
        "median_result_ms": median_result,
        "median_advance_hop_ms": median_hop,
        "median_overhead_ms": median_claim + median_result + median_hop,
        "median_quiet_advance_hop_ms": statistics.median(quiet_ms) if quiet_ms else float("nan"),
        "baseline_commit_ms": bare_commit_ms(database_url),
    }


def run_backend(
    name: str, lf_budget: int, hf_budget: int, repeats: int, full_steps: bool
) -> dict[str, Any]:
    """Run one study on a fresh stack of this backend and return its overhead figures."""
    from service.cli import Cluster, free_port
    from service.client import MfboClient

    state = Path(tempfile.mkdtemp(prefix=f"mfbo-bench-{name}-"))
    backend = Backend(name, state)
    cluster = Cluster(
        "127.0.0.1",
        free_port("127.0.0.1"),
        env=backend.env(),
        log_dir=state / "logs",
        queues=("floris", "scheduler"),
    )
    try:
        cluster.start(timeout_s=180)
        from service.auth import create_key
        from service.db import session_scope

        with session_scope(backend.database_url) as session:
            _, key = create_key(session, scope="admin", owner="bench")
        with MfboClient(cluster.url, timeout=60, api_key=key) as client:
            pids = [proc.pid for proc in cluster.processes]
            ask_tell = ask_tell_path(client, backend.database_url, repeats, pids)
            if not full_steps:
                return {"ask_tell": ask_tell}
            started = time.perf_counter()
            created = client.submit(bench_spec(lf_budget, hf_budget))
            submit_ms = 1e3 * (time.perf_counter() - started)
            study = client.wait(created["id"], poll_s=0.2, timeout_s=600)
            if study["status"] != "completed":
                raise SystemExit(f"{name}: study ended {study['status']}: {study}")
            evaluations = client.evaluations(study["id"])
            get_ms, claim_ms = [], []
            for _ in range(30):
                t0 = time.perf_counter()
                client.get(study["id"])
                t1 = time.perf_counter()
                try:
                    client.claim(study["id"], "gch", "bench", lease_s=10)
                except Exception:  # noqa: BLE001 - a completed study refuses claims (409)
                    pass
                t2 = time.perf_counter()
                get_ms.append(1e3 * (t1 - t0))
                claim_ms.append(1e3 * (t2 - t1))
    finally:
        cluster.stop()
        if not full_steps:
            backend.close()

    engine_s, replayed_s = replay_engine_seconds(backend.database_url, study["id"])
    backend.close()

    from datetime import datetime

    def ts(value: str) -> float:
        return datetime.fromisoformat(value).timestamp()

    initial = [e for e in evaluations if e["source"] != "acquisition"]
    acquisitions = [e for e in evaluations if e["source"] == "acquisition"]
    previous_finish = max(ts(e["finished_at"]) for e in initial)
    steps = []
    for e in acquisitions:
        wall = ts(e["finished_at"]) - previous_finish
        floris = e["wall_time"] or 0.0
        steps.append(
            {
                "step_ms": 1e3 * wall,
                "engine_ms": 1e3 * engine_s[e["id"]],
                "engine_replayed_ms": 1e3 * replayed_s[e["id"]],
                "floris_ms": 1e3 * floris,
                "overhead_ms": 1e3 * (wall - engine_s[e["id"]] - floris),
                "overhead_replayed_ms": 1e3 * (wall - replayed_s[e["id"]] - floris),
            }
        )
        previous_finish = ts(e["finished_at"])
    overheads = [s["overhead_ms"] for s in steps]
    return {
        "ask_tell": ask_tell,
        "steps": len(steps),
        "median_overhead_ms": statistics.median(overheads),
        "p90_overhead_ms": sorted(overheads)[int(0.9 * (len(overheads) - 1))],
        "median_step_ms": statistics.median(s["step_ms"] for s in steps),
        "median_engine_ms": statistics.median(s["engine_ms"] for s in steps),
        "median_engine_replayed_ms": statistics.median(s["engine_replayed_ms"] for s in steps),
        "median_overhead_replayed_ms": statistics.median(s["overhead_replayed_ms"] for s in steps),
        "median_floris_ms": statistics.median(s["floris_ms"] for s in steps),
        "submit_ms": submit_ms,
        "median_get_study_ms": statistics.median(get_ms),
        "median_claim_request_ms": statistics.median(claim_ms),
        "per_step": steps,
    }


def _median_of_runs(found: list[dict[str, Any]]) -> dict[str, Any]:
    """Every number of the runs' results replaced by its median over the runs."""
    first = found[0]
    out: dict[str, Any] = {}
    for key, value in first.items():
        if isinstance(value, dict):
            out[key] = _median_of_runs([r[key] for r in found])
        elif isinstance(value, int | float) and not isinstance(value, bool):
            out[key] = statistics.median(r[key] for r in found)
        else:
            out[key] = value
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--backends", nargs="+", default=["embedded", "pg-redis"], help="embedded, pg-redis"
    )
    parser.add_argument("--repeats", type=int, default=15, help="ask/tell studies per backend")
    parser.add_argument("--lf-budget", type=int, default=14, help="Gauss evaluations")
    parser.add_argument("--hf-budget", type=int, default=6, help="GCH evaluations")
    parser.add_argument(
        "--no-full-steps", action="store_true", help="only the ask/tell path (quicker)"
    )
    parser.add_argument(
        "--runs",
        type=int,
        default=1,
        help="fresh stacks per backend, run in turn; figures are medians over the runs",
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads(1)
    os.chdir(ROOT)

    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in args.backends}
    for _ in range(args.runs):  # interleaved, so both backends see the same machine load
        for name in args.backends:
            runs[name].append(
                run_backend(
                    name, args.lf_budget, args.hf_budget, args.repeats, not args.no_full_steps
                )
            )
    results = {name: _median_of_runs(found) for name, found in runs.items()}
    print()
    print(f"{'':<44}" + "".join(f"{name:>12}" for name in results))
    rows = [
        ("ask/tell path, per evaluation [ms]:", None),
        ("  median claim request", ("ask_tell", "median_claim_ms")),
        ("  median result request (commit + publish)", ("ask_tell", "median_result_ms")),
        ("  median advance hop (broker + DB)", ("ask_tell", "median_advance_hop_ms")),
        ("  MEDIAN OVERHEAD (claim + result + hop)", ("ask_tell", "median_overhead_ms")),
        ("  advance hop after a quiet broker (3 s)", ("ask_tell", "median_quiet_advance_hop_ms")),
        ("  baseline: median GET /healthz", ("ask_tell", "baseline_healthz_ms")),
        ("  baseline: one bare INSERT + COMMIT", ("ask_tell", "baseline_commit_ms")),
        ("  server + workers CPU per evaluation", ("ask_tell", "cpu_ms_per_evaluation")),
        ("    minus idle polling", ("ask_tell", "cpu_ms_per_evaluation_minus_idle")),
        ("  baseline: idle CPU [ms per s]", ("ask_tell", "idle_cpu_ms_per_s")),
    ]
    if not args.no_full_steps:
        rows += [
            ("worker path, per BO step [ms]:", None),
            ("  median step wall time", ("median_step_ms",)),
            ("  - engine (recorded by the scheduler)", ("median_engine_ms",)),
            ("  - FLORIS (recorded by the worker)", ("median_floris_ms",)),
            ("  MEDIAN REMAINDER (2 hops, DB, commits)", ("median_overhead_ms",)),
            ("  p90 remainder", ("p90_overhead_ms",)),
            ("  engine replayed here (least of 3)", ("median_engine_replayed_ms",)),
            ("  remainder with the replayed engine", ("median_overhead_replayed_ms",)),
            ("  POST /studies", ("submit_ms",)),
            ("  median GET /studies/{id}", ("median_get_study_ms",)),
        ]
    for label, keys in rows:
        if keys is None:
            print(label)
            continue
        values = []
        for r in results.values():
            value: Any = r
            for key in keys:
                value = value[key]
            values.append(value)
        print(f"{label:<44}" + "".join(f"{v:>12.1f}" for v in values))
    if args.runs > 1:
        for name, found in runs.items():
            each = ", ".join(f"{r['ask_tell']['median_overhead_ms']:.1f}" for r in found)
            print(f"{name}: median overhead of each run [ms]: {each}")
    verdict = {name: r["ask_tell"]["median_overhead_ms"] < TARGET_MS for name, r in results.items()}
    print(
        f"target: median ask/tell overhead per evaluation < {TARGET_MS:g} ms -> "
        + ", ".join(f"{name}: {'met' if ok else 'NOT met'}" for name, ok in verdict.items())
    )
    worker_verdict = {}
    if not args.no_full_steps:
        worker_verdict = {name: r["median_overhead_ms"] < TARGET_MS for name, r in results.items()}
        print(
            f"target: median worker-path remainder per BO step < {TARGET_MS:g} ms -> "
            + ", ".join(
                f"{name}: {'met' if ok else 'NOT met'}" for name, ok in worker_verdict.items()
            )
        )
    report(
        {
            "target_ms": TARGET_MS,
            "met": verdict,
            "met_worker_path": worker_verdict,
            **{
                name: {k: v for k, v in r.items() if k != "per_step"} for name, r in results.items()
            },
            "runs": {
                name: [{k: v for k, v in r.items() if k != "per_step"} for r in found]
                for name, found in runs.items()
            },
        },
        args.json,
        title="orchestration overhead per evaluation",
    )
    return results


if __name__ == "__main__":
    main()
