"""Tests of ijpf_drake.core.synthetic: construction, coverage, determinism, noise."""

import math

import numpy as np
import pytest

from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.core.synthetic import (
    REFERENCE_NOISE_POSITION_M,
    REFERENCE_NOISE_ROTATION_RAD,
    SyntheticProblem,
    make_move_sequence,
    make_problem,
)

CONDITION_NUMBERS = [1.0, 2.0, 5.0, 20.0, 50.0]


def row_scale(task_space):
    scale = np.full(3 if task_space == "position" else 6, REFERENCE_NOISE_POSITION_M)
    scale[3:] = REFERENCE_NOISE_ROTATION_RAD
    return scale


@pytest.mark.parametrize("task_space", ["position", "pose"])
@pytest.mark.parametrize("condition_number", CONDITION_NUMBERS)
def test_shapes_truth_and_condition_number(task_space, condition_number):
    problem = make_problem(
        task_space=task_space, condition_number=condition_number, rng=np.random.default_rng(1)
    )
    d = 3 if task_space == "position" else 6
    assert isinstance(problem, SyntheticProblem)
    assert problem.jacobian.shape == (d, 3)
    assert problem.inverse_jacobian.shape == (3, d)
    assert (problem.task_space, problem.n_motors, problem.n_task) == (task_space, 3, d)
    assert isinstance(problem.prior, InverseJacobianPrior)
    assert problem.prior.shape == (3, d)
    np.testing.assert_allclose(
        problem.inverse_jacobian, np.linalg.pinv(problem.jacobian), rtol=1e-10, atol=0
    )
    np.testing.assert_allclose(problem.inverse_jacobian @ problem.jacobian, np.eye(3), atol=1e-10)
    scaled = problem.jacobian / row_scale(task_space)[:, np.newaxis]
    assert np.linalg.cond(scaled) == pytest.approx(condition_number, rel=1e-9)
    if task_space == "position":
        assert np.linalg.cond(problem.jacobian) == pytest.approx(condition_number, rel=1e-9)
    # Weakest direction: 8 reference noise std for a typical 0.02 rad move.
    smallest = np.linalg.svd(scaled, compute_uv=False).min()
    assert smallest * 0.02 / np.sqrt(3) == pytest.approx(8.0, rel=1e-9)


def test_realistic_magnitudes_at_default_condition_number():
    position = make_problem(rng=np.random.default_rng(2))
    singular_values = np.linalg.svd(position.jacobian, compute_uv=False)
    # 0.7 mm to 3.5 mm of POM motion per 0.02 rad along the principal directions.
    np.testing.assert_allclose(singular_values * 0.02 * 1e3, [3.46, 1.55, 0.69], rtol=1e-2)
    pose = make_problem(task_space="pose", rng=np.random.default_rng(2))
    position_rows = np.linalg.norm(pose.jacobian[:3])
    rotation_rows = np.linalg.norm(pose.jacobian[3:])
    assert 5 < rotation_rows / position_rows < 80


@pytest.mark.parametrize("task_space", ["position", "pose"])
@pytest.mark.parametrize("offset", [0.1, 0.3, 0.6])
def test_prior_is_off_by_the_offset_and_covers_the_truth(task_space, offset):
    for seed in range(5):
        problem = make_problem(
            task_space=task_space, prior_mean_offset=offset, rng=np.random.default_rng(seed)
        )
        truth = problem.inverse_jacobian
        mean, std = problem.prior.mean, problem.prior.std
        relative = np.abs(mean - truth) / np.abs(truth)
        assert np.all(relative <= 1.5 * offset + 1e-12)
        assert np.all(relative >= 0.5 * offset - 1e-12)
        # The truth lies within 1 / prior_std_factor = 0.5 std of the prior mean.
        assert np.all(np.abs(truth - mean) <= 0.5 * std + 1e-15)
        assert np.all(std >= 2.0 * 0.01 * np.abs(truth).max() - 1e-15)
        assert np.mean(relative) == pytest.approx(offset, rel=0.35)


def test_prior_std_factor_and_metadata():
    problem = make_problem(
        prior_mean_offset=0.2, prior_std_factor=1.5, rng=np.random.default_rng(4)
    )
    truth = problem.inverse_jacobian
    np.testing.assert_allclose(
        problem.prior.std,
        1.5 * np.maximum(np.abs(problem.prior.mean - truth), 0.01 * np.abs(truth).max()),
    )
    metadata = problem.prior.metadata
    assert metadata.hand == "synthetic" and metadata.n_samples == 0
    assert metadata.extra["condition_number"] == 5.0
    assert "make_problem" in metadata.method


@pytest.mark.parametrize("task_space", ["position", "pose"])
def test_seeded_determinism(task_space):
    first = make_problem(task_space=task_space, rng=np.random.default_rng(9))
    second = make_problem(task_space=task_space, rng=np.random.default_rng(9))
    other = make_problem(task_space=task_space, rng=np.random.default_rng(10))
    np.testing.assert_array_equal(first.jacobian, second.jacobian)
    np.testing.assert_array_equal(first.prior.mean, second.prior.mean)
    assert not np.allclose(first.jacobian, other.jacobian)
    moves_a = make_move_sequence(first, 4, np.random.default_rng(1))
    moves_b = make_move_sequence(second, 4, np.random.default_rng(1))
    for a, b in zip(moves_a, moves_b):
        np.testing.assert_array_equal(a, b)
    explore_a = first.explore(np.random.default_rng(2))
    explore_b = second.explore(np.random.default_rng(2))
    for a, b in zip(explore_a, explore_b):
        np.testing.assert_array_equal(a, b)


def test_arrays_are_read_only():
    problem = make_problem(rng=np.random.default_rng(0))
    for array in (problem.jacobian, problem.inverse_jacobian, problem.noise_std):
        with pytest.raises(ValueError):
            array[0] = 0.0


@pytest.mark.parametrize("task_space", ["position", "pose"])
def test_observation_noise_statistics(task_space):
    problem = make_problem(
        task_space=task_space,
        noise_position_m=5e-5,
        noise_rotation_rad=1e-3,
        rng=np.random.default_rng(3),
    )
    n = 4000
    u, chi_delta = make_move_sequence(problem, n, np.random.default_rng(4))
    assert u.shape == (n, 3) and chi_delta.shape == (n, problem.n_task)
    assert np.all(np.abs(u) <= problem.amplitude)
    # Uniform(-a, a): mean 0, variance a^2 / 3.
    assert np.abs(u.mean(axis=0)).max() < 4 * problem.amplitude / np.sqrt(3 * n)
    np.testing.assert_allclose(u.var(axis=0), problem.amplitude**2 / 3, rtol=0.1)
    residual = chi_delta - u @ problem.jacobian.T
    expected_std = problem.noise_std
    np.testing.assert_allclose(expected_std[:3], 5e-5)
    if task_space == "pose":
        np.testing.assert_allclose(expected_std[3:], 1e-3)
    standard_error = expected_std / np.sqrt(n)
    assert np.all(np.abs(residual.mean(axis=0)) < 4 * standard_error)
    # Sample std within 4 of its standard errors (std / sqrt(2 (n - 1))).
    assert np.all(
        np.abs(residual.std(axis=0, ddof=1) - expected_std)
        < 4 * expected_std / np.sqrt(2 * (n - 1))
    )


def test_explore_and_observe():
    problem = make_problem(noise_position_m=0.0, rng=np.random.default_rng(5))
    rng = np.random.default_rng(6)
    for _ in range(20):
        u, chi_delta = problem.explore(rng)
        assert u.shape == (3,) and np.all(np.abs(u) <= 0.02)
        np.testing.assert_allclose(chi_delta, problem.jacobian @ u, rtol=0, atol=1e-18)
    u = np.array([0.01, -0.02, 0.005])
    np.testing.assert_allclose(problem.observe(u, rng), problem.jacobian @ u)


def test_noise_weighted_inverse_and_errors():
    square = make_problem(rng=np.random.default_rng(7))
    np.testing.assert_allclose(
        square.noise_weighted_inverse_jacobian, square.inverse_jacobian, rtol=1e-9
    )
    pose = make_problem(task_space="pose", rng=np.random.default_rng(7))
    weighted = pose.noise_weighted_inverse_jacobian
    np.testing.assert_allclose(weighted @ pose.jacobian, np.eye(3), atol=1e-9)
    # The two left inverses differ a lot: the pose truth is not identifiable.
    assert pose.relative_error(weighted) > 0.5
    assert pose.relative_motion_error(weighted) < 1e-9
    assert pose.relative_error(pose.inverse_jacobian) == 0.0
    assert pose.relative_error(2 * pose.inverse_jacobian) == pytest.approx(1.0)
    assert pose.relative_motion_error(2 * pose.inverse_jacobian) == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"estimate has shape \(3, 3\); expected \(3, 6\)"):
        pose.relative_error(np.zeros((3, 3)))
    noiseless = make_problem(noise_position_m=0.0, rng=np.random.default_rng(7))
    with pytest.raises(ValueError, match="noise_std must be > 0"):
        _ = noiseless.noise_weighted_inverse_jacobian


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"task_space": "rotation"}, "unknown task space"),
        ({"condition_number": 0.5}, "condition_number"),
        ({"condition_number": float("inf")}, "condition_number"),
        ({"prior_mean_offset": -0.1}, "prior_mean_offset"),
        ({"prior_std_factor": 0.0}, "prior_std_factor"),
        ({"noise_position_m": float("nan")}, "noise_position_m"),
        ({"noise_rotation_rad": -1.0}, "noise_rotation_rad"),
        ({"amplitude": 0.0}, "amplitude"),
        ({"weakest_signal_to_noise": 0.0}, "weakest_signal_to_noise"),
        ({"n_motors": 4}, "n_motors"),
        ({"condition_number": "5"}, "condition_number must be a number"),
    ],
)
def test_make_problem_rejects(arguments, message):
    with pytest.raises(ValueError, match=message):
        make_problem(rng=np.random.default_rng(0), **arguments)


def test_bad_rng_and_moves_rejected():
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        make_problem(rng=np.random.RandomState(0))
    problem = make_problem(rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"u must be a finite array of shape \(3,\)"):
        problem.observe(np.zeros(2), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"u must be a finite array"):
        problem.observe([0.0, np.nan, 0.0], np.random.default_rng(0))
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        make_move_sequence(problem, 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="SyntheticProblem"):
        make_move_sequence("problem", 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        problem.explore(None)


def test_fewer_motors_than_task_dimensions():
    problem = make_problem(task_space="pose", n_motors=2, rng=np.random.default_rng(0))
    assert problem.jacobian.shape == (6, 2) and problem.prior.shape == (2, 6)


def test_the_forward_posterior_matches_a_grid_on_a_one_by_one_problem():
    # chi = (u + e) / rho + n: the importance-sampled posterior mean against a fine grid.
    from ijpf_drake.core.synthetic import forward_posterior_mean

    rng = np.random.default_rng(5)
    mu, std, noise, sigma = 2.0, 0.6, 0.05, 0.1
    u = rng.uniform(-0.2, 0.2, 8)
    chi = u / 2.5 + noise * rng.standard_normal(8)
    grid = np.linspace(mu - 8 * std, mu + 8 * std, 400_001)
    grid = grid[np.abs(grid) > 1e-9]
    total = noise**2 + sigma**2 / grid**2
    log_density = -0.5 * ((grid - mu) / std) ** 2
    for move, delta in zip(u, chi):
        log_density += -0.5 * (delta - move / grid) ** 2 / total - 0.5 * np.log(total)
    density = np.exp(log_density - log_density.max())
    density /= density.sum()
    expected = float(grid @ density)
    spread = math.sqrt(float(((grid - expected) ** 2) @ density))
    prior = InverseJacobianPrior.__new__(InverseJacobianPrior)
    prior._mean, prior._std, prior._metadata = np.array([[mu]]), np.array([[std]]), None
    mean, ess = forward_posterior_mean(prior, u[:, None], chi[:, None], sigma=sigma,
                                       chi_noise=noise, rng=np.random.default_rng(6))
    assert ess > 10_000
    assert abs(mean[0, 0] - expected) < 5 * spread / math.sqrt(ess)
    with pytest.raises(ValueError, match="at most as many motors"):
        forward_posterior_mean(_bare_prior(np.ones((2, 1)), np.ones((2, 1))),
                               np.zeros((3, 2)), np.zeros((3, 1)), sigma=sigma,
                               chi_noise=noise, rng=rng)
    with pytest.raises(ValueError, match="chi_noise must be > 0"):
        forward_posterior_mean(prior, u[:, None], chi[:, None], sigma=0.0, chi_noise=0.0,
                               rng=rng)


def test_the_forward_posterior_of_the_filters_own_model_matches_a_grid():
    # The tempered filter's default model on a 1 x 1 problem whose truth is 6 prior std
    # out, 20 moves: a defensive prior (10 % at 5 times the std) and a learnt noise scale lambda in
    # [1, 10] (exponential prior of mean 0.5 on log lambda), against a grid in (rho,
    # log lambda); and the estimate for control, E[J] / E[J^2] with J = 1 / rho.
    from ijpf_drake.core.synthetic import forward_posterior

    rng = np.random.default_rng(7)
    mu, std, noise, sigma = 2.0, 0.1, 0.01, 0.005
    truth = mu + 6 * std
    u = rng.uniform(-0.2, 0.2, 20)
    chi = u / truth + noise * rng.standard_normal(20)
    grid = np.linspace(mu - 40 * std, mu + 40 * std, 20_000)[:, None]  # misses rho = 0
    log_scale = np.linspace(0.0, math.log(10.0), 101)[None, :]
    scale = np.exp(log_scale)
    log_density = (np.logaddexp(math.log(0.9) - 0.5 * ((grid - mu) / std) ** 2,
                                math.log(0.1) - math.log(5.0)
                                - 0.5 * ((grid - mu) / (5.0 * std)) ** 2)
                   - log_scale / 0.5)
    for move, delta in zip(u, chi):
        total = scale * noise**2 + sigma**2 / grid**2
        log_density = log_density - 0.5 * (delta - move / grid) ** 2 / total - 0.5 * np.log(total)
    density = np.exp(log_density - log_density.max())
    density /= density.sum()
    marginal = density.sum(axis=1)
    rho = grid[:, 0]
    expected = float(rho @ marginal)
    control = float((marginal @ (1 / rho)) / (marginal @ (1 / rho**2)))
    spread = math.sqrt(float(((rho - expected) ** 2) @ marginal))
    prior = InverseJacobianPrior.__new__(InverseJacobianPrior)
    prior._mean, prior._std, prior._metadata = np.array([[mu]]), np.array([[std]]), None
    posterior = forward_posterior(prior, u[:, None], chi[:, None], sigma=sigma, chi_noise=noise,
                                  rng=np.random.default_rng(8), defensive_fraction=0.1,
                                  defensive_scale=5.0, noise_prior_scale=0.5)
    ess = posterior.effective_sample_size
    assert ess > 5_000
    assert abs(posterior.mean[0, 0] - expected) < 5 * spread / math.sqrt(ess)
    assert abs(posterior.control[0, 0] - control) < 5 * spread / math.sqrt(ess)
    assert abs(expected - truth) < abs(mu - truth) / 2  # the defensive part reached the truth
    # The plain model's posterior stays near the prior mean on the same data.
    plain = forward_posterior(prior, u[:, None], chi[:, None], sigma=sigma, chi_noise=noise,
                              rng=np.random.default_rng(8))
    assert abs(plain.mean[0, 0] - truth) > 2 * abs(posterior.mean[0, 0] - truth)
    with pytest.raises(ValueError, match="defensive_fraction must lie in"):
        forward_posterior(prior, u[:, None], chi[:, None], sigma=sigma, chi_noise=noise,
                          rng=rng, defensive_fraction=1.0)
    with pytest.raises(ValueError, match="noise_prior_scale must be > 0"):
        forward_posterior(prior, u[:, None], chi[:, None], sigma=sigma, chi_noise=noise,
                          rng=rng, noise_prior_scale=0.0)


def _bare_prior(mean, std):
    prior = InverseJacobianPrior.__new__(InverseJacobianPrior)
    prior._mean, prior._std, prior._metadata = mean, std, None
    return prior


def test_the_forward_posterior_of_a_pose_problem_agrees_with_its_square_counterpart():
    # forward_posterior samples a pose rho in J; its estimate for control identifies the
    # motions of a well-conditioned problem after ten moves, about as well as its mean
    # does the position problem's rho (the Bayes estimates of the two errors).
    from ijpf_drake.core.synthetic import forward_posterior

    for task_space, estimate in (("pose", "control"), ("position", "mean")):
        problem = make_problem(task_space=task_space, condition_number=3.0,
                               noise_position_m=2.24e-5, noise_rotation_rad=4.5e-4,
                               rng=np.random.default_rng(17))
        u, chi = make_move_sequence(problem, 10, np.random.default_rng(18))
        result = forward_posterior(problem.prior, u, chi, sigma=1e-4,
                                   chi_noise=problem.noise_std, rng=np.random.default_rng(19))
        assert result.effective_sample_size > 1000
        error = (problem.relative_motion_error if task_space == "pose"
                 else problem.relative_error)(getattr(result, estimate))
        assert error < 0.05, task_space
