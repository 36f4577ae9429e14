"""Paired LES evaluations compare through their gains, whatever level each run had.

An LES run measures a yaw set's gain over the zero-yaw reference in its own batch to its
paired standard error, but both powers sit on the run's own level: the stretch of inflow it
averaged, and its precursor's realisation, which another machine computes again. The loop
puts every paired evaluation on the study's baseline (``loop.on_study_levels``), so a study
whose runs each moved by up to 1 % takes the same steps as one whose runs did not.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from service import loop
from service.api.dashboard_data import _summary_rows
from service.api.views import study_detail
from service.evaluators import Runs, get_evaluator, register_evaluator
from service.models import Evaluation, Study
from service.runner import run_local
from service.scheduler.planning import load_records
from service.spec import load_spec
from tests.service.test_one_loop import through_the_service

pytestmark = pytest.mark.integration

CASE = Path(__file__).resolve().parents[2] / "cases" / "two_turbines_mf.yaml"


def level_shift(yaw: np.ndarray) -> float:
    """A run's level, relative: up to +-1 %, fixed per yaw set, 0 for the zero-yaw run."""
    return 0.0 if not np.any(yaw) else 0.01 * math.sin(1e3 * float(np.sum(yaw)) + 1.0)


class PairedRuns:
    """FLORIS GCH as an LES run reports it: each yaw set's exact gain over zero yaw with a
    paired SE, and powers on a level of the run's own (``shifted``), with the gain keys in
    ``extra`` or (``paired = False``) only the noise."""

    shifted = False
    paired = True

    def evaluate(self, spec, fidelity, yaw_sets):
        yaw_sets = np.atleast_2d(np.asarray(yaw_sets, dtype=float))
        zero = np.zeros((1, yaw_sets.shape[1]))
        both = np.concatenate([yaw_sets, zero])
        results = get_evaluator("floris").evaluate(spec, fidelity, both)
        p0 = results[-1].farm_power
        out = []
        for r, yaw in zip(results[:-1], yaw_sets, strict=True):
            gain = r.farm_power / p0 - 1.0
            se = 1e-3 + 2e-3 * abs(math.sin(math.radians(float(np.abs(yaw).max()))))
            scale = 1.0 + (level_shift(yaw) if self.shifted else 0.0)
            powers = [p * scale for p in r.turbine_powers]
            extra = {"gain_se": se * p0 * scale}
            if self.paired:
                extra |= {"gain_relative": gain, "gain_se_relative": se}
            out.append(replace(r, turbine_powers=powers, farm_power=sum(powers), extra=extra))
        return out

    def check_fidelity(self, spec, fidelity):
        return get_evaluator("floris").check_fidelity(spec, fidelity)


@register_evaluator("test_paired_runs", runs=Runs.BATCH, queue="floris")
class SameLevel(PairedRuns):
    name = "test_paired_runs"


@register_evaluator("test_paired_runs_shifted", runs=Runs.BATCH, queue="floris")
class ShiftedLevels(PairedRuns):
    name = "test_paired_runs_shifted"
    shifted = True


@register_evaluator("test_unpaired_runs_shifted", runs=Runs.BATCH, queue="floris")
class ShiftedLevelsNoGains(PairedRuns):
    name = "test_unpaired_runs_shifted"
    shifted, paired = True, False


def spec_with(evaluator: str):
    data = load_spec(CASE).model_dump()
    data["fidelities"][1]["evaluator"] = evaluator
    data["optimizer"]["max_evaluations"] = {"gauss": 10, "gch": 7}
    return load_spec(data)


def test_on_study_levels_puts_each_paired_run_on_the_baseline():
    base = loop.Record(level=1, x=(0.0,), source="baseline", farm_power=3.0e6, gain=0.0, key=2)
    far = loop.Record(  # a run whose reference was 2.9 MW: +1 % on it
        level=1, x=(20.0,), source="initial", farm_power=2.929e6, turbine_powers=(2.0e6, 0.929e6),
        gain=0.01, gain_se=0.002, noise=5800.0, key=3,
    )  # fmt: skip
    near = loop.Record(  # a reference of 3.1 MW: +0.5 % on it, more power than `far` raw
        level=1, x=(-9.0,), source="initial", farm_power=3.1155e6, gain=0.005, key=4, noise=1e4
    )
    gauss = loop.Record(level=0, x=(5.0,), source="initial", farm_power=4.0e6, key=1)
    got = loop.on_study_levels([gauss, base, far, near])
    assert got[0] is gauss and got[1].farm_power == 3.0e6
    assert got[2].farm_power == pytest.approx(3.03e6, rel=1e-15)
    assert got[2].turbine_powers == pytest.approx((2.0e6 * 3.03 / 2.929, 0.929e6 * 3.03 / 2.929))
    assert got[2].noise == pytest.approx(6000.0)  # the paired SE on the baseline's level
    assert got[3].farm_power == pytest.approx(3.015e6)
    assert got[3].noise == pytest.approx(1e4 * 3.015 / 3.1155)  # no relative SE: it scales
    spec = spec_with("test_paired_runs")
    summary = loop.summarize(spec, [gauss, base, near, far])
    assert summary.best.key == 3 and summary.best_efficiency == pytest.approx(1.01, rel=1e-15)
    assert summary.efficiency(far, 1) == 1.01  # exactly 1 + gain
    # raw, `near`'s run would be the best, at +3.9 %
    raw = loop.summarize(spec, [replace(r, gain=None) for r in (gauss, base, near, far)])
    assert raw.best.key == 4 and raw.best_efficiency == pytest.approx(3.1155 / 3.0)
    # without a zero-yaw run, a level's paired runs go on the first one's reference
    alone = loop.on_study_levels([far, near])
    assert alone[0].farm_power == pytest.approx(2.929e6)
    assert alone[1].farm_power == pytest.approx(2.9e6 * 1.005)


def test_paired_runs_on_moved_levels_take_the_same_steps(sessions):
    """Gauss -> a paired GCH whose every run moved its level by up to 1 %, through the
    scheduler (its rows' ``extra`` read back on SQLite and PostgreSQL), takes the points of
    the same study whose runs did not move, bit for bit; its efficiencies are ``1 + gain``.
    Without the gains in ``extra`` the moved levels send it elsewhere."""
    same = run_local(spec_with("test_paired_runs"))
    shifted = spec_with("test_paired_runs_shifted")
    study_id, got, best = through_the_service(sessions, shifted)
    assert [(x, source) for x, source, _ in got] == [(h["x"], h["source"]) for h in same["history"]]
    assert best == same["best_efficiency"]
    levels = [p / h["y"] - 1.0 for (_, _, p), h in zip(got, same["history"], strict=True)]
    assert max(abs(v) for v in levels) > 0.005  # the runs did move, by up to 1 %
    with sessions.begin() as session:
        records = load_records(session, study_id)
        study = session.get(Study, study_id)
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id)
        detail = study_detail(study, rows.all())
    paired = [r for r in records if r.level == 1]
    assert all(r.gain is not None and r.gain_se is not None for r in paired)
    etas = [p.efficiency for p in detail.convergence]
    assert etas == [1.0 + r.gain for r in paired]
    # the detail counts the precursor realisations a fidelity's runs were on (a study that
    # went on on another machine has two): none where no run names its precursor's content
    assert [f.precursor_realisations for f in detail.fidelities] == [None, None]
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id)
        top = [r for r in rows.all() if r.fidelity_index == 1]
        for k, row in enumerate(top):
            row.extra = {**(row.extra or {}), "precursor_digest": "ab" * 8 if k < 2 else "cd" * 8}
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id)
        detail = study_detail(session.get(Study, study_id), rows.all())
        # the dashboard's summary reads plain rows of the columns it selects: the same count
        plain = study_detail(session.get(Study, study_id), _summary_rows(session, study_id))
    assert [f.precursor_realisations for f in detail.fidelities] == [None, 2]
    assert [f.precursor_realisations for f in plain.fidelities] == [None, 2]
    raw = run_local(spec_with("test_unpaired_runs_shifted"))
    assert [h["x"] for h in raw["history"]] != [h["x"] for h in same["history"]]


def test_the_surrogate_pick_of_an_exported_les_study():
    """bench/les_study_service.py's surrogate pick on the SF arm's export of session 9: a
    noisy study's largest observation is shrunk towards its neighbours by the GP."""
    import json

    from tests.les_turbines.benches import load_bench

    root = Path(__file__).resolve().parents[2]
    bench = load_bench("les_study_service")
    document = json.loads((root / "bench" / "records" / "study_sf_session9.json").read_text())
    pick = bench.surrogate_pick(document)
    les = [e for e in document["evaluations"] if e["status"] == "succeeded"]
    gains = {tuple(e["x"]): 100 * e["extra"]["gain_relative"] for e in les}
    assert tuple(pick["x"]) in gains  # an evaluated point
    assert pick["observed_best_x"] == [14.854998589789872]  # +0.363 %, the largest gain
    assert pick["observed_best_gain_percent"] == pytest.approx(gains[(14.854998589789872,)])
    assert 0 < pick["posterior_gain_percent"] < pick["observed_best_gain_percent"]
    assert 0 < pick["posterior_std_percent"] < 0.238  # below the best run's own SE


def test_an_exported_les_study_counts_its_runs_apart_from_its_attempts():
    """The SF arm of sessions 8-14: 20 evaluations, one a repeat taken at import (no run),
    one run three times (twice stopped with its session and retried): 19 runs, 21 attempts."""
    import json

    from tests.les_turbines.benches import load_bench

    root = Path(__file__).resolve().parents[2]
    bench = load_bench("les_study_service")
    document = json.loads((root / "bench" / "records" / "study_sf_session14.json").read_text())
    summary = bench.summarize(document["study"], document["evaluations"])
    assert summary["les_evaluations"] == 20
    assert (summary["les_runs"], summary["les_attempts"]) == (19, 21)


def test_the_study_bench_can_give_the_floris_level_the_les_precursors_inflow():
    """``--les-inflow``: both arms' inflow becomes the precursor's measured hub speed and TI
    (the FLORIS level of the MF arm models the flow the LES level simulates); the rest of the
    specs, and the specs without it, stay the case file's."""
    from service.spec import load_spec
    from tests.les_turbines.benches import load_bench

    bench = load_bench("les_study_service")
    plain = bench.study_specs("two_turbines_d8", 10, 20, 2)
    measured = {"wind_speed": 7.921, "turbulence_intensity": 0.0829}  # the seed-1 precursor
    matched = bench.study_specs("two_turbines_d8", 10, 20, 2, inflow=measured)
    for name in ("mf", "sf"):
        assert plain[name]["inflow"]["wind_speed"] == 8.066  # cases/two_turbines_les.yaml's
        assert plain[name]["inflow"]["turbulence_intensity"] == 0.0813
        spec = load_spec(matched[name])
        assert (spec.inflow.wind_speed, spec.inflow.turbulence_intensity) == (7.921, 0.0829)
        assert spec.inflow.wind_direction == 270.0
        assert matched[name]["fidelities"] == plain[name]["fidelities"]
