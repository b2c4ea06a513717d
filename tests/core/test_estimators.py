"""Tests of the baseline estimators in ijpf_drake.core.estimators.

Recovery on synthetic problems, agreement with closed-form references (batch
least squares, ridge regression, Bayesian linear regression, the exact
Gaussian posterior from the prior), their covariances and noise model, the
convergence rules (the shared posterior test by default), and input
validation.
"""

import math

import numpy as np
import pytest

from ijpf_drake.core.convergence import motion_spread, predictive_statistic, step_motor_std
from ijpf_drake.core.estimators import (
    CONVERGENCE_RULES,
    DEFAULT_SIGMA,
    ESTIMATORS,
    BroydenEstimator,
    EstimatorUpdate,
    InverseJacobianEstimator,
    KalmanEstimator,
    RecursiveLeastSquaresEstimator,
    make_estimator,
)
from ijpf_drake.core.synthetic import gaussian_posterior_mean, make_move_sequence, make_problem

CONDITION_NUMBERS = [1.0, 5.0, 20.0, 50.0]


def run_estimator(name, task_space, condition_number, seed, n_updates, **options):
    rng = np.random.default_rng(seed)
    problem = make_problem(task_space=task_space, condition_number=condition_number, rng=rng)
    estimator = make_estimator(name, problem.prior, **options)
    for _ in range(n_updates):
        estimator.update(*problem.explore(rng))
    return problem, estimator


@pytest.mark.parametrize("name", ["rls", "kalman"])
@pytest.mark.parametrize("condition_number", CONDITION_NUMBERS)
def test_position_recovery_within_30_updates(name, condition_number):
    # Over seeds 0-19 the worst error after 30 updates is 0.07 (RLS) / 0.069 (Kalman).
    for seed in range(3):
        problem, estimator = run_estimator(name, "position", condition_number, seed, 30)
        assert problem.relative_error(estimator.estimate()) < 0.10


@pytest.mark.parametrize("name", ["rls", "kalman"])
@pytest.mark.parametrize("condition_number", CONDITION_NUMBERS)
def test_pose_recovery_of_the_identifiable_part_within_60_updates(name, condition_number):
    # For d = 6 only B @ J is identifiable (see ijpf_drake.core.synthetic).
    # From the prior (make_estimator) both are the same Gaussian posterior
    # (sigma 2 mrad), which holds B near the prior mean off the range of J and
    # so does a little worse than plain least squares: over seeds 0-19 the
    # worst relative motion error after 60 updates is 0.196 at condition
    # number 1 (0.118 over seeds 0-2) and at most 0.113 beyond.
    limit = 0.15 if condition_number == 1.0 else 0.10
    for seed in range(3):
        problem, estimator = run_estimator(name, "pose", condition_number, seed, 60)
        assert problem.relative_motion_error(estimator.estimate()) < limit


@pytest.mark.parametrize("condition_number", CONDITION_NUMBERS)
def test_pose_recovery_of_classic_least_squares_within_60_updates(condition_number):
    # The prior-free RLS (a huge shared initial covariance): over seeds 0-19
    # the worst relative motion error after 60 updates is 0.045.
    for seed in range(3):
        problem, estimator = run_estimator(
            "rls", "pose", condition_number, seed, 60, initial_covariance=1e8)
        assert problem.relative_motion_error(estimator.estimate()) < 0.10


def test_pose_rls_tends_to_the_noise_weighted_inverse_not_the_pseudo_inverse():
    # Classic least squares (no prior): the noise alone fixes B off the range of J.
    problem, estimator = run_estimator("rls", "pose", 5.0, 0, 300, initial_covariance=1e8)
    estimate = estimator.estimate()
    weighted = problem.noise_weighted_inverse_jacobian
    assert np.linalg.norm(estimate - weighted) / np.linalg.norm(weighted) < 0.25
    assert problem.relative_error(estimate) > 1.0


@pytest.mark.parametrize("condition_number", [1.0, 5.0])
def test_broyden_recovery_at_moderate_condition_numbers(condition_number):
    # Broyden has no memory: with step 1 noise keeps it ~10 % off; step 0.3
    # averages the noise. Median over 10 seeds after 200 updates (seeds 0-19:
    # median 0.062 at condition number 1, 0.027 at 5).
    errors = []
    for seed in range(10):
        problem, estimator = run_estimator(
            "broyden", "position", condition_number, seed, 200, step=0.3
        )
        errors.append(problem.relative_error(estimator.estimate()))
    assert np.median(errors) < 0.10


def test_broyden_is_slow_on_ill_conditioned_problems():
    # The honest weakness of the secant update: it corrects B only along the
    # chi_delta seen, and a weak direction is seen rarely. RLS is far better.
    for seed in range(5):
        problem, broyden = run_estimator("broyden", "position", 50.0, seed, 60)
        _, rls = run_estimator("rls", "position", 50.0, seed, 60)
        # Seeds 0-19: the ratio of the errors is at most 0.54.
        assert problem.relative_error(rls.estimate()) < 0.75 * problem.relative_error(
            broyden.estimate()
        )


def test_recursive_least_squares_matches_batch_least_squares():
    rng = np.random.default_rng(11)
    problem = make_problem(task_space="position", condition_number=20.0, rng=rng)
    u, chi_delta = make_move_sequence(problem, 40, rng)
    initial = problem.prior.mean
    estimator = RecursiveLeastSquaresEstimator(initial, forgetting=1.0, initial_covariance=1e12)
    for move, delta in zip(u, chi_delta):
        estimator.update(move, delta)
    batch = np.linalg.lstsq(chi_delta, u, rcond=None)[0].T
    relative = np.linalg.norm(estimator.estimate() - batch) / np.linalg.norm(batch)
    assert relative < 1e-6
    # Exactly (to rounding) the ridge solution towards the initial estimate.
    ridge = np.linalg.solve(
        chi_delta.T @ chi_delta + np.eye(3) / 1e12, chi_delta.T @ u + initial.T / 1e12
    ).T
    np.testing.assert_allclose(estimator.estimate(), ridge, rtol=1e-8)


@pytest.mark.parametrize("forgetting", [0.95, 0.99])
def test_recursive_least_squares_with_forgetting_matches_weighted_ridge(forgetting):
    rng = np.random.default_rng(12)
    problem = make_problem(task_space="pose", rng=rng)
    n = 30
    u, chi_delta = make_move_sequence(problem, n, rng)
    initial = problem.prior.mean
    covariance = np.diag(np.linspace(1e4, 1e6, 6))
    estimator = RecursiveLeastSquaresEstimator(
        initial, forgetting=forgetting, initial_covariance=covariance
    )
    for move, delta in zip(u, chi_delta):
        estimator.update(move, delta)
    weights = forgetting ** np.arange(n - 1, -1, -1)
    regulariser = forgetting**n * np.linalg.inv(covariance)
    normal = (chi_delta * weights[:, None]).T @ chi_delta + regulariser
    right = (chi_delta * weights[:, None]).T @ u + regulariser @ initial.T
    np.testing.assert_allclose(estimator.estimate(), np.linalg.solve(normal, right).T, rtol=1e-7)
    np.testing.assert_allclose(
        estimator.covariance,
        np.linalg.inv(normal),
        rtol=1e-6,
        atol=1e-12 * np.abs(np.linalg.inv(normal)).max(),
    )


def test_bounded_covariance_stops_windup_in_unexcited_directions():
    # Moves along one motor direction only: with forgetting, classic RLS lets
    # P grow without bound across it, the bounded one keeps it at the bound.
    rng = np.random.default_rng(4)
    forward = np.array([[8.0, -3.0, 1.0], [2.0, 10.0, -2.0], [1.0, 2.0, 6.0]]) * 1e-3
    moves = np.outer(rng.choice([-1.0, 1.0], size=60), [0.05, -0.05, 0.0])
    classic = RecursiveLeastSquaresEstimator(forward, forgetting=0.9, initial_covariance=10.0)
    bounded = RecursiveLeastSquaresEstimator(
        forward, forgetting=0.9, initial_covariance=10.0, max_covariance=100.0
    )
    for move in moves:
        observed = forward @ move + rng.normal(scale=5e-5, size=3)
        classic.update(observed, move)
        bounded.update(observed, move)
    assert np.linalg.eigvalsh(classic.covariance).max() > 1e3
    assert np.linalg.eigvalsh(bounded.covariance).max() == pytest.approx(100.0)
    # The excited direction is unaffected: forgetting holds it at the steady
    # state (1 - lambda) / |u|^2 = 20, below the bound.
    direction = np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0)
    assert direction @ bounded.covariance @ direction == pytest.approx(20.0, rel=0.01)
    np.testing.assert_allclose(direction @ classic.covariance @ direction, 20.0, rtol=0.01)
    # One unusual move (the unexcited third motor) swings the classic
    # estimate much more than the bounded one.
    unusual = np.array([0.0, 0.0, 0.05])
    before = [classic.estimate(), bounded.estimate()]
    wrong = forward @ unusual + np.array([1e-3, 0.0, 0.0])  # a 1 mm surprise
    classic.update(wrong, unusual)
    bounded.update(wrong, unusual)
    swing_classic = np.linalg.norm(classic.estimate() - before[0])
    swing_bounded = np.linalg.norm(bounded.estimate() - before[1])
    assert swing_bounded < 0.9 * swing_classic


def test_kalman_without_process_noise_is_bayesian_linear_regression():
    rng = np.random.default_rng(13)
    problem = make_problem(task_space="pose", rng=rng)
    u, chi_delta = make_move_sequence(problem, 25, rng)
    prior = problem.prior
    noise = 5e-4
    estimator = KalmanEstimator(prior.mean, initial_std=prior.std, measurement_noise=noise)
    for move, delta in zip(u, chi_delta):
        estimator.update(move, delta)
    precision = np.diag(1.0 / prior.std.ravel() ** 2)
    information = precision @ prior.mean.ravel()
    for move, delta in zip(u, chi_delta):
        observation = np.kron(np.eye(3), delta[None, :])
        precision = precision + observation.T @ observation / noise**2
        information = information + observation.T @ move / noise**2
    posterior_covariance = np.linalg.inv(precision)
    posterior_mean = posterior_covariance @ information
    np.testing.assert_allclose(estimator.estimate().ravel(), posterior_mean, rtol=1e-6)
    np.testing.assert_allclose(
        estimator.entry_std.ravel(), np.sqrt(np.diag(posterior_covariance)), rtol=1e-6
    )


def test_kalman_process_noise_keeps_the_spread_open():
    rng = np.random.default_rng(14)
    problem = make_problem(rng=rng)
    u, chi_delta = make_move_sequence(problem, 100, rng)
    fixed = make_estimator("kalman", problem.prior)
    walking = make_estimator("kalman", problem.prior, process_noise=0.5)
    for move, delta in zip(u, chi_delta):
        fixed_record = fixed.update(move, delta)
        walking_record = walking.update(move, delta)
    assert walking_record.spread > 2 * fixed_record.spread
    assert fixed_record.spread == pytest.approx(np.linalg.norm(fixed.entry_std))


def _exact_posterior(prior, u, chi_delta, sigma):
    """Mean and row covariances of the Gaussian posterior (prior per entry, noise sigma)."""
    mean = gaussian_posterior_mean(prior, u, chi_delta, sigma)
    covariance = np.stack([
        np.linalg.inv(np.diag(1.0 / prior.std[k] ** 2) + chi_delta.T @ chi_delta / sigma**2)
        for k in range(prior.n_motors)])
    return mean, covariance


@pytest.mark.parametrize("task_space", ["position", "pose"])
@pytest.mark.parametrize("name", ["rls", "kalman"])
@pytest.mark.parametrize("sigma", [DEFAULT_SIGMA, 5e-4])
def test_rls_and_kalman_from_the_prior_are_the_exact_gaussian_posterior(task_space, name, sigma):
    rng = np.random.default_rng(31)
    problem = make_problem(task_space=task_space, condition_number=20.0, rng=rng)
    u, chi_delta = make_move_sequence(problem, 25, rng)
    estimator = make_estimator(name, problem.prior, sigma=sigma, chi_noise=0.0)
    for count, (move, delta) in enumerate(zip(u, chi_delta), start=1):
        estimator.update(move, delta)
        if count in (1, 5, 25):
            mean, covariance = _exact_posterior(problem.prior, u[:count], chi_delta[:count], sigma)
            np.testing.assert_allclose(estimator.estimate(), mean, rtol=1e-7,
                                       atol=1e-9 * np.abs(mean).max())
            np.testing.assert_allclose(estimator.row_covariance(), covariance, rtol=1e-6,
                                       atol=1e-9 * np.abs(covariance).max())
    np.testing.assert_allclose(estimator.noise_variance(), np.full(3, sigma**2))


def test_every_estimator_starts_from_the_prior_covariance():
    problem = make_problem(task_space="pose", rng=np.random.default_rng(32))
    prior_covariance = np.stack([np.diag(row**2) for row in problem.prior.std])
    for name in ESTIMATORS:
        estimator = make_estimator(name, problem.prior, chi_noise=1e-4)
        np.testing.assert_allclose(estimator.row_covariance(), prior_covariance, rtol=1e-12)
        np.testing.assert_array_equal(estimator.estimate(), problem.prior.mean)


@pytest.mark.parametrize("task_space", ["position", "pose"])
@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_row_covariance_and_noise_variance(task_space, name):
    rng = np.random.default_rng(33)
    problem = make_problem(task_space=task_space, rng=rng)
    m, d = problem.prior.shape
    estimator = make_estimator(name, problem.prior, chi_noise=problem.noise_std)
    for _ in range(20):
        estimator.update(*problem.explore(rng))
        covariance = estimator.row_covariance()
        assert covariance.shape == (m, d, d) and covariance.dtype == np.float64
        np.testing.assert_allclose(covariance, np.swapaxes(covariance, 1, 2), rtol=1e-12,
                                   atol=1e-15 * np.abs(covariance).max())
        assert np.linalg.eigvalsh(covariance).min() > 0
    # noise_variance_k = sigma^2 + sum_c estimate_kc^2 chi_noise_c^2, at the current estimate.
    variance = estimator.noise_variance()
    assert variance.shape == (m,) and (variance > 0).all()
    np.testing.assert_allclose(
        variance, DEFAULT_SIGMA**2 + estimator.estimate() ** 2 @ problem.noise_std**2)
    # A copy: changing it changes nothing.
    covariance[...] = 0.0
    assert np.abs(estimator.row_covariance()).max() > 0


def test_the_shared_posterior_test_is_the_default():
    problem = make_problem(rng=np.random.default_rng(34))
    assert CONVERGENCE_RULES == ("posterior", "relative_change")
    for name in ESTIMATORS:
        assert make_estimator(name, problem.prior).convergence == "posterior"
        assert make_estimator(name, problem.prior,
                              convergence="relative_change").convergence == "relative_change"
    assert BroydenEstimator(np.eye(3)).convergence == "posterior"


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_the_record_reports_the_shared_test(name):
    rng = np.random.default_rng(35)
    problem = make_problem(rng=rng)
    estimator = make_estimator(name, problem.prior, chi_noise=problem.noise_std)
    statistics = []
    for _ in range(5):
        u, chi_delta = problem.explore(rng)
        before = dict(estimate=estimator.estimate(), noise_variance=estimator.noise_variance(),
                      row_covariance=estimator.row_covariance())
        record = estimator.update(u, chi_delta)
        statistics.append(predictive_statistic(u=u, chi_delta=chi_delta, **before))
        covariance = estimator.row_covariance()
        assert record.relative_spread == pytest.approx(
            motion_spread(estimator.estimate(), covariance))
        assert record.step_motor_std_rad == pytest.approx(step_motor_std(covariance))
        assert record.predictive == pytest.approx(np.mean(statistics[-3:]) / 3)
        check = estimator.last_check
        assert (check.relative_spread, check.predictive) == (
            record.relative_spread, record.predictive)
        assert estimator.converged == check.converged
        for value in (record.relative_spread, record.predictive, record.step_motor_std_rad):
            assert isinstance(value, float) and math.isfinite(value)


def test_the_relative_change_rule_still_reports_the_shared_numbers():
    problem = make_problem(rng=np.random.default_rng(36))
    rng = np.random.default_rng(37)
    moves = [problem.explore(rng) for _ in range(4)]
    posterior = make_estimator("kalman", problem.prior)
    relative = make_estimator("kalman", problem.prior, convergence="relative_change")
    for move in moves:
        first, second = posterior.update(*move), relative.update(*move)
        assert first == second
    # Its default tolerance is the older rule's, 1e-2 (on the relative change).
    assert relative.tolerance == 1e-2 and posterior.tolerance == 0.1


def test_kalman_measurement_noise_overrides_the_noise_model():
    rng = np.random.default_rng(38)
    problem = make_problem(rng=rng)
    estimator = make_estimator("kalman", problem.prior, measurement_noise=3e-4, chi_noise=1e-4)
    np.testing.assert_allclose(estimator.noise_variance(), np.full(3, 9e-8))
    u, chi_delta = make_move_sequence(problem, 10, rng)
    for move, delta in zip(u, chi_delta):
        estimator.update(move, delta)
    np.testing.assert_allclose(estimator.estimate(),
                               gaussian_posterior_mean(problem.prior, u, chi_delta, 3e-4),
                               rtol=1e-7)


def test_kalman_with_chi_noise_uses_each_row_variance_at_the_estimate():
    rng = np.random.default_rng(39)
    problem = make_problem(rng=rng)
    chi_noise = np.array([5e-5, 7e-5, 9e-5])
    estimator = make_estimator("kalman", problem.prior, chi_noise=chi_noise)
    u, chi_delta = problem.explore(rng)
    mean, std = problem.prior.mean, problem.prior.std
    estimator.update(u, chi_delta)
    for k in range(3):
        variance = DEFAULT_SIGMA**2 + mean[k] ** 2 @ chi_noise**2
        prior_covariance = np.diag(std[k] ** 2)
        gain = prior_covariance @ chi_delta / (chi_delta @ prior_covariance @ chi_delta + variance)
        np.testing.assert_allclose(estimator.estimate()[k],
                                   mean[k] + gain * (u[k] - mean[k] @ chi_delta))
        np.testing.assert_allclose(
            estimator.row_covariance()[k],
            prior_covariance - np.outer(gain, chi_delta @ prior_covariance), rtol=1e-9,
            atol=1e-12 * std[k].max() ** 2)


@pytest.mark.parametrize("step", [1.0, 0.4])
def test_broyden_covariance_is_the_joseph_form_of_its_gain(step):
    rng = np.random.default_rng(40)
    problem = make_problem(task_space="pose", rng=rng)
    estimator = make_estimator("broyden", problem.prior, step=step, chi_noise=1e-4)
    covariance = np.stack([np.diag(row**2) for row in problem.prior.std])
    for _ in range(3):
        u, chi_delta = problem.explore(rng)
        variance = estimator.noise_variance()
        gain = step * chi_delta / (chi_delta @ chi_delta)
        reduction = np.eye(6) - np.outer(gain, chi_delta)
        covariance = np.stack([reduction @ c @ reduction.T + v * np.outer(gain, gain)
                               for c, v in zip(covariance, variance)])
        estimator.update(u, chi_delta)
        np.testing.assert_allclose(estimator.row_covariance(), covariance, rtol=1e-9,
                                   atol=1e-12 * np.abs(covariance).max())
    if step == 1.0:
        # The classic step fits the latest move: along it only the noise is left.
        np.testing.assert_allclose(
            np.einsum("c,kcb,b->k", chi_delta, estimator.row_covariance(), chi_delta),
            variance, rtol=1e-6)


def test_broyden_without_a_prior_starts_vague():
    initial = np.array([[3.0, 0.0], [0.0, 4.0]])
    estimator = BroydenEstimator(initial)
    np.testing.assert_allclose(estimator.row_covariance(),
                               np.broadcast_to(6.25 * np.eye(2), (2, 2, 2)))  # rms 2.5
    np.testing.assert_allclose(BroydenEstimator(np.zeros((2, 2))).row_covariance(),
                               np.broadcast_to(np.eye(2), (2, 2, 2)))


def test_rls_covariance_shared_or_per_row():
    problem = make_problem(rng=np.random.default_rng(41))
    classic = make_estimator("rls", problem.prior, initial_covariance=1e8)
    assert classic.covariance.shape == (3, 3)
    np.testing.assert_allclose(classic.row_covariance(),
                               1e8 * DEFAULT_SIGMA**2 * np.broadcast_to(np.eye(3), (3, 3, 3)))
    from_prior = make_estimator("rls", problem.prior)
    assert from_prior.covariance.shape == (3, 3, 3)
    np.testing.assert_allclose(from_prior.covariance,
                               np.stack([np.diag(r**2) for r in problem.prior.std]) / 4e-6)
    per_row = RecursiveLeastSquaresEstimator(
        np.eye(3), initial_covariance=np.stack([np.eye(3), 2 * np.eye(3), 3 * np.eye(3)]))
    assert per_row.covariance.shape == (3, 3, 3)
    # A shared P and the same P given per row agree exactly.
    shared = RecursiveLeastSquaresEstimator(np.eye(3), initial_covariance=2.0 * np.eye(3))
    rows = RecursiveLeastSquaresEstimator(
        np.eye(3), initial_covariance=np.broadcast_to(2.0 * np.eye(3), (3, 3, 3)))
    move_rng = np.random.default_rng(42)
    for _ in range(5):
        move, delta = move_rng.normal(size=3), move_rng.normal(size=3)
        assert shared.update(move, delta) == rows.update(move, delta)
    np.testing.assert_array_equal(shared.estimate(), rows.estimate())
    np.testing.assert_array_equal(shared.covariance, rows.covariance[0])


@pytest.mark.parametrize("step", [1.0, 0.4])
def test_broyden_secant_step(step):
    rng = np.random.default_rng(15)
    initial = rng.normal(size=(3, 6))
    estimator = BroydenEstimator(initial, step=step)
    u = rng.normal(size=3)
    chi_delta = rng.normal(size=6)
    record = estimator.update(u, chi_delta)
    estimate = estimator.estimate()
    # The prediction for chi_delta moves the fraction `step` of the way to u ...
    np.testing.assert_allclose(
        estimate @ chi_delta, initial @ chi_delta + step * (u - initial @ chi_delta)
    )
    # ... and nothing changes orthogonally to chi_delta.
    orthogonal = rng.normal(size=6)
    orthogonal -= (orthogonal @ chi_delta) / (chi_delta @ chi_delta) * chi_delta
    np.testing.assert_allclose(estimate @ orthogonal, initial @ orthogonal)
    assert record.prediction_error == pytest.approx(np.linalg.norm(u - initial @ chi_delta))
    assert record.relative_change == pytest.approx(
        np.linalg.norm(estimate - initial) / np.linalg.norm(initial)
    )
    assert record.spread == record.relative_change


def test_update_record_and_iterations():
    problem = make_problem(rng=np.random.default_rng(16))
    rng = np.random.default_rng(17)
    for name in ESTIMATORS:
        estimator = make_estimator(name, problem.prior)
        assert estimator.iterations == 0 and not estimator.converged
        assert estimator.shape == (3, 3)
        assert (estimator.n_motors, estimator.n_task) == (3, 3)
        for iteration in range(1, 4):
            record = estimator.update(*problem.explore(rng))
            assert isinstance(record, EstimatorUpdate)
            assert record.iteration == iteration == estimator.iterations
            assert record.prediction_error >= 0 and record.spread >= 0
            assert record.relative_spread >= 0 and record.predictive >= 0
            assert record.step_motor_std_rad > 0
        with pytest.raises(AttributeError):
            record.iteration = 0


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_converges_on_noise_free_data(name):
    # Noise-free data: the honest noise model is a small sigma. (At the
    # default 2 mrad Broyden never concentrates: its covariance stays at about
    # sigma^2 / |chi|^2 along the latest moves, a relative spread of 0.2-0.3,
    # while RLS and the Kalman filter converge in 12-15 updates.)
    rng = np.random.default_rng(18)
    problem = make_problem(noise_position_m=0.0, rng=rng)
    estimator = make_estimator(name, problem.prior, sigma=1e-4,
                               **({"step": 1.0} if name == "broyden" else {}))
    for _ in range(300):
        estimator.update(*problem.explore(rng))
        if estimator.converged:
            break
    assert estimator.converged
    assert estimator.iterations < 300
    assert problem.relative_error(estimator.estimate()) < 0.05


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_converges_on_noisy_data_with_the_default_sigma_except_broyden_step_1(name):
    # AprilTag-level noise, condition number 5: RLS and the Kalman filter
    # converge in 12-17 updates (seeds 0-9) to a relative error below 0.07;
    # Broyden with step 0.3 in 63-128; with step 1 it never does (module
    # docstring), although its error is 0.03-0.2.
    for seed in range(2):
        rng = np.random.default_rng(seed)
        problem = make_problem(condition_number=5.0, rng=rng)
        options = {"step": 0.3} if name == "broyden" else {}
        estimator = make_estimator(name, problem.prior, **options)
        for _ in range(200):
            estimator.update(*problem.explore(rng))
            if estimator.converged:
                break
        assert estimator.converged
        assert problem.relative_error(estimator.estimate()) < 0.1
    step_1 = make_estimator("broyden", problem.prior, step=1.0)
    for _ in range(100):
        step_1.update(*problem.explore(rng))
        assert not step_1.converged


def test_convergence_rule_patience_and_reset_of_the_streak():
    # The older rule, by name: relative change below tolerance.
    initial = np.eye(3)
    estimator = RecursiveLeastSquaresEstimator(
        initial, convergence="relative_change", tolerance=1e-3, patience=3)
    # Moves consistent with the initial estimate change nothing: small updates.
    for count in range(1, 4):
        estimator.update([0.01, 0.0, 0.0], [0.01, 0.0, 0.0])
        assert estimator.converged == (count >= 3)
    # A move that contradicts the estimate breaks the streak.
    record = estimator.update([0.02, 0.0, 0.0], [0.0, 0.01, 0.0])
    assert record.relative_change > 1e-3
    assert not estimator.converged


def test_estimate_is_a_copy_and_reset_restores():
    problem = make_problem(rng=np.random.default_rng(19))
    rng = np.random.default_rng(20)
    for name in ESTIMATORS:
        estimator = make_estimator(name, problem.prior)
        estimate = estimator.estimate()
        estimate[0, 0] = 1e9
        np.testing.assert_array_equal(estimator.estimate(), problem.prior.mean)
        for _ in range(5):
            estimator.update(*problem.explore(rng))
        first_pass = estimator.estimate()
        estimator.reset()
        assert estimator.iterations == 0 and not estimator.converged
        np.testing.assert_array_equal(estimator.estimate(), problem.prior.mean)
        replay = np.random.default_rng(20 + 100)
        estimator.reset(problem.inverse_jacobian)
        np.testing.assert_array_equal(estimator.estimate(), problem.inverse_jacobian)
        estimator.update(*problem.explore(replay))
        assert not np.array_equal(first_pass, estimator.estimate())
        with pytest.raises(ValueError, match=r"initial has shape \(3, 6\)"):
            estimator.reset(np.zeros((3, 6)))


def test_reset_replays_identically():
    problem = make_problem(rng=np.random.default_rng(21))
    u, chi_delta = make_move_sequence(problem, 10, np.random.default_rng(22))
    for name in ESTIMATORS:
        estimator = make_estimator(name, problem.prior)
        runs = []
        for _ in range(2):
            for move, delta in zip(u, chi_delta):
                estimator.update(move, delta)
            runs.append(estimator.estimate())
            estimator.reset()
        np.testing.assert_array_equal(runs[0], runs[1])


def test_make_estimator():
    problem = make_problem(task_space="pose", rng=np.random.default_rng(23))
    assert sorted(ESTIMATORS) == ["broyden", "kalman", "rls"]
    assert isinstance(make_estimator("broyden", problem.prior, step=0.5), BroydenEstimator)
    assert isinstance(make_estimator("rls", problem.prior), RecursiveLeastSquaresEstimator)
    np.testing.assert_allclose(
        make_estimator("rls", problem.prior, sigma=1e-3).covariance,
        np.stack([np.diag(row**2) for row in problem.prior.std]) / 1e-6)
    # An initial_covariance is the classic, prior-free RLS.
    assert make_estimator("rls", problem.prior, initial_covariance=1e8).covariance.shape == (6, 6)
    kalman = make_estimator("kalman", problem.prior)
    assert isinstance(kalman, KalmanEstimator)
    np.testing.assert_allclose(kalman.entry_std, problem.prior.std)
    np.testing.assert_array_equal(kalman.estimate(), problem.prior.mean)
    with pytest.raises(
        ValueError, match=r"unknown estimator 'ekf'.*\['broyden', 'kalman', 'rls'\]"
    ):
        make_estimator("ekf", problem.prior)
    with pytest.raises(ValueError, match="InverseJacobianPrior"):
        make_estimator("rls", problem.prior.mean)
    with pytest.raises(TypeError):
        make_estimator("rls", problem.prior, step=0.5)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
@pytest.mark.parametrize(
    ("u", "chi_delta", "message"),
    [
        (np.zeros(2), np.ones(6), r"u must have shape \(3,\), got shape \(2,\)"),
        (np.zeros((3, 1)), np.ones(6), r"u must have shape \(3,\)"),
        (np.zeros(3), np.ones(3), r"chi_delta must have shape \(6,\), got shape \(3,\)"),
        ([0.0, np.nan, 0.0], np.ones(6), "u has non-finite"),
        (np.zeros(3), [1, 1, 1, 1, 1, np.inf], "chi_delta has non-finite"),
        (np.zeros(3), ["a"] * 6, "chi_delta must be an array of numbers"),
    ],
)
def test_update_rejects_bad_moves(name, u, chi_delta, message):
    problem = make_problem(task_space="pose", rng=np.random.default_rng(24))
    estimator = make_estimator(name, problem.prior)
    with pytest.raises(ValueError, match=message):
        estimator.update(u, chi_delta)
    assert estimator.iterations == 0


def test_broyden_rejects_zero_chi_delta():
    estimator = BroydenEstimator(np.eye(3))
    with pytest.raises(ValueError, match="chi_delta is zero"):
        estimator.update([0.01, 0.0, 0.0], np.zeros(3))


@pytest.mark.parametrize(
    ("factory", "message"),
    [
        (lambda: BroydenEstimator(np.eye(3), step=0.0), "step"),
        (lambda: BroydenEstimator(np.eye(3), step=2.0), "step"),
        (lambda: BroydenEstimator(np.ones(3)), r"initial must be a non-empty \(n_motors, n_task\)"),
        (lambda: BroydenEstimator(np.full((3, 3), np.nan)), "initial has non-finite"),
        (lambda: BroydenEstimator(np.eye(3), tolerance=0.0), "tolerance"),
        (lambda: BroydenEstimator(np.eye(3), patience=0), "patience"),
        (lambda: RecursiveLeastSquaresEstimator(np.eye(3), forgetting=0.0), "forgetting"),
        (lambda: RecursiveLeastSquaresEstimator(np.eye(3), forgetting=1.01), "forgetting"),
        (
            lambda: RecursiveLeastSquaresEstimator(np.eye(3), initial_covariance=-1.0),
            "initial_covariance",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(np.eye(3), initial_covariance=np.eye(4)),
            r"\(3, 3\) matrix",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(np.eye(3), initial_covariance=-np.eye(3)),
            "positive definite",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(
                np.eye(3), initial_covariance=np.triu(np.ones((3, 3)))
            ),
            "symmetric",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(np.eye(3), max_covariance=0.0),
            "max_covariance",
        ),
        (lambda: KalmanEstimator(np.eye(3), initial_std=0.0), "initial_std must be finite and > 0"),
        (
            lambda: KalmanEstimator(np.eye(3), initial_std=np.ones((3, 4))),
            r"initial_std must be a number or a \(3, 3\)",
        ),
        (lambda: KalmanEstimator(np.eye(3), initial_std=1.0, process_noise=-1.0), "process_noise"),
        (
            lambda: KalmanEstimator(np.eye(3), initial_std=1.0, measurement_noise=0.0),
            "measurement_noise",
        ),
        (lambda: BroydenEstimator(np.eye(3), sigma=0.0), r"sigma must be finite and in \(0.0"),
        (lambda: BroydenEstimator(np.eye(3), sigma=-1.0), "sigma"),
        (lambda: BroydenEstimator(np.eye(3), chi_noise=-1e-4), "chi_noise must be finite and >= 0"),
        (
            lambda: BroydenEstimator(np.eye(3), chi_noise=[1e-4, 1e-4]),
            "chi_noise must be a number or 3",
        ),
        (lambda: BroydenEstimator(np.eye(3), convergence="spread"),
         r"convergence must be one of \['posterior', 'relative_change'\], got 'spread'"),
        (lambda: BroydenEstimator(np.eye(3), quantile=1.0), "quantile"),
        (
            lambda: BroydenEstimator(np.eye(3), initial_std=0.0),
            "initial_std must be finite and > 0",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(np.eye(3), initial_covariance=1.0,
                                                   initial_std=1.0),
            "give initial_covariance or initial_std, not both",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(np.eye(3), initial_std=np.ones((3, 4))),
            r"initial_std must be a number or a \(3, 3\)",
        ),
        (
            lambda: RecursiveLeastSquaresEstimator(
                np.eye(3), initial_covariance=np.ones((2, 3, 3))),
            r"initial_covariance must be a number, a \(3, 3\) matrix or \(3, 3, 3\) matrices",
        ),
    ],
)
def test_constructors_reject_bad_options(factory, message):
    with pytest.raises(ValueError, match=message):
        factory()


def test_constructors_are_keyword_only_after_initial():
    with pytest.raises(TypeError):
        InverseJacobianEstimator(np.eye(3))
    with pytest.raises(TypeError):
        KalmanEstimator(np.eye(3))
    with pytest.raises(TypeError):
        BroydenEstimator(np.eye(3), 0.5)
