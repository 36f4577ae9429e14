"""Case files: validation with messages that name the key."""

from __future__ import annotations

import pytest

from les_solver.config import CaseConfig, ConfigError

BASE = {
    "domain": {"lx": 2142.0, "ly": 882.0, "lz": 500.0},
    "grid": {"nx": 170, "ny": 70, "nz": 40},
    "time": {"dt": 0.2, "spinup": 600, "average": 7200},
    "inflow": {"kind": "precursor"},
    "turbines": [{"x": 630.0, "y": 441.0}, {"x": 1512.0, "y": 441.0, "yaw_deg": 20}],
}


def with_(section: str, **values):
    data = {k: (dict(v) if isinstance(v, dict) else list(v)) for k, v in BASE.items()}
    if section == "turbines":
        data["turbines"] = [{**data["turbines"][0], **values}]
    else:
        data[section] = {**data.get(section, {}), **values}
    return data


@pytest.mark.unit
def test_paper_case_parses_with_defaults_and_round_trips():
    case = CaseConfig.from_dict(BASE)
    assert case.physics.cs == 0.14 and case.physics.wall_damping_n == 3
    assert case.turbines[0].ct == 0.75 and case.turbines[1].yaw_deg == 20.0
    assert case.pressure_gradient  # precursor inflow drives the ABL
    assert CaseConfig.from_dict(case.to_dict()) == case


@pytest.mark.unit
def test_yaml_file(tmp_path):
    path = tmp_path / "case.yaml"
    path.write_text(
        "domain: {lx: 1000, ly: 500, lz: 300}\ngrid: {nx: 16, ny: 8, nz: 8}\ntime: {cfl: 0.4}\n"
    )
    case = CaseConfig.from_yaml(path)
    assert case.time.cfl == 0.4 and case.time.dt is None and case.domain.lx == 1000.0


@pytest.mark.unit
@pytest.mark.parametrize(
    ("data", "message"),
    [
        (with_("time", foo=1), "time.foo: unknown key"),
        (with_("time", dt=-1.0), "time.dt: must be > 0"),
        (with_("time", cfl=0.5), "time: give exactly one of dt or cfl"),
        (with_("grid", nx=171), "grid.nx: must be even"),
        (with_("grid", nz="forty"), "grid.nz: expected an integer"),
        (with_("physics", sgs="dynamic"), "physics.sgs: must be one of"),
        (with_("physics", z0=0.0), "physics.z0: must be > 0"),
        (with_("physics", wall_sample_cell=-1), "physics.wall_sample_cell: must be >= 0"),
        (with_("inflow", fringe_start=0.9, fringe_end=0.8), "inflow.fringe_start"),
        (with_("turbines", ct=1.2), "turbines[0].ct: must be in (0, 1)"),
        (with_("turbines", ct=0.7, ct_prime=1.2), "turbines[0].ct: give ct or ct_prime"),
        (with_("turbines", x=5000.0), "turbines[0].x: must be inside"),
        (with_("turbines", hub_height=480.0), "turbines[0].hub_height: rotor top"),
        ({k: v for k, v in BASE.items() if k != "grid"}, "grid: required key is missing"),
    ],
)
def test_impossible_values_are_refused_naming_the_key(data, message):
    with pytest.raises(ConfigError) as info:
        CaseConfig.from_dict(data)
    assert message in str(info.value)


@pytest.mark.unit
def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        CaseConfig.from_yaml(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping of sections"):
        CaseConfig.from_yaml(bad)
