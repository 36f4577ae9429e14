"""What the dashboard's plots need, computed once per study state and never on a poll's path.

Three kinds of data, each keyed by the part of a study's state it depends on:

- the study's summary (:func:`study_state` changes with every status change of the study or
  of one of its evaluations): :func:`service.api.views.study_detail` over every evaluation,
  computed in the request that first sees the new state and shared by every later poll;
- the surrogate slice (keyed by the last surrogate snapshot, i.e. once per BO step): the
  engine's own model refitted from that snapshot's hyperparameters, its mean and std per
  fidelity and the (MF)UCB acquisition along one controlled turbine's yaw;
- the best configuration (keyed by the best evaluation): a FLORIS hub-height plane and each
  fidelity's per-turbine efficiency at that yaw.

The last two take up to seconds (a surrogate fit, FLORIS runs), so :class:`PlotCache` computes
them on one background thread: a request gets the result for the current state if it is
ready, else the newest earlier one marked stale (or nothing yet) and polls again.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from service import loop
from service.api.views import study_detail
from service.models import (
    Evaluation,
    EvaluationSource,
    EvaluationStatus,
    Study,
    SurrogateSnapshot,
)
from service.models.evaluation import extra_members
from service.spec import parsed_spec

logger = logging.getLogger(__name__)

#: Points of a surrogate slice along one yaw angle.
SLICE_POINTS = 121
#: Resolution of the FLORIS hub-height plane (stream-wise, span-wise).
FLOW_RESOLUTION = (240, 80)
#: Fields of ``StudyDetail`` the dashboard's summary leaves out: the spec is fetched once
#: (``GET /studies/{id}``), convergence points go out incrementally with the evaluations.
_SUMMARY_EXCLUDE = {"spec", "convergence"}


# -- study state ----------------------------------------------------------------------------
def study_states(session: Session, studies: Sequence[Study]) -> dict[int, str]:
    """A key per study that changes whenever the study or any of its evaluations changes
    status: ``created:version:status|status=count/max_id,...``. One grouped query over the
    ``(study_id, status)`` index, whatever the number of evaluations."""
    ids = [s.id for s in studies]
    counts: dict[int, list[str]] = {i: [] for i in ids}
    if ids:
        rows = session.execute(
            select(
                Evaluation.study_id,
                Evaluation.status,
                func.count(Evaluation.id),
                func.max(Evaluation.id),
            )
            .where(Evaluation.study_id.in_(ids))
            .group_by(Evaluation.study_id, Evaluation.status)
        ).all()
        for study_id, status, n, last in rows:
            counts[study_id].append(f"{status}={n}/{last}")
    # the creation time too: SQLite may give a deleted study's id to a new one
    return {
        s.id: f"{s.created_at.timestamp()}:{s.version}:{s.status}|" + ",".join(sorted(counts[s.id]))
        for s in studies
    }


#: The columns of an evaluation that ``views.study_detail`` reads (with
#: ``loop.Record.of_row``): loading only these, as plain rows with the same attributes,
#: halves the time of a summary over 1000 evaluations.
_SUMMARY_COLUMNS = (
    Evaluation.id,
    Evaluation.fidelity,
    Evaluation.fidelity_index,
    Evaluation.status,
    Evaluation.source,
    Evaluation.error,
    Evaluation.wall_time,
    Evaluation.core_seconds,
    Evaluation.farm_power,
    Evaluation.x,
    Evaluation.yaw,
    *extra_members(loop.EXTRA_KEYS),  # the paired gain (loop.on_study_levels) and the noise
)


def _summary_rows(session: Session, study_id: int) -> list[Any]:
    return list(
        session.execute(
            select(*_SUMMARY_COLUMNS).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
        ).all()
    )


def summary_payload(study: Study, evaluations: Sequence[Any]) -> dict[str, Any]:
    """The study's summary (``StudyDetail`` less spec; convergence kept apart) plus what the
    dashboard adds: budget progress and what a single-fidelity run at the highest fidelity
    would have cost so far.

    Args:
        evaluations: the study's evaluations in id order: ORM rows, or rows of
            ``_SUMMARY_COLUMNS``.
    """
    detail = study_detail(study, evaluations)
    body = detail.model_dump(mode="json", exclude=_SUMMARY_EXCLUDE)
    budgets = study.spec.get("optimizer", {}).get("max_evaluations", {})
    names = [f["name"] for f in study.spec["fidelities"]]
    succeeded = sum(f.succeeded for f in detail.fidelities)
    budget = sum(budgets.values()) if budgets and all(n in budgets for n in names) else None
    top = detail.fidelities[-1]
    per_run = top.core_seconds / top.succeeded if top.succeeded else None
    finished = sum(f.succeeded + f.failed for f in detail.fidelities)
    body["progress"] = {"succeeded": succeeded, "budget": budget}
    body["cost"] = {
        "core_seconds": sum(f.core_seconds for f in detail.fidelities),
        "highest_fidelity": top.name,
        "highest_core_seconds_per_run": per_run,
        "single_fidelity_core_seconds": None if per_run is None else per_run * finished,
        "finished_evaluations": finished,
    }
    body["mode"] = detail.mode
    return {
        "summary": body,
        "convergence": [p.model_dump(mode="json") for p in detail.convergence],
    }


class SummaryCache:
    """Study summaries by study state (a computed summary is shared by every poll that sees
    the same state; thread-safe; the oldest studies are forgotten first)."""

    def __init__(self, max_studies: int = 512) -> None:
        self._lock = threading.Lock()
        self._entries: OrderedDict[int, tuple[str, dict[str, Any]]] = OrderedDict()
        self.max_studies = max_studies
        self.computed = 0  # how many summaries were computed (for tests and the bench)

    def get(self, session: Session, study: Study, state: str) -> dict[str, Any]:
        with self._lock:
            entry = self._entries.get(study.id)
            if entry is not None and entry[0] == state:
                self._entries.move_to_end(study.id)
                return entry[1]
        payload = summary_payload(study, _summary_rows(session, study.id))
        with self._lock:
            self._entries[study.id] = (state, payload)
            self._entries.move_to_end(study.id)
            self.computed += 1
            while len(self._entries) > self.max_studies:
                self._entries.popitem(last=False)
        return payload


# -- background plot data -------------------------------------------------------------------
class PlotCache:
    """Plot data computed on one background thread, at most one computation per key at once.

    ``get(key, state, compute)`` never waits: it returns ``(data, ready)``: the result for
    this state when it is ready, else the newest result for ``key`` from an earlier state (or
    None) with ``ready=False``, and it makes sure ``compute()`` runs for this state. While a
    key's computation runs, only the newest state asked for waits behind it (states that
    came and went meanwhile are skipped, so a fast study never builds a backlog). A
    computation that raises stores ``{"error": message}``, so a broken input is reported
    instead of being retried on every poll.
    """

    def __init__(self, max_entries: int = 256) -> None:
        self._lock = threading.Lock()
        self._done: OrderedDict[Hashable, tuple[Hashable, dict[str, Any]]] = OrderedDict()
        self._running: dict[Hashable, Hashable] = {}  # key -> state being computed
        self._wanted: dict[Hashable, tuple[Hashable, Callable[[], dict[str, Any]]]] = {}
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dashboard-plots")
        self.max_entries = max_entries
        self.computed = 0  # computations finished (for tests and the bench)

    def get(
        self, key: Hashable, state: Hashable, compute: Callable[[], dict[str, Any]]
    ) -> tuple[dict[str, Any] | None, bool]:
        with self._lock:
            entry = self._done.get(key)
            if entry is not None and entry[0] == state:
                self._done.move_to_end(key)
                return entry[1], True
            if key not in self._running:
                self._start(key, state, compute)
            elif self._running[key] != state:
                self._wanted[key] = (state, compute)
            return (entry[1] if entry is not None else None), False

    def _start(self, key: Hashable, state: Hashable, compute: Callable[[], dict[str, Any]]) -> None:
        self._running[key] = state
        self._executor.submit(self._run, key, state, compute)

    def _run(self, key: Hashable, state: Hashable, compute: Callable[[], dict[str, Any]]) -> None:
        try:
            data = compute()
        except Exception as exc:  # shown to the user beside the plot
            logger.exception("dashboard plot data %r failed", key)
            data = {"error": f"{type(exc).__name__}: {exc}"}
        with self._lock:
            self._done[key] = (state, data)
            self._done.move_to_end(key)
            del self._running[key]
            self.computed += 1
            wanted = self._wanted.pop(key, None)
            if wanted is not None and wanted[0] != state:
                self._start(key, *wanted)
            while len(self._done) > self.max_entries:
                self._done.popitem(last=False)

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


def last_snapshot_iteration(session: Session, study_id: int) -> int | None:
    return session.scalar(
        select(func.max(SurrogateSnapshot.iteration)).where(SurrogateSnapshot.study_id == study_id)
    )


def surrogate_slice(
    read_sessions: sessionmaker, study_id: int, iteration: int, turbine: int
) -> dict[str, Any]:
    """The surrogate the engine proposed from at step ``iteration``, along one yaw angle.

    The model is refitted to the observations that step saw (succeeded evaluations older than
    the step's newest proposal) from the step's stored hyperparameters, so it is the one the
    engine used (in sequential mode exactly). The other controlled turbines stay at the best
    highest-fidelity point so far (the paper's slice through the optimum).

    Args:
        turbine: position in ``controls.turbines`` (0..d-1) of the yaw angle to vary.

    Returns:
        ``{"x": [deg], "levels": [{name, mean, std}] (farm power [W]), "acquisition": [W],
        "acquisition_kind", "next": {x, fidelity, evaluation_id} | None, "through": [deg],
        "observations": [{x, y, fidelity}] (d = 1 only), "iteration", "turbine"}``.
    """
    import torch

    from service.engine import stopping
    from service.engine._threads import single_threaded
    from service.engine.acquisition import MFUCB, UCB
    from service.engine.suggest import Engine

    with read_sessions() as session:
        study = session.get(Study, study_id)
        if study is None:
            raise LookupError(f"study {study_id} does not exist")
        spec = parsed_spec(study.spec)
        snapshot = session.scalars(
            select(SurrogateSnapshot).where(
                SurrogateSnapshot.study_id == study_id, SurrogateSnapshot.iteration == iteration
            )
        ).one()
        rows = session.execute(
            select(
                Evaluation.id,
                Evaluation.x,
                Evaluation.fidelity_index,
                Evaluation.farm_power,
                Evaluation.status,
                Evaluation.source,
                Evaluation.error,
                Evaluation.turbine_powers,
                *extra_members(loop.EXTRA_KEYS),
            )
            .where(Evaluation.study_id == study_id)
            .order_by(Evaluation.id)
        ).all()
        seed, state = study.seed, snapshot.state
    records = [loop.Record.of_row(r) for r in rows]
    d = spec.dim
    if not 0 <= turbine < d:
        raise ValueError(f"turbine {turbine}: expected 0..{d - 1} (a controlled turbine)")
    # The step that wrote the snapshot also wrote the newest proposal (one transaction): the
    # observations it saw are the succeeded evaluations older than that proposal.
    nxt = next((r for r in reversed(records) if r.source == EvaluationSource.ACQUISITION), None)
    first_new = nxt.key if nxt is not None else (records[-1].key + 1 if records else 1)
    # as service.loop.plan handed them to the engine (with their noise, on the study's levels)
    observations = loop.observations([r for r in records if r.key < first_new])
    problem = spec.to_problem(seed=seed)
    engine = Engine(
        problem, mirror=loop.study_mirror(spec, [r for r in records if r.key < first_new])
    )
    engine.load_state_dict(state)
    model = engine.fit(observations)
    if model is None:
        raise ValueError("no surrogate yet: some fidelity has no finished evaluation")
    top = problem.highest
    hf = [o for o in observations if o.fidelity == top]
    through = np.array(max(hf, key=lambda o: o.y).x if hf else [0.0] * d, dtype=float)
    grid = np.linspace(problem.lower[turbine], problem.upper[turbine], SLICE_POINTS)
    points = np.repeat(through[None, :], SLICE_POINTS, axis=0)
    points[:, turbine] = grid
    with single_threaded(), torch.no_grad():
        xt = torch.as_tensor(points, dtype=torch.float64)
        mean, std = model.posterior(xt)
        # the acquisition the engine maximised for this step (Engine._propose)
        if stopping.finishing(problem, observations, engine.mirror):
            ucb = UCB(model, problem.finish_beta)
            acquisition, kind = ucb.forward(xt), f"UCB, finishing (beta {ucb.beta:g})"
        elif problem.n_fidelities == 1:
            acquisition, kind = UCB(model, problem.beta).forward(xt), "UCB"
        else:
            acquisition, kind = MFUCB(model, problem.betas()).value(xt), "MFUCB"
    names = [f.name for f in spec.fidelities]
    return {
        "iteration": iteration,
        "turbine": turbine,
        "turbine_index": spec.controls.turbines[turbine],
        "x": grid.round(4).tolist(),
        "through": through.tolist(),
        "levels": [
            {
                "name": names[m],
                "mean": mean[:, m].numpy().round(2).tolist(),
                "std": std[:, m].numpy().round(2).tolist(),
            }
            for m in range(mean.shape[1])
        ],
        "acquisition": acquisition.numpy().round(2).tolist(),
        "acquisition_kind": kind,
        "next": None
        if nxt is None
        else {"evaluation_id": nxt.key, "x": list(nxt.x), "fidelity": names[nxt.level]},
        "observations": [
            {"x": o.x[turbine], "y": o.y, "fidelity": names[o.fidelity]} for o in observations
        ]
        if d == 1
        else [],
    }


def best_configuration(
    read_sessions: sessionmaker, study_id: int, evaluation_id: int, les_run_dir: Path
) -> dict[str, Any]:
    """The hub-height flow at the best yaw (FLORIS, and LES where a run exists) and every
    fidelity's per-turbine efficiency there.

    Per-turbine efficiency is ``P_i(theta*) / P_i(0)`` within one fidelity (paper figures
    10tlf_powers, 10tmf_powers): FLORIS fidelities are run at both yaw sets here; any other
    fidelity shows it only where stored evaluations at exactly those two yaw sets exist. An
    LES run at the best yaw adds its mean hub-height slice.

    Returns:
        ``{"evaluation_id", "yaw_deg", "turbine_powers" [W] (of the best evaluation),
        "fidelities": [{name, efficiency: [..] | None}],
        "flow": {fidelity, height, x [m], y [m], u [[m/s]]} | None (FLORIS), "les_flow": the
        same from the LES run at the best yaw | None, "rotor_diameter": [m] | None}``.
    """
    from service.evaluators.floris import build_model, turbine_powers

    with read_sessions() as session:
        study = session.get(Study, study_id)
        best = session.get(Evaluation, evaluation_id)
        if study is None or best is None or best.study_id != study_id:
            raise LookupError(f"evaluation {evaluation_id} of study {study_id} does not exist")
        spec = parsed_spec(study.spec)
        rows = session.execute(
            select(
                Evaluation.id,
                Evaluation.fidelity,
                Evaluation.fidelity_index,
                Evaluation.evaluator,
                Evaluation.status,
                Evaluation.source,
                Evaluation.error,
                Evaluation.x,
                Evaluation.yaw,
                Evaluation.farm_power,
                Evaluation.turbine_powers,
                Evaluation.handle,
                *extra_members(loop.EXTRA_KEYS),
            )
            .where(
                Evaluation.study_id == study_id,
                Evaluation.status == EvaluationStatus.SUCCEEDED,
            )
            .order_by(Evaluation.id)
        ).all()
        yaw = np.asarray(best.yaw, dtype=float)
        best_powers = best.turbine_powers
    # paired LES evaluations compare through their gains: their powers on the study's levels
    levelled = loop.on_study_levels([loop.Record.of_row(r) for r in rows])
    stored = [(row, record.turbine_powers) for row, record in zip(rows, levelled, strict=True)]
    zero = np.zeros_like(yaw)
    inflow, farm = spec.inflow, spec.farm
    fidelities: list[dict[str, Any]] = []
    flow: dict[str, Any] | None = None
    les_flow: dict[str, Any] | None = None
    rotor_diameter: float | None = None
    for fidelity in spec.fidelities:
        efficiency = None
        if fidelity.evaluator == "floris":
            fm = build_model(farm.turbine, farm.layout_x, farm.layout_y, str(fidelity.wake_model))
            powers = turbine_powers(
                fm,
                np.stack([yaw, zero]),
                inflow.wind_speed,
                inflow.wind_direction,
                inflow.turbulence_intensity,
            )
            efficiency = (powers[0] / powers[1]).round(5).tolist()
            rotor_diameter = float(np.asarray(fm.core.farm.rotor_diameters).ravel()[0])
            flow = _hub_plane(fm, yaw, spec) | {"fidelity": fidelity.name}  # highest FLORIS wins
        else:

            def at(target: np.ndarray, name: str = fidelity.name) -> Any:
                return next(
                    (
                        (row, powers)
                        for row, powers in stored
                        if row.fidelity == name and np.allclose(row.yaw, target, atol=1e-9)
                    ),
                    (None, None),
                )

            (row_best, p_best), (_, p_zero) = at(yaw), at(zero)
            if p_best is not None and p_zero is not None:
                ratio = np.asarray(p_best, dtype=float) / np.asarray(p_zero, dtype=float)
                efficiency = ratio.round(5).tolist()
            if row_best is not None and row_best.evaluator == "les" and les_flow is None:
                les_flow = _les_hub_slice(row_best.handle, yaw, les_run_dir)
                if les_flow is not None:
                    les_flow["fidelity"] = fidelity.name
        fidelities.append({"name": fidelity.name, "efficiency": efficiency})
    return {
        "evaluation_id": evaluation_id,
        "yaw_deg": yaw.tolist(),
        "turbine_powers": best_powers,
        "fidelities": fidelities,
        "flow": flow,
        "les_flow": les_flow,
        "rotor_diameter": rotor_diameter,
    }


def _les_hub_slice(
    handle: dict[str, Any] | None, yaw: np.ndarray, les_run_dir: Path
) -> dict[str, Any] | None:
    """The mean hub-height slice an LES run wrote (``hub_slice.npz``), for the yaw set of
    that run equal to ``yaw``; None when there is none to read.

    The run folder comes from the row's ``handle``, which only the LES worker writes (an
    external evaluator's report cannot set it), and must lie under ``les_run_dir``: no
    stored value makes the server read a file elsewhere.
    """
    if not handle or not isinstance(handle.get("run_dir"), str):
        return None
    root = Path(les_run_dir).resolve()
    path = (Path(handle["run_dir"]).resolve() / "hub_slice.npz").resolve()
    if not path.is_relative_to(root) or not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as data:
        x, y, u = data["x"], data["y"], data["u"]
        sets = np.atleast_2d(data["yaw_deg"])
        z = float(data["z"])
    member = next((b for b, s in enumerate(sets) if np.allclose(s, yaw, atol=1e-6)), 0)
    return {
        "height": z,
        "x": np.asarray(x, dtype=float).round(1).tolist(),
        "y": np.asarray(y, dtype=float).round(1).tolist(),
        "u": np.asarray(u[member], dtype=float).T.round(2).tolist(),  # (ny, nx)
    }


def _hub_plane(fm: Any, yaw: np.ndarray, spec: Any) -> dict[str, Any]:
    """FLORIS's horizontal plane at hub height for one yaw set (stream-wise velocity)."""
    inflow = spec.inflow
    fm.set(
        wind_speeds=[inflow.wind_speed],
        wind_directions=[inflow.wind_direction],
        turbulence_intensities=[inflow.turbulence_intensity],
        yaw_angles=yaw[None, :],
    )
    height = float(np.asarray(fm.core.farm.hub_heights).ravel()[0])
    nx, ny = FLOW_RESOLUTION
    plane = fm.calculate_horizontal_plane(height=height, x_resolution=nx, y_resolution=ny)
    df = plane.df
    x = np.unique(df["x1"].to_numpy())
    y = np.unique(df["x2"].to_numpy())
    u = df.sort_values(["x2", "x1"])["u"].to_numpy().reshape(len(y), len(x))
    return {
        "height": height,
        "x": x.round(1).tolist(),
        "y": y.round(1).tolist(),
        "u": u.round(2).tolist(),
    }
