"""End to end on PostgreSQL + Redis with real worker processes: the service reproduces
``run_local``, runs several studies at once without mixing them, and pauses without loss."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from sqlalchemy import create_engine, text

from service.cli import main
from service.client import MfboClient
from service.runner import run_local

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(420)]

WAIT_S = 300.0


def assert_same_trajectory(
    evaluations: list[dict[str, Any]], local: dict[str, Any], study: dict[str, Any]
) -> None:
    """The service evaluated exactly what run_local evaluated, in the same order."""
    service_steps = [(e["fidelity"], e["source"], e["x"]) for e in evaluations]
    local_steps = [(r["fidelity"], r["source"], r["x"]) for r in local["history"]]
    assert len(service_steps) == len(local_steps), (service_steps, local_steps)
    for i, (ours, theirs) in enumerate(zip(service_steps, local_steps, strict=True)):
        assert ours[:2] == theirs[:2], f"evaluation {i}: {ours} != {theirs}"
        assert ours[2] == pytest.approx(theirs[2], abs=1e-9), f"evaluation {i}: {ours} != {theirs}"
    for e, r in zip(evaluations, local["history"], strict=True):
        assert e["status"] == "succeeded"
        assert e["turbine_powers"] == pytest.approx(r["turbine_powers"], rel=1e-12)
    assert study["best"]["yaw_deg"] == pytest.approx(local["best_yaw_deg"], abs=1e-9)
    assert study["gain_percent"] == pytest.approx(local["gain_percent"], rel=1e-9)
    counts = {f["name"]: f["succeeded"] for f in study["fidelities"]}
    assert counts == local["evaluations"]


def test_same_trajectory_as_run_local(
    client: MfboClient,
    pg_redis_stack: dict[str, str],
    tiny_spec,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Through the CLI, as a user would: submit --wait, then status and export.
    monkeypatch.setenv("MFBO_API_KEY", pg_redis_stack["admin_key"])
    spec = tiny_spec(seed=3)
    spec_file = tmp_path / "tiny.yaml"
    spec_file.write_text(yaml.safe_dump(spec))
    url = ["--url", pg_redis_stack["url"]]
    assert main(["submit", str(spec_file), "--wait", "--timeout", str(WAIT_S), *url]) == 0
    out = capsys.readouterr().out
    study_id = int(re.search(r"submitted study (\d+)", out).group(1))
    assert f"study {study_id} (tiny-mf): completed" in out
    study = client.get(study_id)
    assert f"gain: {study['gain_percent']:+.3f} %" in out
    evaluations = client.evaluations(study_id)
    assert_same_trajectory(evaluations, run_local(spec), study)
    # Incremental polling returns exactly the tail.
    tail = client.evaluations(study_id, after=evaluations[3]["id"])
    assert [e["id"] for e in tail] == [e["id"] for e in evaluations[4:]]

    assert main(["status", *url]) == 0
    assert re.search(rf"^\s*{study_id}\s+completed\s+tiny-mf", capsys.readouterr().out, re.M)
    export = tmp_path / "tiny.csv"
    assert main(["export", str(study_id), "--format", "csv", "-o", str(export), *url]) == 0
    rows = export.read_text().splitlines()
    assert len(rows) == 1 + len(evaluations)
    assert rows[0].startswith("id,fidelity,fidelity_index,source,status,farm_power")


def test_three_studies_at_once_each_consistent(
    client: MfboClient, pg_redis_stack: dict[str, str], tiny_spec
) -> None:
    specs = {seed: tiny_spec(seed=seed, name=f"concurrent-{seed}") for seed in (11, 12, 13)}
    ids = {seed: client.submit(spec)["id"] for seed, spec in specs.items()}
    finals = {seed: client.wait(ids[seed], poll_s=0.3, timeout_s=WAIT_S) for seed in specs}
    for seed, spec in specs.items():
        study = finals[seed]
        assert study["status"] == "completed", study
        evaluations = client.evaluations(study["id"])
        assert {e["study_id"] for e in evaluations} == {study["id"]}
        assert_same_trajectory(evaluations, run_local(spec), study)
    # In the database: every evaluation was claimed exactly once and belongs to its study.
    engine = create_engine(pg_redis_stack["database_url"])
    with engine.connect() as connection:
        rows = connection.execute(
            text(
                "SELECT study_id, count(*), max(attempts), min(attempts) FROM evaluations "
                "WHERE study_id = ANY(:ids) GROUP BY study_id"
            ),
            {"ids": list(ids.values())},
        ).all()
    engine.dispose()
    assert {r[0] for r in rows} == set(ids.values())
    for study_id, n, max_attempts, min_attempts in rows:
        assert n == len(client.evaluations(study_id))
        assert max_attempts == min_attempts == 1


def test_pause_and_resume_lose_nothing(client: MfboClient, tiny_spec) -> None:
    spec = tiny_spec(seed=21, name="paused")
    study_id = client.submit(spec)["id"]
    deadline = time.monotonic() + WAIT_S
    # Let it get past the initial design into the BO loop, then pause.
    while sum(f["succeeded"] for f in client.get(study_id)["fidelities"]) < 8:
        assert time.monotonic() < deadline, "study did not get past its initial design"
        time.sleep(0.2)
    paused = client.pause(study_id)
    assert paused["status"] == "paused"
    time.sleep(1.0)  # what was in flight when we paused finishes (and is kept)
    before = client.evaluations(study_id)
    time.sleep(4.0)
    during = client.evaluations(study_id)
    assert [(e["id"], e["status"]) for e in during] == [(e["id"], e["status"]) for e in before]
    assert client.get(study_id)["status"] == "paused"
    with pytest.raises(Exception, match="only a paused study resumes|paused"):
        client.pause(study_id)  # pausing twice is refused (409), the study stays paused

    resumed = client.resume(study_id)
    assert resumed["status"] == "running"
    study = client.wait(study_id, poll_s=0.3, timeout_s=WAIT_S)
    assert study["status"] == "completed", study
    evaluations = client.evaluations(study_id)
    # Every evaluation that existed while paused is still there, with its result.
    kept = {e["id"]: e for e in evaluations}
    for e in before:
        assert e["id"] in kept
        if e["status"] == "succeeded":
            assert kept[e["id"]]["turbine_powers"] == e["turbine_powers"]
    # And the whole run is exactly the uninterrupted in-process run.
    assert_same_trajectory(evaluations, run_local(spec), study)
