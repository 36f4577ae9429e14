"""Keys, scopes and limits over real HTTP, tried as an outsider, another user and a worker.

Every request needs a key; a user key sees its owner's studies only (another user's study is
404, as if it did not exist); a worker key only claims and reports; leases belong to the key
that took them; bodies are bounded before they are read and must be JSON or YAML.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from sqlalchemy import Engine, text

from service.client import MfboClient, MfboError

pytestmark = pytest.mark.integration

API = "/api/v1"


def call(server: dict[str, str], method: str, path: str, key: str | None, **kw: Any):
    headers = {**kw.pop("headers", {})}
    if key is not None:
        headers["Authorization"] = f"Bearer {server[key + '_key']}"
    return httpx.request(method, server["url"] + API + path, headers=headers, timeout=60, **kw)


def as_(server: dict[str, str], key: str) -> MfboClient:
    return MfboClient(server["url"], timeout=60, api_key=server[key + "_key"])


@pytest.fixture
def alices(server: dict[str, str], spec: dict[str, Any]) -> dict[str, Any]:
    """A study of alice's, made with her user key."""
    with as_(server, "alice") as alice:
        return alice.submit(spec)


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/studies"),
        ("POST", "/studies"),
        ("GET", "/studies/1"),
        ("POST", "/studies/1/cancel"),
        ("DELETE", "/studies/1"),
        ("POST", "/studies/1/claims"),
        ("POST", "/evaluations/1/result"),
        ("GET", "/metrics"),
    ],
)
def test_no_key_is_401_everywhere_but_healthz(server, method: str, path: str) -> None:
    response = call(server, method, path, None)
    assert response.status_code == 401, response.text
    assert response.headers["www-authenticate"] == "Bearer"
    assert "Authorization: Bearer" in response.json()["message"]
    wrong = httpx.request(
        method,
        server["url"] + API + path,
        headers={"Authorization": "Bearer mfbo_not-a-key"},
        timeout=60,
    )
    assert wrong.status_code == 401 and "unknown or revoked" in wrong.json()["message"]
    assert httpx.get(server["url"] + API + "/healthz", timeout=60).status_code == 200


def test_a_user_sees_and_steers_only_their_own_studies(server, alices, db: Engine) -> None:
    sid = alices["id"]
    with as_(server, "bob") as bob:
        assert sid not in [s["id"] for s in bob.list()]
        for action in (bob.get, bob.cancel, bob.pause, bob.evaluations):
            with pytest.raises(MfboError) as info:
                action(sid)
            assert info.value.status_code == 404 and f"study {sid} does not exist" in str(
                info.value
            )
    with as_(server, "alice") as alice:
        assert sid in [s["id"] for s in alice.list()]
        assert alice.get(sid)["owner"] == "alice"
    with as_(server, "admin") as admin:
        assert admin.get(sid)["status"] == "running"  # an admin sees every study
    with db.connect() as connection:
        assert connection.execute(
            text("SELECT status, owner FROM studies WHERE id = :id"), {"id": sid}
        ).one() == ("running", "alice")


def test_a_user_cannot_create_studies_for_someone_else(server, spec) -> None:
    response = call(server, "POST", "/studies?owner=bob", "alice", json=spec)
    assert response.status_code == 422 and "creates studies of its own user" in response.text
    made = call(server, "POST", "/studies?owner=bob", "admin", json=spec)
    assert made.status_code == 201 and made.json()["owner"] == "bob"


def test_a_worker_key_only_claims_and_reports(server, alices) -> None:
    sid = alices["id"]
    forbidden = [
        ("GET", "/studies"),
        ("GET", f"/studies/{sid}/evaluations"),
        ("POST", f"/studies/{sid}/cancel"),
        ("DELETE", f"/studies/{sid}"),
        ("GET", "/metrics"),
    ]
    for method, path in forbidden:
        response = call(server, method, path, "worker")
        assert response.status_code == 403, (path, response.text)
        assert "a worker key may not" in response.json()["message"]
    # what it computes: the study it serves (spec and status), nothing more
    assert call(server, "GET", f"/studies/{sid}", "worker").json()["spec"]["fidelities"]
    # a user key may not claim work either
    body = {"fidelity": "gch", "worker": "node-1", "lease_s": 60}
    assert call(server, "POST", f"/studies/{sid}/claims", "alice", json=body).status_code == 403
    claimed = call(server, "POST", f"/studies/{sid}/claims", "worker", json=body)
    assert claimed.status_code == 201, claimed.text
    evaluation = claimed.json()
    assert evaluation["worker"].endswith("/node-1")  # the lease is held as <key name>/<worker>
    # Another key, naming the same worker, cannot heartbeat or report for it.
    forged = {"worker": "node-1", "turbine_powers": [1.0e6, 1.0e6]}
    response = call(server, "POST", f"/evaluations/{evaluation['id']}/result", "admin", json=forged)
    assert response.status_code == 409 and "held by" in response.json()["message"]
    # Its own key can, once.
    done = call(server, "POST", f"/evaluations/{evaluation['id']}/result", "worker", json=forged)
    assert done.status_code == 200 and done.json()["status"] == "succeeded"


def test_a_worker_of_another_user_cannot_claim(server, spec) -> None:
    with as_(server, "bob") as bob:
        sid = bob.submit(spec)["id"]
    body = {"fidelity": "gch", "worker": "node-1"}
    response = call(server, "POST", f"/studies/{sid}/claims", "worker", json=body)  # alice's
    assert response.status_code == 404


def test_cross_site_form_posts_are_refused(server, alices) -> None:
    sid = alices["id"]
    form = {"Content-Type": "application/x-www-form-urlencoded"}
    # what a browser sends cross-site: no key, a form body
    assert call(server, "POST", f"/studies/{sid}/cancel", None, headers=form, content="a=1") \
        .status_code in (401, 415)  # fmt: skip
    # even with a key, a form body is refused
    response = call(server, "POST", f"/studies/{sid}/cancel", "alice", headers=form, content="a=1")
    assert response.status_code == 415
    assert call(server, "GET", f"/studies/{sid}", "alice").json()["status"] == "running"


def test_bodies_are_bounded_and_typed(server, spec) -> None:
    huge = b"{" + b" " * 2_000_000 + b"}"
    response = call(
        server, "POST", "/studies", "alice", content=huge,
        headers={"Content-Type": "application/json"},
    )  # fmt: skip
    assert response.status_code == 413 and "over the" in response.json()["message"]
    response = call(
        server,
        "POST",
        "/studies",
        "alice",
        content=b"name: x",
        headers={"Content-Type": "text/plain"},
    )
    assert response.status_code == 415
    bomb = "name: x\na: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a]\n"
    response = call(
        server, "POST", "/studies", "alice", content=bomb.encode(),
        headers={"Content-Type": "application/yaml"},
    )  # fmt: skip
    assert response.status_code == 422 and "aliases are not accepted" in response.text


def test_ids_beyond_64_bits_are_422_not_500(server) -> None:
    for path in (f"/studies/{2**63}", f"/evaluations/{2**64}"):
        response = call(server, "GET", path, "admin")
        assert response.status_code == 422, (path, response.text)


def test_an_les_case_is_never_a_path(server, spec) -> None:
    spec["fidelities"][1] = {"name": "les", "evaluator": "les", "case": "/etc/shadow"}
    spec["optimizer"]["max_evaluations"] = {"les": 5}
    response = call(server, "POST", "/studies", "alice", json=spec)
    assert response.status_code == 422
    assert "spec.fidelities[1].case" in [p["path"] for p in response.json()["problems"]]


def test_results_must_be_physical_and_small(server, alices, db: Engine) -> None:
    body = {"fidelity": "gauss", "worker": "w", "lease_s": 60}
    evaluation = call(server, "POST", f"/studies/{alices['id']}/claims", "worker", json=body).json()
    path = f"/evaluations/{evaluation['id']}/result"
    negative = {"worker": "w", "turbine_powers": [-1.0e6, 2.0e6]}
    response = call(server, "POST", path, "worker", json=negative)
    assert response.status_code == 422 and "non-negative" in response.json()["message"]
    big = {"worker": "w", "turbine_powers": [1.0e6, 2.0e6], "extra": {"log": "x" * 200_000}}
    response = call(server, "POST", path, "worker", json=big)
    assert response.status_code == 413 and "extra is" in response.json()["message"]
    with db.connect() as connection:
        status = connection.execute(
            text("SELECT status FROM evaluations WHERE id = :id"), {"id": evaluation["id"]}
        ).scalar_one()
    assert status == "running"  # nothing stored; the lease is kept for a good result
