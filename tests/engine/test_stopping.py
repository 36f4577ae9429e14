"""Stopping: the lambda criterion counts only points near the best value observed."""

from __future__ import annotations

import pytest

from service.engine import Engine, FidelityConfig, Observation, Problem
from service.engine.stopping import lambda_met_at, lambda_step, stalled_at

pytestmark = pytest.mark.unit


def problem(max_evaluations: int | None = None, finish: int = 0) -> Problem:
    fid = FidelityConfig(name="hf", initial_points=2, max_evaluations=max_evaluations)
    return Problem(
        lower=(-40.0, -40.0),
        upper=(40.0, 40.0),
        fidelities=(fid,),
        tolerance_deg=1.0,
        finish_evaluations=finish,
        strategy="gp",
    )


def obs(x, y, source="acquisition"):
    return Observation(x=x, fidelity=0, y=y, source=source)


def test_two_close_points_below_the_best_seen_are_not_convergence():
    p = problem(max_evaluations=5)
    data = [obs((20.0, 10.0), 1.10, "initial"), obs((0.0, 0.0), 1.0, "baseline")]
    data += [obs((-30.0, 5.0), 1.02), obs((-30.2, 5.1), 1.021)]  # within lambda, 7 % short
    assert lambda_met_at(p, data) is None
    assert stalled_at(p, data) == (1, pytest.approx(1 - 1.021 / 1.10))
    decision = Engine(p).should_stop(data)
    assert not decision.stop  # the search goes on instead of reporting convergence
    data.append(obs((-30.1, 5.0), 1.021))
    decision = Engine(p).should_stop(data)
    assert decision.stop and not decision.converged
    assert "not converged" in decision.reason and "below the best" in decision.reason


def test_two_close_points_at_the_best_are_convergence():
    p = problem()
    data = [obs((20.0, 10.0), 1.05, "initial"), obs((0.0, 0.0), 1.0, "baseline")]
    data += [obs((18.0, 9.0), 1.0999), obs((18.2, 9.1), 1.1)]
    assert lambda_met_at(p, data) == 1
    decision = Engine(p).should_stop(data)
    assert decision.stop and decision.converged and decision.reason.startswith("converged")


def test_a_point_within_its_known_noise_of_the_best_is_near_it():
    """An LES's paired standard errors: two close points 1 % below a best whose difference
    from them has a standard error of about 0.7 % are within noise (lambda met); the same
    values told no noise are a stalled search."""
    p = problem(max_evaluations=10)

    def noisy(x, y, se, source="acquisition"):
        return Observation(x=x, fidelity=0, y=y, source=source, noise=se)

    exact = [obs((20.0, 10.0), 1.10, "initial"), obs((0.0, 0.0), 1.0, "baseline")]
    exact += [obs((-30.0, 5.0), 1.089), obs((-30.2, 5.1), 1.089)]
    assert lambda_met_at(p, exact) is None and stalled_at(p, exact) is not None
    told = [noisy((20.0, 10.0), 1.10, 0.005, "initial"), noisy((0.0, 0.0), 1.0, 0.0, "baseline")]
    told += [noisy((-30.0, 5.0), 1.089, 0.005), noisy((-30.2, 5.1), 1.089, 0.005)]
    assert lambda_met_at(p, told) == 1 and stalled_at(p, told) is None


def test_a_point_and_its_mirror_image_are_one_point_of_lambda():
    """A mirror-symmetric study (an LES whose inflow members come in mirrored pairs): the
    acquisitions +17.89 and -17.94 deg for the one yawed turbine are 0.05 deg apart once the
    first is taken as its mirror image, so lambda is met; without the symmetry they are
    35.8 deg apart and the search goes on (session 19's SF arm alternated like this)."""
    fid = FidelityConfig(name="les", initial_points=2)
    p = Problem(
        lower=(-30.0,),
        upper=(30.0,),
        fidelities=(fid,),
        tolerance_deg=0.5,
        finish_evaluations=0,
        strategy="gp",
    )
    data = [obs((14.85,), 1.0099, "initial"), obs((0.0,), 1.0, "baseline")]
    data += [obs((-17.25,), 1.0119), obs((17.89,), 1.0119), obs((-17.94,), 1.0118)]
    assert lambda_step([(17.89,), (-17.94,)]) == pytest.approx(35.83)
    assert lambda_step([(17.89,), (-17.94,)], mirror=(0,)) == pytest.approx(0.05)
    # -17.25 -> +17.89 is 0.64 deg from the mirror image: above lambda, so the point met is 2
    assert lambda_met_at(p, data) is None
    assert lambda_met_at(p, data, mirror=(0,)) == 2
    assert not Engine(p).should_stop(data).stop
    decision = Engine(p, mirror=(0,)).should_stop(data)
    assert decision.stop and decision.converged and "0.05 deg" in decision.reason


def test_the_mirror_of_two_turbines_swaps_their_yaws_and_flips_the_sign():
    """perm (1, 0): the image of (a, b) is (-b, -a); (10, 5) then meets (-5, -10)."""
    assert lambda_step([(10.0, 5.0), (-5.0, -10.0)], mirror=(1, 0)) == pytest.approx(0.0)
    # (-10, -5) is 22.4 deg from (10, 5) and 7.07 deg from its image (-5, -10)
    assert lambda_step([(10.0, 5.0), (-10.0, -5.0)], mirror=(1, 0)) == pytest.approx(50**0.5 / 2)
