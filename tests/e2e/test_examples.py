"""The examples against the real stack: an external evaluator process serves a fidelity over
ask/tell (and the study still follows run_local exactly), and the sweep script collects CSV."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service.client import MfboClient
from service.runner import run_local

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(420)]

ROOT = Path(__file__).resolve().parents[2]


def test_external_evaluator_process_serves_the_high_fidelity(
    client: MfboClient, pg_redis_stack: dict[str, str], tiny_spec, new_key
) -> None:
    local_spec = tiny_spec(seed=5, name="external-gch")
    spec = yaml.safe_load(yaml.safe_dump(local_spec))
    spec["fidelities"][1] = {"name": "gch", "evaluator": "external", "initial_points": 2}
    study_id = client.submit(spec)["id"]
    evaluator = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "external_evaluator.py"),
            "--study",
            str(study_id),
            "--fidelity",
            "gch",
            "--wake-model",
            "gch",
            "--worker",
            "cluster-a/job-1",
            "--lease",
            "30",
            "--poll",
            "0.1",
            "--url",
            pg_redis_stack["url"],
        ],
        capture_output=True,
        text=True,
        timeout=360,
        cwd=ROOT,
        # a worker key of the study's owner: it may claim and report, nothing else
        env={
            **os.environ,
            "MFBO_API_KEY": new_key(pg_redis_stack["database_url"], "worker", "ops"),
        },
    )
    assert evaluator.returncode == 0, evaluator.stderr[-3000:]
    study = client.get(study_id)
    assert study["status"] == "completed", study
    evaluations = client.evaluations(study_id)
    gch = [e for e in evaluations if e["fidelity"] == "gch"]
    # the lease holder is the worker as named by its key: <key name>/<worker>
    assert gch and {e["worker"].split("/", 1)[1] for e in gch} == {"cluster-a/job-1"}
    assert len({e["worker"] for e in gch}) == 1 and gch[0]["worker"].startswith("ops-worker-")
    assert all(e["attempts"] == 1 for e in gch)
    # FLORIS GCH behind the REST ask/tell path: the same run as the in-process FLORIS one.
    local = run_local(local_spec)
    assert [(e["fidelity"], e["x"]) for e in evaluations] == [
        (r["fidelity"], r["x"]) for r in local["history"]
    ]
    assert study["best"]["yaw_deg"] == pytest.approx(local["best_yaw_deg"], abs=1e-9)


def test_sweep_collects_one_row_per_study(
    pg_redis_stack: dict[str, str], tiny_spec, tmp_path: Path
) -> None:
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump(tiny_spec(seed=7, name="sweep")))
    out = tmp_path / "sweep.csv"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "sweep.py"),
            "--spec",
            str(base),
            "--bounds",
            "25",
            "40",
            "--models",
            "gch",
            "--out",
            str(out),
            "--url",
            pg_redis_stack["url"],
            "--timeout",
            "300",
        ],
        capture_output=True,
        text=True,
        timeout=360,
        cwd=ROOT,
        env={**os.environ, "MFBO_API_KEY": pg_redis_stack["admin_key"]},
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = list(csv.DictReader(out.open()))
    assert [(r["yaw_bound"], r["wake_model"], r["status"]) for r in rows] == [
        ("25.0", "gch", "completed"),
        ("40.0", "gch", "completed"),
    ]
    for row in rows:
        yaw = [float(v) for v in row["best_yaw_deg"].split()]
        assert abs(yaw[0]) <= float(row["yaw_bound"]) + 1e-9
        assert float(row["gain_percent"]) >= 0.0  # the zero-yaw baseline is a candidate
