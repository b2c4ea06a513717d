"""The offline part of the convergence experiment on a synthetic grasp (no simulation)."""

import numpy as np
import pytest

from ijpf_drake.core.estimators import make_estimator
from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter
from ijpf_drake.core.synthetic import make_move_sequence, make_problem
from ijpf_drake.experiments.convergence import (
    TrueJacobian,
    motion_error,
    moves_to_threshold,
    replay,
)


def _truth(problem) -> TrueJacobian:
    return TrueJacobian(jacobian=problem.jacobian, inverse_jacobian=problem.inverse_jacobian,
                        motor_goals=np.zeros(3), step=0.01, settle_time=0.3)


@pytest.mark.parametrize("name", ["particle_filter", "broyden", "rls", "kalman"])
def test_replay_curves_start_at_the_prior_and_improve(name):
    rng = np.random.default_rng(3)
    problem = make_problem(task_space="position", rng=rng)
    u, chi = make_move_sequence(problem, 15, rng)
    if name == "particle_filter":
        estimator = InverseJacobianParticleFilter(problem.prior, n_particles=3000,
                                                  rng=np.random.default_rng(0))
    else:
        estimator = make_estimator(name, problem.prior)
    curves = replay(estimator, u, chi, _truth(problem))
    relative = curves["relative_error_curve"]
    assert len(relative) == 16 and len(curves["motion_error_curve"]) == 16
    # k = 0 is the initial estimate: the prior mean (the mean of the particles drawn from it).
    tolerance = 0.05 if name == "particle_filter" else 1e-9
    assert relative[0] == pytest.approx(problem.relative_error(problem.prior.mean),
                                        rel=tolerance)
    assert np.all(np.isfinite(relative))
    assert relative[-1] < 0.5 * relative[0]


def test_replay_is_deterministic_for_a_seed():
    rng = np.random.default_rng(5)
    problem = make_problem(task_space="position", rng=rng)
    u, chi = make_move_sequence(problem, 6, rng)
    curves = [replay(InverseJacobianParticleFilter(problem.prior, n_particles=2000,
                                                   rng=np.random.default_rng(1)),
                     u, chi, _truth(problem))["relative_error_curve"] for _ in range(2)]
    assert curves[0] == curves[1]


def test_moves_to_threshold_and_motion_error():
    assert moves_to_threshold([0.5, 0.3, 0.1, 0.15, 0.05], 0.2) == 2
    assert moves_to_threshold([0.5, 0.1, 0.3, 0.1], 0.2) == 3
    assert moves_to_threshold([0.1, 0.1], 0.2) == 0
    assert moves_to_threshold([0.5, 0.3], 0.2) is None
    jacobian = np.diag([2.0, 1.0, 0.5])
    assert motion_error(np.linalg.inv(jacobian), jacobian) == pytest.approx(0.0, abs=1e-12)
    assert motion_error(np.zeros((3, 3)), jacobian) == pytest.approx(1.0)
