"""Each study's pick measured again in one LES batch: MF against SF without the winner's curse.

A study's best point is the largest of its noisy LES evaluations, so the gain its own run
reports is biased upwards by the selection, and two studies' picks were measured on different
runs (other averaging windows, perhaps other precursors). This bench takes one yaw set of each
exported study (``GET /studies/{id}/export?format=json``, e.g. ``bench/records/``): the one
it recommends (``--pick recommended``, the default: ``service.loop.recommend``, the
surrogate's best evaluated point where the LES is noisy) or its largest observation
(``--pick observed``), and runs them together in one batch of the LES case, with the zero-yaw reference, on the case's
inflow members: one inflow, one averaging window. Reported per pick: the gain its study
reported and the gain measured here with its paired SE; per pair of picks, the gain of one
over the other, paired sample by sample (batch means of their difference, blocks of
``time.block``), with its SE; and the ratio of the measured gains (the issue's "MF reaches
at least 95 % of the SF gain").

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_pick_remeasure.py \\
        mf=bench/records/study_mf_session10.json sf=bench/records/study_sf_session9.json \\
        --ranks 2 --out var/remeasure --json bench/out/remeasure.json

``--target-se`` and ``--average`` override the case's SE target and cap (a difference of
0.1 % between picks needs a smaller SE than the case's 0.25 %). ``--reuse`` reads a finished
run in ``--out`` instead of running; ``--until T`` uses its samples up to ``T`` only, and
``--groups 0,1 2,3`` also reports each group of inflow members alone (a case with more
members, e.g. ``bench/cases/two_turbines_d8_members4.yaml``: the recorded planes, a copy
shifted by half the span, and the mirror image of each).
"""

from __future__ import annotations

import argparse
import json
import sys
from itertools import combinations
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, case_with_time, report, run_les_cli  # noqa: E402
from les_early_stop import read_powers  # noqa: E402
from les_study_service import recommendation  # noqa: E402

from les_solver.diagnostics.gains import paired_gains  # noqa: E402

CASE = ROOT / "les_solver" / "examples" / "two_turbines_d8.yaml"


def pick(document: dict[str, Any], how: str = "recommended") -> dict[str, Any]:
    """A study export's pick, its yaw of every turbine and the gain its study gives it:
    ``recommended``, the yaw set the study recommends (``service.loop.recommend``: for a
    noisy LES study the surrogate's best evaluated point, with its posterior gain), or
    ``observed``, its largest observation (``study.best``, with that run's gain)."""
    study = document["study"]
    best = study.get("best")
    if not best:
        raise SystemExit(f"study {study.get('name')!r}: no best point yet")
    reported = study.get("gain_percent")
    yaw = [float(v) for v in best["yaw_deg"]]
    if how == "recommended":
        chosen = recommendation(document)
        if chosen is not None:
            yaw = [float(v) for v in chosen["yaw_deg"]]
            reported = 100.0 * (chosen["efficiency"] - 1.0)
    runs = [
        e
        for e in document["evaluations"]
        if e["fidelity"] == study["spec"]["fidelities"][-1]["name"]
    ]
    finished = [e for e in runs if e["status"] == "succeeded"]
    return {
        "study": study["name"],
        "pick": how,
        "yaw_deg": yaw,
        "reported_gain_percent": reported,
        # an evaluation that ran (a repeat did not); a retried one ran once more per attempt
        "les_runs": sum(1 for e in runs if int(e.get("attempts") or 0) > 0),
        "les_attempts": sum(int(e.get("attempts") or 0) for e in runs),
        "les_evaluations": len(finished),
        "les_core_hours": sum(e.get("core_seconds") or 0.0 for e in runs) / 3600.0,
    }


def derived_case(case: Path, out: Path, target_se: float | None, average: float | None) -> Path:
    """The case file with the overrides, written into ``out`` (the case itself otherwise)."""
    if target_se is None and average is None:
        return case
    overrides = {"target_se": target_se, "average": average}
    timing = {key: value for key, value in overrides.items() if value is not None}
    return case_with_time(case, out, "remeasure", **timing)


def _paired(
    picks: dict[str, dict[str, Any]],
    times: Any,
    power: Any,
    reference: int,
    t_start: float,
    block: float,
) -> dict[str, Any]:
    """Each pick's gain over the reference, and each pair's difference, from ``power``
    ``(T, K, M, N)`` (the picks are sets 0..K-2 in order)."""
    names = list(picks)
    sets = list(range(len(names)))
    base = paired_gains(times, power, reference=reference, t_start=t_start, block=block)
    p0 = float(base.farm_power[reference])
    rows: dict[str, Any] = {}
    for name, k in zip(names, sets, strict=True):
        rows[name] = {
            **picks[name],
            "gain_percent": 100.0 * float(base.gain[k]) / p0,
            "gain_se_percent": 100.0 * float(base.gain_se[k]) / p0,
        }
    pairs = {}
    for (a, ka), (b, kb) in combinations(zip(names, sets, strict=True), 2):
        diff = paired_gains(times, power, reference=kb, t_start=t_start, block=block)
        pairs[f"{a}-{b}"] = {
            "gain_percent": 100.0 * float(diff.gain[ka]) / p0,
            "se_percent": 100.0 * float(diff.gain_se[ka]) / p0,
        }
    return {"p0_w": p0, "blocks": base.blocks, "picks": rows, "pairs": pairs}


def measure(
    picks: dict[str, dict[str, Any]],
    out: Path,
    case_path: Path,
    groups: list[list[int]] | None = None,
    until: float | None = None,
) -> dict[str, Any]:
    """Gains of the finished run in ``out`` (its sets: the picks in order), paired against
    the reference and against each other; with ``groups``, the same on each group of inflow
    members alone (``groups`` in the result); with ``until``, on the samples up to that
    time only (a shorter average of the same run)."""
    result = json.loads((out / "result.json").read_text())
    times, power = read_powers(out / "power_timeseries.csv")
    if until is not None:
        keep = times <= until
        times, power = times[keep], power[keep]
    case = yaml.safe_load(case_path.read_text())
    timing = case["time"]
    t_start, block = float(timing.get("spinup", 0.0)), float(timing.get("block", 300.0))
    sets = len(result["yaw_sets"])  # the picks, in order
    if sets != len(picks):
        raise SystemExit(f"{out}: {sets} yaw sets, {len(picks)} picks")
    index = result.get("reference_index")
    reference = sets if index is None else int(index)  # appended after the picks
    table = _paired(picks, times, power, reference, t_start, block)
    members = power.shape[2]
    by_group = {}
    for group in groups or []:
        if not group or any(not 0 <= m < members for m in group):
            raise SystemExit(f"member group {group}: the run has members 0..{members - 1}")
        sub = power[:, :, group, :]
        by_group[",".join(map(str, group))] = _paired(picks, times, sub, reference, t_start, block)
    return {
        "run": str(out),
        **{k: table[k] for k in ("p0_w", "blocks")},
        "averaged_s": (
            result.get("averaging", {}).get("time") if until is None else until - t_start
        ),
        "stopped": result.get("averaging", {}).get("stopped") if until is None else "until",
        "core_seconds": result.get("core_seconds"),
        "members": members,
        "picks": table["picks"],
        "pairs": table["pairs"],
        **({"groups": by_group} if by_group else {}),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("exports", nargs="+", metavar="NAME=FILE", help="study exports (JSON)")
    parser.add_argument("--case", type=Path, default=CASE, help="LES case file")
    parser.add_argument("--ranks", type=int, default=1, help="MPI ranks (mpirun)")
    parser.add_argument("--out", type=Path, default=ROOT / "var" / "remeasure")
    parser.add_argument("--cache", type=Path, default=ROOT / "var" / "precursors")
    parser.add_argument("--target-se", type=float, default=None, help="override time.target_se")
    parser.add_argument("--average", type=float, default=None, help="override time.average [s]")
    parser.add_argument("--reuse", action="store_true", help="read a finished run in --out")
    parser.add_argument(
        "--groups",
        nargs="+",
        default=[],
        metavar="M,M",
        help="also report each group of inflow members alone (e.g. 0,1 2,3)",
    )
    parser.add_argument(
        "--until", type=float, default=None, help="use the samples up to this time [s] only"
    )
    parser.add_argument(
        "--pick",
        choices=("recommended", "observed"),
        default="recommended",
        help="each study's recommended yaw set (the surrogate's pick where it is noisy; "
        "mfbo recommend) or its largest observation",
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    picks = {}
    for item in args.exports:
        name, _, file = item.partition("=")
        if not file:
            parser.error(f"{item!r}: expected NAME=FILE")
        picks[name] = pick(json.loads(Path(file).read_text()), args.pick)
    case = derived_case(args.case, args.out, args.target_se, args.average)
    if not args.reuse:
        yaws = [",".join(f"{v:.6f}" for v in p["yaw_deg"]) for p in picks.values()]
        run_les_cli(case, args.out, args.cache, yaws, args.ranks)
    groups = [[int(m) for m in g.split(",")] for g in args.groups]
    results = measure(picks, args.out, case, groups, args.until)
    for name, row in results["picks"].items():
        print(
            f"{name}: yaw {row['yaw_deg']} deg, its study reported {row['reported_gain_percent']}"
            f" %; measured here {row['gain_percent']:+.3f} +- {row['gain_se_percent']:.3f} %"
        )
    for pair, row in results["pairs"].items():
        print(f"{pair}: {row['gain_percent']:+.3f} +- {row['se_percent']:.3f} % of P0")
    for group, table in results.get("groups", {}).items():
        cells = [
            f"{name} {row['gain_percent']:+.3f} +- {row['gain_se_percent']:.3f} %"
            for name, row in table["picks"].items()
        ]
        cells += [
            f"{pair} {row['gain_percent']:+.3f} +- {row['se_percent']:.3f} %"
            for pair, row in table["pairs"].items()
        ]
        print(f"members {group}: " + "; ".join(cells))
    names = list(results["picks"])
    if len(names) == 2:
        a, b = (results["picks"][n]["gain_percent"] for n in names)
        if b > 0:
            results[f"{names[0]}_over_{names[1]}_gain"] = a / b
            print(f"{names[0]} / {names[1]} measured gain: {a / b:.3f}")
    report(results, args.json, title="Study picks measured again in one LES batch")
    return results


if __name__ == "__main__":
    main()
