"""The two-turbine yaw-gain curve on the HF LES level, paired and with error bars (issue 12).

Runs `les_solver/examples/two_turbines_d8.yaml` (float32) on its cached precursor, theta_2 = 0,
in one batch by default:

* batch "mirrored": theta_1 in {0, +-10, +-12.5, +-15, +-20, +-25} deg (the issue's curve and
  12.5 deg, near the peak the service's studies found). The case's members are the recorded
  inflow and its mirror image, so for this layout (symmetric about y = ly / 2) -theta sees
  the same ensemble as +theta; since the solver takes a batch member from its simulated
  mirror image (`les_solver/symmetry.py`), the negative sets are not simulated, nor is the
  zero-yaw reference where the case pairs with its stored run (`time.reference: cached`):
  10 of the 22 members are simulated, and P(+g) = P(-g) exactly (`--no-mirror-reuse` on the CLI simulates them: their difference is then what
  round-off and the domain's own chaos leave);
* batches "symmetry" ({0, +-15, +-25}) and "curve" ({+-10, +-20}), the earlier layout;
* batch "probe" ({+-15, +-20}, the reference appended): two angles about the D/8 peak and
  the paper's, for another case (`--case`, e.g. `bench/cases/two_turbines_d10.yaml`, the
  paper's D/10 grid) where a full curve costs too much;
* batch "wings" ({+-10, +-17.5, +-25}, the reference appended): run into the probe's `--out`
  (`--batches wings`) and read with it (`--reuse --batches probe wings`), the issue's curve
  and the paper's peak angles in two runs of 5 and 7 simulated members on one precursor.

`--ranks N` runs a batch under `mpirun -n N` (the CLI), one thread per rank.

Each yaw set runs on the case's inflow members and averages until the paired standard error
of every gain is below the case's `time.target_se` (0.25 % of P0), or to its cap. Reported:

* |P(+g) - P(-g)| / P0 at g = 15 and 25 deg (target <= 0.3 %; without Coriolis force and with a
  non-rotating disc the two are the same by symmetry), with the SE of that difference;
* the largest paired SE of a gain, relative to P0 (target <= 0.25 %), and the cost in
  core-minutes per yaw set (target <= 15);
* the gain curve (P - P0) / P0 beside FLORIS GCH on the same inflow (the precursor's hub
  speed and TI), plotted into docs/validation/gain_curve.png, and beside FLORIS with GCH's
  added terms off (the Gauss wake with Bastankhah & Porte-Agel's deflection). The paper's LES
  peak: 0.9 - 1.5 % at 17.7 - 19.1 deg;
* the steered wake's centroid offset at 3 / 5 / 6.5D, LES against GCH and against the
  lifting line's far-wake model (Shapiro et al. 2018) with the LES's own thrust.

`--batches symmetry` runs one batch only; `--reuse` reads finished (or, with `--partial`,
running: progress.json) batches from `--out` without running anything.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/les_gain_validation.py \\
        --json bench/out/gain_d8.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, limit_threads, report, run_les_cli  # noqa: E402

from les_solver.cli import run_case  # noqa: E402
from les_solver.config import CaseConfig  # noqa: E402
from les_solver.io import PROGRESS_FILE, RESULT_FILE  # noqa: E402
from les_solver.physics.turbines import lifting_line_offset, lifting_line_velocity  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "les_solver" / "examples" / "two_turbines_d8.yaml"
BATCHES = {
    "mirrored": [0.0, 10.0, -10.0, 12.5, -12.5, 15.0, -15.0, 20.0, -20.0, 25.0, -25.0],
    "symmetry": [0.0, 15.0, -15.0, 25.0, -25.0],
    "curve": [10.0, -10.0, 20.0, -20.0],
    "probe": [15.0, -15.0, 20.0, -20.0],
    "wings": [10.0, -10.0, 17.5, -17.5, 25.0, -25.0],
}
ASYMMETRY_TARGET = 0.003
SE_TARGET = 0.0025
COST_TARGET_CORE_MIN = 15.0
PAPER_PEAK = {"gain_percent": (0.9, 1.5), "theta_deg": (17.7, 19.1)}


def run_batch(name: str, out: Path, cache: Path, ranks: int = 1, case: Path = CASE) -> dict:
    """Run one batch (theta_2 = 0) of ``case`` and return its result.json."""
    if ranks > 1:
        return run_batch_mpi(name, out, cache, ranks, case)
    config = CaseConfig.from_yaml(case)
    if cache is not None:
        settings = dataclasses.replace(config.inflow.precursor, cache_dir=str(cache))
        config = config.replace(inflow=dataclasses.replace(config.inflow, precursor=settings))
    yaw_sets = [[theta, 0.0] for theta in BATCHES[name]]
    return run_case(config, yaw_sets, out / name, dtype=torch.float32, case_name=case.name)


def run_batch_mpi(name: str, out: Path, cache: Path, ranks: int, case: Path = CASE) -> dict:
    """The same batch through the CLI under ``mpirun -n ranks`` (the solver's z-slabs)."""
    run_les_cli(case, out / name, cache, [f"{theta},0" for theta in BATCHES[name]], ranks)
    return json.loads((out / name / RESULT_FILE).read_text())


def read_batch(name: str, out: Path, partial: bool) -> dict | None:
    for file in (RESULT_FILE, PROGRESS_FILE) if partial else (RESULT_FILE,):
        path = out / name / file
        if path.is_file():
            result = json.loads(path.read_text())
            result["finished"] = file == RESULT_FILE
            return result
    return None


def nrel_5mw(speed: float, ct: float | None = None) -> dict:
    """FLORIS's NREL 5MW turbine, its thrust table scaled to ``C_T = ct`` at ``speed``.

    With ``ct=None`` the table is FLORIS's own (0.787 at 8.0-8.2 m/s). The scaling matches the
    wake model's thrust to the LES disc's (the case's ``ct``), so both model the same wake;
    the power table is left as it is (a gain is a ratio of powers).
    """
    import floris
    import yaml

    library = Path(floris.__file__).parent / "turbine_library" / "nrel_5MW.yaml"
    turbine = yaml.safe_load(library.read_text())
    if ct is not None:
        table = turbine["power_thrust_table"]
        own = float(np.interp(speed, table["wind_speed"], table["thrust_coefficient"]))
        table["thrust_coefficient"] = [c * ct / own for c in table["thrust_coefficient"]]
    return turbine


def disc_ct(turbine) -> float:
    """A case turbine's C_T (from its C_T' where it gives that: C_T = 4a(1 - a), a = C_T'/(4 + C_T'))."""
    if turbine.ct is not None:
        return float(turbine.ct)
    a = turbine.ct_prime / (4.0 + turbine.ct_prime)
    return 4.0 * a * (1.0 - a)


def gch_gains(
    thetas: list[float], speed: float, ti: float, gch_terms: bool = True, ct: float | None = None
) -> list[float]:
    """FLORIS v4 GCH gains (P - P0) / P0 [-] of theta_1 (theta_2 = 0), 7D apart.

    With ``gch_terms=False`` GCH's secondary steering, transverse velocities and yaw-added
    recovery are off, which leaves the Gauss wake with Bastankhah & Porte-Agel (2016)'s
    deflection: the wake model of a deflected wake without the curled wake's extra recovery.
    ``ct``: the turbines' C_T at ``speed`` (`nrel_5mw`; None: FLORIS's table).
    """
    from floris import FlorisModel

    config = FlorisModel.get_defaults()
    config["logging"]["console"]["enable"] = False
    for term in ("secondary_steering", "transverse_velocities", "yaw_added_recovery"):
        config["wake"][f"enable_{term}"] = gch_terms
    config["farm"]["layout_x"] = [0.0, 882.0]
    config["farm"]["layout_y"] = [0.0, 0.0]
    config["farm"]["turbine_type"] = [nrel_5mw(speed, ct)]
    config["flow_field"]["reference_wind_height"] = 90.0
    model = FlorisModel(config)  # the defaults are GCH: gauss + secondary steering + YAR
    yaw = np.array([[0.0, 0.0], *[[t, 0.0] for t in thetas]])
    n = len(yaw)
    model.set(
        wind_speeds=np.full(n, speed),
        wind_directions=np.full(n, 270.0),
        turbulence_intensities=np.full(n, ti),
        yaw_angles=yaw.astype(float),
    )
    model.run()
    farm = model.get_turbine_powers().sum(axis=1)
    return [float(p / farm[0] - 1.0) for p in farm[1:]]


DEFLECTION_X_D = (3.0, 5.0, 6.5)  # downstream of the first disc [D]


def deficit_centroid(u: np.ndarray, reference: np.ndarray, y: np.ndarray, axis: float) -> float:
    """Lateral centroid [m] of the velocity deficit ``reference - u`` within 1.5D of ``axis``."""
    near = np.abs(y - axis) <= 1.5 * 126.0
    deficit = np.clip(reference[near] - u[near], 0.0, None)
    return float((deficit * y[near]).sum() / deficit.sum())


def les_deflection(out: Path, case: CaseConfig) -> dict[str, list[float]]:
    """Mean-wake centre offsets [D] behind the first disc, per theta_1, from hub_slice.npz.

    The time-mean hub-height u of each yaw set (its members averaged; both members are yawed
    the same way in the simulation's frame), against the profile 2D upstream of the disc.
    """
    data = np.load(out / "hub_slice.npz")
    x, y, u, yaw = data["x"], data["y"], data["u"], data["yaw_deg"]
    first = case.turbines[0]
    diameter = first.diameter
    upstream = int(np.argmin(np.abs(x - (first.x - 2 * diameter))))
    by_theta: dict[float, list[np.ndarray]] = {}
    for b in range(len(yaw)):
        by_theta.setdefault(float(yaw[b, 0]), []).append(u[b])
    offsets = {}
    for theta, fields in sorted(by_theta.items()):
        mean = np.mean(fields, axis=0)
        row = []
        for xd in DEFLECTION_X_D:
            i = int(np.argmin(np.abs(x - (first.x + xd * diameter))))
            row.append((deficit_centroid(mean[i], mean[upstream], y, first.y) - first.y) / diameter)
        offsets[f"{theta:g}"] = row
    return offsets


def lifting_line_deflection(
    result: dict, speed: float, rho: float, k_w: float = 0.1
) -> dict[str, list[float]]:
    """Shapiro et al. (2018)'s wake-centre offsets [D] for the same yaw sets, from the LES thrust.

    Lifting line for the initial transverse velocity (`lifting_line_velocity`, the first disc's
    mean thrust in ``result``), carried downstream by their far-wake model with wake growth
    ``k_w`` (`lifting_line_offset`; 0.1 is a typical value for TI of about 8-10 %). Signed as
    `les_deflection` (a positive yaw moves the wake to -y).
    """
    area = math.pi * 126.0**2 / 4.0
    offsets = {}
    for entry in result["yaw_sets"]:
        theta = float(entry["yaw"][0])
        dv0 = lifting_line_velocity(entry["turbines"][0]["thrust"], theta, speed, area, rho=rho)
        magnitudes = lifting_line_offset(DEFLECTION_X_D, dv0 / speed, k_w)
        offsets[f"{theta:g}"] = [-math.copysign(m, theta) for m in magnitudes]  # +yaw: to -y
    return offsets


def gch_deflection(
    thetas: list[float], speed: float, ti: float, ct: float | None = None
) -> dict[str, list[float]]:
    """The same centroids [D] in FLORIS GCH's hub-height plane behind one NREL 5MW turbine."""
    from floris import FlorisModel

    config = FlorisModel.get_defaults()
    config["logging"]["console"]["enable"] = False
    config["farm"]["layout_x"] = [0.0]
    config["farm"]["layout_y"] = [0.0]
    config["farm"]["turbine_type"] = [nrel_5mw(speed, ct)]
    config["flow_field"]["reference_wind_height"] = 90.0
    model = FlorisModel(config)
    d = 126.0
    offsets = {}
    for theta in sorted(thetas):
        model.set(
            wind_speeds=[speed],
            wind_directions=[270.0],
            turbulence_intensities=[ti],
            yaw_angles=np.array([[float(theta)]]),
        )
        row = []
        for xd in DEFLECTION_X_D:
            plane = model.calculate_horizontal_plane(
                height=90.0,
                x_resolution=2,
                y_resolution=241,
                x_bounds=[xd * d, xd * d + 1.0],
                y_bounds=[-3.5 * d, 3.5 * d],
            ).df
            line = plane[plane.x1 == plane.x1.min()].sort_values("x2")
            yy, uu = line.x2.to_numpy(), line.u.to_numpy()
            row.append(deficit_centroid(uu, np.full_like(uu, speed), yy, 0.0) / d)
        offsets[f"{theta:g}"] = row
    return offsets


def points(results: dict[str, dict]) -> list[dict]:
    """(theta_1, gain, SE) relative to each batch's own P0, sorted by theta_1."""
    rows = []
    for name, result in results.items():
        for entry in result["yaw_sets"]:
            rows.append(
                {
                    "batch": name,
                    "theta": entry["yaw"][0],
                    "gain": entry["gain_relative"],
                    "se": entry["gain_se_relative"],
                    "farm_power": entry["farm_power"],
                }
            )
    return sorted(rows, key=lambda r: r["theta"])


def plot(
    rows: list[dict], floris: dict[float, float], path: Path, note: str, grid: str = "D/8"
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    theta = [r["theta"] for r in rows]
    gain = [100 * r["gain"] for r in rows]
    se = [100 * (r["se"] or 0.0) for r in rows]
    ax.errorbar(
        theta, gain, yerr=[2 * s for s in se], fmt="o", capsize=3, label=f"LES {grid} (2 SE)"
    )
    angles = sorted(floris)
    ax.plot(angles, [100 * floris[t] for t in angles], "-", label="FLORIS GCH, same inflow")
    for sign in (1, -1):
        ax.add_patch(
            plt.Rectangle(
                (
                    sign * PAPER_PEAK["theta_deg"][0] if sign > 0 else -PAPER_PEAK["theta_deg"][1],
                    PAPER_PEAK["gain_percent"][0],
                ),
                PAPER_PEAK["theta_deg"][1] - PAPER_PEAK["theta_deg"][0],
                PAPER_PEAK["gain_percent"][1] - PAPER_PEAK["gain_percent"][0],
                alpha=0.25,
                color="gray",
                label="paper's LES peak" if sign > 0 else None,
            )
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("theta_1 [deg] (theta_2 = 0)")
    ax.set_ylabel("farm power gain (P - P0) / P0 [%]")
    ax.set_title(note, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def summarise(results: dict[str, dict]) -> dict:
    figures: dict = {}
    sym = results.get("mirrored") or results.get("symmetry")
    if sym is not None:
        p0 = sym["reference"]["farm_power"]
        by_theta = {e["yaw"][0]: e for e in sym["yaw_sets"]}
        for g in (15.0, 25.0):
            plus, minus = by_theta[g], by_theta[-g]
            diff = abs(plus["farm_power"] - minus["farm_power"]) / p0
            se = [plus["gain_se"], minus["gain_se"]]
            figures[f"asymmetry_{g:g}"] = diff
            figures[f"asymmetry_{g:g}_se"] = (
                math.hypot(*se) / p0 if all(s is not None for s in se) else None
            )
        figures["asymmetry_target"] = ASYMMETRY_TARGET
    mirrored = results.get("mirrored")
    if mirrored is not None:
        # One member alone at +g against the other alone at +g is, by the mirror symmetry,
        # P(+g) - P(-g) on one inflow realisation: the asymmetry a run without the mirrored
        # member would show, and so the bias the mirrored member takes out of the gain.
        members = mirrored.get("inflow_members", [])
        single = {}
        for e in mirrored["yaw_sets"]:
            theta, per_member = e["yaw"][0], e.get("member_gain_relative")
            if theta > 0 and per_member and len(per_member) == 2 and members[1]["mirror"]:
                single[f"{theta:g}"] = abs(per_member[0] - per_member[1])
        figures["single_realisation_asymmetry"] = single
    worst, cost = [], []
    for name, result in results.items():
        worst.append(result["averaging"]["worst_gain_se_relative"])
        cost.append(result["core_seconds_per_yaw_set"] / 60.0)
        figures[f"{name}_finished"] = result["finished"]
        figures[f"{name}_averaged_s"] = result["averaging"]["time"]
        figures[f"{name}_blocks"] = result["averaging"]["blocks"]
        figures[f"{name}_stopped"] = result["averaging"]["stopped"] if result["finished"] else None
        figures[f"{name}_core_min_per_yaw_set"] = cost[-1]
        figures[f"{name}_peak_rss_mb"] = result.get("peak_rss_mb")
        figures[f"{name}_ranks"] = result.get("ranks")
    figures["worst_gain_se_relative"] = max((w for w in worst if w is not None), default=None)
    figures["se_target"] = SE_TARGET
    figures["cost_target_core_min"] = COST_TARGET_CORE_MIN
    figures["peak"] = symmetric_peak(points(results))
    return figures


def symmetric_peak(rows: list[dict]) -> dict | None:
    """The peak of the curve folded about theta = 0 (gains of +-theta averaged where both exist).

    Returns the largest folded gain and its angle (SE: the mean of the pair's, as they are not
    independent), and the vertex of a parabola fitted (by
    weighted least squares, weights 1 / SE^2) through the folded points at |theta| >= 10.
    """
    folded: dict[float, list[tuple[float, float]]] = {}
    for r in rows:
        if r["theta"] != 0.0 and r["se"] is not None:
            folded.setdefault(abs(r["theta"]), []).append((r["gain"], r["se"]))
    if not folded:
        return None
    theta = np.array(sorted(folded))
    gain = np.array([np.mean([g for g, _ in folded[t]]) for t in theta])
    # +theta and -theta on mirrored members are one ensemble (the same numbers to round-off),
    # not two independent estimates: their mean keeps the SE of one
    se = np.array([np.mean([s for _, s in folded[t]]) for t in theta])
    best = int(np.argmax(gain))
    peak = {
        "theta_deg": float(theta[best]),
        "gain": float(gain[best]),
        "gain_se": float(se[best]),
        "folded": {f"{t:g}": [float(g), float(s)] for t, g, s in zip(theta, gain, se, strict=True)},
    }
    if len(theta) >= 3:
        a, b, c = np.polyfit(theta, gain, 2, w=1.0 / np.maximum(se, 1e-12))
        if a < 0:
            vertex = -b / (2 * a)
            peak["parabola_theta_deg"] = float(vertex)
            peak["parabola_gain"] = float(c - b * b / (4 * a))
    return peak


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", type=Path, default=CASE, help="the LES case (theta_2 = 0)")
    parser.add_argument("--out", type=Path, default=ROOT / "var" / "gain_d8")
    parser.add_argument("--cache", type=Path, default=ROOT / "var" / "precursors")
    parser.add_argument("--batches", nargs="+", default=["mirrored"], choices=list(BATCHES))
    parser.add_argument("--ranks", type=int, default=1, help="MPI ranks per batch (mpirun)")
    parser.add_argument(
        "--inflow",
        type=Path,
        default=ROOT / "bench" / "out" / "inflow_d8.json",
        help="bench/les_inflow_validation.py's figures of the precursor (FLORIS's inflow)",
    )
    parser.add_argument("--reuse", action="store_true", help="read results, run nothing")
    parser.add_argument("--partial", action="store_true", help="with --reuse: progress.json too")
    parser.add_argument(
        "--plot", type=Path, default=ROOT / "docs" / "validation" / "gain_curve.png"
    )
    parser.add_argument(
        "--floris-thrust",
        choices=["case", "table"],
        default="case",
        help="FLORIS's C_T at the hub speed: the case's disc's (default; the same wake in both "
        "models) or FLORIS's own NREL 5MW table (0.787 at 8 m/s)",
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads()
    results: dict[str, dict] = {}
    for name in args.batches:
        result = read_batch(name, args.out, args.partial) if args.reuse else None
        if result is None and not args.reuse:
            result = run_batch(name, args.out, args.cache, args.ranks, args.case)
            result["finished"] = True
        if result is not None:
            results[name] = result
    if not results:
        raise SystemExit(f"no batch results under {args.out}")
    rows = points(results)
    case = CaseConfig.from_yaml(args.case)
    grid = f"D/{case.turbines[0].diameter / (case.domain.lx / case.grid.nx):.3g}"
    inflow = json.loads(args.inflow.read_text())
    inflow = inflow.get("results", inflow)  # the --json file of bench/_common.report
    speed, ti = inflow["u_hub_mean"], inflow["hub_ti"]
    ct = disc_ct(case.turbines[0]) if args.floris_thrust == "case" else None
    thetas = [float(t) for t in np.linspace(-30, 30, 61)]
    floris = dict(zip(thetas, gch_gains(thetas, speed, ti, ct=ct), strict=True))
    figures = summarise(results)
    figures["points"] = rows
    figures["floris_inflow"] = {"speed": speed, "ti": ti, "ct": ct or "FLORIS's table"}
    figures["floris_gch_at_points"] = {
        r["theta"]: gch_gains([r["theta"]], speed, ti, ct=ct)[0] for r in rows
    }
    figures["floris_gauss_deflection_only_at_points"] = {
        r["theta"]: gch_gains([r["theta"]], speed, ti, gch_terms=False, ct=ct)[0] for r in rows
    }
    slice_batch = next((n for n in results if (args.out / n / "hub_slice.npz").is_file()), None)
    if slice_batch is not None:  # the steered wake's lateral offset, LES against GCH
        les = les_deflection(args.out / slice_batch, case)
        figures["deflection_x_d"] = list(DEFLECTION_X_D)
        figures["deflection_les_d"] = les
        figures["deflection_gch_d"] = gch_deflection([float(t) for t in les], speed, ti, ct)
        figures["deflection_lifting_line_d"] = lifting_line_deflection(
            results[slice_batch], speed, case.physics.rho
        )
    state = "finished" if all(r["finished"] for r in results.values()) else "partial (running)"
    plot(
        rows,
        floris,
        args.plot,
        f"two turbines 7D, {grid} LES, {state}; U {speed:.2f} m/s, TI {100 * ti:.1f} %, "
        f"disc C_T {disc_ct(case.turbines[0]):.3g}"
        + ("" if ct is not None else " (FLORIS: its table)"),
        grid,
    )
    figures["plot"] = str(args.plot)
    figures["case"] = str(args.case)
    figures["grid"] = grid
    report(figures, args.json, title=f"two-turbine yaw gains (LES {grid})")
    return figures


if __name__ == "__main__":
    main()
