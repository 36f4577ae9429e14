"""The paper's two-turbine study through the real service: MF GCH -> LES against SF LES.

``mfbo up``'s processes (``service.supervisor.Cluster``: the API, a scheduler worker with
beat, a FLORIS worker and an LES worker, each its own process) on a state folder of the
bench's own, two studies submitted over the REST API on the same LES level:

* **MF**: ``cases/two_turbines_les.yaml`` (GCH -> LES, the paper's 6 GCH + 3 LES initial
  points, beta 1, gamma 8), at most ``--mf-budget`` LES evaluations;
* **SF**: the same LES fidelity alone (3 initial points + the zero-yaw baseline, UCB with
  beta 1), at most ``--sf-budget`` LES evaluations.

Every LES run is the real ``les_solver`` started by the LES worker through the default
command template (``mpirun -n {ranks} ... --dtype float32``), one yaw set per run
(``options.batch = 1``, the paper's sequential loop). Reported per study: LES runs (the
evaluations that ran; a repeat did not) and attempts (a retried run counts again), LES
core-hours (the runs' own ``core_seconds``), wall time, and the LES-measured gain of its
best point; then MF / SF gain (target >= 0.95) and MF / SF LES runs (target <= 0.5; paper:
7 against 20).

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_study_service.py [--json OUT]
    .venv/bin/python bench/les_study_service.py --case ci_tiny --mf-budget 5 --sf-budget 8
    OMP_NUM_THREADS=1 .venv/bin/python bench/les_study_service.py --studies mf --mf-budget 7 \
        --ranks 2 --json bench/out/study_mf.json   # the MF arm alone, the paper's 7 LES runs

The case file's inflow is the hub speed and TI measured on the D/8 precursor (key e419f7e5,
content 76ba73b9). On another precursor (another seed, CPU or thread count), ``--les-inflow
FILE`` (bench/les_inflow_validation.py's JSON of it) sets the studies' inflow to its measured
hub speed and TI, so the FLORIS level models the flow the LES level simulates. It matters:
GCH's optimum of this layout is 12.5 deg (+0.68 %) at the paper's 8.2 m/s and 8.6 % and
17.0 deg (+1.73 %) at the D/8 precursor's 8.07 m/s and 8.13 %, where the LES curve peaks at
17.6 deg (docs/validation.md, "The study at the NREL 5MW's thrust").

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_study_service.py --studies mf --ranks 2 \
        --les-inflow bench/records/inflow_d8_seed1_session17.json

A study that outlives its machine goes on elsewhere: ``--save DIR`` writes each study's JSON
export (``GET /studies/{id}/export``: its evaluations, their noise and cost, the engine's
state) to ``DIR/<mf|sf>.json`` at every poll, and ``--resume-from sf=FILE`` imports such a
document (``POST /studies/import``) instead of submitting the study, and resumes it: the
finished LES runs are kept, the one that was running is run again, and the study goes on as
it would have. Its LES runs and core-hours then count the whole study; its wall time only
this leg.

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_study_service.py --studies sf --ranks 2 \
        --resume-from sf=bench/records/study_sf.json --save bench/records

``--table FILE...`` runs nothing: it prints the LES runs of exported studies (yaw, paired
gain and SE, how the averaging stopped, cost, precursor) as a Markdown table.

``--case ci_tiny`` is a seconds-cheap smoke run of the harness (its LES is not a physical
level). The D/8 case costs about 17-29 core-minutes per yaw set on this machine: the SF study
alone is a night of one core.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, declare_mirror, report  # noqa: E402

GAIN_TARGET = 0.95
RUNS_TARGET = 0.5


def study_specs(
    case: str, mf_budget: int, sf_budget: int, ranks: int, inflow: dict[str, float] | None = None
) -> dict[str, dict]:
    """The MF and SF specs on LES case ``case`` (an id of the case registry). ``inflow``:
    ``{"wind_speed", "turbulence_intensity"}`` of the studies' inflow instead of the case
    file's (the D/8 precursor's measured 8.066 m/s and 8.13 %); the FLORIS level models it,
    the LES its own precursor."""
    import yaml

    mf = yaml.safe_load((ROOT / "cases" / "two_turbines_les.yaml").read_text())
    if inflow is not None:
        mf["inflow"] = {**mf["inflow"], **inflow}
    les = mf["fidelities"][1]
    les.update({"case": case, "options": {"ranks": ranks, "batch": 1}})
    mf["optimizer"]["max_evaluations"] = {"les": mf_budget}
    sf = {**mf, "name": "two-turbines-les-sf", "fidelities": [dict(les)]}
    sf["optimizer"] = {**mf["optimizer"], "gamma": [], "max_evaluations": {"les": sf_budget}}
    mf["name"] = "two-turbines-gch-les-mf"
    return {"mf": mf, "sf": sf}


def summarize(study: dict[str, Any], evaluations: list[dict[str, Any]]) -> dict[str, Any]:
    les = [e for e in evaluations if e["fidelity"] == "les"]
    return {
        "status": study["status"],
        "stop_reason": study.get("stop_reason"),
        "les_evaluations": len(les),
        "les_failed": sum(1 for e in les if e["status"] == "failed"),
        # an evaluation that ran (a repeat did not); a retried one ran once more per attempt
        "les_runs": sum(1 for e in les if int(e["attempts"] or 0) > 0),
        "les_attempts": sum(int(e["attempts"] or 0) for e in les),
        "les_core_hours": sum(e["core_seconds"] or 0.0 for e in les) / 3600.0,
        "gch_evaluations": sum(1 for e in evaluations if e["fidelity"] == "gch"),
        "best_yaw_deg": (study.get("best") or {}).get("yaw_deg"),
        "les_gain_percent": study.get("gain_percent"),
    }


def run_table(document: dict[str, Any]) -> str:
    """The LES runs of an exported study as a Markdown table, in creation order."""
    lines = [
        "| LES run | kind | theta | gain (P - P0) / P0 | paired SE | stopped | steps | core-s "
        "| precursor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    runs = [e for e in document["evaluations"] if e["fidelity"] == "les"]
    for n, e in enumerate(runs, 1):
        extra = e.get("extra") or {}
        gain, se = extra.get("gain_relative"), extra.get("gain_se_relative")
        cells = [
            str(n),
            e["source"],
            ", ".join(f"{v:.2f}" for v in e["x"]) + " deg",
            "" if gain is None else f"{100 * gain:+.3f} %",
            "" if se is None else f"{100 * se:.3f} %",
            str(extra.get("stopped") or e["status"]),
            str(extra.get("steps", "")),
            "" if e.get("core_seconds") is None else f"{e['core_seconds']:.0f}",
            str(extra.get("precursor_key") or "")[:8],
        ]
        lines.append("| " + " | ".join(cells) + " |")
    done = [e for e in runs if e["status"] == "succeeded"]
    core_h = sum(e.get("core_seconds") or 0.0 for e in runs) / 3600.0
    lines.append(f"\n{len(done)} LES runs finished, {core_h:.2f} LES core-hours")
    return "\n".join(lines)


def recommendation(document: dict[str, Any]) -> dict[str, Any] | None:
    """``service.loop.recommend`` on a study export: the engine refitted to the study's
    observations as the loop gives them, warm-started from the export's engine state (what
    ``GET /studies/{id}/recommendation`` answers)."""
    from types import SimpleNamespace

    from service import loop
    from service.spec import load_spec

    study = document["study"]
    records = [loop.Record.of_row(SimpleNamespace(**e)) for e in document["evaluations"]]
    engine = document.get("engine") or {}
    return loop.recommend(
        load_spec(study["spec"]), records, engine.get("state"), seed=study.get("seed")
    )


def surrogate_pick(document: dict[str, Any]) -> dict[str, Any] | None:
    """The evaluated highest-fidelity point that the study's surrogate ranks highest, beside
    its largest observation (the study's ``best``), from :func:`recommendation`. Gains are
    over the study's baseline. None before the surrogate can be fitted."""
    pick = recommendation(document)
    if pick is None or pick["method"] != "posterior":
        return None
    return {
        "x": pick["x"],
        "posterior_gain_percent": 100.0 * (pick["efficiency"] - 1.0),
        "posterior_std_percent": 100.0 * pick["efficiency_std"],
        "observed_best_x": pick["best_observed"]["x"],
        "observed_best_gain_percent": 100.0 * (pick["best_observed"]["efficiency"] - 1.0),
    }


def resume(client: Any, spec: dict[str, Any], path: Path, mirror: list[int] | None = None) -> int:
    """Import the study exported to ``path`` and resume it; its id. Refused unless its spec
    is this bench's spec for it (a resumed arm must be the same study). ``mirror``: the LES
    case's mirror symmetry, declared for the export's LES evaluations that lack it (runs from
    before the solver wrote it), so that the import and the study take mirror images of them
    as repeats."""
    import json

    from service.spec import load_spec

    document = json.loads(path.read_text())
    if mirror is not None:
        for fidelity in spec["fidelities"]:
            if fidelity["evaluator"] == "les":
                declare_mirror(document, fidelity["name"], mirror)
    # compared parsed: an export from before a spec field was added lacks its default
    if load_spec(document["study"]["spec"]) != load_spec(spec):
        raise SystemExit(f"{path}: its study spec is not this bench's {spec['name']!r} spec")
    study = client.import_study(document)
    done = sum(f["succeeded"] for f in study["fidelities"])
    print(f"imported {path} as study {study['id']} ({done} evaluations done); resuming", flush=True)
    client.resume(study["id"])
    return int(study["id"])


def save(client: Any, study_id: int, path: Path) -> None:
    """Write the study's JSON export to ``path`` (through a temporary file: a reader never
    sees half a document)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    partial.write_text(client.export(study_id, format="json"))
    partial.replace(path)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="two_turbines_d8", help="LES case id")
    parser.add_argument("--mf-budget", type=int, default=10, help="LES evaluations, MF")
    parser.add_argument("--sf-budget", type=int, default=20, help="LES evaluations, SF")
    parser.add_argument("--ranks", type=int, default=1, help="MPI ranks of each LES run")
    parser.add_argument("--state", type=Path, default=None, help="state folder (default: new)")
    parser.add_argument("--timeout-h", type=float, default=48.0)
    parser.add_argument(
        "--studies",
        nargs="+",
        choices=("mf", "sf"),
        default=["mf", "sf"],
        help="which studies to run (one at a time shares the LES worker with nothing else)",
    )
    parser.add_argument(
        "--save", type=Path, default=None, help="write each study's export to DIR/<name>.json"
    )
    parser.add_argument(
        "--resume-from",
        nargs="+",
        default=[],
        metavar="NAME=FILE",
        help="import and resume a study from its export (mf=FILE, sf=FILE) instead of submitting",
    )
    parser.add_argument(
        "--mirror",
        default=None,
        metavar="PI",
        help="with --resume-from: the case's mirror symmetry (0,1 for two_turbines_d8) for the "
        "export's LES runs from before the solver wrote it",
    )
    parser.add_argument(
        "--les-inflow",
        type=Path,
        default=None,
        metavar="FILE",
        help="bench/les_inflow_validation.py's JSON of the LES case's precursor: the studies' "
        "inflow (so the FLORIS level's) becomes its hub speed and TI",
    )
    parser.add_argument("--table", nargs="+", type=Path, default=None, metavar="FILE",
                        help="print the LES runs of exported studies, run nothing")  # fmt: skip
    add_json_arg(parser)
    args = parser.parse_args(argv)
    if args.table:
        import json

        for path in args.table:
            document = json.loads(path.read_text())
            print(f"{path}:\n{run_table(document)}")
            pick = surrogate_pick(document)
            if pick is not None:
                print(
                    f"largest observation: {pick['observed_best_x']} deg, "
                    f"{pick['observed_best_gain_percent']:+.3f} %; the surrogate's pick among "
                    f"the evaluated points: {[round(v, 2) for v in pick['x']]} deg, posterior "
                    f"{pick['posterior_gain_percent']:+.3f} +- {pick['posterior_std_percent']:.3f} %"
                )
            print()
        return {}
    resume_from = dict(item.split("=", 1) for item in args.resume_from)
    les_inflow = None
    if args.les_inflow is not None:
        import json

        measured = json.loads(args.les_inflow.read_text())["results"]
        les_inflow = {
            "wind_speed": round(float(measured["u_hub_mean"]), 3),
            "turbulence_intensity": round(float(measured["hub_ti"]), 4),
        }
        print(f"studies' inflow from {args.les_inflow}: {les_inflow}", flush=True)
    mirror = [int(v) for v in args.mirror.split(",")] if args.mirror else None
    if unknown := set(resume_from) - set(args.studies):
        parser.error(f"--resume-from names {sorted(unknown)}, not among --studies")

    from service.auth import create_key
    from service.client import MfboClient
    from service.db import session_scope
    from service.supervisor import Cluster, free_port

    state = args.state or Path(tempfile.mkdtemp(prefix="mfbo-les-study-"))
    state.mkdir(parents=True, exist_ok=True)
    database_url = f"sqlite:///{state / 'mfbo.sqlite3'}"
    env = {
        "MFBO_DATABASE_URL": database_url,
        "MFBO_BROKER_URL": f"sqla+sqlite:///{state / 'broker.sqlite3'}",
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
        "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
        "MFBO_LES_RUN_DIR": str(state / "les_runs"),
        "MFBO_LES_PRECURSOR_DIR": str(ROOT / "var" / "precursors"),  # shared with the benches
        "MFBO_LES_LEASE_S": "3600",
        "OMP_NUM_THREADS": "1",
    }
    print(f"state folder {state}; LES case {args.case}", flush=True)
    results: dict[str, Any] = {"case": args.case, "state": str(state), "inflow": les_inflow}
    with Cluster(
        "127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state,
        queues=("floris", "les", "scheduler"),
    ) as cluster:  # fmt: skip
        with session_scope(database_url) as session:
            _, key = create_key(session, scope="user", owner="bench")
        with MfboClient(cluster.url, api_key=key, timeout=60) as client:
            specs = study_specs(
                args.case, args.mf_budget, args.sf_budget, args.ranks, inflow=les_inflow
            )
            ids = {
                name: (
                    resume(client, specs[name], Path(resume_from[name]), mirror)
                    if name in resume_from
                    else client.submit(specs[name])["id"]
                )
                for name in args.studies
            }
            started = {name: time.monotonic() for name in ids}
            for name, study_id in ids.items():

                def progress(
                    study: dict[str, Any], name: str = name, study_id: int = study_id
                ) -> None:
                    done = {f["name"]: f["succeeded"] + f["failed"] for f in study["fidelities"]}
                    print(f"  {name}: {study['status']}, finished {done}", flush=True)
                    if args.save is not None:
                        save(client, study_id, args.save / f"{name}.json")

                study = client.wait(
                    study_id, poll_s=30.0, timeout_s=3600 * args.timeout_h, progress=progress
                )
                if args.save is not None:
                    save(client, study_id, args.save / f"{name}.json")
                row = summarize(study, client.evaluations(study_id))
                row["wall_h"] = (time.monotonic() - started[name]) / 3600.0
                results[name] = row
                print(f"{name}: {row}", flush=True)
    for name in args.studies:
        row = results[name]
        print(
            f"{name.upper()}: LES gain {row['les_gain_percent']} % with {row['les_runs']} LES "
            f"runs, {row['les_core_hours']:.2f} LES core-hours, {row['wall_h']:.2f} h of wall"
        )
    if "mf" in results and "sf" in results:
        mf, sf = results["mf"], results["sf"]
        if mf["les_gain_percent"] is not None and sf["les_gain_percent"]:
            results["mf_over_sf_gain"] = mf["les_gain_percent"] / sf["les_gain_percent"]
        results["mf_over_sf_les_runs"] = mf["les_runs"] / max(sf["les_runs"], 1)
        print(
            f"MF / SF gain {results.get('mf_over_sf_gain')} (target >= {GAIN_TARGET}); MF / SF "
            f"LES runs {results['mf_over_sf_les_runs']:.2f} (target <= {RUNS_TARGET})"
        )
    report(results, args.json, title="GCH -> LES through the service against SF LES")
    return results


if __name__ == "__main__":
    main()
