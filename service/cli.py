"""``mfbo``: the one command-line entry point of the project.

Server side: ``serve``, ``worker``, ``up`` (server + one worker per queue on one machine),
``keys`` (API keys in the configured database).
Client side (talk to a running server over REST): ``submit``, ``status``, ``export``.
In-process: ``run-local`` (the engine and evaluators, no server) and ``demo`` (``up`` on a fresh
embedded state, one study through the API, compared with ``run-local``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from service.client import MfboClient, MfboError, default_url
from service.supervisor import Cluster, free_port

DEMO_SPEC = Path("cases/two_turbines_mf.yaml")
DEMO_DIR = Path("var/demo")


# -- helpers ----------------------------------------------------------------------------------
def _print_summary(study: dict[str, Any], out: TextIO | None = None) -> None:
    """Print a study's headline numbers: status, best yaw, efficiency, gain, evaluation counts."""
    out = out or sys.stdout
    best = study.get("best") or {}
    print(f"study {study['id']} ({study.get('name', '')}): {study['status']}", file=out)
    if study.get("stop_reason"):
        print(f"  stopped: {study['stop_reason']}", file=out)
    if best:
        yaw = ", ".join(f"{v:.2f}" for v in best["yaw_deg"])
        print(f"  best yaw [deg]: [{yaw}]", file=out)
        if best.get("efficiency") is not None:
            print(f"  best efficiency: {best['efficiency']:.5f}", file=out)
    if study.get("gain_percent") is not None:
        print(f"  gain: {study['gain_percent']:+.3f} %", file=out)
    for fid in study.get("fidelities", []):
        print(
            f"  {fid['name']:>12}: {fid['succeeded']} done, {fid['running']} running, "
            f"{fid['queued']} queued, {fid['failed']} failed, "
            f"{fid['core_seconds']:.2f} core-s",
            file=out,
        )
        if (fid.get("precursor_realisations") or 0) > 1:
            print(
                f"  {'':>12}  its runs are on {fid['precursor_realisations']} realisations of "
                "the precursor (the study went on on another machine): their gains compare "
                "to about 0.2-0.5 points, not to their paired SE",
                file=out,
            )


def progress_text(progress: dict[str, Any] | None) -> str:
    """One line of what a running evaluation reports of its progress (the dashboard's
    wording): phase and percentage, time left, the gain SE against its target."""
    if not progress:
        return ""
    parts = []
    phase = progress.get("phase")
    fraction = progress.get("fraction")
    if isinstance(fraction, int | float):
        parts.append(f"{phase + ' ' if phase else ''}{100 * fraction:.0f} %")
    elif phase:
        parts.append(str(phase))
    eta = progress.get("eta_s")
    if isinstance(eta, int | float):
        left = f"{eta / 3600:.1f} h" if eta >= 5400 else f"{round(eta / 60)} min"
        parts.append(f"{'at most ' if progress.get('eta_is_upper_bound') else ''}{left} left")
    se = progress.get("worst_gain_se_relative")
    if isinstance(se, int | float):
        target = progress.get("target_se")
        aim = f" (target {100 * target:.2f} %)" if isinstance(target, int | float) else ""
        parts.append(f"gain SE {100 * se:.2f} %{aim}")
    return ", ".join(parts)


def _print_running(client: MfboClient, study: dict[str, Any], out: TextIO | None = None) -> None:
    """The study's running evaluations, each with its worker and reported progress."""
    out = out or sys.stdout
    if not any(f.get("running") for f in study.get("fidelities", [])):
        return
    for e in client.evaluations(study["id"]):
        if e["status"] != "running":
            continue
        yaw = ", ".join(f"{v:.2f}" for v in e["x"])
        report = progress_text(e.get("progress"))
        print(
            f"  running: evaluation {e['id']} ({e['fidelity']}, yaw [{yaw}]) on "
            f"{e.get('worker') or '?'}" + (f": {report}" if report else ""),
            file=out,
        )


def _wait_with_progress(client: MfboClient, study_id: int, timeout_s: float | None) -> dict:
    """Follow a study with a tqdm bar (finished evaluations) until it reaches a final state."""
    from tqdm import tqdm

    with tqdm(desc=f"study {study_id}", unit="eval", dynamic_ncols=True) as bar:

        def progress(study: dict[str, Any]) -> None:
            done = sum(f["succeeded"] + f["failed"] for f in study.get("fidelities", []))
            bar.update(max(0, done - bar.n))
            best = study.get("best") or {}
            eff = best.get("efficiency")
            bar.set_postfix_str(
                f"{study['status']}" + (f", best eta {eff:.4f}" if eff is not None else "")
            )

        return client.wait(study_id, poll_s=0.25, timeout_s=timeout_s, progress=progress)


# -- commands ---------------------------------------------------------------------------------
def cmd_migrate(_: argparse.Namespace) -> int:
    from service.db import upgrade_database
    from service.settings import get_settings

    upgrade_database()
    print(f"database schema is up to date: {_redact(get_settings().database_url)}")
    return 0


def _redact(url: str) -> str:
    """A URL with its password hidden, for printing."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.app import create_app

    if not args.no_migrate:
        cmd_migrate(args)
    _ensure_local_key()
    if args.workers > 1:  # several processes: uvicorn imports the app factory in each
        uvicorn.run(
            "service.app:create_app",
            factory=True,
            workers=args.workers,
            host=args.host,
            port=args.port,
            log_level=args.log_level,
        )
    else:
        uvicorn.run(create_app(), host=args.host, port=args.port, log_level=args.log_level)
    return 0


def _ensure_local_key() -> None:
    """The embedded default's first start makes the local admin key (see service.auth)."""
    from service.auth import ensure_local_key
    from service.db import session_scope
    from service.settings import get_settings

    settings = get_settings()
    if not settings.is_sqlite:
        return
    with session_scope() as session:
        key = ensure_local_key(session, settings.local_key_path)
    if key is not None:
        print(
            f"made the local admin API key in {settings.local_key_path} (mode 0600): the mfbo "
            "CLI and client started here use it by themselves; elsewhere send it as "
            f"'Authorization: Bearer <key>' (export MFBO_API_KEY=$(cat "
            f"{settings.local_key_path}))",
            flush=True,
        )


def cmd_keys(args: argparse.Namespace) -> int:
    """``mfbo keys create|list|revoke``: API keys, straight in the configured database."""
    from sqlalchemy import select

    from service.auth import create_key, revoke_key
    from service.db import session_scope
    from service.models import ApiKey

    with session_scope() as session:
        if args.action == "create":
            if not args.owner:
                raise MfboError("keys create needs --owner (the user the key acts for)")
            row, key = create_key(session, scope=args.scope, owner=args.owner, name=args.name)
            print(f"key {row.id} ({row.name}, {row.scope} of {row.owner!r}); shown once:")
            print(key)
        elif args.action == "list":
            for row in session.scalars(select(ApiKey).order_by(ApiKey.id)):
                state = "revoked" if row.revoked_at is not None else "active"
                print(
                    f"{row.id:>4}  {row.prefix}...  {row.scope:<7} {row.owner:<20} "
                    f"{row.name:<30} {state}"
                )
        else:
            if args.id is None:
                raise MfboError("keys revoke needs the key's id (see mfbo keys list)")
            if revoke_key(session, args.id) is None:
                raise MfboError(f"no API key has id {args.id}")
            print(f"key {args.id} revoked")
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    """Become the worker process (``python -m workers``): the CLI stays free of Celery's
    consumer side, and ``service`` never imports ``workers``."""
    from service.dispatch import queues

    if args.queue not in queues():
        raise MfboError(f"--queue {args.queue!r}: expected one of {', '.join(queues())}")
    if args.concurrency < 1:
        raise MfboError(f"--concurrency must be at least 1, got {args.concurrency}")
    argv = [sys.executable, "-m", "workers", "--queue", args.queue]
    argv += ["--concurrency", str(args.concurrency), "--log-level", args.log_level]
    argv += [*(["--pool", args.pool] if args.pool else []), *(["--beat"] if args.beat else [])]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, argv)
    return 0  # pragma: no cover - execv does not return


_STOP_REQUESTED: list[int] = []  # the signals asked to stop `mfbo up` (Ctrl-C, kill)


def _request_stop(signum: int, _frame: object) -> None:
    # Remembered as well as raised: a KeyboardInterrupt that some library call swallows
    # (while the children start, say) must not leave `mfbo up` running without its stop.
    _STOP_REQUESTED.append(signum)
    raise KeyboardInterrupt


def cmd_up(args: argparse.Namespace) -> int:
    import faulthandler

    cluster = Cluster(args.host, args.port)
    # Ctrl-C and `kill PID` stop the children alike; `kill -USR1 PID` prints where every
    # thread of this process is (for a stop that seems to hang).
    _STOP_REQUESTED.clear()
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        cluster.start()
        if _STOP_REQUESTED:
            return 0
        print(
            f"mfbo is up at {cluster.url} (API docs at {cluster.url}/docs); Ctrl-C stops it",
            flush=True,
        )
        while not _STOP_REQUESTED and all(proc.poll() is None for proc in cluster.processes):
            time.sleep(0.5)
        if _STOP_REQUESTED:
            return 0
        dead = [p for p in cluster.processes if p.poll() is not None]
        print(f"`{' '.join(dead[0].args)}` exited with code {dead[0].returncode}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        # a second Ctrl-C while the children stop must not cut their stop short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("mfbo up: stopping the server and workers", file=sys.stderr, flush=True)
        cluster.stop()
        print("mfbo up: stopped", file=sys.stderr, flush=True)


def cmd_submit(args: argparse.Namespace) -> int:
    with MfboClient(args.url) as client:
        study = client.submit(Path(args.spec))
        print(f"submitted study {study['id']} ({study.get('name', '')})")
        if not args.wait:
            return 0
        study = _wait_with_progress(client, study["id"], args.timeout)
        _print_summary(study)
        return 0 if study["status"] == "completed" else 1


def cmd_status(args: argparse.Namespace) -> int:
    with MfboClient(args.url) as client:
        if args.id is not None:
            study = client.get(args.id)
            _print_summary(study)
            _print_running(client, study)
            return 0
        studies = client.list()
        if not studies:
            print("no studies")
        for study in studies:
            eff = study.get("best_efficiency")
            print(
                f"{study['id']:>5}  {study['status']:<10} {study.get('name', ''):<32} "
                f"{study.get('n_evaluations', 0):>5} evals"
                + (f"  best eta {eff:.4f}" if eff is not None else "")
            )
        return 0


def cmd_recommend(args: argparse.Namespace) -> int:
    with MfboClient(args.url) as client:
        pick = client.recommendation(args.id)
    if args.json:
        print(json.dumps(pick, indent=2))
        return 0
    if pick is None:
        print(f"study {args.id}: no recommendation yet (no baseline or no highest-fidelity result)")
        return 0
    yaw = ", ".join(f"{v:.2f}" for v in pick["x"])  # of the controlled turbines
    best = pick["best_observed"]
    if pick["method"] == "posterior":
        print(
            f"recommended controlled yaw [{yaw}] deg: surrogate eta {pick['efficiency']:.5f} +- "
            f"{pick['efficiency_std']:.5f} ({100 * (pick['efficiency'] - 1):+.3f} %), measured "
            f"{pick['observed_efficiency']:.5f} (evaluations {pick['evaluations']})"
        )
        print(
            f"largest observation: [{', '.join(f'{v:.2f}' for v in best['x'])}] deg at eta "
            f"{best['efficiency']:.5f} (a noisy maximum: biased up by being the largest)"
        )
        if pick.get("mirror"):
            image = [0.0] * len(pick["x"])
            for j, c in enumerate(pick["mirror"]):
                image[c] = -pick["x"][j]
            print(
                "the case is mirror-symmetric, and so is the surrogate: the image "
                f"[{', '.join(f'{v + 0.0:.2f}' for v in image)}] deg is as good"
            )
    else:
        print(
            f"recommended controlled yaw [{yaw}] deg: eta {pick['efficiency']:.5f} "
            "(the best evaluation)"
        )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    with MfboClient(args.url) as client:
        text = client.export(args.id, format=args.format)
    if args.output:
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    path = Path(args.document)
    if not path.is_file():
        print(f"mfbo import: no such file {path}", file=sys.stderr)
        return 2
    with MfboClient(args.url) as client:
        study = client.import_study(path)
        n = sum(f["succeeded"] + f["failed"] for f in study["fidelities"])
        print(
            f"imported study {study['id']} ({study['name']}) from {path}: {n} finished "
            f"evaluations, {study['status']}"
        )
        if args.resume and study["status"] == "paused":
            study = client.resume(study["id"])
            print(f"resumed study {study['id']}")
        elif study["status"] == "paused":
            print(f"run it with: mfbo resume {study['id']}")
    return 0


def cmd_steer(args: argparse.Namespace) -> int:
    with MfboClient(args.url) as client:
        study = getattr(client, args.command)(args.id)
    print(f"study {study['id']} ({study['name']}): {study['status']}")
    return 0


def cmd_run_local(args: argparse.Namespace) -> int:
    summary = _run_local(args.spec, args.seed)
    _print_local_summary(summary)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
        print(f"wrote {args.json}")
    return 0


def _run_local(spec_path: str | Path, seed: int | None) -> dict[str, Any]:
    from tqdm import tqdm

    from service.runner import run_local
    from service.spec import load_spec

    spec = load_spec(Path(spec_path))
    with tqdm(desc="run-local", unit="step", dynamic_ncols=True) as bar:

        def progress(line: str) -> None:
            bar.update(1)
            bar.set_postfix_str(line.rsplit(": ", 1)[-1][-60:])

        return run_local(spec, seed=seed, progress=progress)


def _print_local_summary(summary: dict[str, Any]) -> None:
    yaw = ", ".join(f"{v:.2f}" for v in summary["best_yaw_deg"])
    print(f"  best yaw [deg]: [{yaw}]")
    print(f"  best efficiency: {summary['best_efficiency']:.5f}")
    print(f"  gain: {summary['gain_percent']:+.3f} %")
    print(f"  evaluations: {summary['evaluations']}, converged: {summary['converged']}")


def cmd_demo(args: argparse.Namespace) -> int:
    from concurrent.futures import ThreadPoolExecutor

    import yaml

    from service.runner import run_local

    spec_path = Path(args.spec)
    if not spec_path.is_file():
        print(f"demo spec {spec_path} not found (run from the repository root)", file=sys.stderr)
        return 2
    spec = yaml.safe_load(spec_path.read_text())
    spec.setdefault("optimizer", {})["mode"] = "sequential"  # the paper's loop
    state = DEMO_DIR
    shutil.rmtree(state, ignore_errors=True)
    state.mkdir(parents=True)
    env = {
        "MFBO_DATABASE_URL": f"sqlite:///{(state / 'mfbo.sqlite3').resolve()}",
        "MFBO_BROKER_URL": f"sqla+sqlite:///{(state / 'broker.sqlite3').resolve()}",
        "MFBO_BEAT_SCHEDULE_PATH": str((state / "celerybeat-schedule").resolve()),
        "MFBO_LES_RUN_DIR": str((state / "les_runs").resolve()),
        "MFBO_LOCAL_KEY_PATH": str((state / "api-key").resolve()),
    }
    host = "127.0.0.1"
    port = args.port or free_port(host)
    started = time.monotonic()
    print(f"starting server and workers on {host}:{port} (state and logs in {state}/)")
    with ThreadPoolExecutor(max_workers=1) as pool:
        with Cluster(host, port, env=env, log_dir=state / "logs") as cluster:
            key = (state / "api-key").read_text().strip()  # made by the server's first start
            with MfboClient(cluster.url, api_key=key) as client:
                study = client.submit(spec)
                seed = study["seed"]
                print(
                    f"submitted {spec_path} as study {study['id']} (sequential, seed {seed}); "
                    f"meanwhile the same spec runs in-process (mfbo run-local {spec_path} "
                    f"--seed {seed})"
                )
                # The service is mostly waiting on messages: use the idle CPU for run-local.
                local_future = pool.submit(run_local, spec, seed)
                study = _wait_with_progress(client, study["id"], args.timeout)
                evaluations = client.evaluations(study["id"])
        print(f"service run took {time.monotonic() - started:.1f} s")
        _print_summary(study)
        if study["status"] != "completed":
            print(f"demo failed: study ended {study['status']}", file=sys.stderr)
            return 1
        local = local_future.result()
    print(f"run-local (in-process, seed {seed}):")
    _print_local_summary(local)
    diff = compare_with_local(study, evaluations, local)
    if diff["identical"]:
        print(
            f"service and run-local MATCH: the same {len(evaluations)} evaluations in the "
            "same order, the same best yaw and gain"
        )
    else:
        print(
            f"service and run-local trajectories differ from evaluation "
            f"{diff['first_difference']} on ({len(evaluations)} vs {len(local['history'])} "
            f"evaluations); best yaw differs by {diff.get('best_yaw_diff_deg', float('nan')):.3g}"
            f" deg, best eta by {diff.get('eta_rel_diff', float('nan')):.2g} (relative): "
            + ("the same optimum" if diff["same_optimum"] else "NOT the same optimum")
        )
    return 0 if diff["same_optimum"] else 1


def compare_with_local(
    study: dict[str, Any], evaluations: Sequence[dict[str, Any]], local: dict[str, Any]
) -> dict[str, Any]:
    """Compare a service study with a ``run_local`` summary of the same spec and seed.

    Args:
        study: the finished study (``GET /studies/{id}``).
        evaluations: its evaluations in id order (``GET /studies/{id}/evaluations``).
        local: the ``run_local`` summary (with its ``history`` in proposal order).

    Returns:
        ``identical`` (same fidelities and yaw, to 1e-9 deg, in the same order),
        ``first_difference`` (index of the first differing evaluation, or None),
        ``best_yaw_diff_deg`` (largest per-turbine difference of the best yaw [deg]),
        ``eta_rel_diff`` (relative difference of the best efficiencies), and ``same_optimum``
        (best yaw within the study's lambda and eta within 1e-4).
    """
    ours = [(e["fidelity"], e["x"]) for e in evaluations]
    theirs = [(r["fidelity"], r["x"]) for r in local["history"]]
    first = next(
        (
            i
            for i, (a, b) in enumerate(zip(ours, theirs, strict=False))
            if a[0] != b[0] or any(abs(u - v) > 1e-9 for u, v in zip(a[1], b[1], strict=True))
        ),
        None if len(ours) == len(theirs) else min(len(ours), len(theirs)),
    )
    best = study.get("best") or {}
    if not best or best.get("efficiency") is None:
        return {"identical": False, "first_difference": first, "same_optimum": False}
    yaw_diff = max(abs(a - b) for a, b in zip(best["yaw_deg"], local["best_yaw_deg"], strict=True))
    eta_diff = abs(best["efficiency"] - local["best_efficiency"]) / local["best_efficiency"]
    tolerance = study["spec"]["optimizer"]["tolerance_deg"]
    return {
        "identical": first is None,
        "first_difference": first,
        "best_yaw_diff_deg": yaw_diff,
        "eta_rel_diff": eta_diff,
        "same_optimum": yaw_diff <= tolerance and eta_diff <= 1e-4,
    }


# -- parser -----------------------------------------------------------------------------------
def _add_url(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url",
        default=None,
        help=f"server URL (default: $MFBO_URL, else {default_url()})",
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``mfbo`` argument parser: one sub-command per action, each with its own ``--help``."""
    parser = argparse.ArgumentParser(
        prog="mfbo",
        description="Multi-fidelity Bayesian optimisation of wind-farm yaw angles "
        "(FLORIS wake models + LES) as a service.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, func: Callable[[argparse.Namespace], int], help: str):
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        return p

    add("migrate", cmd_migrate, "Create or upgrade the database schema (Alembic) and exit.")

    p = add(
        "serve",
        cmd_serve,
        "Run the REST API server (FastAPI under uvicorn); upgrades the schema first.",
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on")
    p.add_argument("--port", type=int, default=8000, help="TCP port to listen on")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="API processes on this port (uvicorn workers); every one is safe beside the others",
    )
    p.add_argument(
        "--no-migrate",
        action="store_true",
        help="do not upgrade the schema at start (when a separate `mfbo migrate` does it)",
    )
    p.add_argument("--log-level", default="info", help="uvicorn log level")

    p = add("worker", cmd_worker, "Run a Celery worker that consumes one queue.")
    p.add_argument(
        "--queue",
        required=True,
        help="queue to consume: scheduler, or an evaluator's (floris, les, ...)",
    )
    p.add_argument("--concurrency", type=int, default=1, help="tasks at a time (prefork processes)")
    p.add_argument(
        "--pool",
        default=None,
        help="Celery pool (prefork, solo, threads); default: solo for a scheduler or batch "
        "(floris) worker with --concurrency 1 (no hand-off per task), prefork otherwise",
    )
    p.add_argument(
        "--beat",
        action="store_true",
        help="also run the periodic reconcile and harvest passes (in ONE process only)",
    )
    p.add_argument("--log-level", default="info", help="Celery log level")

    p = add(
        "up",
        cmd_up,
        "Run the server and one worker per queue (scheduler, floris, les) together; "
        "Ctrl-C stops them all. Uses the configured database and broker (embedded SQLite "
        "by default).",
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on")
    p.add_argument("--port", type=int, default=8000, help="TCP port to listen on")

    p = add(
        "keys",
        cmd_keys,
        "Create, list or revoke API keys in the configured database (server side). A user "
        "key sees and steers its owner's studies only; a worker key only claims and reports "
        "evaluations; an admin key does everything.",
    )
    p.add_argument("action", choices=("create", "list", "revoke"), help="what to do")
    p.add_argument("id", nargs="?", type=int, default=None, help="key id (revoke)")
    p.add_argument(
        "--scope", choices=("user", "worker", "admin"), default="user", help="the key's scope"
    )
    p.add_argument("--owner", default=None, help="the user the key acts for (create)")
    p.add_argument("--name", default=None, help="a label (default: owner-scope-xxxxxx)")

    p = add("submit", cmd_submit, "Submit a study spec (YAML or JSON file) to a server.")
    p.add_argument("spec", help="path to the study spec")
    p.add_argument("--wait", action="store_true", help="follow with a progress bar until done")
    p.add_argument("--timeout", type=float, default=None, help="give up waiting after N s")
    _add_url(p)

    p = add("status", cmd_status, "List studies, or show one study's summary.")
    p.add_argument("id", nargs="?", type=int, default=None, help="study id (omit to list)")
    _add_url(p)

    p = add(
        "recommend",
        cmd_recommend,
        "The yaw set to use: for a noisy highest fidelity (LES), the evaluated point the "
        "study's surrogate ranks highest (its largest observation is biased up by being the "
        "largest of noisy runs), else the best evaluation. Fits the surrogate (seconds).",
    )
    p.add_argument("id", type=int, help="study id")
    p.add_argument("--json", action="store_true", help="print the answer as JSON")
    _add_url(p)

    p = add("export", cmd_export, "Export a study's evaluations as CSV or JSON.")
    p.add_argument("id", type=int, help="study id")
    p.add_argument("--format", choices=("csv", "json"), default="csv", help="output format")
    p.add_argument("-o", "--output", default=None, help="write to FILE instead of stdout")
    _add_url(p)

    p = add(
        "import",
        cmd_import,
        "Import a study from a JSON export (`mfbo export ID --format json`, from this or "
        "another server): same spec, seed, evaluations and engine state; it comes back "
        "paused, or running with --resume.",
    )
    p.add_argument("document", help="path to the exported JSON document")
    p.add_argument("--resume", action="store_true", help="resume it at once (runs evaluations)")
    _add_url(p)

    for name, text in (
        ("pause", "Pause a running study: what is running finishes, nothing new is proposed."),
        ("resume", "Resume a paused (or imported) study where it stopped."),
        ("cancel", "Cancel a study for good; its queued evaluations are dropped."),
    ):
        p = add(name, cmd_steer, text)
        p.add_argument("id", type=int, help="study id")
        _add_url(p)

    p = add("run-local", cmd_run_local, "Run a whole study in this process (no server).")
    p.add_argument("spec", help="path to the study spec")
    p.add_argument("--seed", type=int, default=None, help="override the spec's seed")
    p.add_argument("--json", default=None, metavar="OUT", help="write the summary to OUT")

    p = add(
        "demo",
        cmd_demo,
        "Start server and workers on a fresh embedded state under var/demo, run the two-turbine "
        "Gauss -> GCH study through the API, compare with run-local, stop everything.",
    )
    p.add_argument("--spec", default=str(DEMO_SPEC), help="study spec to run")
    p.add_argument("--port", type=int, default=None, help="API port (default: a free one)")
    p.add_argument("--timeout", type=float, default=240.0, help="give up after N s")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command; errors from the server become a one-line message."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MfboError as exc:
        print(f"mfbo {args.command}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
