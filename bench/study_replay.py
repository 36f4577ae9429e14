"""Replay an exported study through today's loop: where it would have taken a repeat.

    .venv/bin/python bench/study_replay.py bench/records/study_mf_session10.json [--json OUT]
    .venv/bin/python bench/study_replay.py bench/records/study_sf_session12.json --mirror les=0,1

The study's initial design is taken as recorded; then, step by step, ``service.loop.plan``
is asked for the next proposal given the records so far (the engine state carried from step
to step, as the scheduler does):

* a proposal that repeats a succeeded evaluation (``loop.repeat_of``, the fidelity's
  ``repeat_tolerance()``) is taken as the scheduler takes it: that evaluation's result, no run;
* any other proposal must be the study's next recorded evaluation (same fidelity, the same
  point within ``--match-deg``): its recorded result is taken; where the loop proposes
  something else, the replay stops there ("diverged"), since it cannot run it;
* a ``stop`` ends the replay.

A repeat may be the mirror image of an evaluation whose evaluator declared the mirror
symmetry (``extra.mirror_turbines``: today's LES on a mirror-symmetric case;
``service.loop.mirror_map``). ``--mirror FIDELITY=PI`` declares it for a fidelity's recorded
evaluations that lack it (runs from before the solver wrote it: the D/8 case has it, with
``PI`` = ``0,1`` on the two-turbine row).

Printed: each step (recorded evaluation, or repeat of which), then per fidelity the
evaluations, runs and core-hours the study had against those the replay needed, and how the
replay ended. The baseline is the recorded study itself, in the same output.

A study recorded under another version of the loop (one that saw other observations: before
``loop.on_study_levels``, session 10's MF arm) diverges from the replay early. For it the
record check says which of its recorded evaluations were themselves repeats under the rule
(``loop.repeat_of`` of each recorded point against the succeeded evaluations before it), and
what the study cost without their runs: what the rule saves where the study's decisions do
not depend on the copy's difference from the run (a repeat's run is the same realisation).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, declare_mirror, limit_threads, report  # noqa: E402


def replay(document: dict[str, Any], match_deg: float = 0.01) -> dict[str, Any]:
    """Replay an export (``GET /studies/{id}/export``); see the module docstring."""
    from service import loop
    from service.spec import load_spec

    study = document["study"]
    spec = load_spec(study["spec"])
    seed = study.get("seed")
    rows = sorted(document["evaluations"], key=lambda e: e["id"])
    designed = [e for e in rows if e["source"] != "acquisition"]
    recorded = [e for e in rows if e["source"] == "acquisition"]
    records = [loop.Record.of_row(SimpleNamespace(**e)) for e in designed]
    cost = {e["id"]: float(e.get("core_seconds") or 0.0) for e in rows}
    runs = {e["id"]: int(e.get("attempts") or 0) for e in rows}
    taken = [e["id"] for e in designed]  # ids of recorded evaluations the replay used
    steps: list[dict[str, Any]] = []
    state: dict[str, Any] | None = None
    ended, reason = "records", "the record has no further evaluation"
    next_key = max(e["id"] for e in rows) + 1  # keys for repeats, past the recorded ids
    while True:
        plan = loop.plan(spec, records, state, seed=seed, sequential=True)
        if plan.action != loop.Action.PROPOSE:
            ended, reason = plan.action.value, plan.reason
            break
        state = plan.state
        (candidate,), (earlier,) = plan.candidates, plan.repeats
        name = spec.fidelities[candidate.fidelity].name
        if earlier is not None:
            copied = loop.repeat_result(earlier)
            records.append(
                loop.Record(
                    level=candidate.fidelity,
                    x=tuple(float(v) for v in candidate.x),
                    source="acquisition",
                    farm_power=copied["farm_power"],
                    turbine_powers=tuple(copied["turbine_powers"] or ()) or None,
                    key=next_key,
                    noise=earlier.noise,
                    gain=earlier.gain,
                    gain_se=earlier.gain_se,
                    mirror=earlier.mirror,
                )
            )
            next_key += 1
            steps.append(
                {
                    "fidelity": name,
                    "x": list(candidate.x),
                    "repeat_of": earlier.key,
                    "mirrored": earlier.mirrored,
                }
            )
            continue
        if not recorded:
            ended, reason = "records", "the loop proposes past the record's last evaluation"
            steps.append({"fidelity": name, "x": list(candidate.x), "beyond_record": True})
            break
        e = recorded[0]
        step = math.dist(candidate.x, e["x"]) / len(candidate.x)
        if e["fidelity_index"] != candidate.fidelity or step > match_deg:
            ended = "diverged"
            reason = (
                f"the loop proposes {name} at {[round(v, 4) for v in candidate.x]}, the record "
                f"has {e['fidelity']} at {[round(v, 4) for v in e['x']]} (evaluation {e['id']})"
            )
            break
        recorded.pop(0)
        records.append(loop.Record.of_row(SimpleNamespace(**e)))
        taken.append(e["id"])
        steps.append({"fidelity": name, "x": list(candidate.x), "evaluation": e["id"]})
    fidelities = {}
    for f in spec.fidelities:
        mine = [e for e in rows if e["fidelity"] == f.name]
        used = [e for e in mine if e["id"] in taken]
        fidelities[f.name] = {
            "recorded_evaluations": len(mine),
            "recorded_runs": sum(runs[e["id"]] for e in mine),
            "recorded_core_hours": sum(cost[e["id"]] for e in mine) / 3600.0,
            "replay_evaluations": len(used)
            + sum(s.get("repeat_of") is not None and s["fidelity"] == f.name for s in steps),
            "replay_runs": sum(runs[e["id"]] for e in used),
            "replay_core_hours": sum(cost[e["id"]] for e in used) / 3600.0,
        }
    summary = loop.summarize(spec, records)
    return {
        "record_check": record_check(spec, rows),
        "study": study.get("name"),
        "recorded_stop_reason": study.get("stop_reason"),
        "ended": ended,
        "reason": reason,
        "steps": steps,
        "fidelities": fidelities,
        "replay_best_x": list(summary.best.x) if summary.best else None,
        "replay_gain_percent": summary.gain_percent,
        "recorded_gain_percent": study.get("gain_percent"),
    }


def record_check(spec: Any, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Which recorded evaluations are repeats of earlier ones under today's rule, and the
    study's runs and core-hours per fidelity without them."""
    from service import loop
    from service.engine.records import Candidate

    before: list[Any] = []
    repeats = []
    for e in rows:
        record = loop.Record.of_row(SimpleNamespace(**e))
        if e["source"] == "acquisition":
            earlier = loop.repeat_of(
                spec, before, Candidate(x=record.x, fidelity=record.level, source="acquisition")
            )
            if earlier is not None:
                repeats.append(
                    {
                        "evaluation": e["id"],
                        "repeat_of": earlier.key,
                        "mirrored": earlier.mirrored,
                        "deg": math.dist(record.x, earlier.x) / len(record.x),
                        "core_seconds": float(e.get("core_seconds") or 0.0),
                    }
                )
        before.append(record)
    skipped = {r["evaluation"] for r in repeats}
    fidelities = {}
    for f in spec.fidelities:
        mine = [e for e in rows if e["fidelity"] == f.name]
        kept = [e for e in mine if e["id"] not in skipped]
        fidelities[f.name] = {
            "runs": sum(int(e.get("attempts") or 0) for e in mine),
            "runs_without_repeats": sum(int(e.get("attempts") or 0) for e in kept),
            "core_hours": sum(float(e.get("core_seconds") or 0.0) for e in mine) / 3600.0,
            "core_hours_without_repeats": sum(float(e.get("core_seconds") or 0.0) for e in kept)
            / 3600.0,
        }
    return {"repeats": repeats, "fidelities": fidelities}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("export", type=Path, help="a study's JSON export")
    parser.add_argument(
        "--match-deg",
        type=float,
        default=0.01,
        help="a proposal matches the recorded evaluation this close [deg per variable]",
    )
    parser.add_argument(
        "--mirror",
        action="append",
        default=[],
        metavar="FIDELITY=PI",
        help="declare the mirror symmetry PI (e.g. les=0,1) for that fidelity's evaluations",
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads(1)
    document = json.loads(args.export.read_text())
    for item in args.mirror:
        name, _, pi = item.partition("=")
        given = declare_mirror(document, name, [int(v) for v in pi.split(",")])
        print(f"mirror symmetry {pi} declared for {given} evaluations of {name}")
    out = replay(document, match_deg=args.match_deg)
    for n, s in enumerate(out["steps"], 1):
        where = ", ".join(f"{v:.4f}" for v in s["x"])
        if s.get("repeat_of") is not None:
            image = "mirror image" if s.get("mirrored") else "repeat"
            what = f"{image} of evaluation {s['repeat_of']}: no run"
        elif s.get("beyond_record"):
            what = "not in the record"
        else:
            what = f"recorded evaluation {s['evaluation']}"
        print(f"step {n:2d}: {s['fidelity']} at [{where}] deg -> {what}")
    print(f"replay ended: {out['ended']} ({out['reason']})")
    print(f"recorded study stopped: {out['recorded_stop_reason']}")
    for name, f in out["fidelities"].items():
        print(
            f"{name}: recorded {f['recorded_evaluations']} evaluations, {f['recorded_runs']} "
            f"runs, {f['recorded_core_hours']:.2f} core-h; replay {f['replay_evaluations']} "
            f"evaluations, {f['replay_runs']} runs, {f['replay_core_hours']:.2f} core-h"
        )
    print(
        f"best: recorded {out['recorded_gain_percent']}, replay {out['replay_gain_percent']} % "
        f"at {out['replay_best_x']}"
    )
    for r in out["record_check"]["repeats"]:
        print(
            f"record check: evaluation {r['evaluation']} repeats evaluation {r['repeat_of']}"
            f"{' (its mirror image)' if r['mirrored'] else ''} ({r['deg']:.2g} deg per variable "
            f"apart; its run: {r['core_seconds']:.0f} core-s)"
        )
    for name, f in out["record_check"]["fidelities"].items():
        print(
            f"record check, {name}: {f['runs']} runs, {f['core_hours']:.2f} core-h as "
            f"recorded; {f['runs_without_repeats']} runs, "
            f"{f['core_hours_without_repeats']:.2f} core-h without the repeats' runs"
        )
    report({k: v for k, v in out.items() if k != "steps"}, None, title="study replay")
    if args.json is not None:  # the steps too
        report(out, args.json, title="study replay")
    return out


if __name__ == "__main__":
    main()
