"""The dashboard's endpoints: pages and offline assets, incremental polls, and plot data
computed once per study state (against the engine and FLORIS they come from)."""

from __future__ import annotations

import re
import shutil
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from les_solver.io import write_hub_slice
from service.api.dashboard_data import PlotCache, _les_hub_slice
from service.db import session_scope
from service.evaluations import claim, record_result
from service.evaluators.floris import build_model, turbine_powers
from service.models import Evaluation
from tests.dashboard.conftest import case, make_key, new_study

pytestmark = [pytest.mark.unit, pytest.mark.timeout(300)]


def wait_ready(client: TestClient, path: str, timeout_s: float = 120.0) -> dict[str, Any]:
    """Poll a background-computed endpoint until its answer is ready (a condition, with a
    deadline; the computation runs on the server's thread)."""
    deadline = time.monotonic() + timeout_s
    while True:
        answer = client.get(path).json()
        if answer["ready"]:
            return answer
        assert time.monotonic() < deadline, f"{path} not ready in {timeout_s} s: {answer}"
        time.sleep(0.05)


def test_pages_and_assets_are_local(app_env: dict[str, Any]) -> None:
    client = app_env["client"]
    index = client.get("/")
    assert index.status_code == 200 and "text/html" in index.headers["content-type"]
    for src in re.findall(r'(?:src|href)="([^"#]+)"', index.text):
        assert src.startswith("/"), f"the dashboard loads {src} from elsewhere"
        assert client.get(src).status_code == 200, src
    assert "Plotly" in client.get("/dashboard/vendor/plotly.min.js").text[:20000]
    for page in ("/docs", "/redoc"):
        html = client.get(page).text
        assert not re.search(r"https?://", html), f"{page} refers to the internet"
        for src in re.findall(r'(?:src|href)="([^"]+)"', html):
            assert client.get(src).status_code == 200, (page, src)
    assert client.get("/dashboard/../app.py").status_code == 404
    assert client.get("/dashboard/nothing.js").status_code == 404
    # the data endpoints are documented with the API, the pages are not
    paths = client.get("/openapi.json").json()["paths"]
    assert "/api/v1/dashboard/studies/{study_id}/poll" in paths
    assert "/" not in paths and "/docs" not in paths


def test_data_needs_a_key_and_a_user_sees_only_their_own(app_env: dict[str, Any]) -> None:
    url, app = app_env["url"], app_env["app"]
    alices = new_study(url, case("two_turbines_mf.yaml"), owner="alice").study_id
    bobs = new_study(url, case("two_turbines_mf.yaml"), owner="bob").study_id
    study_paths = [f"/api/v1/dashboard/studies/{alices}/{p}" for p in ("poll", "surrogate", "best")]
    anonymous = TestClient(app)
    for path in ["/api/v1/dashboard/studies", "/api/v1/dashboard/cases", *study_paths]:
        assert anonymous.get(path).status_code == 401, path
    assert anonymous.get("/").status_code == 200  # the pages hold no data
    alice = TestClient(app, headers={"Authorization": f"Bearer {make_key(url, 'user', 'alice')}"})
    bob = TestClient(app, headers={"X-API-Key": make_key(url, "user", "bob")})
    worker = TestClient(app, headers={"X-API-Key": make_key(url, "worker", "alice")})
    assert [s["id"] for s in alice.get("/api/v1/dashboard/studies").json()] == [alices]
    assert [s["id"] for s in bob.get("/api/v1/dashboard/studies").json()] == [bobs]
    admin = app_env["client"].get("/api/v1/dashboard/studies").json()
    assert {s["id"] for s in admin} == {alices, bobs}
    for path in study_paths:
        assert alice.get(path).status_code == 200, path
        assert bob.get(path).status_code == 404, path  # not even known to exist
        assert worker.get(path).status_code == 403, path


def test_cases_lists_the_shipped_specs(app_env: dict[str, Any]) -> None:
    cases = app_env["client"].get("/api/v1/dashboard/cases").json()
    by_file = {c["file"]: c for c in cases}
    assert by_file["two_turbines_mf.yaml"]["spec"]["fidelities"][1]["name"] == "gch"
    # each one is a spec the API takes as it is
    created = app_env["client"].post("/api/v1/studies", json=by_file["horns_rev_row.yaml"]["spec"])
    assert created.status_code == 201, created.text


def test_poll_is_incremental_and_its_summary_is_the_study_view(app_env: dict[str, Any]) -> None:
    client, url = app_env["client"], app_env["url"]
    driver = new_study(url, case("two_turbines_mf.yaml"))
    base = f"/api/v1/dashboard/studies/{driver.study_id}/poll"
    first = client.get(base).json()
    n0 = len(first["evaluations"])
    assert n0 == 10 and first["cursor"] == 0  # 6 + 3 initial + baseline, all queued
    assert first["summary"]["status"] == "running"
    driver.run_queued()
    driver.step()
    second = client.get(base, params={"after": first["cursor"], "state": first["state"]}).json()
    assert second["state"] != first["state"] and second["summary"] is not None
    assert [e["id"] for e in second["evaluations"]] == list(range(1, n0 + 2))
    assert second["cursor"] == n0  # the new proposal is still queued
    # nothing changed: no summary, only the one evaluation that may still change
    third = client.get(base, params={"after": second["cursor"], "state": second["state"]}).json()
    assert third["summary"] is None and [e["id"] for e in third["evaluations"]] == [n0 + 1]
    # the summary is the study view's numbers (best, gain, convergence)
    detail = client.get(f"/api/v1/studies/{driver.study_id}").json()
    for key in ("best", "gain_percent", "baseline_power", "fidelities", "status"):
        assert second["summary"][key] == detail[key], key
    assert second["convergence"] == detail["convergence"]
    assert second["summary"]["cost"]["core_seconds"] == pytest.approx(n0)  # 1 core-s each


def test_summary_is_computed_once_per_state(app_env: dict[str, Any]) -> None:
    client, url = app_env["client"], app_env["url"]
    driver = new_study(url, case("two_turbines_mf.yaml"))
    client.get(f"/api/v1/dashboard/studies/{driver.study_id}/poll")
    summaries = app_env["app"].state.dashboard_summaries
    before = summaries.computed
    for _ in range(5):
        client.get(f"/api/v1/dashboard/studies/{driver.study_id}/poll")
        client.get("/api/v1/dashboard/studies")
    assert summaries.computed == before
    client.post(f"/api/v1/studies/{driver.study_id}/pause")
    listed = client.get("/api/v1/dashboard/studies").json()
    assert listed[0]["status"] == "paused" and summaries.computed == before + 1


def test_surrogate_slice_is_the_engines_model(app_env: dict[str, Any]) -> None:
    client, url = app_env["client"], app_env["url"]
    driver = new_study(url, case("two_turbines_mf.yaml"))
    path = f"/api/v1/dashboard/studies/{driver.study_id}/surrogate"
    assert client.get(path).json() == {"ready": True, "state": None, "data": None}
    driver.run_queued()
    proposal = driver.step()
    data = wait_ready(client, path)["data"]
    assert "error" not in data, data
    assert data["acquisition_kind"] == "MFUCB" and [lv["name"] for lv in data["levels"]] == [
        "gauss",
        "gch",
    ]
    # deterministic FLORIS data: each level's mean goes through its observations
    x = np.array(data["x"])
    for level in data["levels"]:
        for obs in (o for o in data["observations"] if o["fidelity"] == level["name"]):
            assert np.interp(obs["x"], x, level["mean"]) == pytest.approx(obs["y"], rel=2e-3)
    # the next point marked is the step's proposal, near the acquisition's maximum
    assert data["next"]["evaluation_id"] == proposal[0]
    best_x = x[int(np.argmax(data["acquisition"]))]
    assert abs(data["next"]["x"][0] - best_x) <= 2 * (x[1] - x[0])
    # the same state gives the cached answer; a new step a new one
    plots = app_env["app"].state.dashboard_plots
    done = plots.computed
    assert client.get(path).json()["data"] == data and plots.computed == done
    driver.step()
    assert wait_ready(client, path)["state"] == data["iteration"] + 1


def test_surrogate_slice_in_the_finishing_phase_shows_its_acquisition(
    app_env: dict[str, Any],
) -> None:
    """After lambda the engine maximises mu_M + finish_beta sigma_M: the slice shows that, and
    the last proposal is at its maximum."""
    client, url = app_env["client"], app_env["url"]
    driver = new_study(url, case("two_turbines_mf.yaml"))
    driver.until(10_000)  # to the end (lambda, then a finishing point)
    assert client.get(f"/api/v1/studies/{driver.study_id}").json()["status"] == "completed"
    data = wait_ready(client, f"/api/v1/dashboard/studies/{driver.study_id}/surrogate")["data"]
    assert data["acquisition_kind"].startswith("UCB, finishing"), data["acquisition_kind"]
    assert data["next"]["fidelity"] == "gch"
    x = np.array(data["x"])
    best_x = x[int(np.argmax(data["acquisition"]))]
    assert abs(data["next"]["x"][0] - best_x) <= 2 * (x[1] - x[0])


def test_best_configuration_is_floris_at_the_best_yaw(app_env: dict[str, Any]) -> None:
    client, url = app_env["client"], app_env["url"]
    driver = new_study(url, case("two_turbines_mf.yaml"))
    driver.until(14)
    data = wait_ready(client, f"/api/v1/dashboard/studies/{driver.study_id}/best")["data"]
    detail = client.get(f"/api/v1/studies/{driver.study_id}").json()
    assert data["evaluation_id"] == detail["best"]["evaluation_id"]
    yaw = np.array(detail["best"]["yaw_deg"])
    fm = build_model("nrel_5MW", (0.0, 882.0), (0.0, 0.0), "gch")
    p = turbine_powers(fm, np.stack([yaw, 0 * yaw]), 8.2, 270.0, 0.086)
    gch = next(f for f in data["fidelities"] if f["name"] == "gch")
    assert gch["efficiency"] == pytest.approx(p[0] / p[1], rel=1e-4)
    flow = data["flow"]
    u = np.array(flow["u"])
    assert flow["fidelity"] == "gch" and u.shape == (len(flow["y"]), len(flow["x"]))
    # the wake: slower than the free stream downstream of the first rotor, free upstream
    row = int(np.argmin(np.abs(np.array(flow["y"]))))
    xs = np.array(flow["x"])
    assert u[row, np.argmin(np.abs(xs - 5 * 126))] < 0.8 * 8.2
    assert u[row, 0] == pytest.approx(8.2, rel=1e-3)


def test_best_configuration_shows_the_les_runs_mean_slice(app_env: dict[str, Any]) -> None:
    """An LES highest fidelity: its per-turbine efficiency comes from the stored runs at the
    best yaw and at zero yaw, and the flow from the best run's hub_slice.npz (written here
    as the LES worker's run would; the solver itself is tested in tests/les*)."""
    client, url, runs = app_env["client"], app_env["url"], Path(app_env["les_run_dir"])
    driver = new_study(url, case("two_turbines_les.yaml"))
    fm = build_model("nrel_5MW", (0.0, 882.0), (0.0, 0.0), "gch")
    with session_scope(url) as session:
        rows = list(session.scalars(select(Evaluation).where(Evaluation.fidelity == "les")))
        for k, row in enumerate(rows):
            claim(session, row.id, "les-worker")
            run_dir = runs / f"run-{k}"
            run_dir.mkdir(parents=True)
            row.handle = {"run_dir": str(run_dir), "pid": 1, "host": "here"}
            u = np.full((1, 30, 12), 8.0 + k)  # (yaw sets, nx, ny): one value per run
            write_hub_slice(
                run_dir / "hub_slice.npz",
                x=np.linspace(0, 2000, 30),
                y=np.linspace(-400, 400, 12),
                z=90.0,
                u=u,
                v=0 * u,
                w=0 * u,
                yaw_deg=np.array([row.yaw]),
            )
            powers = turbine_powers(fm, np.array([row.yaw]), 8.2, 270.0, 0.086)[0]
            record_result(session, row.id, "les-worker", list(powers * 1.1), 10.0, 100.0)
    driver.run_queued()  # the GCH initial points (the FLORIS evaluator)
    data = wait_ready(client, f"/api/v1/dashboard/studies/{driver.study_id}/best")["data"]
    detail = client.get(f"/api/v1/studies/{driver.study_id}").json()
    best = next(r for r in rows if r.id == detail["best"]["evaluation_id"])
    k = rows.index(best)
    les = data["les_flow"]
    assert les["fidelity"] == "les" and les["height"] == 90.0
    assert np.array(les["u"]).shape == (12, 30) and np.all(np.array(les["u"]) == 8.0 + k)
    zero = next(r for r in rows if not any(r.yaw))
    p_best = turbine_powers(fm, np.array([best.yaw, zero.yaw]), 8.2, 270.0, 0.086)
    by_name = {f["name"]: f["efficiency"] for f in data["fidelities"]}
    assert by_name["les"] == pytest.approx(p_best[0] / p_best[1], rel=1e-4)
    # a run folder outside the LES run folder is never read
    outside = Path(app_env["les_run_dir"]).parent / "elsewhere"
    shutil.copytree(runs / f"run-{k}", outside)
    assert _les_hub_slice({"run_dir": str(outside)}, np.array(best.yaw), runs) is None
    assert _les_hub_slice({"run_dir": str(runs / "../elsewhere")}, np.array(best.yaw), runs) is None
    assert _les_hub_slice({"run_dir": str(runs / f"run-{k}")}, np.array(best.yaw), runs)


def test_plot_cache_never_waits_and_skips_states_that_went_by() -> None:
    cache = PlotCache()
    release = threading.Event()
    ran: list[int] = []

    def compute(state: int) -> dict[str, Any]:
        if state == 1:
            assert release.wait(30)
        ran.append(state)
        return {"state": state}

    assert cache.get("k", 1, lambda: compute(1)) == (None, False)  # started, not waited for
    assert cache.get("k", 2, lambda: compute(2)) == (None, False)
    assert cache.get("k", 3, lambda: compute(3)) == (None, False)  # 2 is skipped
    release.set()
    deadline = time.monotonic() + 30
    while cache.get("k", 3, lambda: compute(3)) != ({"state": 3}, True):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert ran == [1, 3]
    # a stale answer is the newest earlier result
    assert cache.get("k", 4, lambda: compute(4))[0] == {"state": 3}
    failing = cache.get("bad", 1, lambda: 1 / 0)
    assert failing == (None, False)
    while not cache.get("bad", 1, lambda: 1 / 0)[1]:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert "ZeroDivisionError" in cache.get("bad", 1, lambda: {})[0]["error"]
    cache.shutdown()
