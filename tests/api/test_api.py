"""The REST API over real HTTP: bad input gets a 4xx that says what and where, and nothing is
ever stored twice; the ask/tell path, export, metrics and OpenAPI."""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import Engine, text

from service import cli
from service.client import MfboClient, MfboError

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.integration

API = "/api/v1"


def count(db: Engine, table: str) -> int:
    with db.connect() as connection:
        return connection.execute(text(f"SELECT count(*) FROM {table}")).scalar_one()


def row(db: Engine, evaluation_id: int) -> dict[str, Any]:
    with db.connect() as connection:
        return dict(
            connection.execute(
                text("SELECT * FROM evaluations WHERE id = :id"), {"id": evaluation_id}
            )
            .mappings()
            .one()
        )


def request(
    server: dict[str, str], method: str, path: str, key: str = "admin", **kwargs: Any
) -> httpx.Response:
    """A raw request with the server's ``key`` key (``admin``, ``alice``, ``bob``, ``worker``)."""
    headers = {"Authorization": f"Bearer {server[key + '_key']}", **kwargs.pop("headers", {})}
    return httpx.request(method, server["url"] + API + path, timeout=60, headers=headers, **kwargs)


def post(server: dict[str, str], path: str, **kwargs: Any) -> httpx.Response:
    return request(server, "POST", path, **kwargs)


@pytest.fixture
def study(client: MfboClient, spec: dict[str, Any]) -> dict[str, Any]:
    return client.submit(spec)


# -- malformed specs --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "content_type", "status", "path", "words"),
    [
        ("name: [unclosed\n", "application/yaml", 422, "spec", "not valid YAML"),
        ('{"name": ', "application/json", 422, "body", "not valid JSON"),
        ('"cases/two_turbines.yaml"', "application/json", 422, "spec", "expected a mapping"),
        ("name: x\n", "text/plain", 415, "headers.content-type", "unsupported Content-Type"),
        ("", "application/json", 422, "body", "empty request body"),
    ],
)
def test_unreadable_spec_is_4xx_and_stores_nothing(
    server: dict[str, str],
    db: Engine,
    body: str,
    content_type: str,
    status: int,
    path: str,
    words: str,
) -> None:
    before = count(db, "studies")
    response = post(server, "/studies", content=body, headers={"Content-Type": content_type})
    assert response.status_code == status, response.text
    error = response.json()
    assert words in error["message"]
    assert error["problems"][0]["path"] == path
    assert count(db, "studies") == before


@pytest.mark.parametrize(
    ("change", "path", "words"),
    [
        (
            lambda s: s["fidelities"][1].update(wake_model="gausss"),
            "fidelities[1].wake_model",
            "unknown FLORIS wake model 'gausss'; expected one of jensen, gauss, gch",
        ),
        (lambda s: s["controls"].update(yaw_bound=120.0), "controls.yaw_bound", "90"),
        (lambda s: s["farm"].update(layout_x=[]), "farm.layout_x", "at least 1 item"),
        (lambda s: s["inflow"].update(wind_speed=float("nan")), "inflow.wind_speed", "finite"),
        (lambda s: s.update(colour="blue"), "colour", "unknown key"),
        (lambda s: s.pop("fidelities"), "fidelities", "required"),
    ],
)
def test_invalid_spec_names_the_field(
    client: MfboClient, db: Engine, spec: dict[str, Any], change: Any, path: str, words: str
) -> None:
    change(spec)
    before = count(db, "studies"), count(db, "evaluations")
    with pytest.raises(MfboError) as info:
        client.submit(spec)
    assert info.value.status_code == 422
    detail = info.value.detail
    assert detail["error"] == "invalid_spec"
    paths = [p["path"] for p in detail["problems"]]
    assert f"spec.{path}" in paths, paths
    message = next(p["message"] for p in detail["problems"] if p["path"] == f"spec.{path}")
    assert words in message
    assert path in info.value.message
    assert (count(db, "studies"), count(db, "evaluations")) == before


def test_yaml_and_json_bodies_create_the_same_study(
    server: dict[str, str], client: MfboClient, spec: dict[str, Any]
) -> None:
    from service.spec import load_spec

    yaml_text = load_spec(spec).to_yaml()
    by_yaml = post(
        server, "/studies", content=yaml_text, headers={"Content-Type": "application/yaml"}
    )
    by_json = post(server, "/studies", json=spec)
    assert by_yaml.status_code == by_json.status_code == 201
    a, b = by_yaml.json(), by_json.json()
    assert a["id"] != b["id"]
    assert a["spec"] == b["spec"]
    assert a["status"] == "running"
    # The initial design (6 gauss + 3 gch) plus the zero-yaw gch baseline, all queued.
    counts = {f["name"]: f["queued"] for f in a["fidelities"]}
    assert counts == {"gauss": 6, "gch": 4}
    ev_a = [(e["fidelity"], e["x"]) for e in client.evaluations(a["id"])]
    ev_b = [(e["fidelity"], e["x"]) for e in client.evaluations(b["id"])]
    assert ev_a == ev_b  # same spec and seed: the same design
    assert ("gch", [0.0]) in ev_a


# -- unknown ids ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/studies/999999"),
        ("POST", "/studies/999999/pause"),
        ("POST", "/studies/999999/resume"),
        ("POST", "/studies/999999/cancel"),
        ("DELETE", "/studies/999999"),
        ("GET", "/studies/999999/evaluations"),
        ("GET", "/studies/999999/export?format=csv"),
    ],
)
def test_unknown_study_is_404(server: dict[str, str], method: str, path: str) -> None:
    response = request(server, method, path)
    assert response.status_code == 404
    assert response.json()["message"] == "study 999999 does not exist"
    assert response.json()["error"] == "not_found"


def test_unknown_study_claim_and_unknown_evaluation_are_404(server: dict[str, str]) -> None:
    claim = post(server, "/studies/999999/claims", json={"fidelity": "gch", "worker": "w"})
    assert claim.status_code == 404
    assert "study 999999" in claim.json()["message"]
    for path in ("/evaluations/999999/result", "/evaluations/999999/heartbeat"):
        body = (
            {"worker": "w", "turbine_powers": [1.0, 2.0]} if "result" in path else {"worker": "w"}
        )
        response = post(server, path, json=body)
        assert response.status_code == 404
        assert response.json()["message"] == "evaluation 999999 does not exist"
    assert request(server, "GET", "/evaluations/999999").status_code == 404


def test_non_integer_id_names_the_parameter(server: dict[str, str]) -> None:
    response = request(server, "GET", "/studies/abc")
    assert response.status_code == 422
    assert response.json()["problems"][0]["path"] == "path.study_id"


# -- the ask/tell path ------------------------------------------------------------------------
def test_result_for_a_queued_evaluation_is_409_and_stores_nothing(
    client: MfboClient, db: Engine, study: dict[str, Any]
) -> None:
    queued = client.evaluations(study["id"])[0]
    with pytest.raises(MfboError) as info:
        client.result(queued["id"], "w", [1.0e6, 1.0e6])
    assert info.value.status_code == 409
    assert f"evaluation {queued['id']}" in info.value.message
    assert "not running" in info.value.message
    stored = row(db, queued["id"])
    assert stored["status"] == "queued"
    assert stored["turbine_powers"] is None and stored["farm_power"] is None


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_powers_are_422_and_the_lease_is_kept(
    server: dict[str, str], client: MfboClient, db: Engine, study: dict[str, Any], bad: str
) -> None:
    claimed = client.claim(study["id"], "gch", "evaluator-a", lease_s=60)
    body = f'{{"worker": "evaluator-a", "turbine_powers": [1.5e6, {bad}]}}'
    response = post(
        server,
        f"/evaluations/{claimed['id']}/result",
        content=body,
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422
    problem = response.json()["problems"][0]
    assert problem["path"] == "turbine_powers"
    assert "finite" in problem["message"] and "turbine 1" in problem["message"]
    stored = row(db, claimed["id"])
    assert stored["status"] == "running" and stored["worker"].endswith("/evaluator-a")
    assert stored["turbine_powers"] is None


def test_a_second_result_is_refused_and_the_first_is_kept(
    client: MfboClient, db: Engine, study: dict[str, Any]
) -> None:
    claimed = client.claim(study["id"], "gauss", "evaluator-a", lease_s=60)
    assert claimed["status"] == "running" and claimed["attempts"] == 1
    first = client.result(claimed["id"], "evaluator-a", [2.0e6, 1.0e6], wall_time=0.5)
    assert first["status"] == "succeeded" and first["farm_power"] == 3.0e6
    for worker in ("evaluator-a", "evaluator-b"):
        with pytest.raises(MfboError) as info:
            client.result(claimed["id"], worker, [9.0e6, 9.0e6])
        assert info.value.status_code == 409
        assert "already succeeded" in info.value.message
    with pytest.raises(MfboError, match="already succeeded"):
        client.heartbeat(claimed["id"], "evaluator-a")
    stored = row(db, claimed["id"])
    powers = stored["turbine_powers"]  # text on SQLite, decoded JSON on PostgreSQL
    assert (json.loads(powers) if isinstance(powers, str) else powers) == [2.0e6, 1.0e6]
    assert stored["farm_power"] == 3.0e6 and stored["attempts"] == 1


def test_a_heartbeat_keeps_the_progress_it_reports(
    client: MfboClient, db: Engine, study: dict[str, Any]
) -> None:
    claimed = client.claim(study["id"], "gauss", "evaluator-a", lease_s=60)
    assert claimed["progress"] is None
    beat = client.heartbeat(
        claimed["id"], "evaluator-a", progress={"phase": "averaging", "fraction": 0.4}
    )
    assert beat["progress"] == {"phase": "averaging", "fraction": 0.4}
    again = client.heartbeat(claimed["id"], "evaluator-a")  # a beat without any keeps it
    assert again["progress"] == {"phase": "averaging", "fraction": 0.4}
    listed = {e["id"]: e for e in client.evaluations(study["id"])}
    assert listed[claimed["id"]]["progress"]["fraction"] == 0.4
    # `mfbo status ID` lists it with its progress
    out = io.StringIO()
    cli._print_running(client, client.get(study["id"]), out)
    assert f"evaluation {claimed['id']} (gauss" in out.getvalue()
    assert "/evaluator-a: " in out.getvalue()  # held as <key name>/<worker>
    assert out.getvalue().rstrip().endswith(": averaging 40 %"), out.getvalue()
    with pytest.raises(MfboError) as info:
        client.heartbeat(claimed["id"], "evaluator-a", progress={"log": "x" * 100_000})
    assert info.value.status_code == 413 and "progress is" in info.value.message


def test_the_example_evaluators_heartbeat_sends_its_runs_status(
    client: MfboClient, study: dict[str, Any], tmp_path: Any
) -> None:
    """examples/external_evaluator.py: the heartbeat thread sends the run's status.json."""
    import importlib.util
    import time
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "external_evaluator.py"
    module_spec = importlib.util.spec_from_file_location("external_evaluator", path)
    example = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(example)
    claimed = client.claim(study["id"], "gauss", "evaluator-c", lease_s=60)
    status = tmp_path / "status.json"
    status.write_text(json.dumps({"phase": "spinup", "fraction": 0.1}))
    beat = example.Heartbeat(client, claimed["id"], "evaluator-c", 0.3, status)
    beat.start()
    try:
        deadline = time.monotonic() + 20.0
        while client.evaluation(claimed["id"])["progress"] is None:
            assert time.monotonic() < deadline and beat.lost is None, beat.lost
            time.sleep(0.05)
        assert client.evaluation(claimed["id"])["progress"] == {"phase": "spinup", "fraction": 0.1}
    finally:
        beat.stopped.set()
        beat.join(5)


def test_wrong_worker_wrong_length_and_bad_bodies(
    server: dict[str, str], client: MfboClient, db: Engine, study: dict[str, Any]
) -> None:
    claimed = client.claim(study["id"], "gauss", "owner", lease_s=60)
    with pytest.raises(MfboError) as info:
        client.result(claimed["id"], "intruder", [1.0, 2.0])
    assert info.value.status_code == 409 and "/owner'" in info.value.message
    with pytest.raises(MfboError) as info:
        client.result(claimed["id"], "owner", [1.0, 2.0, 3.0])
    assert info.value.status_code == 422 and "expected one per turbine (2)" in info.value.message
    bad_bodies = [
        ({"worker": "owner"}, "turbine_powers"),
        ({"worker": "owner", "turbine_powers": []}, "turbine_powers"),
        ({"worker": "", "turbine_powers": [1.0, 2.0]}, "worker"),
        ({"worker": "owner", "turbine_powers": [1.0, 2.0], "wall_time": -1}, "wall_time"),
        ({"worker": "owner", "turbine_powers": [1.0, 2.0], "farm": 3}, "farm"),
    ]
    for body, path in bad_bodies:
        response = post(server, f"/evaluations/{claimed['id']}/result", json=body)
        assert response.status_code == 422, body
        assert response.json()["problems"][0]["path"] == path
    assert row(db, claimed["id"])["status"] == "running"


def test_claims_validate_fidelity_and_lease(
    server: dict[str, str], client: MfboClient, study: dict[str, Any]
) -> None:
    response = post(
        server, f"/studies/{study['id']}/claims", json={"fidelity": "les", "worker": "w"}
    )
    assert response.status_code == 422
    assert "has no fidelity 'les'" in response.json()["message"]
    assert "gauss" in response.json()["message"]
    response = post(
        server,
        f"/studies/{study['id']}/claims",
        json={"fidelity": "gch", "worker": "w", "lease_s": -5},
    )
    assert response.status_code == 422
    assert response.json()["problems"][0]["path"] == "lease_s"


def test_claims_hand_out_each_evaluation_once_then_204(
    client: MfboClient, study: dict[str, Any]
) -> None:
    claimed = []
    while (evaluation := client.claim(study["id"], "gch", "w", lease_s=60)) is not None:
        claimed.append(evaluation["id"])
    assert len(claimed) == len(set(claimed)) == 4  # 3 initial + baseline, none twice
    detail = client.get(study["id"])
    gch = next(f for f in detail["fidelities"] if f["name"] == "gch")
    assert gch["running"] == 4 and gch["queued"] == 0


def test_failure_requeues_with_the_error_kept(client: MfboClient, study: dict[str, Any]) -> None:
    claimed = client.claim(study["id"], "gch", "w", lease_s=60)
    failed = client.failure(claimed["id"], "w", "solver diverged at step 12")
    assert failed["status"] == "queued" and failed["error"] == "solver diverged at step 12"
    again = client.claim(study["id"], "gch", "w2", lease_s=60)
    assert again["id"] == claimed["id"] and again["attempts"] == 2


# -- study life cycle -------------------------------------------------------------------------
def test_pause_stops_claims_resume_restores_them(client: MfboClient, study: dict[str, Any]) -> None:
    assert client.pause(study["id"])["status"] == "paused"
    with pytest.raises(MfboError) as info:
        client.claim(study["id"], "gch", "w")
    assert info.value.status_code == 409 and "is paused" in info.value.message
    with pytest.raises(MfboError) as info:
        client.pause(study["id"])
    assert info.value.status_code == 409
    assert client.resume(study["id"])["status"] == "running"
    with pytest.raises(MfboError, match="only a paused study resumes"):
        client.resume(study["id"])
    assert client.claim(study["id"], "gch", "w") is not None


def test_delete_needs_a_stopped_study(client: MfboClient, study: dict[str, Any]) -> None:
    with pytest.raises(MfboError) as info:
        client.delete(study["id"])
    assert info.value.status_code == 409 and "cancel it first" in info.value.message
    cancelled = client.cancel(study["id"])
    assert cancelled["status"] == "cancelled"
    with pytest.raises(MfboError, match="already cancelled"):
        client.cancel(study["id"])
    client.delete(study["id"])
    with pytest.raises(MfboError) as info:
        client.get(study["id"])
    assert info.value.status_code == 404


def test_list_filters_by_status(client: MfboClient, study: dict[str, Any]) -> None:
    running = client.list(status="running")
    assert study["id"] in [s["id"] for s in running]
    assert all(s["status"] == "running" for s in running)
    mine = next(s for s in running if s["id"] == study["id"])
    assert mine["n_evaluations"] == 10
    with pytest.raises(MfboError) as info:
        client.list(status="sleeping")
    assert info.value.status_code == 422


# -- export, metrics, health, OpenAPI ---------------------------------------------------------
def test_export_csv_and_json(client: MfboClient, study: dict[str, Any]) -> None:
    claimed = client.claim(study["id"], "gch", "w", lease_s=60)
    client.result(claimed["id"], "w", [1.25e6, 0.75e6], wall_time=0.1, core_seconds=0.1)
    rows = list(csv.DictReader(io.StringIO(client.export(study["id"], format="csv"))))
    assert len(rows) == 10
    done = next(r for r in rows if r["id"] == str(claimed["id"]))
    assert done["status"] == "succeeded"
    assert float(done["power_0"]) == 1.25e6 and float(done["farm_power"]) == 2.0e6
    assert float(done["yaw_0"]) == pytest.approx(claimed["x"][0])
    document = json.loads(client.export(study["id"], format="json"))
    assert document["study"]["id"] == study["id"]
    assert len(document["evaluations"]) == 10
    with pytest.raises(MfboError) as info:
        client.export(study["id"], format="xlsx")
    assert info.value.status_code == 422


def test_import_gives_back_the_exported_study(
    server: dict[str, str],
    client: MfboClient,
    study: dict[str, Any],
    db: Engine,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Export (two results, one with a known noise, one failed attempt, the rest queued) and import:
    a new paused study of the importing user with the same spec, seed and evaluations, in the
    same order, powers and noise exact; in-flight ones queued again; nothing sent until it is
    resumed. A cancelled study comes back cancelled. ``mfbo import`` does the same."""
    first = client.claim(study["id"], "gch", "w", lease_s=60)
    client.result(first["id"], "w", [1.25e6, 0.75e6], core_seconds=3.5, extra={"gain_se": 1234.5})
    second = client.claim(study["id"], "gch", "w", lease_s=60)
    client.result(second["id"], "w", [1.5e6, 0.625e6])
    third = client.claim(study["id"], "gch", "w", lease_s=60)
    client.failure(third["id"], "w", "solver diverged")
    client.claim(study["id"], "gch", "w", lease_s=60)  # still running at the export
    document = json.loads(client.export(study["id"], format="json"))
    assert document["format"] == "mfbo-study" and document["version"] == 1

    alice = MfboClient(server["url"], timeout=60, api_key=server["alice_key"])
    imported = alice.import_study(document)
    assert imported["id"] != study["id"] and imported["status"] == "paused"
    assert imported["owner"] == "alice" and imported["seed"] == study["seed"]
    assert imported["spec"] == study["spec"]
    old, new = client.evaluations(study["id"]), alice.evaluations(imported["id"])
    assert [(e["x"], e["source"], e["fidelity"]) for e in new] == [
        (e["x"], e["source"], e["fidelity"]) for e in old
    ]
    assert [e["status"] for e in new] == [
        "queued" if e["status"] == "running" else e["status"] for e in old
    ]
    assert [e["farm_power"] for e in new] == [e["farm_power"] for e in old]
    at = {e["id"]: n for n, e in enumerate(old)}
    extra = row(db, new[at[first["id"]]]["id"])["extra"]  # JSON text on SQLite
    assert (json.loads(extra) if isinstance(extra, str) else extra) == {"gain_se": 1234.5}
    assert new[at[first["id"]]]["core_seconds"] == 3.5
    assert new[at[third["id"]]]["status"] == "queued"  # it had attempts left: queued again
    assert all(e["worker"] is None for e in new)
    with pytest.raises(MfboError) as info:  # bob does not see alice's import
        MfboClient(server["url"], timeout=60, api_key=server["bob_key"]).get(imported["id"])
    assert info.value.status_code == 404
    resumed = alice.resume(imported["id"])
    assert resumed["status"] == "running"
    alice.cancel(imported["id"])

    client.cancel(study["id"])
    archived = client.import_study(client.export(study["id"], format="json"))
    assert archived["status"] == "cancelled" and archived["stop_reason"] == "cancelled"

    path = tmp_path / "study.json"
    path.write_text(json.dumps(document))
    monkeypatch.setenv("MFBO_API_KEY", server["alice_key"])
    assert cli.main(["import", str(path), "--resume", "--url", server["url"]]) == 0
    said = capsys.readouterr().out
    assert re.search(r"imported study (\d+) .*: 2 finished evaluations, paused", said), said
    again = int(re.search(r"imported study (\d+)", said).group(1))
    assert f"resumed study {again}" in said and alice.get(again)["status"] == "running"
    for command, status in (("pause", "paused"), ("resume", "running"), ("cancel", "cancelled")):
        assert cli.main([command, str(again), "--url", server["url"]]) == 0
        assert f"study {again} (two-turbines-mf): {status}" in capsys.readouterr().out
        assert alice.get(again)["status"] == status
    assert cli.main(["import", str(tmp_path / "missing.json")]) == 2
    alice.close()


def _document(client: MfboClient, study: dict[str, Any]) -> dict[str, Any]:
    claimed = client.claim(study["id"], "gch", "w", lease_s=60)
    client.result(claimed["id"], "w", [1.25e6, 0.75e6])
    return json.loads(client.export(study["id"], format="json"))


@pytest.mark.parametrize(
    ("change", "path", "words"),
    [
        (lambda d: d["evaluations"][0].update(fidelity="les"), "evaluations.0.fidelity",
         "not one of"),
        (lambda d: d["evaluations"][0].update(fidelity_index=7), "evaluations.0.fidelity_index", "is fidelity"),
        (lambda d: d["evaluations"][0].update(x=[1.0, 2.0, 3.0]), "evaluations.0.x",
         "controls"),
        (lambda d: next(e for e in d["evaluations"] if e["status"] == "succeeded").update(
            turbine_powers=None), "evaluations.", "needs farm_power"),
        (lambda d: d["evaluations"][1].update(id=d["evaluations"][0]["id"]), "evaluations.",
         "appears twice"),
        (lambda d: d["study"]["spec"].update(fidelities=[]), "study.spec", ""),
        (lambda d: d.update(engine={"iteration": 1, "state": {"version": -1}}),
         "engine.state", "version"),
        (lambda d: d["evaluations"][0].update(status="done"), "evaluations.0.status", ""),
        (lambda d: d.update(format="other"), "format", ""),
    ],
)  # fmt: skip
def test_a_bad_document_is_422_naming_where_and_stores_nothing(
    server: dict[str, str],
    client: MfboClient,
    study: dict[str, Any],
    db: Engine,
    change: Any,
    path: str,
    words: str,
) -> None:
    document = _document(client, study)
    change(document)
    before = count(db, "studies"), count(db, "evaluations")
    response = post(server, "/studies/import", json=document)
    assert response.status_code == 422, response.text
    problems = response.json()["problems"]
    assert any(p["path"].startswith(path) and words in p["message"] for p in problems), problems
    assert (count(db, "studies"), count(db, "evaluations")) == before


def test_metrics_health_and_openapi(
    server: dict[str, str], client: MfboClient, study: dict
) -> None:
    metrics = client.metrics()
    assert "# TYPE mfbo_studies gauge" in metrics
    assert 'mfbo_studies{status="running"}' in metrics
    assert 'mfbo_evaluations{fidelity="gauss",status="queued"}' in metrics
    depth = next(
        line
        for line in metrics.splitlines()
        if line.startswith('mfbo_queue_depth{evaluator="floris"}')
    )
    assert float(depth.split()[-1]) >= 10
    backend = "sqlite" if server["database_url"].startswith("sqlite") else "postgresql"
    assert client.health() == {"status": "ok", "database": backend}
    document = httpx.get(server["url"] + "/openapi.json", timeout=60).json()
    paths = document["paths"]
    # Every reference resolves (the study spec's parts included).
    refs = set(re.findall(r"#/components/schemas/(\w+)", json.dumps(document)))
    assert refs <= set(document["components"]["schemas"])
    assert {"StudySpec", "FidelitySpec", "ErrorBody", "ResultRequest"} <= refs
    expected = {
        "/studies",
        "/studies/{study_id}",
        "/studies/{study_id}/pause",
        "/studies/{study_id}/resume",
        "/studies/{study_id}/cancel",
        "/studies/{study_id}/evaluations",
        "/studies/{study_id}/claims",
        "/studies/{study_id}/export",
        "/evaluations/{evaluation_id}",
        "/evaluations/{evaluation_id}/heartbeat",
        "/evaluations/{evaluation_id}/result",
        "/evaluations/{evaluation_id}/failure",
        "/healthz",
        "/metrics",
    }
    assert {API + p for p in expected} <= set(paths)
    post_studies = paths[API + "/studies"]["post"]["requestBody"]["content"]
    assert {"application/json", "application/yaml"} <= set(post_studies)


def test_recommendation_of_a_noisy_study_and_of_one_without_results(
    server: dict[str, str],
    client: MfboClient,
    study: dict[str, Any],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``GET /studies/{id}/recommendation`` (``service.loop.recommend``) on the D/8 SF arm's
    record, imported: the surrogate's pick (15.51 deg), not its largest run (14.85 deg);
    ``null`` for a study without results; 404 for another user's study; ``mfbo recommend``."""
    assert client.recommendation(study["id"]) is None
    document = json.loads((ROOT / "bench" / "records" / "study_sf_session10.json").read_text())
    alice = MfboClient(server["url"], timeout=60, api_key=server["alice_key"])
    imported = alice.import_study(document)
    pick = alice.recommendation(imported["id"])
    assert pick["method"] == "posterior" and pick["x"] == pytest.approx([15.507], abs=1e-3)
    assert pick["efficiency"] == pytest.approx(1.00241, abs=2e-4)
    assert pick["best_observed"]["x"] == pytest.approx([14.855], abs=1e-3)
    with pytest.raises(MfboError) as info:
        MfboClient(server["url"], timeout=60, api_key=server["bob_key"]).recommendation(
            imported["id"]
        )
    assert info.value.status_code == 404
    monkeypatch.setenv("MFBO_API_KEY", server["alice_key"])
    assert cli.main(["recommend", str(imported["id"]), "--url", server["url"]]) == 0
    said = capsys.readouterr().out
    assert "recommended controlled yaw [15.51] deg: surrogate eta 1.002" in said, said
    assert "largest observation: [14.85] deg" in said, said
