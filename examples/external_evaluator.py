"""An external evaluator: claim evaluations over REST, compute them here, post the results.

Run it next to an LES on your own cluster, for a study fidelity with ``evaluator: external``.
The loop is ask/tell with a lease:

1. ``POST /studies/{id}/claims`` leases the next queued evaluation of the fidelity;
2. a background thread renews the lease (``/heartbeat``) while the run goes on, sending what
   the run reports of its progress (les_solver's ``{out}/status.json``: phase, time left,
   gain SE), which the dashboard and ``mfbo status ID`` show;
3. ``/result`` posts the per-turbine powers once, or ``/failure`` the error text.

If this process dies, its lease runs out and the next claim (here or elsewhere) takes the
evaluation over: nothing is lost and nothing is stored twice.

How an evaluation is computed:
- ``--command TEMPLATE``: run a program per evaluation, e.g.
  ``"mpirun -n 8 python -m les_solver run {case} --yaw {yaw} --out {out}"``; it must write
  ``{out}/result.json`` with ``turbines: [{power: W}, ...]`` (the les_solver output format).
- otherwise a FLORIS run with ``--wake-model`` stands in for the LES (useful to try the loop).

It authenticates with a worker key of the study's owner in ``MFBO_API_KEY`` (``mfbo keys
create --scope worker --owner NAME``): that key may claim and report, nothing else, and the
leases it takes are its own.

Example:
    MFBO_API_KEY=mfbo_... python examples/external_evaluator.py --study 7 --fidelity les \
        --worker cluster-a/1
"""

from __future__ import annotations

import argparse
import json
import shlex
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from service.client import MfboClient, MfboError, default_url


def compute_with_command(
    template: str, evaluation: dict[str, Any], case: str | None, out: Path
) -> dict:
    """Run ``template`` for one evaluation in folder ``out`` and read the powers from
    ``{out}/result.json``.

    Returns:
        ``{"turbine_powers": [W, ...], "wall_time": s, "core_seconds": core s, "extra": {...}}``.
    """
    yaw = ",".join(f"{v:g}" for v in evaluation["yaw_deg"])
    command = template.format(case=case or "", yaw=yaw, out=out)
    started = time.perf_counter()
    proc = subprocess.run(shlex.split(command), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            f"`{command}` exited with {proc.returncode}: {proc.stderr.strip()[-2000:]}"
        )
    result = json.loads((out / "result.json").read_text())
    # les_solver's paired powers where it gives them (comparable between runs that averaged
    # for different times), and the paired gain's SE as the evaluation's known noise
    first = (result.get("yaw_sets") or [result])[0]
    turbines = first["turbines"]
    key = "power_paired" if all("power_paired" in t for t in turbines) else "power"
    noise = {k: first[k] for k in ("gain_se", "gain_relative", "gain_se_relative") if k in first}
    return {
        "turbine_powers": [float(t[key]) for t in turbines],
        "wall_time": float(result.get("wall_time", time.perf_counter() - started)),
        "core_seconds": float(result.get("core_seconds", 0.0)),
        "extra": {k: v for k, v in noise.items() if v is not None},
    }


def compute_with_floris(
    spec: dict[str, Any], fidelity_name: str, wake_model: str, yaw_deg: list[float]
) -> dict:
    """A FLORIS stand-in for an LES run (the same evaluator the floris workers use)."""
    import numpy as np

    from service.evaluators import get_evaluator
    from service.spec import load_spec

    study_spec = load_spec(spec)
    fidelity = study_spec.fidelity(fidelity_name).model_copy(
        update={"evaluator": "floris", "wake_model": wake_model}
    )
    (result,) = get_evaluator("floris").evaluate(study_spec, fidelity, np.array([yaw_deg]))
    return {
        "turbine_powers": result.turbine_powers,
        "wall_time": result.wall_time,
        "core_seconds": result.core_seconds,
    }


class Heartbeat(threading.Thread):
    """Renews a lease every third of it until stopped (or until the server refuses), with
    the run's progress from ``status_path`` (a JSON object) when it has written one."""

    def __init__(
        self,
        client: MfboClient,
        evaluation_id: int,
        worker: str,
        lease_s: float,
        status_path: Path | None = None,
    ):
        super().__init__(daemon=True)
        self.client, self.evaluation_id, self.worker, self.lease_s = (
            client,
            evaluation_id,
            worker,
            lease_s,
        )
        self.status_path = status_path
        self.stopped = threading.Event()
        self.lost: str | None = None

    def progress(self) -> dict[str, Any] | None:
        """The run's status file, if it has written a readable one."""
        try:
            data = json.loads(self.status_path.read_text()) if self.status_path else None
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) else None

    def run(self) -> None:
        while not self.stopped.wait(min(self.lease_s / 3, 30.0)):
            try:
                self.client.heartbeat(
                    self.evaluation_id, self.worker, self.lease_s, progress=self.progress()
                )
            except MfboError as exc:
                self.lost = exc.message
                return


def run_one(client: MfboClient, args: argparse.Namespace, spec: dict[str, Any]) -> bool:
    """Claim, compute and report one evaluation; False when nothing was queued."""
    evaluation = client.claim(args.study, args.fidelity, args.worker, args.lease)
    if evaluation is None:
        return False
    print(f"claimed evaluation {evaluation['id']}: yaw {evaluation['yaw_deg']}")
    out = Path(tempfile.mkdtemp(prefix=f"mfbo-eval-{evaluation['id']}-"))
    beat = Heartbeat(client, evaluation["id"], args.worker, args.lease, out / "status.json")
    beat.start()
    try:
        fidelity = next(f for f in spec["fidelities"] if f["name"] == args.fidelity)
        if args.command:
            result = compute_with_command(args.command, evaluation, fidelity.get("case"), out)
        else:
            result = compute_with_floris(
                spec, args.fidelity, args.wake_model, evaluation["yaw_deg"]
            )
    except Exception as exc:  # report any failure of the run, then keep serving
        beat.stopped.set()
        client.failure(evaluation["id"], args.worker, f"{type(exc).__name__}: {exc}")
        print(f"evaluation {evaluation['id']} failed: {exc}", file=sys.stderr)
        return True
    beat.stopped.set()
    if beat.lost:
        print(f"lease lost while computing ({beat.lost}); result dropped", file=sys.stderr)
        return True
    stored = client.result(evaluation["id"], args.worker, **result)
    print(f"evaluation {stored['id']}: farm power {stored['farm_power'] / 1e6:.4f} MW")
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--study", type=int, required=True, help="study id")
    parser.add_argument("--fidelity", required=True, help="fidelity name to evaluate")
    parser.add_argument("--worker", default=f"external@{socket.gethostname()}")
    parser.add_argument("--lease", type=float, default=600.0, help="lease [s]")
    parser.add_argument("--command", default=None, help="command template per evaluation")
    parser.add_argument("--wake-model", default="gch", help="FLORIS stand-in wake model")
    parser.add_argument("--poll", type=float, default=2.0, help="seconds between empty claims")
    parser.add_argument("--once", action="store_true", help="stop when nothing is queued")
    parser.add_argument("--url", default=None, help=f"server URL (default {default_url()})")
    args = parser.parse_args(argv)

    # a daemon: it waits out a server restart (about 40 s of retries) rather than exit
    with MfboClient(args.url, retries=8) as client:
        while True:
            study = client.get(args.study)
            if study["status"] in ("completed", "failed", "cancelled"):
                print(f"study {args.study} is {study['status']}; done")
                return 0
            try:
                worked = study["status"] == "running" and run_one(client, args, study["spec"])
            except MfboError as exc:
                if exc.status_code != 409:  # 409: the study stopped between two requests
                    raise
                worked = False
            if not worked:
                if args.once:
                    return 0
                time.sleep(args.poll)


if __name__ == "__main__":
    sys.exit(main())
