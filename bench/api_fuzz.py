"""Property-based fuzzing of the REST API with schemathesis, stateless and stateful, with keys.

Starts the embedded server (SQLite, a fresh folder), makes one study of an external fidelity
and claims one of its evaluations, so that ids 1.. exist, then runs ``schemathesis run``
against ``/openapi.json`` with an admin key: every operation, the coverage, fuzzing and
stateful phases. The checks are ``not_a_server_error`` (no 5xx) and
``response_schema_conformance`` (every answer matches the documented schema). Prints the
cases generated and failed, and writes them with ``--json``.

    .venv/bin/pip install schemathesis
    .venv/bin/python bench/api_fuzz.py [--examples 30] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, report  # noqa: E402

SPEC = {
    "name": "fuzz",
    "farm": {"layout_x": [0.0, 882.0], "layout_y": [0.0, 0.0]},
    "controls": {"turbines": [0]},
    "fidelities": [{"name": "ext", "evaluator": "external", "initial_points": 3}],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=30, help="examples per operation")
    add_json_arg(parser)
    args = parser.parse_args()
    schemathesis = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    if schemathesis is None:
        sys.exit("schemathesis is not installed: .venv/bin/pip install schemathesis")
    from service.client import MfboClient
    from service.supervisor import Cluster, free_port

    state = Path(tempfile.mkdtemp(prefix="mfbo-fuzz-"))
    env = {
        "MFBO_DATABASE_URL": f"sqlite:///{state / 'mfbo.sqlite3'}",
        "MFBO_BROKER_URL": f"sqla+sqlite:///{state / 'broker.sqlite3'}",
        "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
    }
    with Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state, queues=()) as api:
        key = (state / "api-key").read_text().strip()
        with MfboClient(api.url, api_key=key) as client:
            study = client.submit(SPEC)
            client.claim(study["id"], "ext", "fuzz-worker", lease_s=3600)
        run = subprocess.run(
            [
                schemathesis, "run", f"{api.url}/openapi.json",
                "-H", f"Authorization: Bearer {key}",
                "--checks", "not_a_server_error,response_schema_conformance",
                "--max-examples", str(args.examples), "--workers", "1",
                "--phases", "examples,coverage,fuzzing,stateful",
            ],
            capture_output=True, text=True, env={**os.environ, "NO_COLOR": "1"},
        )  # fmt: skip
        logs = "".join(p.read_text(errors="replace") for p in state.glob("*.log"))
    out = run.stdout + run.stderr
    print(out[-4000:])
    generated = re.search(r"(\d+) generated", out)
    passed = re.search(r"generated, (\d+) passed", out)
    failed = re.search(r"generated, (?:\d+ passed, )?(\d+) failed", out)
    results = {
        "cases_generated": int(generated.group(1)) if generated else None,
        "cases_passed": int(passed.group(1)) if passed else 0,
        "cases_failed": int(failed.group(1)) if failed else 0,
        "server_tracebacks": logs.count("Traceback"),
        "exit_code": run.returncode,
        "target": "no 5xx and every answer as documented, over >= 1000 cases",
        "met": run.returncode == 0
        and (int(generated.group(1)) if generated else 0) >= 1000
        and "Traceback" not in logs,
    }
    report(results, args.json, title="REST API fuzzing (schemathesis, with keys)")
    shutil.rmtree(state, ignore_errors=True)


if __name__ == "__main__":
    main()
