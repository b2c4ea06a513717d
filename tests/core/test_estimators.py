"""Tests of the baseline estimators in ijpf_drake.core.estimators.

Recovery on synthetic problems, agreement with closed-form references (batch
least squares, ridge regression, Bayesian linear regression), the convergence
rule, and input validation.
"""

import numpy as np
import pytest

from ijpf_drake.core.estimators import (
    ESTIMATORS,
    BroydenEstimator,
    EstimatorUpdate,
    InverseJacobianEstimator,
    KalmanEstimator,
    RecursiveLeastSquaresEstimator,
    make_estimator,
)
from ijpf_drake.core.synthetic import make_move_sequence, make_problem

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
    # For d = 6 only B @ J is identifiable (see ijpf_drake.core.synthetic); over
    # seeds 0-19 the worst relative motion error after 60 updates is 0.045
    # (RLS) / 0.086 (Kalman).
    for seed in range(3):
        problem, estimator = run_estimator(name, "pose", condition_number, seed, 60)
        assert problem.relative_motion_error(estimator.estimate()) < 0.10


def test_pose_rls_tends_to_the_noise_weighted_inverse_not_the_pseudo_inverse():
    problem, estimator = run_estimator("rls", "pose", 5.0, 0, 300)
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
        with pytest.raises(AttributeError):
            record.iteration = 0


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_converges_on_noise_free_data(name):
    rng = np.random.default_rng(18)
    problem = make_problem(noise_position_m=0.0, rng=rng)
    estimator = make_estimator(name, problem.prior, **({"step": 1.0} if name == "broyden" else {}))
    for _ in range(300):
        estimator.update(*problem.explore(rng))
        if estimator.converged:
            break
    assert estimator.converged
    assert estimator.iterations < 300


def test_convergence_rule_patience_and_reset_of_the_streak():
    initial = np.eye(3)
    estimator = RecursiveLeastSquaresEstimator(initial, tolerance=1e-3, patience=3)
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
