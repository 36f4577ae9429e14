"""Submit a sweep of studies to a running MFBO server and collect their results in a CSV.

The sweep varies the yaw bound and the high-fidelity wake model of a base spec; every
combination becomes one study. All studies are submitted first (the server runs them side by
side), then followed until each is finished.

It authenticates with ``MFBO_API_KEY``, or the embedded default's ``var/api-key`` when run
where ``mfbo up`` runs.

Example:
    mfbo up &
    python examples/sweep.py --spec cases/two_turbines_mf.yaml --bounds 20 30 40 \
        --models gch cc --out sweep.csv
"""

from __future__ import annotations

import argparse
import copy
import csv
import itertools
import sys
from pathlib import Path
from typing import Any

import yaml

from service.client import MfboClient, MfboError, default_url

COLUMNS = (
    "study_id",
    "name",
    "yaw_bound",
    "wake_model",
    "status",
    "best_yaw_deg",
    "best_efficiency",
    "gain_percent",
    "evaluations",
    "core_seconds",
    "stop_reason",
)


def sweep_specs(
    base: dict[str, Any], bounds: list[float], models: list[str]
) -> list[tuple[dict[str, Any], float, str]]:
    """One spec per (yaw bound, highest-fidelity wake model), named after both.

    Args:
        base: the base study spec (a mapping, as loaded from YAML).
        bounds: yaw bounds theta_b [deg].
        models: FLORIS wake models for the highest fidelity.

    Returns:
        ``(spec, bound, model)`` for every combination.
    """
    out = []
    for bound, model in itertools.product(bounds, models):
        spec = copy.deepcopy(base)
        spec["name"] = f"{base['name']}-b{bound:g}-{model}"
        spec["controls"]["yaw_bound"] = float(bound)
        spec["fidelities"][-1]["wake_model"] = model
        out.append((spec, bound, model))
    return out


def result_row(study: dict[str, Any], bound: float, model: str) -> dict[str, Any]:
    """The CSV row of one finished study."""
    best = study.get("best") or {}
    fidelities = study.get("fidelities", [])
    return {
        "study_id": study["id"],
        "name": study["name"],
        "yaw_bound": bound,
        "wake_model": model,
        "status": study["status"],
        "best_yaw_deg": " ".join(f"{v:.3f}" for v in best.get("yaw_deg", [])),
        "best_efficiency": best.get("efficiency"),
        "gain_percent": study.get("gain_percent"),
        "evaluations": " ".join(f"{f['name']}={f['succeeded']}" for f in fidelities),
        "core_seconds": sum(f["core_seconds"] for f in fidelities),
        "stop_reason": study.get("stop_reason"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default="cases/two_turbines_mf.yaml", help="base study spec")
    parser.add_argument("--bounds", type=float, nargs="+", default=[20.0, 30.0, 40.0])
    parser.add_argument("--models", nargs="+", default=["gch"], help="highest-fidelity models")
    parser.add_argument("--out", default="sweep.csv", help="CSV file to write")
    parser.add_argument("--timeout", type=float, default=None, help="per-study wait limit [s]")
    parser.add_argument("--url", default=None, help=f"server URL (default {default_url()})")
    args = parser.parse_args(argv)

    base = yaml.safe_load(Path(args.spec).read_text())
    rows = []
    with MfboClient(args.url) as client:
        submitted = []
        for spec, bound, model in sweep_specs(base, args.bounds, args.models):
            try:
                study = client.submit(spec)
            except MfboError as exc:
                print(f"{spec['name']}: refused: {exc}", file=sys.stderr)
                continue
            print(f"submitted {spec['name']} as study {study['id']}")
            submitted.append((study["id"], bound, model))
        for study_id, bound, model in submitted:
            final = client.wait(study_id, timeout_s=args.timeout)
            row = result_row(final, bound, model)
            gain = row["gain_percent"]
            gain_text = "n/a" if gain is None else f"{gain:+.3f} %"
            print(f"study {study_id} {row['name']}: {row['status']}, gain {gain_text}")
            rows.append(row)
    with open(args.out, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {len(rows)} rows to {args.out}")
    return 0 if rows and all(r["status"] == "completed" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
