"""bench/les_gain_validation.py: FLORIS beside the LES with the disc's thrust."""

from __future__ import annotations

import numpy as np
import pytest

from tests.les_turbines.benches import load_bench


def test_the_wake_model_takes_the_disc_thrust_at_the_hub_speed():
    bench = load_bench("les_gain_validation")
    table = bench.nrel_5mw(8.07)["power_thrust_table"]
    scaled = bench.nrel_5mw(8.07, 0.75)["power_thrust_table"]
    own = np.interp(8.07, table["wind_speed"], table["thrust_coefficient"])
    assert own == pytest.approx(0.787, abs=0.002)
    assert np.interp(8.07, scaled["wind_speed"], scaled["thrust_coefficient"]) == pytest.approx(
        0.75
    )
    assert scaled["power"] == table["power"]
    # FLORIS's own table and the default turbine give the same gains; a weaker thrust steers
    # a weaker wake, so less is gained at 20 deg (the LES shows the same: docs/validation.md)
    own_gain = bench.gch_gains([20.0], 8.07, 0.081, gch_terms=False)[0]
    assert bench.gch_gains([20.0], 8.07, 0.081, gch_terms=False, ct=float(own))[0] == (
        pytest.approx(own_gain, abs=1e-9)
    )
    assert bench.gch_gains([20.0], 8.07, 0.081, gch_terms=False, ct=0.75)[0] < own_gain - 0.003


def test_a_disc_given_by_ct_prime_has_the_momentum_theory_ct():
    bench = load_bench("les_gain_validation")

    class Disc:
        ct, ct_prime = None, 4.0 / 3.0

    assert bench.disc_ct(Disc()) == pytest.approx(0.75)
