"""A zero-yaw reference simulated once per precursor and paired with every run
(``time.reference: cached``, `les_solver.reference`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from les_solver.cli import run_case
from les_solver.config import CaseConfig, ConfigError
from les_solver.io import SLICE_FILE, TIMESERIES_FILE
from les_solver.precursor import precursor_key
from les_solver.reference import ensure_reference, reference_dir, reference_key
from tests.les_turbines.test_members import abl_run_case

MIRRORED = [{"shift": 0.0}, {"mirror": True}]


def _cached(case: CaseConfig, **timing) -> CaseConfig:
    return case.replace(time=dataclasses.replace(case.time, reference="cached", **timing))


@pytest.mark.unit
def test_the_mode_is_checked_and_keys_ignore_what_does_not_change_the_flow(tmp_path):
    case = abl_run_case(tmp_path, MIRRORED)
    data = case.to_dict()
    data["time"]["reference"] = "stored"
    with pytest.raises(ConfigError, match="time.reference"):
        CaseConfig.from_dict(data)
    data["time"]["reference"] = "cached"
    data["inflow"] = {"kind": "uniform", "speed": 8.0}
    with pytest.raises(ConfigError, match="cached needs inflow.kind: precursor"):
        CaseConfig.from_dict(data)
    cached = _cached(case)
    # the precursor is the same whichever reference the runs use
    assert precursor_key(cached) == precursor_key(case)
    # stopping controls and yaw angles do not change the stored reference; the cap does
    key = reference_key(cached)
    assert reference_key(_cached(case, target_se=0.01, min_blocks=3, block=5.0)) == key
    turned = cached.replace(
        turbines=tuple(dataclasses.replace(t, yaw_deg=10.0) for t in cached.turbines)
    )
    assert reference_key(turned) == key
    assert reference_key(_cached(case, average=20.0)) != key
    assert reference_key(cached, dtype=torch.float32) != key
    assert reference_dir(cached).parent == tmp_path


@pytest.mark.validation
def test_a_run_paired_with_the_stored_reference_answers_as_one_that_simulates_it(tmp_path):
    """+20 deg and -10 deg: the reference simulated alone (once) and in the batch give the same
    powers and gains (fixed dt: the two runs take the same steps), with one member fewer."""
    case = abl_run_case(tmp_path / "cache", MIRRORED)
    sets = [[20.0, 0.0], [-10.0, 0.0]]
    batch = run_case(case, sets, tmp_path / "batch", dtype=torch.float64)
    cached = run_case(_cached(case), sets, tmp_path / "cached", dtype=torch.float64)
    assert batch["reference_run"] == {"source": "batch"}
    stored = cached["reference_run"]
    assert stored["source"] == "cached" and stored["built_by_this_run"] is True
    assert (batch["batch"], batch["simulated_batch"]) == (6, 5)  # (0, m1) is (0, m0) mirrored
    assert (cached["batch"], cached["simulated_batch"]) == (6, 4)
    assert stored["simulated_batch"] == 1
    for a, b in zip(cached["yaw_sets"], batch["yaw_sets"], strict=True):
        assert a["yaw"] == b["yaw"]
        assert a["farm_power"] == pytest.approx(b["farm_power"], rel=1e-9)
        assert a["gain"] == pytest.approx(b["gain"], rel=1e-6, abs=1e-9 * a["farm_power"])
        assert abs(a["gain"]) > 1e-4 * a["farm_power"]  # the yaw changes the power
    assert cached["reference"]["farm_power"] == pytest.approx(
        batch["reference"]["farm_power"], rel=1e-9
    )
    series = {
        name: np.loadtxt(
            (tmp_path / name / TIMESERIES_FILE).read_text().splitlines()[1:], delimiter=","
        )
        for name in ("batch", "cached")
    }
    np.testing.assert_allclose(series["cached"], series["batch"], rtol=1e-7)
    # the stored run is fed by the case's own precursor: no other one was computed
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 1
    # the reference's hub slice is the stored run's
    with (
        np.load(tmp_path / "cached" / SLICE_FILE) as a,
        np.load(Path(stored["directory"]) / SLICE_FILE) as b,
        np.load(tmp_path / "batch" / SLICE_FILE) as c,
    ):
        assert a["u"].shape == c["u"].shape == (6, 32, 32) and b["u"].shape == (2, 32, 32)
        np.testing.assert_array_equal(a["u"][4:], b["u"])
        np.testing.assert_allclose(a["u"][:4], c["u"][:4], atol=1e-8)  # the yawed sets

    # a second run finds it stored: no reference simulated, nor built again
    again = run_case(_cached(case), [[15.0, 0.0]], tmp_path / "again", dtype=torch.float64)
    assert again["reference_run"]["built_by_this_run"] is False
    assert again["simulated_batch"] == 2
    assert again["reference"]["farm_power"] == cached["reference"]["farm_power"]


@pytest.mark.validation
def test_zero_yaw_alone_is_answered_from_the_stored_run(tmp_path):
    case = _cached(abl_run_case(tmp_path / "cache", MIRRORED))
    seen = []
    stored, built = ensure_reference(case, dtype=torch.float64, status=seen.append)
    assert built and stored.power.shape[1:] == (2, 2)
    assert seen == [{"phase": "reference", "reference_dir": str(stored.directory)}]
    _, built_again = ensure_reference(case, dtype=torch.float64, status=seen.append)
    assert not built_again and len(seen) == 1
    result = run_case(case, [[0.0, 0.0]], tmp_path / "zero", dtype=torch.float64)
    assert result["simulated_batch"] == 0 and result["reference_run"]["built_by_this_run"] is False
    (entry,) = result["yaw_sets"]
    assert entry["is_reference"] and entry["gain"] == 0.0
    cap = case.time.spinup + case.time.average
    assert stored.end == pytest.approx(cap) and stored.reach == pytest.approx(cap + 4.05)
    with pytest.raises(ValueError, match="the run needs it to t = 24.10 s"):
        stored.at(np.array([cap + 4.1]))
    held = stored.at(np.array([cap + 1.0]))[0]  # past its last sample: that sample, held
    np.testing.assert_array_equal(held[0], stored.power[-1])
    window = stored.times > case.time.spinup
    assert entry["farm_power"] == pytest.approx(
        stored.power[window].mean(axis=1).sum(axis=-1).mean(), rel=1e-12
    )
    assert result["averaging"]["time"] == pytest.approx(case.time.average)
    batch = run_case(
        case.replace(time=dataclasses.replace(case.time, reference="batch")),
        [[0.0, 0.0]],
        tmp_path / "simulated",
        dtype=torch.float64,
    )
    assert entry["farm_power"] == pytest.approx(batch["yaw_sets"][0]["farm_power"], rel=1e-9)
    for name in (TIMESERIES_FILE, SLICE_FILE):
        assert (tmp_path / "zero" / name).is_file()


@pytest.mark.validation
def test_the_precursor_command_stores_the_reference_ahead_of_the_runs(tmp_path, capsys):
    from les_solver.cli import main

    case = _cached(abl_run_case(tmp_path / "cache", MIRRORED))
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(case.to_dict()))
    assert main(["precursor", str(path), "--dtype", "float64"]) == 0
    assert "zero-yaw reference simulated and stored" in capsys.readouterr().err
    assert (reference_dir(case) / "result.json").is_file()
    assert main(["precursor", str(path), "--dtype", "float64"]) == 0
    assert "zero-yaw reference found stored" in capsys.readouterr().err


@pytest.mark.validation
def test_a_stored_reference_from_another_realisation_of_the_precursor_is_simulated_again(
    tmp_path,
):
    """The same precursor key computed again (another machine, a cleared cache) is another
    realisation of the inflow: a run on it is not paired with the reference stored on the
    first one; that reference is moved aside and simulated again on this one. Every
    ``result.json`` names its precursor's content (``precursor_digest``)."""
    from les_solver.precursor import (
        load_precursor,
        precursor_path,
        record_digest,
        save_precursor,
    )
    from les_solver.reference import stored_digest

    case = _cached(abl_run_case(tmp_path / "cache", MIRRORED))
    first = run_case(case, [[15.0, 0.0]], tmp_path / "first", dtype=torch.float64)
    path = precursor_path(case, dtype=torch.float64)
    record = load_precursor(path)
    digest = record_digest(record)
    assert first["precursor_digest"] == digest and len(digest) == 16
    assert first["reference_run"]["built_by_this_run"]
    directory = reference_dir(case, dtype=torch.float64)
    assert stored_digest(directory) == digest
    # another realisation under the same key: the planes differ in their last bits
    other = dataclasses.replace(record, planes=record.planes * (1.0 + 1e-12))
    save_precursor(other, path)
    assert record_digest(load_precursor(path)) != digest
    second = run_case(case, [[15.0, 0.0]], tmp_path / "second", dtype=torch.float64)
    assert second["reference_run"]["built_by_this_run"]  # not the stale one
    assert second["precursor_digest"] == record_digest(other) == stored_digest(directory)
    assert stored_digest(directory.with_name(f"{directory.name}.stale-{digest}")) == digest
    third = run_case(case, [[15.0, 0.0]], tmp_path / "third", dtype=torch.float64)
    assert not third["reference_run"]["built_by_this_run"]  # now it is this realisation's
    assert third["yaw_sets"][0]["gain"] == second["yaw_sets"][0]["gain"]
