"""NARGP accuracy and speed on the standard multi-fidelity benchmarks, beside Emukit.

For each benchmark pair (lowest fidelity first) and each seed: a Latin hypercube of low-fidelity
points, the high-fidelity points a maximin subset of them (nested, as NARGP prefers; all
models get the same data), and 1000 test points (a Latin hypercube; a uniform grid in 1-D).
Reported per benchmark (medians over seeds):

* relative L2 error ``||mu - f_h|| / ||f_h||`` on the test points of
  ours (``service.engine.nargp.NARGP``), Emukit's ``NonLinearMultiFidelityModel`` (GPy, RBF ARD
  kernels, its defaults: 5 restarts, 100 quasi-MC samples) and a high-fidelity-only GP (ours);
* fit + predict(1000) wall and CPU time of ours and Emukit's, and the speed-ups; both run with
  BLAS limited to one thread, after one untimed warm-up run each (on a shared 2-core machine
  the CPU time is the steadier figure).

Emukit is given inputs scaled to the unit cube and outputs standardised (ours does this itself),
so that neither model is handicapped by the raw scales. Benchmarks and data sizes:

* ``perdikaris`` 1-D: ``f_l = sin(8 pi x)``, ``f_h = (x - sqrt 2) f_l^2`` (Perdikaris et al. 2017),
  50 LF / 14 HF;
* ``currin`` 2-D, ``park`` 4-D, ``borehole`` 8-D: the forms of the Virtual Library of Simulation
  Experiments (sfu.ca/~ssurjano) used by Cutajar et al. 2019 and Emukit, with their data sizes
  12/5, 30/5 and 60/5 (LF/HF), noise-free.

Run: ``.venv/bin/python bench/nargp_accuracy.py [--seeds 0 1 2] [--only currin] [--json OUT]``
(needs ``pip install emukit GPy``, the ``bench`` extra; without it only our figures are shown).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # both models single-threaded, set before numpy loads

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import add_json_arg, format_row, limit_threads, report  # noqa: E402

limit_threads(1)

from service.engine._threads import single_threaded_blas  # noqa: E402
from service.engine.design import latin_hypercube, maximin_subset  # noqa: E402
from service.engine.gp import GP  # noqa: E402
from service.engine.nargp import NARGP  # noqa: E402

Array = np.ndarray


def perdikaris_low(x: Array) -> Array:
    return np.sin(8 * np.pi * x[:, 0])


def perdikaris_high(x: Array) -> Array:
    return (x[:, 0] - np.sqrt(2.0)) * perdikaris_low(x) ** 2


def currin_high(x: Array) -> Array:
    x1, x2 = x[:, 0], x[:, 1]
    with np.errstate(divide="ignore"):
        factor = 1.0 - np.exp(-1.0 / (2.0 * x2))
    return (
        factor
        * (2300 * x1**3 + 1900 * x1**2 + 2092 * x1 + 60)
        / (100 * x1**3 + 500 * x1**2 + 4 * x1 + 20)
    )


def currin_low(x: Array) -> Array:
    x1, x2 = x[:, 0], x[:, 1]
    total = np.zeros(x.shape[0])
    for dx1 in (0.05, -0.05):
        for x2_shift in (x2 + 0.05, np.maximum(0.0, x2 - 0.05)):
            total += currin_high(np.stack([x1 + dx1, x2_shift], axis=1))
    return total / 4.0


def park_high(x: Array) -> Array:
    x1, x2, x3, x4 = x.T
    return (x1 / 2.0) * (np.sqrt(1.0 + (x2 + x3**2) * x4 / x1**2) - 1.0) + (x1 + 3 * x4) * np.exp(
        1.0 + np.sin(x3)
    )


def park_low(x: Array) -> Array:
    x1, x2, x3, _ = x.T
    return (1.0 + np.sin(x1) / 10.0) * park_high(x) - 2.0 * x1 + x2**2 + x3**2 + 0.5


def _borehole(x: Array, numerator_coef: float, denominator_const: float) -> Array:
    rw, r, tu, hu, tl, hl, length, kw = x.T
    log_ratio = np.log(r / rw)
    return (
        numerator_coef
        * tu
        * (hu - hl)
        / (log_ratio * (denominator_const + 2 * length * tu / (log_ratio * rw**2 * kw) + tu / tl))
    )


def borehole_high(x: Array) -> Array:
    return _borehole(x, 2 * np.pi, 1.0)


def borehole_low(x: Array) -> Array:
    return _borehole(x, 5.0, 1.5)


@dataclass(frozen=True)
class Benchmark:
    name: str
    low: Callable[[Array], Array]
    high: Callable[[Array], Array]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    n_low: int
    n_high: int


BENCHMARKS = {
    b.name: b
    for b in (
        Benchmark("perdikaris", perdikaris_low, perdikaris_high, (0.0,), (1.0,), 50, 14),
        Benchmark("currin", currin_low, currin_high, (0.0, 0.0), (1.0, 1.0), 12, 5),
        Benchmark("park", park_low, park_high, (0.0,) * 4, (1.0,) * 4, 30, 5),
        Benchmark(
            "borehole",
            borehole_low,
            borehole_high,
            (0.05, 100.0, 63070.0, 990.0, 63.1, 700.0, 1120.0, 9855.0),
            (0.15, 50000.0, 115600.0, 1110.0, 116.0, 820.0, 1680.0, 12045.0),
            60,
            5,
        ),
    )
}


def make_data(bench: Benchmark, seed: int) -> tuple[list[Array], list[Array], Array, Array]:
    lo, hi = np.asarray(bench.lower), np.asarray(bench.upper)
    x_low = latin_hypercube(bench.n_low, lo, hi, seed)
    x_high = x_low[maximin_subset((x_low - lo) / (hi - lo), bench.n_high)]
    if lo.size == 1:
        x_test = np.linspace(lo[0], hi[0], 1000)[:, None]
    else:
        x_test = latin_hypercube(1000, lo, hi, (seed, 99))
    return (
        [x_low, x_high],
        [bench.low(x_low), bench.high(x_high)],
        x_test,
        bench.high(x_test),
    )


def rel_l2(pred: Array, truth: Array) -> float:
    return float(np.linalg.norm(pred - truth) / np.linalg.norm(truth))


def timed(fn: Callable[[], Array]) -> tuple[Array, float, float]:
    """``fn()`` with its wall and CPU time [s], BLAS limited to one thread for either model."""
    with single_threaded_blas():
        start, cpu = time.perf_counter(), time.process_time()
        out = fn()
        return out, time.perf_counter() - start, time.process_time() - cpu


def run_ours(bench: Benchmark, xs, ys, x_test, seed: int) -> Array:
    model = NARGP(seed=seed, kernel="rbf", bounds=(bench.lower, bench.upper)).fit(xs, ys)
    return model.predict(x_test)[0]


def run_hf_gp(bench: Benchmark, xs, ys, x_test, seed: int) -> Array:
    gp = GP(kernel="rbf", bounds=(bench.lower, bench.upper), seed=seed).fit(xs[-1], ys[-1])
    return gp.predict(x_test)[0]


def run_emukit(bench: Benchmark, xs, ys, x_test, seed: int) -> Array:
    import GPy
    from emukit.multi_fidelity.convert_lists_to_array import convert_xy_lists_to_arrays
    from emukit.multi_fidelity.models.non_linear_multi_fidelity_model import (
        NonLinearMultiFidelityModel,
        make_non_linear_kernels,
    )

    np.random.seed(seed)  # Emukit draws its quasi-MC numbers and restarts from numpy's global RNG
    lo, hi = np.asarray(bench.lower), np.asarray(bench.upper)
    y_mean, y_std = float(np.mean(ys[0])), float(np.std(ys[0]))
    x_arr, y_arr = convert_xy_lists_to_arrays(
        [(x - lo) / (hi - lo) for x in xs], [((y - y_mean) / y_std)[:, None] for y in ys]
    )
    kernels = make_non_linear_kernels(GPy.kern.RBF, 2, lo.size, ARD=True)
    model = NonLinearMultiFidelityModel(x_arr, y_arr, n_fidelities=2, kernels=kernels)
    model.optimize()
    x_query = np.concatenate([(x_test - lo) / (hi - lo), np.ones((x_test.shape[0], 1))], axis=1)
    mean, _ = model.predict(x_query)
    return mean[:, 0] * y_std + y_mean


def emukit_status() -> str | None:
    """None when Emukit and GPy import, else why not (shown in the report)."""
    try:
        import GPy  # noqa: F401
        from emukit.multi_fidelity.models.non_linear_multi_fidelity_model import (  # noqa: F401
            NonLinearMultiFidelityModel,
        )
    except Exception as exc:  # noqa: BLE001 - any import failure is reported, not hidden
        return f"{type(exc).__name__}: {exc}"
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--only", choices=sorted(BENCHMARKS), nargs="+", default=None)
    add_json_arg(parser)
    args = parser.parse_args()
    emukit_error = emukit_status()
    if emukit_error:
        print(f"Emukit unavailable ({emukit_error}); showing our figures only")
    results: dict[str, object] = {"seeds": args.seeds, "emukit_error": emukit_error}
    for name in args.only or list(BENCHMARKS):
        bench = BENCHMARKS[name]
        rows: dict[str, list[float]] = {
            k: []
            for k in ("ours", "emukit", "hf_gp", "t_ours", "t_emukit", "cpu_ours", "cpu_emukit")
        }
        # one untimed run of each model first: imports, first-call and allocation costs
        xs, ys, x_test, _ = make_data(bench, args.seeds[0])
        run_ours(bench, xs, ys, x_test, args.seeds[0])
        if not emukit_error:
            run_emukit(bench, xs, ys, x_test, args.seeds[0])
        for seed in args.seeds:
            xs, ys, x_test, y_test = make_data(bench, seed)
            mean, t_ours, cpu_ours = timed(lambda: run_ours(bench, xs, ys, x_test, seed))  # noqa: B023
            rows["ours"].append(rel_l2(mean, y_test))
            rows["t_ours"].append(t_ours)
            rows["cpu_ours"].append(cpu_ours)
            rows["hf_gp"].append(rel_l2(run_hf_gp(bench, xs, ys, x_test, seed), y_test))
            if not emukit_error:
                mean_e, t_emukit, cpu_emukit = timed(
                    lambda: run_emukit(bench, xs, ys, x_test, seed)  # noqa: B023
                )
                rows["emukit"].append(rel_l2(mean_e, y_test))
                rows["t_emukit"].append(t_emukit)
                rows["cpu_emukit"].append(cpu_emukit)
            print(
                f"  {name} seed {seed}: ours {rows['ours'][-1]:.4g} ({t_ours:.2f} s, "
                f"{cpu_ours:.2f} s CPU)"
                + (
                    f"  emukit {rows['emukit'][-1]:.4g} ({rows['t_emukit'][-1]:.2f} s, "
                    f"{rows['cpu_emukit'][-1]:.2f} s CPU)"
                    if rows["emukit"]
                    else ""
                )
                + f"  hf-only GP {rows['hf_gp'][-1]:.4g}",
                flush=True,
            )
        med = {k: statistics.median(v) for k, v in rows.items() if v}
        entry = {
            "data": f"{bench.n_low} LF / {bench.n_high} HF, d = {len(bench.lower)}",
            "rel_l2_ours": med["ours"],
            "rel_l2_hf_only_gp": med["hf_gp"],
            "fit_predict_s_ours": med["t_ours"],
            "per_seed": rows,
        }
        print(f"{name} ({entry['data']}), medians over {len(args.seeds)} seeds:")
        if "emukit" in med:
            entry.update(
                rel_l2_emukit=med["emukit"],
                fit_predict_s_emukit=med["t_emukit"],
                fit_predict_cpu_s_ours=med["cpu_ours"],
                fit_predict_cpu_s_emukit=med["cpu_emukit"],
                speedup_wall=med["t_emukit"] / med["t_ours"],
                speedup_cpu=med["cpu_emukit"] / med["cpu_ours"],
            )
            for label, ours, theirs in (
                ("relative L2 error (baseline: Emukit)", med["ours"], med["emukit"]),
                ("fit+predict(1000) wall [s] (Emukit)", med["t_ours"], med["t_emukit"]),
                ("fit+predict(1000) CPU [s] (Emukit)", med["cpu_ours"], med["cpu_emukit"]),
            ):
                print("  " + format_row(label, ours, theirs))
        print(
            "  " + format_row("relative L2 error (baseline: HF-only GP)", med["ours"], med["hf_gp"])
        )
        results[name] = entry
    report(results, args.json, title="NARGP accuracy and speed")


if __name__ == "__main__":
    main()
