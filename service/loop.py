"""The one BO loop: from a study's evaluations to its next proposals, stop decision and summary.

Every caller goes through here: ``service.runner.run_local`` (everything in one process), the
scheduler (``service.scheduling``: it loads rows, calls :func:`plan`, persists the plan), the
REST views and the dashboard (:func:`summarize`). So the meaning of a result, the zero-yaw
baseline, the best point and the gain, is defined once, and the service and ``run-local``
make the same proposals from the same evaluations by construction.

A loop step is a pure function of ``(spec, records, engine state)``: no database, broker or
clock. The engine state is the JSON warm-start of the previous step's fit; it goes through
:func:`portable_state` (a JSON round trip) on every path, so that a state kept in memory and
one read back from the database are the same numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from service.engine.records import Candidate, Observation, StopDecision
from service.evaluators import farm_power

if TYPE_CHECKING:
    from service.spec import StudySpec

__all__ = [
    "Action",
    "Plan",
    "Record",
    "Summary",
    "check_state",
    "efficiency",
    "farm_power",
    "initial_design",
    "observation_noise",
    "observations",
    "on_study_levels",
    "paired_gain",
    "plan",
    "portable_state",
    "summarize",
]

SUCCEEDED, FAILED = "succeeded", "failed"
PENDING_STATUSES = frozenset({"queued", "running"})


#: the keys of an evaluation's ``extra`` that give its noise [W], in order of preference
NOISE_KEYS = ("gain_se", "farm_power_se")
#: the keys of an evaluation's ``extra`` that give its paired gain over the zero-yaw reference
#: of its own run, and that gain's standard error, both relative to that reference's power
GAIN_KEYS = ("gain_relative", "gain_se_relative")
#: the key of an evaluation's ``extra`` that gives its evaluator's mirror symmetry: per
#: turbine, the turbine at its mirrored position (:func:`mirror_map`)
MIRROR_KEY = "mirror_turbines"
#: the key of an LES evaluation's ``extra`` that names its precursor's realisation (its
#: content digest); the study's detail counts them per fidelity
PRECURSOR_KEY = "precursor_digest"
#: the keys of a repeat's ``extra`` (:func:`repeat_result`): the evaluation it copies, and
#: whether it is that one's mirror image
REPEAT_KEY, REPEAT_MIRRORED_KEY = "repeat_of", "repeat_mirrored"
#: every member of ``extra`` the loop reads (a reader that selects columns selects these)
EXTRA_KEYS = NOISE_KEYS + GAIN_KEYS + (MIRROR_KEY, PRECURSOR_KEY, REPEAT_KEY, REPEAT_MIRRORED_KEY)


def _key(value: Any) -> int | None:
    """An evaluation key read from ``extra`` (an int), or None."""
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def row_extra(row: Any) -> Mapping[str, Any] | None:
    """An evaluation row's ``extra``: the ORM object's, or the :data:`EXTRA_KEYS` members a
    plain row selected as columns of those names."""
    return row.extra if hasattr(row, "extra") else getattr(row, "_mapping", None)


def _finite(value: Any, *, low: float = -math.inf) -> float | None:
    if isinstance(value, int | float) and not isinstance(value, bool):
        if math.isfinite(value) and value >= low:
            return float(value)
    return None


def observation_noise(extra: Mapping[str, Any] | None) -> float | None:
    """The known noise of an evaluation, the standard deviation [W] the engine gives its
    observation, from the evaluator's ``extra``: ``gain_se``, else ``farm_power_se``, else
    None (FLORIS: deterministic).

    Why the paired standard error ``gain_se`` and not ``farm_power_se``: the optimiser only
    compares farm powers between yaw sets, and every LES run computes all its yaw sets, and
    its zero-yaw reference, on the same cached precursor inflow. The part of a run's error that
    comes from that inflow realisation is common to every yaw set on it and cancels in those
    comparisons; what remains is the error of the difference from the reference, which the
    LES measures as ``gain_se`` (batch means of the paired difference). ``farm_power_se``
    counts the common part too and would make the GP smooth away gains that the paired runs
    resolve. A result that has no reference (an older ``result.json``, or the reference
    itself) falls back on ``farm_power_se``; a missing or non-finite value means no known
    noise. Both come back in W (``service/evaluators/les.py``).
    """
    if not extra:
        return None
    for key in NOISE_KEYS:
        value = _finite(extra.get(key), low=0.0)
        if value is not None:
            return value
    return None


def paired_gain(extra: Mapping[str, Any] | None) -> tuple[float | None, float | None]:
    """An evaluation's paired gain and its standard error, both relative to the zero-yaw
    reference of its own run (``gain_relative``, ``gain_se_relative`` of the LES evaluator's
    ``extra``), or None where it has none (FLORIS; a gain of -100 % or less is no gain).

    The gain is what a run measures well (the paired difference of a yaw set and its
    reference on one inflow); its farm power is on its run's own level, which moves with the
    stretch of inflow the run averaged and with the precursor's realisation (a study resumed
    on another machine recomputes it): :func:`on_study_levels` puts every paired evaluation
    on its study's baseline instead.
    """
    if not extra:
        return None, None
    gain = _finite(extra.get("gain_relative"), low=-1.0)
    if gain is not None and gain <= -1.0:
        gain = None
    se = _finite(extra.get("gain_se_relative"), low=0.0) if gain is not None else None
    return gain, se


def mirror_map(extra: Mapping[str, Any] | None) -> tuple[int, ...] | None:
    """The mirror symmetry an evaluation's evaluator declared (``extra["mirror_turbines"]``),
    or None: ``pi``, an involution of the layout's turbines, such that the yaw set Y and its
    mirror image ``Y'[pi(i)] = -Y[i]`` have the same farm power and turbine i of one has
    turbine ``pi(i)``'s power of the other, exactly (the LES on a case whose inflow members
    come in mirrored pairs and whose layout maps onto itself: ``les_solver.symmetry``).
    Anything else (not a permutation that is its own inverse) is no symmetry."""
    value = (extra or {}).get(MIRROR_KEY)
    if not isinstance(value, list | tuple) or not value:
        return None
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        return None
    n = len(value)
    if sorted(value) != list(range(n)) or any(value[value[i]] != i for i in range(n)):
        return None
    return tuple(value)


@dataclass(frozen=True, slots=True)
class Record:
    """One evaluation of a study as the loop sees it (a database row or a local result).

    Attributes:
        level: fidelity index, 0 = lowest.
        x: the controlled turbines' yaw angles [deg].
        source: ``initial``, ``baseline`` or ``acquisition``.
        status: ``queued``, ``running``, ``succeeded`` or ``failed``.
        farm_power: the objective [W] once succeeded, else None.
        turbine_powers: each turbine's power [W] once succeeded (the wake sweep judges a
            turbine's yaw by the powers of the turbines in its wake).
        key: the evaluation's id (service) or its index (``run_local``): how it is cited.
        error: why it failed, if it did.
        noise: the known standard deviation of ``farm_power`` [W] (:func:`observation_noise`
            of the evaluator's ``extra``), or None: the engine's ``Observation.noise``.
        gain: the paired gain over its run's zero-yaw reference, relative (:func:`paired_gain`),
            or None.
        gain_se: that gain's standard error, relative, or None.
        mirror: the evaluator's mirror symmetry (:func:`mirror_map`), or None.
        mirrored: True for the mirror image of an evaluation (:func:`repeat_of`): ``x`` and
            ``turbine_powers`` are that evaluation's, reflected.
        repeat_of: for a repeat (:func:`repeat_result`), the key of the evaluation whose
            result it took; else None.
        repeat_mirrored: a repeat taken at that evaluation's mirror image.
    """

    level: int
    x: tuple[float, ...]
    source: str
    status: str = SUCCEEDED
    farm_power: float | None = None
    turbine_powers: tuple[float, ...] | None = None
    key: int | None = None
    error: str | None = None
    noise: float | None = None
    gain: float | None = None
    gain_se: float | None = None
    mirror: tuple[int, ...] | None = None
    mirrored: bool = False
    repeat_of: int | None = None
    repeat_mirrored: bool = False

    @classmethod
    def of_row(cls, row: Any) -> Record:
        """The record of a row of the evaluations table (an ORM object or a plain row with
        ``id, status, fidelity_index, x, farm_power, source, error``, and ``turbine_powers``
        and the noise where the reader needs them: summaries do not, the engine does). The
        noise and the paired gain are read from the row's ``extra`` (an ORM object) or from its
        columns named after :data:`EXTRA_KEYS` (a plain row that selected just those members
        of it)."""
        extra = row_extra(row)
        gain, gain_se = paired_gain(extra)
        return cls(
            level=row.fidelity_index,
            x=tuple(row.x),
            source=str(row.source),
            status=str(row.status),
            farm_power=row.farm_power,
            turbine_powers=(
                tuple(powers) if (powers := getattr(row, "turbine_powers", None)) else None
            ),
            key=row.id,
            error=row.error,
            noise=observation_noise(extra),
            gain=gain,
            gain_se=gain_se,
            mirror=mirror_map(extra),
            repeat_of=_key(extra.get(REPEAT_KEY)) if extra else None,
            repeat_mirrored=bool(extra and extra.get(REPEAT_MIRRORED_KEY) is True),
        )

    @property
    def succeeded(self) -> bool:
        return self.status == SUCCEEDED and self.farm_power is not None

    @property
    def pending(self) -> bool:
        return self.status in PENDING_STATUSES


@dataclass(frozen=True)
class Summary:
    """What a study's evaluations say so far: the baseline, the best point and its gain.

    Attributes:
        baseline_power: zero-yaw farm power at the highest fidelity [W] (the normaliser of
            eta), or None before it is in.
        best: the succeeded highest-fidelity record with the most farm power (earliest on
            ties), or None.
        best_yaw: the best point's yaw of every turbine [deg] (uncontrolled ones at 0).
        best_efficiency: eta of the best point, ``P / P_baseline``.
        gain_percent: ``100 (eta - 1)``.
        counts: succeeded evaluations per fidelity name.
    """

    baseline_power: float | None
    best: Record | None
    best_yaw: list[float] | None
    best_efficiency: float | None
    gain_percent: float | None
    counts: dict[str, int]

    def efficiency(self, record: Record, highest: int) -> float | None:
        """eta of one record (None for lower fidelities or without a baseline)."""
        return efficiency(
            record.farm_power, record.level, self.baseline_power, highest, record.gain
        )


def efficiency(
    power: float | None,
    level: int,
    baseline_power: float | None,
    highest: int,
    gain: float | None = None,
) -> float | None:
    """eta = farm power / zero-yaw farm power, both at the highest fidelity (DESIGN.md 2);
    None for a lower fidelity's power, a missing result or a missing baseline.

    For a paired evaluation (``gain``: its paired gain over its run's zero-yaw reference) it
    is ``1 + gain``: the farm power :func:`on_study_levels` gives it, over the baseline's."""
    if power is None or not baseline_power or level != highest:
        return None
    if gain is not None:
        return 1.0 + gain
    return power / baseline_power


def _anchor(records: Sequence[Record]) -> float | None:
    """The reference power [W] a level's paired evaluations are put on: its zero-yaw
    evaluation's power (the baseline first), else the run reference of its first paired one."""
    done = [r for r in records if r.succeeded]
    zero = next((r for r in done if r.source == "baseline"), None) or next(
        (r for r in done if not any(r.x)), None
    )
    if zero is not None:
        return zero.farm_power
    first = next((r for r in done if r.gain is not None), None)
    return first.farm_power / (1.0 + first.gain) if first is not None else None


def on_study_levels(records: Sequence[Record]) -> list[Record]:
    """The records with every paired evaluation's powers put on its study's own level.

    An LES run measures a yaw set's gain over the zero-yaw reference in the same batch to its
    paired standard error, but the level of both powers is that of the run: of the stretch of
    inflow it averaged and of its precursor's realisation, which a study resumed on another
    machine computes again (docs/validation.md, item 5). So within a fidelity, the farm power
    of a succeeded evaluation with a paired gain g becomes ``P_0 (1 + g)``, its turbines'
    powers scale with it, and its noise is ``P_0 se(g)``; ``P_0`` is the fidelity's zero-yaw
    evaluation (the study's baseline at the highest fidelity), else the reference of its first
    paired evaluation. Evaluations without a gain (FLORIS) are returned as they are. So the
    engine compares two LES runs through their gains, with the error it is told, whatever
    precursor or averaging window each had; the efficiency of a paired evaluation at the
    highest fidelity is exactly ``1 + g``.
    """
    out = list(records)
    for level in {r.level for r in records if r.gain is not None}:
        anchor = _anchor([r for r in records if r.level == level])
        if not anchor:
            continue
        for i, r in enumerate(out):
            if r.level != level or r.gain is None or not r.succeeded:
                continue
            power = anchor * (1.0 + r.gain)
            scale = power / r.farm_power if r.farm_power else None
            if r.gain_se is not None:
                noise = anchor * r.gain_se
            else:
                noise = r.noise * scale if r.noise is not None and scale is not None else r.noise
            powers = r.turbine_powers
            if powers is not None and scale is not None:
                powers = tuple(p * scale for p in powers)
            out[i] = dataclasses.replace(r, farm_power=power, turbine_powers=powers, noise=noise)
    return out


def observations(records: Sequence[Record]) -> list[Observation]:
    """What the engine is given of a study's records: the succeeded ones, on the study's
    levels (:func:`on_study_levels`), in creation order; a repeat marked as the copy it is
    (``Observation.repeat``, :func:`copy_kind`)."""
    by_key = {r.key: r for r in records if r.key is not None}
    return [
        Observation(
            x=r.x,
            fidelity=r.level,
            y=r.farm_power,
            source=r.source,
            turbine_powers=r.turbine_powers,
            noise=r.noise,
            repeat=copy_kind(r, by_key),
        )
        for r in on_study_levels(records)
        if r.succeeded
    ]


def copy_kind(record: Record, by_key: Mapping[Any, Record]) -> str | None:
    """None for a measurement; for a repeat, where it sits against the run whose result it
    carries: ``"same"`` (its point) or ``"mirror"`` (that point's mirror image). A repeat
    may copy a repeat: the chain is followed to its run, and two mirror images make the
    run's own point."""
    if record.repeat_of is None:
        return None
    flipped, seen, current = False, set(), record
    while current is not None and current.repeat_of is not None and current.key not in seen:
        seen.add(current.key)
        flipped ^= current.repeat_mirrored
        current = by_key.get(current.repeat_of)
    return "mirror" if flipped else "same"


def baseline_record(records: Sequence[Record], highest: int) -> Record | None:
    """The zero-yaw evaluation at the highest fidelity: the design's baseline point, else any
    succeeded highest-fidelity point at zero yaw (a design that contains x = 0)."""
    done = [r for r in records if r.level == highest and r.succeeded]
    return next((r for r in done if r.source == "baseline"), None) or next(
        (r for r in done if not any(r.x)), None
    )


def summarize(spec: StudySpec, records: Sequence[Record]) -> Summary:
    """The study's summary from its records (any order of creation; ties go to the first),
    with paired evaluations on the study's levels (:func:`on_study_levels`)."""
    highest = len(spec.fidelities) - 1
    records = on_study_levels(records)
    base = baseline_record(records, highest)
    baseline = base.farm_power if base is not None else None
    best: Record | None = None
    for r in records:
        if r.level == highest and r.succeeded and (best is None or r.farm_power > best.farm_power):
            best = r
    eta = best.farm_power / baseline if best is not None and baseline else None
    done = Counter(r.level for r in records if r.succeeded)
    return Summary(
        baseline_power=baseline,
        best=best,
        best_yaw=[float(v) for v in spec.full_yaw(best.x)] if best is not None else None,
        best_efficiency=eta,
        gain_percent=100.0 * (eta - 1.0) if eta is not None else None,
        counts={f.name: done.get(m, 0) for m, f in enumerate(spec.fidelities)},
    )


#: the recommendation's caution: among the evaluated points it takes the one whose posterior
#: ``mean - RECOMMEND_RISK * sd`` is largest, so that a point the surrogate knows little about
#: (a noisy run at the edge of the box, whose mean reverts towards the prior) does not outrank
#: one the runs pin down
RECOMMEND_RISK = 1.0


def recommend(
    spec: StudySpec,
    records: Sequence[Record],
    state: dict[str, Any] | None = None,
    *,
    seed: int | None = None,
) -> dict[str, Any] | None:
    """The yaw set to use: among the evaluated highest-fidelity points, the one the study's
    surrogate ranks highest, where that fidelity's evaluations are noisy.

    A noisy study's best observation (``Summary.best``) is the largest of its noisy runs, so
    its gain is biased up by that selection, and one lucky run can stand above neighbours that
    say otherwise. The surrogate's posterior at the evaluated points (the engine fitted to
    :func:`observations`, with their known noise, warm-started from ``state``) weighs each
    run by its SE and its neighbours; the pick maximises its mean less
    :data:`RECOMMEND_RISK` SDs (bench/mf_vs_sf.py: on a flat-tailed stand-in the mean alone
    took -40 deg, where one run measured -0.36 +- 0.59 % and the mean reverts towards the
    prior; on the fitted one the same picks as the mean alone but one, 0.003 points apart). Where the highest fidelity has no known noise (FLORIS,
    deterministic) the best observation is the answer (``method`` "observed"), and the
    wake-sweep strategy, which fits no surrogate, gets it too.

    Returns:
        ``{"method": "posterior" | "observed", "x", "yaw_deg", "efficiency",
        "efficiency_std" (None for "observed"), "evaluations" (keys of the records at that
        point, or within the fidelity's ``repeat_tolerance()`` of it), "observed_efficiency"
        (the mean of their efficiencies), "best_observed": {"x", "efficiency"}, "mirror"
        (:func:`study_mirror`'s map where the surrogate is symmetric, so the pick's mirror
        image is as good; else None)}``; None before the baseline and one highest-fidelity
        success.
    """
    summary = summarize(spec, records)
    base = summary.baseline_power
    if not base or summary.best is None:
        return None
    highest = len(spec.fidelities) - 1
    levelled = [r for r in on_study_levels(records) if r.succeeded]
    top = [r for r in levelled if r.level == highest]

    near = spec.fidelities[highest].repeat_tolerance()
    mirror = study_mirror(spec, records)

    def answer(x: tuple[float, ...], method: str, eta: float, std: float | None) -> dict[str, Any]:
        at = [r for r in top if math.dist(r.x, x) / len(x) <= near]  # with its repeats
        return {
            "method": method,
            "x": [float(v) for v in x],
            "yaw_deg": [float(v) for v in spec.full_yaw(x)],
            "efficiency": eta,
            "efficiency_std": std,
            "evaluations": [r.key for r in at],
            "observed_efficiency": math.fsum(r.farm_power for r in at) / len(at) / base,
            "best_observed": {
                "x": [float(v) for v in summary.best.x],
                "efficiency": summary.best_efficiency,
            },
            "mirror": list(mirror) if mirror is not None else None,
        }

    observed = answer(summary.best.x, "observed", summary.best_efficiency, None)
    noisy = spec.fidelities[highest].noise is not None or any(r.noise for r in top)
    if not noisy:
        return observed
    from service.engine.strategies import resolve_strategy
    from service.engine.suggest import Engine  # torch and gpytorch: only where it is needed

    problem = spec.to_problem(seed)
    if resolve_strategy(problem) != "gp":  # the wake sweep fits no surrogate
        return observed
    engine = Engine(problem, mirror=mirror)
    if state is not None:
        engine.load_state_dict(portable_state(state))
    points = sorted({r.x for r in top})
    try:
        mean, std = engine.predict(
            np.array(points, dtype=float), observations=observations(records)
        )
    except RuntimeError:  # no surrogate yet (a fidelity without a success)
        return observed
    k = int(np.argmax(mean - RECOMMEND_RISK * std))
    return answer(points[k], "posterior", float(mean[k]) / base, float(std[k]) / base)


class Action(StrEnum):
    """What a loop step tells its caller to do."""

    PROPOSE = "propose"  # evaluate ``Plan.candidates``
    WAIT = "wait"  # nothing to do until an evaluation in flight reports
    STOP = "stop"  # the study is over: ``Plan.decision`` says why
    FAIL = "fail"  # an evaluation failed for good: ``Plan.error`` says which and why


@dataclass(frozen=True)
class Plan:
    """The outcome of one loop step.

    Attributes:
        action: what to do (:class:`Action`).
        summary: the study's summary from the records the step saw.
        candidates: the new evaluations to create, in this order (``PROPOSE`` only).
        decision: the engine's stop decision (None when the engine was not asked).
        state: the engine's warm-start state after the step (``PROPOSE`` only): pass it to
            the next step.
        engine_seconds: time spent in the engine (stop test, fit and proposal) [s].
        reason: why it waits or stops, in words.
        error: the failure that ends the study (``FAIL`` only).
        repeats: per candidate, the record it repeats (:func:`repeat_of`), or None: a
            repeat is not sent to its evaluator; its caller records it at once as succeeded
            with that record's result (:func:`repeat_result`) and plans again.
    """

    action: Action
    summary: Summary
    candidates: tuple[Candidate, ...] = ()
    repeats: tuple[Record | None, ...] = ()
    decision: StopDecision | None = None
    state: dict[str, Any] | None = None
    engine_seconds: float = 0.0
    reason: str = ""
    error: str | None = None


def mirror_image(spec: StudySpec, record: Record) -> Record | None:
    """``record`` reflected by its evaluator's mirror symmetry (:func:`mirror_map`): the
    evaluation of the mirrored yaw set, which that symmetry says has the same farm power and
    gain and the turbines' powers permuted. None where it declared none, where the map does
    not fit the layout, or where the mirror would yaw a turbine the study does not control."""
    pi = record.mirror
    if pi is None or len(pi) != spec.n_turbines or len(record.x) != spec.dim:
        return None
    yaw = spec.full_yaw(np.asarray(record.x, dtype=float))
    image = np.zeros_like(yaw)
    image[list(pi)] = -yaw
    controlled = list(spec.controls.turbines)
    rest = np.delete(image, controlled)
    if rest.size and np.max(np.abs(rest)) > 0.0:
        return None
    powers = record.turbine_powers
    if powers is not None and len(powers) == len(pi):
        powers = tuple(powers[j] for j in pi)
    return dataclasses.replace(
        record,
        x=tuple(float(v) + 0.0 for v in image[controlled]),
        turbine_powers=powers,
        mirrored=not record.mirrored,
    )


def study_mirror(spec: StudySpec, records: Sequence[Record]) -> tuple[int, ...] | None:
    """The mirror symmetry the study's surrogate may use (``Engine(mirror=...)``), as a map
    of its inputs: ``perm`` with the mirror image of ``x`` being ``x'[perm[j]] = -x[j]``.

    Only where every fidelity has succeeded evaluations and every one of them declared the
    same turbine map ``pi`` (:func:`mirror_map`; a FLORIS evaluation declares none, so a study
    with a FLORIS level has none), ``pi`` takes the controlled turbines onto themselves, and
    ``optimizer.mirror`` is ``"auto"``. ``perm[j]`` is the input of turbine
    ``pi(controls.turbines[j])``; the yaw box is symmetric (``+-yaw_bound``).
    """
    if spec.optimizer.mirror == "off":
        return None
    maps: set[tuple[int, ...] | None] = set()
    for level in range(len(spec.fidelities)):
        done = [r for r in records if r.level == level and r.succeeded]
        if not done:
            return None
        maps.update(r.mirror for r in done)
    if len(maps) != 1:
        return None
    pi = maps.pop()
    if pi is None or len(pi) != spec.n_turbines:
        return None
    controlled = list(spec.controls.turbines)
    if any(pi[t] not in controlled for t in controlled):
        return None
    return tuple(controlled.index(pi[t]) for t in controlled)


def repeat_of(spec: StudySpec, records: Sequence[Record], candidate: Candidate) -> Record | None:
    """The succeeded evaluation of ``candidate``'s fidelity that it repeats, or None.

    A candidate repeats an evaluation at most ``FidelitySpec.repeat_tolerance()`` away from
    it [deg, ``||x - x_r|| / d`` like lambda]: the nearest, the earliest of equals. An
    evaluator that gives one input one output (FLORIS; the LES on one precursor, whose run
    of a point it ran before is the same realisation) would only give that result again,
    so the study takes it instead of running it (at no cost; it still counts as one
    evaluation for the engine, its budgets and its stopping rule, exactly as a run would).

    Where the evaluation's evaluator declared a mirror symmetry (:func:`mirror_map`: the
    LES with mirrored inflow members on a layout that maps onto itself gives -theta exactly
    what it gives +theta), a candidate near its mirror image repeats it too: the record
    returned is then that image (:func:`mirror_image`, ``mirrored`` set), the direct match
    preferred at equal distance.
    """
    tolerance = spec.fidelities[candidate.fidelity].repeat_tolerance()
    if tolerance <= 0.0:
        return None
    x = [float(v) for v in candidate.x]
    found, nearest = None, math.inf
    for r in records:
        if r.level != candidate.fidelity or not r.succeeded or len(r.x) != len(x):
            continue
        for seen in (r, mirror_image(spec, r) if r.mirror is not None else None):
            if seen is None:
                continue
            step = math.dist(x, seen.x) / len(x)
            if step <= tolerance and step < nearest:
                found, nearest = seen, step
    return found


def repeat_result(record: Record) -> dict[str, Any]:
    """What a repeat of ``record`` is recorded with: its farm and turbine powers and the
    members of its ``extra`` that the loop reads (noise, paired gain, mirror symmetry); not
    its cost, which was paid once. ``extra["repeat_of"]`` cites it, and
    ``extra["repeat_mirrored"]`` says the repeat is its mirror image (:func:`repeat_of`)."""
    extra: dict[str, Any] = {REPEAT_KEY: record.key}
    if record.mirrored:  # the mirror image of that evaluation, its turbines permuted
        extra[REPEAT_MIRRORED_KEY] = True
    if record.mirror is not None:  # a repeat answers for its own mirror image as well
        extra[MIRROR_KEY] = list(record.mirror)
    if record.noise is not None:  # read back as its noise whichever key it came from
        extra["gain_se" if record.gain is not None else "farm_power_se"] = record.noise
    if record.gain is not None:
        extra["gain_relative"] = record.gain
        if record.gain_se is not None:
            extra["gain_se_relative"] = record.gain_se
    return {
        "farm_power": record.farm_power,
        "turbine_powers": list(record.turbine_powers) if record.turbine_powers else None,
        "extra": extra,
    }


def portable_state(state: dict[str, Any] | None) -> dict[str, Any] | None:
    """The engine state as it reads back from storage (JSON, numbers as Python floats)."""
    if state is None:
        return None
    return json.loads(json.dumps(state, default=float))


def _engine(
    spec: StudySpec,
    seed: int | None,
    state: dict[str, Any] | None,
    records: Sequence[Record] = (),
) -> Any:
    from service.engine.suggest import Engine  # torch and gpytorch: only where a step fits

    engine = Engine(spec.to_problem(seed), mirror=study_mirror(spec, records))
    if state is not None:
        engine.load_state_dict(state)
    return engine


def check_state(spec: StudySpec, seed: int | None, state: dict[str, Any]) -> None:
    """Raise ValueError if ``state`` is not an engine state for this spec's problem (an
    imported study's warm start: its version, fidelities and kernel must match)."""
    _engine(spec, seed, portable_state(state))


def initial_design(spec: StudySpec, seed: int | None = None) -> list[Candidate]:
    """Latin hypercube per fidelity plus the zero-yaw baseline at the highest fidelity."""
    return _engine(spec, seed, None).initial_design()


def free_slots(spec: StudySpec, pending: Sequence[Candidate]) -> int:
    """How many more evaluations may be in flight now, summed over fidelities."""
    in_flight = Counter(c.fidelity for c in pending)
    return sum(max(f.max_in_flight - in_flight[m], 0) for m, f in enumerate(spec.fidelities))


def _fatal_failure(spec: StudySpec, failed: Sequence[Record]) -> str | None:
    """Why the study's failed evaluations end it, or None while it can go on without them."""
    if not failed:
        return None

    def words(r: Record) -> str:
        return f"evaluation {r.key} ({spec.fidelities[r.level].name}) failed: {r.error}"

    base = next((r for r in failed if r.source == "baseline"), None)
    if base is not None:
        return f"{words(base)}; it is the zero-yaw baseline, without which there is no gain"
    limit = spec.optimizer.max_failed
    if len(failed) > limit:
        return (
            f"{len(failed)} evaluations failed for good, more than optimizer.max_failed = "
            f"{limit}; the last: {words(failed[-1])}"
        )
    return None


def plan(
    spec: StudySpec,
    records: Sequence[Record],
    state: dict[str, Any] | None = None,
    *,
    seed: int | None = None,
    sequential: bool | None = None,
    clock: Any = time.perf_counter,
) -> Plan:
    """One step of the BO loop.

    ``sequential`` studies (the paper's loop) wait until nothing is in flight and then
    propose one candidate; ``async`` studies wait for the initial design, then fill each
    fidelity's free ``max_in_flight`` slots (at most ``optimizer.batch_size`` per step, if
    set), the evaluations in flight passed to the engine as pending points.

    An evaluation that failed for good (its retries spent) is passed to the engine as failed:
    it is not proposed again, proposals steer away from it and it counts against the
    budgets. The study goes on without it, unless it is the zero-yaw baseline or more than
    ``optimizer.max_failed`` evaluations have failed (then ``FAIL``).

    Args:
        spec: the study.
        records: all its evaluations, in creation order (evaluation id order).
        state: the engine state of the previous step's plan (None on the first step).
        seed: overrides ``spec.seed``.
        sequential: overrides ``spec.optimizer.mode``.
        clock: returns seconds; times the engine.

    Returns:
        The :class:`Plan`.
    """
    summary = summarize(spec, records)
    failed = [r for r in records if r.status == FAILED]
    error = _fatal_failure(spec, failed)
    if error is not None:
        return Plan(Action.FAIL, summary, reason="evaluation failed", error=error)
    if sequential is None:
        sequential = spec.optimizer.mode == "sequential"
    in_flight = [r for r in records if r.pending]
    if sequential and in_flight:
        return Plan(Action.WAIT, summary, reason="sequential: waiting for the evaluation in flight")
    if any(r.source != "acquisition" for r in in_flight):
        return Plan(Action.WAIT, summary, reason="waiting for the initial design")

    observed = observations(records)
    pending = [Candidate(x=r.x, fidelity=r.level, source=r.source) for r in in_flight]
    lost = [Candidate(x=r.x, fidelity=r.level, source=r.source) for r in failed]
    engine = _engine(spec, seed, state, records)
    started = clock()
    decision = engine.should_stop(observed, pending, lost)
    if decision.stop:
        if pending:  # stop once what is in flight is in
            return Plan(Action.WAIT, summary, decision=decision, reason="stopping: draining")
        return Plan(Action.STOP, summary, decision=decision, reason=decision.reason)
    k = 1 if sequential else free_slots(spec, pending)
    if not sequential and spec.optimizer.batch_size is not None:
        k = min(k, spec.optimizer.batch_size)
    candidates = tuple(engine.suggest(observed, pending, k=k, failed=lost)) if k > 0 else ()
    seconds = clock() - started
    if not candidates:
        reason = "no free slot" if k == 0 else "the engine proposed no further candidates"
        return Plan(Action.WAIT, summary, decision=decision, engine_seconds=seconds, reason=reason)
    return Plan(
        Action.PROPOSE,
        summary,
        candidates=candidates,
        repeats=tuple(repeat_of(spec, records, c) for c in candidates),
        decision=decision,
        state=portable_state(engine.state_dict()),
        engine_seconds=seconds,
    )
