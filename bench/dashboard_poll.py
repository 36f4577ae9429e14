"""Dashboard page load and poll cost on a study of 1000 evaluations.

A Horns Rev row study (10 turbines, GCH) is made in this process with 999 initial points plus
the zero-yaw baseline, all evaluated by the FLORIS evaluator in one batch, and one scheduler
step (a surrogate fit and a proposal: the snapshot the surrogate slice is drawn from). Then a
real server (``mfbo serve``, no workers) serves it and this measures:

- the first poll (``after=0``: every evaluation) and a steady poll (nothing changed): bytes,
  the handler's time (its ``Server-Timing`` header) and the round trip over loopback;
- a poll right after the study changed (pause): the summary recomputed over 1000 rows;
- the surrogate slice and the best configuration (flow field): time until ready;
- in headless Chromium (if installed): time from opening the study page to the convergence
  plot holding every point, and to the surrogate and flow plots.

Usage: ``python bench/dashboard_poll.py [--evaluations 1000] [--json FILE]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import yaml
from sqlalchemy import select

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service import scheduler  # noqa: E402
from service.auth import create_key  # noqa: E402
from service.cli import Cluster, free_port  # noqa: E402
from service.db import dispose_engines, session_scope, upgrade_database  # noqa: E402
from service.evaluations import claim, record_result  # noqa: E402
from service.evaluators import get_evaluator  # noqa: E402
from service.models import Evaluation  # noqa: E402
from service.spec import load_spec, parsed_spec  # noqa: E402


def make_study(url: str, n: int) -> int:
    """A study with ``n`` succeeded evaluations and one scheduler step applied."""
    spec = yaml.safe_load((ROOT / "cases" / "horns_rev_row.yaml").read_text())
    spec["name"] = f"bench-{n}"
    spec["fidelities"][0]["initial_points"] = n - 1  # + the zero-yaw baseline
    spec["optimizer"]["max_evaluations"] = {"gch": n + 100}
    upgrade_database(url)
    with session_scope(url) as session:
        study = scheduler.create_study(session, load_spec(spec))
        scheduler.start_study(session, study)
        study_id = study.id
    with session_scope(url) as session:
        rows = list(session.scalars(select(Evaluation).where(Evaluation.study_id == study_id)))
        study_spec = parsed_spec(rows[0].study.spec)
        for row in rows:
            claim(session, row.id, "bench")
        results = get_evaluator("floris").evaluate(
            study_spec, study_spec.fidelities[0], np.array([r.yaw for r in rows])
        )
        for row, result in zip(rows, results, strict=True):
            record_result(session, row.id, "bench", result.turbine_powers, result.wall_time, 0.5)
    started = time.perf_counter()
    with session_scope(url) as session:
        scheduler.advance(session, study_id)
    print(
        f"made study {study_id}: {n} evaluations, one step in {time.perf_counter() - started:.1f} s"
    )
    return study_id


def timed_get(client: httpx.Client, path: str, **params: Any) -> tuple[httpx.Response, float]:
    started = time.perf_counter()
    response = client.get(path, params=params)
    response.raise_for_status()
    return response, 1000 * (time.perf_counter() - started)


def server_ms(response: httpx.Response) -> float:
    return float(response.headers["server-timing"].split("dur=")[1])


def wait_ready(client: httpx.Client, path: str, timeout_s: float = 300.0) -> float:
    started = time.perf_counter()
    while not client.get(path).json()["ready"]:
        if time.perf_counter() - started > timeout_s:
            raise TimeoutError(f"{path} not ready in {timeout_s} s")
        time.sleep(0.05)
    return time.perf_counter() - started


def browser_times(url: str, key: str, study_id: int, n: int) -> dict[str, float] | None:
    """Seconds from opening the study page to its plots (``n`` succeeded evaluations and the
    one queued proposal)."""
    chromium = shutil.which("chromium")
    if chromium is None:
        print("chromium not installed: no browser timings")
        return None
    from playwright.sync_api import sync_playwright

    points = """() => { const d = document.getElementById('plot-convergence');
      return d && d.data ? d.data.filter(t => t.mode === 'markers')
        .reduce((k, t) => k + t.x.length, 0) : 0; }"""
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        # the key as the page keeps it once typed in (localStorage)
        page.add_init_script(f"localStorage.setItem('mfbo.apiKey', {json.dumps(key)})")
        started = time.perf_counter()
        page.goto(f"{url}/#/study/{study_id}")
        page.wait_for_function(f"({points})() >= {n}", timeout=120_000)
        first_plot = time.perf_counter() - started
        page.wait_for_function(
            "() => document.getElementById('plot-surrogate').data?.length > 3", timeout=120_000
        )
        surrogate = time.perf_counter() - started
        page.wait_for_function(
            "() => document.getElementById('plot-flow').data?.[0]?.type === 'heatmap'",
            timeout=120_000,
        )
        flow = time.perf_counter() - started
        rows = page.locator("#evaluations tbody tr").count()
        browser.close()
    assert rows == n + 1, f"the evaluation table has {rows} rows, expected {n + 1}"
    return {"first_plot_s": first_plot, "surrogate_plot_s": surrogate, "flow_plot_s": flow}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--polls", type=int, default=50, help="steady polls to time")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    args = parser.parse_args()
    n = args.evaluations
    with tempfile.TemporaryDirectory(prefix="mfbo-dash-bench-") as tmp:
        state = Path(tmp)
        url = f"sqlite:///{state / 'mfbo.sqlite3'}"
        study_id = make_study(url, n)
        env = {
            "MFBO_DATABASE_URL": url,
            "MFBO_BROKER_URL": f"sqla+sqlite:///{state / 'broker.sqlite3'}",
            "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
        }
        with session_scope(url) as session:
            key = create_key(session, scope="admin", owner="bench")[1]
        headers = {"Authorization": f"Bearer {key}"}
        dispose_engines()
        cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state, queues=())
        with cluster, httpx.Client(base_url=cluster.url, timeout=120, headers=headers) as client:
            poll = f"/api/v1/dashboard/studies/{study_id}/poll"
            first, first_rt = timed_get(client, poll, after=0)
            body = first.json()
            assert len(body["evaluations"]) == n + 1, len(body["evaluations"])  # + the proposal
            cursor, state_key = body["cursor"], body["state"]
            steady = [
                timed_get(client, poll, after=cursor, state=state_key) for _ in range(args.polls)
            ]
            client.post(f"/api/v1/studies/{study_id}/pause").raise_for_status()
            changed, changed_rt = timed_get(client, poll, after=cursor, state=state_key)
            assert changed.json()["summary"] is not None
            client.post(f"/api/v1/studies/{study_id}/resume").raise_for_status()
            surrogate_s = wait_ready(client, f"/api/v1/dashboard/studies/{study_id}/surrogate")
            best_s = wait_ready(client, f"/api/v1/dashboard/studies/{study_id}/best")
            # a fresh server for the browser: its page load includes the summary and plots
        cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state, queues=())
        with cluster:
            browser = browser_times(cluster.url, key, study_id, n)
    figures: dict[str, Any] = {
        "evaluations": n,
        "first_poll": {
            "bytes": len(first.content),
            "server_ms": server_ms(first),
            "round_trip_ms": first_rt,
        },
        "steady_poll": {
            "bytes": statistics.median(len(r.content) for r, _ in steady),
            "server_ms": statistics.median(server_ms(r) for r, _ in steady),
            "round_trip_ms": statistics.median(rt for _, rt in steady),
        },
        "poll_after_change": {
            "bytes": len(changed.content),
            "server_ms": server_ms(changed),
            "round_trip_ms": changed_rt,
        },
        "surrogate_ready_s": surrogate_s,
        "best_ready_s": best_s,
        "browser": browser,
    }
    print(json.dumps(figures, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
