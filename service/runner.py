"""Run a whole study in this process: the engine and the evaluators, no server.

This is what ``mfbo run-local SPEC.yaml [--seed N] [--json OUT]`` calls. The loop is the paper's
sequential one (DESIGN.md section 2): the initial design (Latin hypercube per fidelity plus the
zero-yaw baseline at the highest fidelity), then ``suggest`` / evaluate / ``should_stop`` until
the lambda criterion or a budget stops it. Candidates of the same fidelity proposed together are
evaluated with one evaluator call (one batched FLORIS run).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service import loop
from service.engine.records import Candidate
from service.evaluators import EvaluationError, farm_power, get_evaluator
from service.loop import Record
from service.spec import StudySpec, load_spec

__all__ = ["ProgressCallback", "run_local", "stderr_progress", "summarize"]

#: Receives one human-readable progress line per step (initial design, each iteration, stop).
ProgressCallback = Callable[[str], None]


def stderr_progress(line: str) -> None:
    """A progress callback that prints to stderr (what the CLI uses)."""
    print(line, file=sys.stderr, flush=True)


def _evaluate(
    spec: StudySpec, candidates: Sequence[Candidate], start_index: int
) -> list[dict[str, Any]]:
    """Evaluate candidates, one evaluator call per fidelity (per run of a launched
    evaluator's ``batch_size``), and return history records. A call that raises
    :class:`EvaluationError` records its evaluations as failed.

    Records come back in the candidates' order, whatever order the fidelity groups ran in.
    """
    records: list[dict[str, Any] | None] = [None] * len(candidates)
    levels = sorted({c.fidelity for c in candidates})
    for level in levels:
        fidelity = spec.fidelities[level]
        evaluator = get_evaluator(fidelity.evaluator)
        every = [i for i, c in enumerate(candidates) if c.fidelity == level]
        # a launched evaluator's run takes batch_size() yaw sets, as in the service: a run
        # that fails fails those evaluations only
        size = evaluator.batch_size(fidelity) if hasattr(evaluator, "batch_size") else len(every)
        for start in range(0, len(every), max(size, 1)):
            _evaluate_group(spec, candidates, every[start : start + size], start_index, records)
    return [r for r in records if r is not None]


def _evaluate_group(
    spec: StudySpec,
    candidates: Sequence[Candidate],
    idx: list[int],
    start_index: int,
    records: list[dict[str, Any] | None],
) -> None:
    """One evaluator call on ``candidates[idx]`` (one fidelity), written into ``records``."""
    level = candidates[idx[0]].fidelity
    fidelity = spec.fidelities[level]
    evaluator = get_evaluator(fidelity.evaluator)
    yaw_sets = spec.full_yaw(np.array([candidates[i].x for i in idx], dtype=float))
    try:
        results: list[Any] = list(evaluator.evaluate(spec, fidelity, yaw_sets))
        error = None
    except EvaluationError as exc:  # the run failed (e.g. an LES diverged): as the
        results, error = [None] * len(idx), str(exc)  # service, the study goes on
    if len(results) != len(idx):
        raise RuntimeError(
            f"evaluator {fidelity.evaluator!r} returned {len(results)} results for "
            f"{len(idx)} yaw sets (fidelity {fidelity.name!r})"
        )
    for i, result in zip(idx, results, strict=True):
        c = candidates[i]
        gain, gain_se = loop.paired_gain(result.extra) if result is not None else (None, None)
        records[i] = {
            "index": start_index + i,
            "x": [float(v) for v in c.x],
            "fidelity": fidelity.name,
            "level": level,
            "source": c.source,
            "acquisition": c.acquisition,
            "status": loop.SUCCEEDED if result is not None else loop.FAILED,
            "error": error,
            "y": farm_power(result.turbine_powers) if result is not None else None,
            "turbine_powers": list(result.turbine_powers) if result is not None else None,
            "noise": loop.observation_noise(result.extra) if result is not None else None,
            "gain": gain,
            "gain_se": gain_se,
            "mirror": _listed(loop.mirror_map(result.extra)) if result is not None else None,
            "wall_time": result.wall_time if result is not None else None,
            "cost": fidelity.cost,
        }


def _evaluate_step(spec: StudySpec, step: loop.Plan, start_index: int) -> list[dict[str, Any]]:
    """History records of a step's candidates, in their order: a repeat of an earlier
    evaluation (``step.repeats``) takes that one's result at no cost, as in the service;
    the others are evaluated (:func:`_evaluate`)."""
    repeats = step.repeats or (None,) * len(step.candidates)
    fresh = [c for c, r in zip(step.candidates, repeats, strict=True) if r is None]
    evaluated = iter(_evaluate(spec, fresh, start_index))
    records: list[dict[str, Any]] = []
    for i, (c, earlier) in enumerate(zip(step.candidates, repeats, strict=True)):
        if earlier is None:
            record = dict(next(evaluated))
        else:
            copied = loop.repeat_result(earlier)
            record = {
                "x": [float(v) for v in c.x],
                "fidelity": spec.fidelities[c.fidelity].name,
                "level": c.fidelity,
                "source": c.source,
                "acquisition": c.acquisition,
                "status": loop.SUCCEEDED,
                "error": None,
                "y": copied["farm_power"],
                "turbine_powers": copied["turbine_powers"],
                "noise": earlier.noise,
                "gain": earlier.gain,
                "gain_se": earlier.gain_se,
                "mirror": _listed(earlier.mirror),
                "wall_time": 0.0,
                "cost": 0.0,
                "repeat_of": earlier.key,
                "repeat_mirrored": earlier.mirrored,
            }
        record["index"] = start_index + i
        records.append(record)
    return records


def _record(r: Mapping[str, Any]) -> Record:
    powers = r["turbine_powers"]
    return Record(
        level=r["level"],
        x=tuple(r["x"]),
        source=r["source"],
        status=r.get("status", loop.SUCCEEDED),
        farm_power=r["y"],
        turbine_powers=tuple(powers) if powers is not None else None,
        key=r["index"],
        error=r.get("error"),
        noise=r.get("noise"),
        gain=r.get("gain"),
        gain_se=r.get("gain_se"),
        mirror=tuple(r["mirror"]) if r.get("mirror") else None,
        repeat_of=r.get("repeat_of"),
        repeat_mirrored=bool(r.get("repeat_mirrored")),
    )


def _listed(mirror: Sequence[int] | None) -> list[int] | None:
    return list(mirror) if mirror is not None else None


def _eta(r: Mapping[str, Any], baseline: float, highest: int) -> float | None:
    """A history record's eta: ``1 + gain`` for a paired highest-fidelity result
    (``loop.efficiency``), else its power over the baseline (lower fidelities too)."""
    if r["y"] is None:
        return None
    if r.get("gain") is not None and r["level"] == highest:
        return 1.0 + float(r["gain"])
    return float(r["y"]) / baseline


def run_local(
    spec: StudySpec | str | Path | Mapping[str, Any],
    seed: int | None = None,
    progress: ProgressCallback | None = None,
    json_out: str | Path | None = None,
    max_iterations: int | None = None,
) -> dict[str, Any]:
    """Run a study to its end in-process and return its summary.

    Each step is :func:`service.loop.plan` on the records so far, as the service's scheduler
    takes it on its database rows, with the engine state carried between steps as the
    scheduler stores it: so the service reproduces this run.

    Args:
        spec: a :class:`StudySpec`, a path to a spec file, YAML text or a dict.
        seed: overrides the spec's seed (same spec and seed give the same run).
        progress: called with one line per step; :func:`stderr_progress` prints to stderr.
        json_out: if given, the summary is also written there as JSON.
        max_iterations: optional cap on BO iterations (steps after the initial design), on top
            of the spec's own budgets; stops with ``stop_reason`` ``"max_iterations"``.

    Returns:
        The summary from :func:`summarize`: ``best_yaw_deg`` (one per turbine),
        ``best_efficiency``, ``gain_percent``, ``evaluations`` (per fidelity name),
        ``iterations``, ``converged``, ``stop_reason``, ``history``, ...

    Raises:
        SpecError: the spec is invalid.
        EvaluatorUnavailable: a fidelity's evaluator cannot run in this process.
    """
    spec = load_spec(spec)
    say = progress or (lambda _line: None)
    started = time.perf_counter()

    history = _evaluate(spec, loop.initial_design(spec, seed), 0)
    records = [_record(r) for r in history]
    first = loop.summarize(spec, records)
    if first.baseline_power is None:
        base = next((r for r in records if r.source == "baseline"), None)
        if base is not None and base.error:
            raise EvaluationError(
                f"study {spec.name!r}: the zero-yaw baseline ({spec.highest.name}) failed: "
                f"{base.error}"
            )
        raise RuntimeError(
            f"no zero-yaw baseline at the highest fidelity {spec.highest.name!r} in the "
            "initial design"
        )
    say(
        f"[{spec.name}] initial design: "
        + ", ".join(f"{n} {name}" for name, n in first.counts.items())
        + f"; zero-yaw {spec.highest.name} farm power {first.baseline_power / 1e6:.4f} MW"
    )

    iterations, stop_reason, converged = 0, "", False
    state: dict[str, Any] | None = None
    while True:
        if max_iterations is not None and iterations >= max_iterations:
            stop_reason = "max_iterations"
            break
        step = loop.plan(spec, records, state, seed=seed)
        if step.action == loop.Action.FAIL:
            raise EvaluationError(f"study {spec.name!r} failed: {step.error}")
        if step.action != loop.Action.PROPOSE:
            stop_reason = step.reason
            converged = bool(step.decision and step.decision.converged)
            break
        state = step.state
        new = _evaluate_step(spec, step, len(history))
        history.extend(new)
        records.extend(_record(r) for r in new)
        iterations += 1
        best, last = loop.summarize(spec, records), new[-1]
        outcome = (
            f"eta {last['y'] / first.baseline_power:.5f}"
            if last["y"] is not None
            else f"failed ({last['error']})"
        )
        say(
            f"[{spec.name}] iteration {iterations}: {last['fidelity']} at "
            f"[{', '.join(f'{v:.2f}' for v in last['x'])}] deg -> {outcome}; "
            f"best eta {best.best_efficiency:.5f}"
        )

    summary = summarize(
        spec,
        history,
        iterations=iterations,
        converged=converged,
        stop_reason=stop_reason,
        seed=spec.seed if seed is None else int(seed),
    )
    summary["wall_time_s"] = time.perf_counter() - started
    say(
        f"[{spec.name}] stopped after {iterations} iterations ({stop_reason}); best eta "
        f"{summary['best_efficiency']:.5f} ({summary['gain_percent']:+.2f} %)"
    )
    if json_out is not None:
        path = Path(json_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def summarize(
    spec: StudySpec,
    history: Sequence[Mapping[str, Any]],
    *,
    iterations: int,
    converged: bool,
    stop_reason: str,
    seed: int,
) -> dict[str, Any]:
    """The JSON-serialisable summary of a finished (or stopped) study.

    Args:
        spec: the study.
        history: evaluation records in creation order (``x``, ``fidelity``, ``level``, ``y``
            [W], ``source``, ``turbine_powers`` [W], ``cost``, ...).
        iterations: BO iterations after the initial design.
        converged: whether the lambda criterion (not a budget) stopped it.
        stop_reason: the engine's words for why it stopped.
        seed: the seed the engine ran with.

    Returns:
        ``best_yaw_deg`` (every turbine [deg]), ``best_controlled_yaw_deg``, ``best_efficiency``
        (eta: farm power over the zero-yaw farm power, both at the highest fidelity),
        ``gain_percent`` (100 (eta - 1)), ``best_farm_power_w``, ``baseline_power_w``,
        ``best_turbine_powers_w``, ``evaluations`` and ``cost`` per fidelity name,
        ``iterations``, ``converged``, ``stop_reason``, ``history`` (each record with its eta).
    """
    result = loop.summarize(spec, [_record(r) for r in history])
    if result.best is None or result.baseline_power is None:
        raise RuntimeError(f"study {spec.name!r}: no highest-fidelity result to summarise")
    baseline = result.baseline_power
    best = history[result.best.key]
    eta = result.best_efficiency
    return {
        "name": spec.name,
        "seed": seed,
        "fidelities": [f.name for f in spec.fidelities],
        "best_yaw_deg": result.best_yaw,
        "best_controlled_yaw_deg": [float(v) for v in best["x"]],
        "best_efficiency": eta,
        "gain_percent": result.gain_percent,
        "best_farm_power_w": float(result.best.farm_power),  # on the study's level
        "best_turbine_powers_w": list(result.best.turbine_powers or best["turbine_powers"]),
        "baseline_power_w": baseline,
        "evaluations": {
            f.name: sum(1 for r in history if r["fidelity"] == f.name) for f in spec.fidelities
        },
        "cost": {
            f.name: float(sum(r["cost"] for r in history if r["fidelity"] == f.name))
            for f in spec.fidelities
        },
        "iterations": iterations,
        "converged": bool(converged),
        "stop_reason": stop_reason,
        "failed": sum(1 for r in history if r.get("status") == loop.FAILED),
        "history": [{**r, "eta": _eta(r, baseline, len(spec.fidelities) - 1)} for r in history],
    }
