"""Latency of ``Engine.suggest()`` for a Horns Rev-like multi-fidelity state.

State: d = 10 yaw angles in [-40, 40] deg, 200 low-fidelity + 30 high-fidelity observations
(the HF points a nested subset of the LF Latin hypercube) of a cheap analytic 10-D pair that
mimics a row of yawed turbines, and 4 evaluations pending (2 LF, 2 HF). Each timed call adds
one new observation first, so every call pays the warm-started NARGP refit (the cache for
unchanged data never kicks in), then conditions on the pending points and optimises MFUCB.

Printed side by side: median warm ``suggest()`` (the figure; target < 1 s on the 2-core dev
machine) and median cold ``suggest()`` (a fresh Engine: full multi-start fit, no warm start,
the baseline), plus the share of the refit in a warm call. Wall and CPU time are both shown:
on a shared machine the CPU time (one thread) is the load-independent figure.

``--farm``: the 80-turbine Horns Rev farm (``cases/horns_rev.yaml``, GCH through FLORIS) at
the end of a wake-sweep study: the sweep is run to its end first, then ``suggest()`` is timed
on the states of its last ``--calls`` steps (each a fresh Engine, as the service's scheduler
makes one per step) and on the finished state; the baseline is one ``suggest()`` of the
``"gp"`` strategy (one GP over all 80 yaws) on the same finished state.

Run: ``.venv/bin/python bench/suggest_latency.py [--calls 9] [--farm] [--json OUT]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import add_json_arg, format_row, limit_threads, report  # noqa: E402

limit_threads(1)

from service.engine import Candidate, Engine, FidelityConfig, Observation, Problem  # noqa: E402
from service.engine.design import latin_hypercube, maximin_subset  # noqa: E402

D = 10
LOWER, UPPER = (-40.0,) * D, (40.0,) * D


def row_power(x: np.ndarray, strength: float, skew: float) -> float:
    """A smooth stand-in for a row's power: each turbine loses cos^1.9 of its yaw, and its
    wake on the next one is weakened by yawing (more so for positive angles)."""
    x = np.radians(np.asarray(x, dtype=float))
    own = np.cos(x) ** 1.9
    deficit = strength * np.exp(-((np.sin(x) + skew) ** 2) / 0.08)
    return float(own.sum() - deficit[:-1].sum() + 0.05 * np.sin(3 * x).sum())


def high(x: np.ndarray) -> float:
    return row_power(x, 0.30, 0.05)


def low(x: np.ndarray) -> float:
    return 0.95 * row_power(x, 0.25, 0.0) + 0.02


def make_state(seed: int = 0) -> tuple[Problem, list[Observation], list[Candidate]]:
    problem = Problem(
        lower=LOWER,
        upper=UPPER,
        fidelities=(
            FidelityConfig(name="gauss", initial_points=200, gamma=8.0, max_in_flight=4),
            FidelityConfig(name="gch", initial_points=30, cost=50.0, max_in_flight=4),
        ),
        beta=0.5,
        tolerance_deg=2.0,
        seed=seed,
    )
    x_low = latin_hypercube(200, LOWER, UPPER, seed)
    x_high = x_low[maximin_subset((x_low + 40.0) / 80.0, 30)]
    obs = [Observation(x=tuple(x), fidelity=0, y=low(x), source="initial") for x in x_low]
    obs += [Observation(x=tuple(x), fidelity=1, y=high(x), source="initial") for x in x_high]
    rng = np.random.default_rng(seed + 1)
    pending = [
        Candidate(x=tuple(rng.uniform(-40, 40, D)), fidelity=m, source="acquisition")
        for m in (0, 0, 1, 1)
    ]
    return problem, obs, pending


def farm_state() -> tuple[Problem, list[Observation], list[int]]:
    """The finished wake-sweep study of ``cases/horns_rev.yaml`` (no LHS points), and the
    number of observations before each of its steps."""
    import dataclasses

    from service.evaluators import get_evaluator
    from service.spec import load_spec

    spec = load_spec(Path(__file__).resolve().parents[1] / "cases" / "horns_rev.yaml")
    problem = spec.to_problem()
    fidelities = tuple(
        dataclasses.replace(f, initial_points=0, max_in_flight=64, max_evaluations=2500)
        for f in problem.fidelities
    )
    problem = dataclasses.replace(problem, fidelities=fidelities, strategy="wake_sweep")
    engine, evaluator = Engine(problem), get_evaluator("floris")
    obs: list[Observation] = []
    steps: list[int] = []

    def run(cands: list[Candidate]) -> None:
        yaw = spec.full_yaw(np.array([c.x for c in cands]))
        for c, r in zip(cands, evaluator.evaluate(spec, spec.highest, yaw), strict=True):
            obs.append(
                Observation(
                    x=c.x,
                    fidelity=0,
                    y=r.farm_power,
                    source=c.source,
                    turbine_powers=tuple(r.turbine_powers),
                )
            )

    run(engine.initial_design())
    while not engine.should_stop(obs).stop:
        steps.append(len(obs))
        run(engine.suggest(obs, [], k=64))
    return problem, obs, steps


def farm_main(args: argparse.Namespace) -> None:
    import dataclasses

    problem, obs, steps = farm_state()
    print(f"  finished sweep: {len(obs)} observations, {len(steps)} steps", flush=True)
    times, cpus = [], []
    for n in [*steps[-args.calls :], len(obs)]:
        start, cpu = time.perf_counter(), time.process_time()
        Engine(problem).suggest(obs[:n], [], k=64)
        times.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    start = time.perf_counter()
    Engine(dataclasses.replace(problem, strategy="gp")).suggest(obs, [])
    gp = time.perf_counter() - start
    med = statistics.median(times)
    print(format_row("80-turbine suggest() median wall [s] (baseline: gp)", med, gp))
    report(
        {
            "state": f"horns_rev 80 turbines, wake sweep, {len(obs)} observations",
            "median_s": med,
            "max_s": max(times),
            "cpu_median_s": statistics.median(cpus),
            "gp_strategy_s": gp,
            "target_s": 1.0,
            "meets_target": med < 1.0,
            "times_s": times,
        },
        args.json,
        title="suggest() latency, 80-turbine farm",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--calls", type=int, default=9, help="timed warm calls")
    parser.add_argument("--cold", type=int, default=3, help="timed cold calls")
    parser.add_argument("--farm", action="store_true", help="the 80-turbine farm instead")
    add_json_arg(parser)
    args = parser.parse_args()
    if args.farm:
        farm_main(args)
        return

    problem, obs, pending = make_state()
    engine = Engine(problem)
    engine.suggest(obs, pending)  # first (cold) fit; also warms up imports and caches
    rng = np.random.default_rng(7)
    warm, warm_cpu, refit = [], [], []
    for i in range(args.calls):
        x = rng.uniform(-40, 40, D)
        m = i % 2
        obs.append(Observation(x=tuple(x), fidelity=m, y=(low, high)[m](x), source="acquisition"))
        start = time.perf_counter()
        engine.fit(obs)
        refit.append(time.perf_counter() - start)
        engine._data_key = None  # measure suggest() with its own refit, not the cached one
        start, cpu = time.perf_counter(), time.process_time()
        out = engine.suggest(obs, pending)
        warm.append(time.perf_counter() - start)
        warm_cpu.append(time.process_time() - cpu)
        assert len(out) == 1, out
        print(
            f"  warm call {i}: {warm[-1]:.3f} s wall, {warm_cpu[-1]:.3f} s CPU "
            f"(refit alone {refit[-1]:.3f} s) -> fidelity {out[0].fidelity}",
            flush=True,
        )
    cold, cold_cpu = [], []
    for _ in range(args.cold):
        start, cpu = time.perf_counter(), time.process_time()
        Engine(problem).suggest(obs, pending)
        cold.append(time.perf_counter() - start)
        cold_cpu.append(time.process_time() - cpu)
        print(f"  cold call: {cold[-1]:.3f} s wall, {cold_cpu[-1]:.3f} s CPU", flush=True)
    med_warm, med_cold = statistics.median(warm), statistics.median(cold)
    print(format_row("suggest() median wall [s] (baseline: cold)", med_warm, med_cold))
    print(
        format_row(
            "suggest() median CPU [s] (baseline: cold)",
            statistics.median(warm_cpu),
            statistics.median(cold_cpu),
        )
    )
    report(
        {
            "state": "d=10, 200 LF + 30 HF (+ 1 per call), 4 pending",
            "warm_median_s": med_warm,
            "warm_max_s": max(warm),
            "warm_cpu_median_s": statistics.median(warm_cpu),
            "cold_cpu_median_s": statistics.median(cold_cpu),
            "refit_median_s": statistics.median(refit),
            "cold_median_s": med_cold,
            "speedup_warm_vs_cold": med_cold / med_warm,
            "target_s": 1.0,
            "meets_target": med_warm < 1.0,
            "warm_s": warm,
            "cold_s": cold,
        },
        args.json,
        title="suggest() latency",
    )


if __name__ == "__main__":
    main()
