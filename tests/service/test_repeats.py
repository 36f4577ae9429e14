"""A proposal that repeats an evaluated point takes that point's result instead of a run.

The LES on one precursor gives a yaw set it ran before the same realisation again (session
10's D/8 study ran 12.1263 deg twice after 12.1265 deg and got +0.20731 % three times), so a
repeat costs a run and teaches nothing. ``service.loop.repeat_of`` finds such proposals; the
scheduler writes them succeeded at once, with the earlier result and no cost, and steps
again; ``run_local`` does the same. Here on real FLORIS (GCH) with a tolerance of 1 deg, wide
enough that repeats come in the middle of the study and their copied results steer it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from service import loop, scheduler
from service.api.views import evaluation_out
from service.engine.records import Candidate
from service.evaluators import Runs, get_evaluator, register_evaluator
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus
from service.runner import run_local
from service.scheduler.planning import load_records
from service.spec import LES_REPEAT_TOLERANCE_DEG, FidelitySpec, load_spec
from tests.service.test_one_loop import evaluate_queued, through_the_service

CASE = Path(__file__).resolve().parents[2] / "cases" / "two_turbines.yaml"


def spec_with(tolerance: float | None):
    data = load_spec(CASE).model_dump()
    data["fidelities"][0]["repeat_tolerance_deg"] = tolerance
    return load_spec(data)


def test_the_default_tolerance_is_the_les_only():
    assert FidelitySpec(name="les", evaluator="les", case="c").repeat_tolerance() == 0.01
    assert LES_REPEAT_TOLERANCE_DEG == 0.01
    assert FidelitySpec(name="gch", evaluator="floris").repeat_tolerance() == 0.0
    assert FidelitySpec(name="x", evaluator="external").repeat_tolerance() == 0.0
    explicit = FidelitySpec(name="les", evaluator="les", repeat_tolerance_deg=0.0)
    assert explicit.repeat_tolerance() == 0.0
    with pytest.raises(ValueError):
        FidelitySpec(name="les", evaluator="les", repeat_tolerance_deg=-1.0)


def test_repeat_of_takes_the_nearest_succeeded_point_of_the_fidelity():
    spec = spec_with(0.05)
    records = [
        loop.Record(level=0, x=(10.0,), source="initial", farm_power=1.0, key=1),
        loop.Record(level=0, x=(12.04,), source="initial", farm_power=2.0, key=2),
        loop.Record(level=0, x=(11.99,), source="acquisition", status="failed", key=3),
        loop.Record(level=0, x=(11.98,), source="acquisition", farm_power=3.0, key=4),
        loop.Record(level=0, x=(12.03,), source="acquisition", farm_power=4.0, key=5),
    ]
    assert loop.repeat_of(spec, records, Candidate(x=(12.0,), fidelity=0)).key == 4
    assert loop.repeat_of(spec, records, Candidate(x=(12.026,), fidelity=0)).key == 5
    assert loop.repeat_of(spec, records, Candidate(x=(12.06,), fidelity=0)).key == 2
    assert loop.repeat_of(spec, records, Candidate(x=(10.2,), fidelity=0)) is None
    assert loop.repeat_of(spec_with(None), records, Candidate(x=(12.0,), fidelity=0)) is None
    paired = loop.Record(
        level=0,
        x=(5.0,),
        source="acquisition",
        farm_power=9.0,
        key=7,
        turbine_powers=(5.0, 4.0),
        noise=0.5,
        gain=0.01,
        gain_se=0.002,
    )
    assert loop.repeat_result(paired) == {
        "farm_power": 9.0,
        "turbine_powers": [5.0, 4.0],
        "extra": {"repeat_of": 7, "gain_se": 0.5, "gain_relative": 0.01, "gain_se_relative": 0.002},
    }
    # what the loop reads back from that extra: the source's noise and paired gain
    assert loop.observation_noise(loop.repeat_result(paired)["extra"]) == 0.5
    assert loop.paired_gain(loop.repeat_result(paired)["extra"]) == (0.01, 0.002)


def started(sessions, spec) -> int:
    """A new study of ``spec``, started: its id."""
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        scheduler.start_study(session, study)
        return study.id


def drive(sessions, spec, study_id: int, max_steps: int = 100) -> list[int]:
    """Act as the workers (FLORIS) and the scheduler until the study ends; the ids each
    step sent, concatenated."""
    sent: list[int] = []
    for _ in range(max_steps):
        evaluate_queued(sessions, spec, study_id)
        with sessions.begin() as session:
            step = scheduler.plan_step(session, study_id)
            sent += scheduler.apply_step(session, step)
            assert len(step.targets) == sum(
                r["status"] == EvaluationStatus.QUEUED for r in step.rows
            )
        with sessions.begin() as session:
            if session.get(Study, study_id).status != StudyStatus.RUNNING:
                return sent
    raise AssertionError(f"study {study_id} still running after {max_steps} steps")


@pytest.mark.integration
def test_the_scheduler_writes_repeats_as_run_local_takes_them(sessions):
    spec = spec_with(1.0)
    local = run_local(spec)
    repeats = [h for h in local["history"] if h.get("repeat_of") is not None]
    assert len(repeats) >= 3  # in the middle of the study, not only at its end
    assert local["cost"]["gch"] == pytest.approx(
        spec.fidelities[0].cost * (len(local["history"]) - len(repeats))
    )
    study_id = started(sessions, spec)
    sent = drive(sessions, spec, study_id)
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id).all()
        got = [(list(r.x), str(r.source), r.farm_power) for r in rows]
        want = [(h["x"], h["source"], h["y"]) for h in local["history"]]
        assert got == want  # the same points and powers, bit for bit
        study = session.get(Study, study_id)
        assert study.status == StudyStatus.COMPLETED and study.converged
        assert study.best_efficiency == local["best_efficiency"]
        by_id = {r.id: r for r in rows}
        first = rows[0].id
        written = [r for r in rows if r.extra and "repeat_of" in r.extra]
        assert [r.id - first for r in written] == [h["index"] for h in repeats]
        assert all(evaluation_out(r, study).repeat_of is None for r in rows if r not in written)
        # the scheduler's plain rows carry the copies as run_local's history does: the engine
        # fits its surrogate without them (their points and powers agree above, bit for bit)
        records = load_records(session, study_id)
        assert [r.key for r in records if r.repeat_of is not None] == [r.id for r in written]
        kinds = [o.repeat for o in loop.observations(records)]
        assert kinds.count("same") == len(written) and kinds.count(None) == len(rows) - len(written)
        for r in written:
            source = by_id[r.extra["repeat_of"]]
            assert r.extra["repeat_of"] - first == local["history"][r.id - first]["repeat_of"]
            assert abs(r.x[0] - source.x[0]) <= 1.0 and r.x != source.x
            assert r.farm_power == source.farm_power  # its result, not a run of its own
            assert r.turbine_powers == source.turbine_powers
            assert r.status == EvaluationStatus.SUCCEEDED and r.worker is None
            assert r.attempts == 0 and r.core_seconds is None and r.finished_at is not None
            assert r.id not in sent  # sent to no queue
            assert evaluation_out(r, study).repeat_of == source.id  # what the API shows
        assert sorted(sent) == [
            r.id
            for r in rows
            if r not in written and r.source != "initial" and r.source != "baseline"
        ]


def test_off_by_default_for_floris_and_no_repeat_without_a_near_point():
    """FLORIS studies are untouched: the same 15 evaluations as with the tolerance at 0."""
    default = run_local(load_spec(CASE))
    assert not any(h.get("repeat_of") is not None for h in default["history"])
    off = run_local(spec_with(0.0))["history"]
    assert [(h["x"], h["y"]) for h in default["history"]] == [(h["x"], h["y"]) for h in off]


@pytest.mark.integration
def test_the_replay_bench_reproduces_a_study_and_finds_its_repeats(sessions):
    """``bench/study_replay.py`` on an export of a study run through the scheduler (no
    repeats, tolerance 0): replayed as it is, every recorded evaluation comes back in order
    and the loop stops where the study did; with the spec's tolerance at 0.05 deg, its last two
    evaluations (the lambda and the finishing point, 0.002 deg from the ones before) are
    repeats: the replay stops as converged without their runs, and the record check agrees."""
    import importlib.util
    import json

    from service.api.views import export_json

    path = Path(__file__).resolve().parents[2] / "bench" / "study_replay.py"
    module_spec = importlib.util.spec_from_file_location("study_replay", path)
    bench = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(bench)

    study_id, _, _ = through_the_service(sessions, spec_with(0.0))  # no repeats
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id).all()
        for r in rows:  # a cost to count, as the LES reports it
            r.core_seconds = 10.0
        document = json.loads(export_json(session.get(Study, study_id), rows))
    n = len(document["evaluations"])

    same = bench.replay(document)
    assert same["ended"] == "stop" and "converged" in same["reason"]
    assert [s.get("evaluation") for s in same["steps"]] == [
        e["id"] for e in document["evaluations"] if e["source"] == "acquisition"
    ]
    assert same["fidelities"]["gch"]["replay_runs"] == n
    assert same["record_check"]["repeats"] == []

    document["study"]["spec"]["fidelities"][0]["repeat_tolerance_deg"] = 0.05
    with_repeats = bench.replay(document)
    assert with_repeats["ended"] == "stop" and "converged" in with_repeats["reason"]
    steps = with_repeats["steps"]
    assert [s.get("repeat_of") is not None for s in steps][-2:] == [True, True]
    assert not any(s.get("repeat_of") is not None for s in steps[:-2])
    gch = with_repeats["fidelities"]["gch"]
    assert (gch["replay_evaluations"], gch["replay_runs"]) == (n, n - 2)
    assert gch["replay_core_hours"] == pytest.approx((n - 2) * 10.0 / 3600.0)
    check = with_repeats["record_check"]
    assert [r["evaluation"] for r in check["repeats"]] == [
        e["id"] for e in document["evaluations"][-2:]
    ]
    assert check["fidelities"]["gch"]["runs_without_repeats"] == n - 2


THREE = {  # turbine 1 is turbine 0's mirror image about the wind axis, turbine 2 is on it
    "name": "three",
    "farm": {
        "turbine": "nrel_5MW",
        "layout_x": [0.0, 0.0, 882.0],
        "layout_y": [-200.0, 200.0, 0.0],
    },
    "controls": {"turbines": [0, 1, 2]},
    "fidelities": [{"name": "les", "evaluator": "les", "case": "two_turbines_d8"}],
}


def test_mirror_map_is_an_involution_of_the_turbines_or_nothing():
    assert loop.mirror_map({"mirror_turbines": [1, 0, 2]}) == (1, 0, 2)
    assert loop.mirror_map({"mirror_turbines": [0, 1]}) == (0, 1)
    for bad in ([1, 2, 0], [0, 0], [0, 1.0], [True, False], "01", [], None, [0, -1]):
        assert loop.mirror_map({"mirror_turbines": bad}) is None, bad
    assert loop.mirror_map(None) is None and loop.mirror_map({}) is None
    assert loop.MIRROR_KEY in loop.EXTRA_KEYS  # the scheduler's reader selects it


def test_a_proposal_near_the_mirror_image_of_an_evaluation_repeats_it():
    spec = load_spec(THREE)
    ran = loop.Record(
        level=0,
        x=(10.0, -4.0, 2.0),
        source="acquisition",
        farm_power=9.0,
        key=3,
        turbine_powers=(4.0, 3.0, 2.0),
        gain=0.01,
        gain_se=0.002,
        mirror=(1, 0, 2),
    )
    # the mirror image of (10, -4, 2): turbine 1 takes -10, turbine 0 takes +4, turbine 2 -2
    image = loop.repeat_of(spec, [ran], Candidate(x=(4.0, -10.0, -2.004), fidelity=0))
    assert image.key == 3 and image.mirrored
    assert image.x == (4.0, -10.0, -2.0) and image.turbine_powers == (3.0, 4.0, 2.0)
    assert (image.farm_power, image.gain, image.gain_se) == (9.0, 0.01, 0.002)
    copied = loop.repeat_result(image)
    assert copied["turbine_powers"] == [3.0, 4.0, 2.0] and copied["farm_power"] == 9.0
    assert copied["extra"]["repeat_mirrored"] is True
    assert loop.mirror_map(copied["extra"]) == (1, 0, 2)  # a repeat is a mirror source too
    assert loop.mirror_image(spec, image).x == ran.x  # and its image is the evaluation
    # a direct repeat is not mirrored, and wins at equal distance
    direct = loop.repeat_of(spec, [ran], Candidate(x=(10.0, -4.0, 2.0), fidelity=0))
    assert direct is ran and "repeat_mirrored" not in loop.repeat_result(direct)["extra"]
    # no symmetry declared, or the candidate is not near the image: no repeat
    plain = dataclasses.replace(ran, mirror=None)
    assert loop.repeat_of(spec, [plain], Candidate(x=(4.0, -10.0, -2.0), fidelity=0)) is None
    assert loop.repeat_of(spec, [ran], Candidate(x=(-10.0, 4.0, -2.0), fidelity=0)) is None
    # an image that would yaw a turbine the study does not control is no evaluation of it
    data = dict(THREE, controls={"turbines": [0, 2]})
    two = load_spec(data)
    partial = dataclasses.replace(ran, x=(10.0, 2.0), turbine_powers=(4.0, 3.0, 2.0))
    assert loop.mirror_image(two, partial) is None
    zero = dataclasses.replace(partial, x=(0.0, 2.0))
    assert loop.mirror_image(two, zero).x == (0.0, -2.0)
    # a map that does not fit the layout is ignored
    assert loop.mirror_image(spec, dataclasses.replace(ran, mirror=(1, 0))) is None


@register_evaluator("test_floris_mirror", runs=Runs.BATCH, queue="floris")
class FlorisWithMirror:
    """FLORIS's Gauss model declaring the mirror symmetry as the LES does on a mirror-symmetric
    case (``extra.mirror_turbines``): on two turbines in a row the Gauss wake has it, to 1e-12."""

    name = "test_floris_mirror"

    def evaluate(self, spec, fidelity, yaw_sets):
        results = get_evaluator("floris").evaluate(spec, fidelity, yaw_sets)
        return [
            dataclasses.replace(r, extra={**r.extra, "mirror_turbines": [0, 1]}) for r in results
        ]

    def check_fidelity(self, spec, fidelity):
        return get_evaluator("floris").check_fidelity(spec, fidelity)


def mirror_spec(mirror: str = "off"):
    """The two-turbine GCH case on ``test_floris_mirror`` (Gauss), repeats within 1 deg;
    ``optimizer.mirror`` as given (off: the surrogate ignores the symmetry, so the study
    proposes mirror images, which the repeat rule must catch)."""
    data = load_spec(CASE).model_dump()
    data["fidelities"][0].update(
        evaluator="test_floris_mirror", wake_model="gauss", repeat_tolerance_deg=1.0
    )
    data["optimizer"]["mirror"] = mirror
    return load_spec(data)


def test_the_surrogate_is_symmetric_only_where_every_level_declares_one_map():
    """``loop.study_mirror``: the input map of the one turbine map that every succeeded
    evaluation of every fidelity declares; nothing where a level has none or another one,
    where the map takes a controlled turbine onto an uncontrolled one, or with
    ``optimizer.mirror: off``."""
    spec = load_spec(THREE)

    def rec(level, mirror, x=(1.0, 2.0, 3.0), status="succeeded"):
        return loop.Record(
            level=level, x=x, source="initial", status=status, farm_power=1.0, mirror=mirror
        )

    assert loop.study_mirror(spec, [rec(0, (1, 0, 2)), rec(0, (1, 0, 2))]) == (1, 0, 2)
    assert loop.study_mirror(spec, []) is None
    assert loop.study_mirror(spec, [rec(0, (1, 0, 2)), rec(0, None)]) is None
    assert loop.study_mirror(spec, [rec(0, (1, 0, 2)), rec(0, (0, 1, 2))]) is None
    # a queued evaluation has no say
    assert loop.study_mirror(spec, [rec(0, (1, 0, 2)), rec(0, None, status="queued")]) == (1, 0, 2)
    off = load_spec({**THREE, "optimizer": {"mirror": "off"}})
    assert loop.study_mirror(off, [rec(0, (1, 0, 2))]) is None
    # controls [2, 1, 0]: input j is turbine controls[j]; turbine 0 <-> 1 is input 2 <-> 1
    reordered = load_spec({**THREE, "controls": {"turbines": [2, 1, 0]}})
    assert loop.study_mirror(reordered, [rec(0, (1, 0, 2))]) == (0, 2, 1)
    # turbine 0's image is turbine 1, which the study does not control
    partial = load_spec({**THREE, "controls": {"turbines": [0, 2]}})
    assert loop.study_mirror(partial, [rec(0, (1, 0, 2), x=(1.0, 2.0))]) is None
    # two levels: both must declare it
    data = dict(THREE)
    data["fidelities"] = [
        {"name": "gauss", "evaluator": "floris", "wake_model": "gauss"},
        THREE["fidelities"][0],
    ]
    two = load_spec({**data, "optimizer": {"gamma": [8.0]}})
    assert loop.study_mirror(two, [rec(0, None), rec(1, (1, 0, 2))]) is None
    assert loop.study_mirror(two, [rec(0, (1, 0, 2)), rec(1, (1, 0, 2))]) == (1, 0, 2)
    assert loop.study_mirror(two, [rec(1, (1, 0, 2))]) is None


def test_a_study_on_a_symmetric_evaluator_learns_from_mirror_images():
    """The same study with ``optimizer.mirror`` auto and off: with it, the engine's surrogate
    gives a point and its mirror image the same posterior, so the study never proposes
    the mirror side of what it has seen, and it stops with fewer evaluations at the same
    best point."""
    from service.engine.suggest import Engine

    auto, off = run_local(mirror_spec("auto")), run_local(mirror_spec("off"))
    assert auto["best_efficiency"] == off["best_efficiency"]
    assert auto["best_controlled_yaw_deg"] == off["best_controlled_yaw_deg"]
    assert len(auto["history"]) < len(off["history"]), (len(auto["history"]), len(off["history"]))
    assert not any(h.get("repeat_mirrored") for h in auto["history"])
    spec = mirror_spec("auto")
    records = [
        loop.Record(level=0, x=tuple(h["x"]), source=h["source"], farm_power=h["y"], mirror=(0, 1))
        for h in auto["history"]
    ]
    engine = Engine(spec.to_problem(), mirror=loop.study_mirror(spec, records))
    grid = np.linspace(-40.0, 40.0, 33)[:, None]
    mean, sd = engine.predict(grid, observations=loop.observations(records))
    assert np.allclose(mean, mean[::-1], rtol=1e-12) and np.allclose(sd, sd[::-1], atol=1e-9)
    assert loop.recommend(spec, records)["mirror"] == [0]  # the API says so
    assert loop.recommend(mirror_spec("off"), records)["mirror"] is None


@pytest.mark.integration
def test_the_scheduler_takes_mirror_images_as_repeats_as_run_local_does(sessions):
    """A study on an evaluator that declares the mirror symmetry, through the scheduler on
    SQLite and PostgreSQL: its proposals near the mirror image of a point it evaluated are
    written as repeats of that point (``repeat_mirrored``), with its powers, sent to no
    worker; the same points and powers as ``run_local``, bit for bit. The Gauss wake on two
    turbines in a row gives +theta and -theta the same power (to 1e-12), so a repeat is
    what a run of the image would have given."""
    spec = mirror_spec()
    evaluator, fidelity = get_evaluator("floris"), spec.fidelities[0]
    both = evaluator.evaluate(spec, fidelity, np.array([[17.3, 0.0], [-17.3, 0.0]]))
    assert both[0].turbine_powers == pytest.approx(both[1].turbine_powers, rel=1e-12)
    local = run_local(spec)
    local_mirrored = [h["index"] for h in local["history"] if h.get("repeat_mirrored")]
    assert local_mirrored  # the study does propose mirror images
    study_id = started(sessions, spec)
    sent = drive(sessions, spec, study_id)
    with sessions.begin() as session:
        study = session.get(Study, study_id)
        assert study.status == StudyStatus.COMPLETED
        assert study.best_efficiency == local["best_efficiency"]
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id).all()
        got = [(list(r.x), str(r.source), r.farm_power) for r in rows]
        assert got == [(h["x"], h["source"], h["y"]) for h in local["history"]]
        by_id, first = {r.id: r for r in rows}, rows[0].id
        mirrored = [r for r in rows if (r.extra or {}).get("repeat_mirrored")]
        assert [r.id - first for r in mirrored] == local_mirrored
        for r in mirrored:
            source = by_id[r.extra["repeat_of"]]
            assert abs(r.x[0] + source.x[0]) <= 1.0 and r.x[0] * source.x[0] <= 0
            assert r.farm_power == source.farm_power and r.turbine_powers == source.turbine_powers
            assert r.worker is None and r.attempts == 0 and r.id not in sent
            assert r.extra["mirror_turbines"] == [0, 1]
            out = evaluation_out(r, study)
            assert out.repeat_of == source.id and out.repeat_mirrored
            # what a run of the exact mirror image of the run behind it gives
            origin = source
            while (origin.extra or {}).get("repeat_of") is not None:
                origin = by_id[origin.extra["repeat_of"]]
            run = evaluator.evaluate(spec, fidelity, np.array([[-origin.x[0], 0.0]]))[0]
            assert run.farm_power == pytest.approx(r.farm_power, rel=1e-12)
        assert not any(evaluation_out(r, study).repeat_mirrored for r in rows if r not in mirrored)
        records = load_records(session, study_id)
        assert all(rec.mirror == (0, 1) for rec in records if rec.succeeded)
    # without the declaration the same spec runs those points
    data = spec.model_dump()
    data["fidelities"][0]["evaluator"] = "floris"
    plain = run_local(load_spec(data))
    assert not any(h.get("repeat_mirrored") for h in plain["history"])


def test_the_replay_bench_finds_the_mirror_images_in_the_sf_record():
    """Session 12's SF arm ran -40 deg after +40 deg (and started -14.85 deg after 14.85
    deg): with the D/8 case's symmetry declared (``--mirror les=0,1``), the record check
    finds both as mirror images; without it, no repeat."""
    import importlib.util
    import json

    root = Path(__file__).resolve().parents[2]
    module_spec = importlib.util.spec_from_file_location(
        "study_replay", root / "bench" / "study_replay.py"
    )
    bench = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(bench)
    document = json.loads((root / "bench" / "records" / "study_sf_session12.json").read_text())
    spec = load_spec(document["study"]["spec"])
    rows = sorted(document["evaluations"], key=lambda e: e["id"])
    assert bench.record_check(spec, rows)["repeats"] == []
    assert bench.declare_mirror(document, "les", [0, 1]) == len(rows)  # from bench/_common
    check = bench.record_check(spec, sorted(document["evaluations"], key=lambda e: e["id"]))
    assert [(r["evaluation"], r["repeat_of"], r["mirrored"]) for r in check["repeats"]] == [
        (15, 14, True),
        (16, 1, True),
    ]
    les = check["fidelities"]["les"]
    assert les["runs"] - les["runs_without_repeats"] == 2
    assert les["core_hours"] - les["core_hours_without_repeats"] == pytest.approx(
        717.26 / 3600, rel=1e-3
    )


@pytest.mark.integration
def test_an_imported_in_flight_evaluation_that_repeats_one_comes_back_as_the_repeat(sessions):
    """A study exported with evaluations in flight (session 12's SF arm was exported while it
    ran -14.85 deg, the mirror image of its first run): on import, an in-flight evaluation
    near a succeeded one of the document, or near its mirror image, comes back succeeded
    as that repeat instead of queued to run again; the others come back queued."""
    import json

    from service.api.views import export_json
    from service.schemas.transfer import StudyDocument

    spec = mirror_spec()
    study_id = started(sessions, spec)
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id)
        design = [list(r.x) for r in rows.all()]
    evaluate_queued(sessions, spec, study_id)
    with sessions.begin() as session:
        rows = session.query(Evaluation).filter_by(study_id=study_id).order_by(Evaluation.id)
        document = json.loads(export_json(session.get(Study, study_id), rows.all()))
    done = [e for e in document["evaluations"] if e["status"] == "succeeded"]
    assert len(done) == len(design) >= 3 and all(e["extra"]["mirror_turbines"] for e in done)
    base = max(e["id"] for e in document["evaluations"])
    flight = [
        {**done[0], "id": base + 1, "x": [-done[0]["x"][0] + 0.3], "status": "running"},
        {**done[1], "id": base + 2, "x": [done[1]["x"][0] - 0.2], "status": "queued"},
        {**done[2], "id": base + 3, "x": [33.3], "status": "queued"},
    ]
    for e in flight:
        e.update(source="acquisition", farm_power=None, turbine_powers=None, extra=None)
        e.update(yaw_deg=[e["x"][0], 0.0], finished_at=None, attempts=0)
    document["evaluations"] += flight
    document["study"]["status"] = "running"
    with sessions.begin() as session:
        imported = scheduler.import_study(session, StudyDocument.model_validate(document), None)
        rows = session.query(Evaluation).filter_by(study_id=imported.id).order_by(Evaluation.id)
        rows = rows.all()
        first = rows[0].id
        mirror, direct, fresh = rows[-3:]
        assert mirror.status == direct.status == EvaluationStatus.SUCCEEDED
        assert mirror.extra["repeat_of"] == first and mirror.extra["repeat_mirrored"] is True
        assert mirror.farm_power == done[0]["farm_power"] and mirror.attempts == 0
        assert direct.extra["repeat_of"] == first + 1 and "repeat_mirrored" not in direct.extra
        assert direct.turbine_powers == done[1]["turbine_powers"]
        assert fresh.status == EvaluationStatus.QUEUED and fresh.farm_power is None
        assert evaluation_out(mirror, imported).repeat_mirrored


def test_a_copy_of_a_copy_is_followed_to_its_run():
    run = loop.Record(level=0, x=(12.0,), source="acquisition", farm_power=1.0, key=1)
    image = dataclasses.replace(
        run, x=(-12.0,), key=2, repeat_of=1, repeat_mirrored=True
    )  # the run's mirror image
    back = dataclasses.replace(run, key=3, repeat_of=2, repeat_mirrored=True)  # its image's
    again = dataclasses.replace(image, key=4, repeat_of=2, repeat_mirrored=False)
    by_key = {r.key: r for r in (run, image, back, again)}
    assert [loop.copy_kind(r, by_key) for r in by_key.values()] == [
        None,
        "mirror",
        "same",  # two mirror images: the run's own point
        "mirror",
    ]
    orphan = dataclasses.replace(run, key=5, repeat_of=99)  # its source not among the records
    assert loop.copy_kind(orphan, by_key) == "same"
    assert [o.repeat for o in loop.observations([run, image, back, again])] == [
        None,
        "mirror",
        "same",
        "mirror",
    ]


def test_a_row_names_the_evaluation_it_copies():
    copied = loop.repeat_result(
        loop.Record(level=0, x=(3.0,), source="acquisition", farm_power=2.0, key=7, mirrored=True)
    )
    row = Evaluation(
        id=9,
        fidelity_index=0,
        x=[-3.0],
        source="acquisition",
        status="succeeded",
        farm_power=2.0,
        extra=copied["extra"],
    )
    record = loop.Record.of_row(row)
    assert (record.repeat_of, record.repeat_mirrored) == (7, True)
    measured = Evaluation(
        id=10, fidelity_index=0, x=[1.0], source="initial", status="succeeded", farm_power=1.0
    )
    plain = loop.Record.of_row(measured)
    assert (plain.repeat_of, plain.repeat_mirrored) == (None, False)
    assert {loop.REPEAT_KEY, loop.REPEAT_MIRRORED_KEY} <= set(loop.EXTRA_KEYS)
