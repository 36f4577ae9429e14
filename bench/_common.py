"""Shared helpers for the benchmarks in ``bench/``.

Every benchmark prints its figure next to a baseline measured in the same run and can write
both to a JSON file. The API is small and stable so that every benchmark can use it:

```python
parser = argparse.ArgumentParser()
add_json_arg(parser)
args = parser.parse_args()
t = median_time(lambda: work(), repeats=5)            # seconds
results = {"ours_s": t, "baseline_s": t0, "speedup": t0 / t}
report(results, args.json, title="suggest latency")
```
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


def add_json_arg(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--json FILE`` (where to write the results) to a benchmark's parser.

    Args:
        parser: The benchmark's argument parser.

    Returns:
        The same parser, for chaining.
    """
    parser.add_argument(
        "--json", type=Path, default=None, metavar="FILE", help="also write the results here"
    )
    return parser


def limit_threads(n: int = 1) -> None:
    """Pin torch and the BLAS libraries to ``n`` threads so timings are comparable.

    Call it before heavy imports where possible; the environment variables only affect
    libraries loaded afterwards, ``torch.set_num_threads`` takes effect at once.
    """
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    try:
        import torch

        torch.set_num_threads(n)
    except ImportError:  # pragma: no cover - torch is a hard dependency
        pass


def median_time(fn: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls after ``warmup`` calls.

    Args:
        fn: Zero-argument callable to time.
        repeats: Number of timed calls (at least 1).
        warmup: Untimed calls made first (imports, caches, JIT).

    Returns:
        The median of the timed calls [s].
    """
    if repeats < 1:
        raise ValueError(f"median_time: repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if value == 0.0 or not math.isfinite(value):
            return str(value)
        return f"{value:.4g}"
    return str(value)


def format_row(name: str, ours: Any, baseline: Any, unit: str = "") -> str:
    """One aligned line ``name  ours  baseline  ratio`` for printing a figure beside its baseline."""
    ratio = ""
    if isinstance(ours, int | float) and isinstance(baseline, int | float) and ours:
        ratio = f"  (baseline/ours = {baseline / ours:.3g})"
    return f"{name:<40s} ours {_fmt(ours):>12s}{unit}   baseline {_fmt(baseline):>12s}{unit}{ratio}"


def report(results: Mapping[str, Any], json_path: Path | str | None, title: str = "") -> None:
    """Print ``results`` and, if ``json_path`` is given, write them (plus machine info) as JSON.

    Args:
        results: JSON-serialisable mapping of figure names to values (nested dicts allowed).
        json_path: File to write, or None to only print.
        title: Heading printed above the results and stored under ``"title"``.
    """
    if title:
        print(f"== {title} ==")
    for key, value in results.items():
        print(
            f"{key}: {json.dumps(value, default=_fmt) if isinstance(value, dict | list) else _fmt(value)}"
        )
    if json_path is None:
        return
    payload = {
        "title": title,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
        },
        "results": dict(results),
    }
    path = Path(json_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, default=str) + "\n")
    print(f"wrote {path}")


def case_with_time(case: Path, out: Path, suffix: str, **timing: Any) -> Path:
    """The LES case file with ``time`` entries replaced, written into ``out`` as
    ``CASE-SUFFIX.yaml``; a relative precursor ``cache_dir`` is made absolute (it was
    relative to the original file)."""
    import yaml

    data = yaml.safe_load(case.read_text())
    data["time"].update(timing)
    cache = (data.get("inflow") or {}).get("precursor") or {}
    if "cache_dir" in cache:
        cache["cache_dir"] = str((case.parent / cache["cache_dir"]).resolve())
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{case.stem}-{suffix}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_les_cli(
    case: Path | str, out: Path | str, cache: Path | str, yaw_sets: list[str], ranks: int
) -> None:
    """``python -m les_solver run`` in float32 under ``mpirun -n ranks`` (one thread per rank).

    Args:
        case: the case file.
        out: the run's output folder.
        cache: the precursor cache.
        yaw_sets: one ``DEG,DEG,...`` string per yaw set.
        ranks: MPI ranks.
    """
    mpirun = Path(sys.executable).parent / "mpirun"
    command = [str(mpirun), "--oversubscribe", "-n", str(ranks), sys.executable, "-m"]
    command += ["les_solver", "run", str(case), "--out", str(out), "--dtype", "float32"]
    command += ["--cache", str(cache)]
    for yaw in yaw_sets:
        command += ["--yaw", yaw]
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    if os.geteuid() == 0:
        env |= {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    subprocess.run(command, env=env, check=True)


def declare_mirror(document: dict[str, Any], fidelity: str, pi: list[int]) -> int:
    """Give ``fidelity``'s recorded evaluations of an export the mirror symmetry ``pi`` where
    their ``extra`` has none (``--mirror`` of study_replay.py and les_study_service.py); how
    many were given it."""
    given = 0
    for e in document["evaluations"]:
        if e["fidelity"] == fidelity and "mirror_turbines" not in (e.get("extra") or {}):
            e["extra"] = {**(e.get("extra") or {}), "mirror_turbines": list(pi)}
            given += 1
    return given
