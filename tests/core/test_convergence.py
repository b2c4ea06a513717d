"""Tests of the shared convergence test in ijpf_drake.core.convergence.

Closed forms of each number, the Wilson-Hilferty quantile against SciPy, the
rule (a collapsed cloud on a wrong estimate is refused, a right one converges
after exactly ``patience`` updates), and input validation.
"""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from ijpf_drake.core.convergence import (
    DEFAULT_PATIENCE,
    DEFAULT_QUANTILE,
    DEFAULT_TOLERANCE,
    ConvergenceCheck,
    ConvergenceTest,
    chi_square_quantile,
    motion_spread,
    predictive_statistic,
    step_motor_std,
)

SIGMA = 2e-3


def _random_covariances(rng, m, d, scale=1.0):
    factors = rng.normal(size=(m, d, d))
    return scale * (factors @ np.swapaxes(factors, 1, 2) + 0.1 * np.eye(d))


def test_defaults():
    assert (DEFAULT_TOLERANCE, DEFAULT_PATIENCE, DEFAULT_QUANTILE) == (0.1, 3, 0.99)
    test = ConvergenceTest()
    assert (test.tolerance, test.patience, test.quantile) == (0.1, 3, 0.99)
    assert not test.converged and test.last_check is None


def test_motion_spread_closed_form_for_a_diagonal_estimate():
    # Jh = diag(1 / a); trace(Jh^T (s_k^2 I) Jh) = s_k^2 sum_i 1 / a_i^2.
    a = np.array([2.0, 4.0, 5.0])
    s = np.array([0.1, 0.2, 0.3])
    covariance = s[:, None, None] ** 2 * np.eye(3)
    expected = math.sqrt(np.sum(s**2) * np.sum(1.0 / a**2) / 3)
    assert motion_spread(np.diag(a), covariance) == pytest.approx(expected, rel=1e-12)
    assert motion_spread(np.diag(a), np.zeros((3, 3, 3))) == 0.0


@pytest.mark.parametrize("d", [3, 6])
def test_motion_spread_matches_the_trace_formula_and_is_scale_free(d):
    rng = np.random.default_rng(0)
    estimate = rng.normal(size=(3, d))
    covariance = _random_covariances(rng, 3, d, scale=1e-3)
    if d == 3:
        forward = np.linalg.inv(estimate)
    else:  # the right inverse of least posterior spread
        weighted = np.linalg.inv(covariance.sum(axis=0)) @ estimate.T
        forward = weighted @ np.linalg.inv(estimate @ weighted)
    assert np.allclose(estimate @ forward, np.eye(3))
    expected = math.sqrt(sum(np.trace(forward.T @ c @ forward) for c in covariance) / 3)
    assert motion_spread(estimate, covariance) == pytest.approx(expected, rel=1e-9)
    # Units cancel: B in rad/mm instead of rad/m scales B by 1e-3, Sigma by 1e-6.
    assert motion_spread(1e-3 * estimate, 1e-6 * covariance) == pytest.approx(expected, rel=1e-9)


def test_motion_spread_of_a_pose_estimate_ignores_what_no_data_inform():
    # A 3 x 6 posterior that is tight along the range of J and prior-wide outside it:
    # the spread follows the tight part (pinv would mix in the wide one).
    rng = np.random.default_rng(4)
    jacobian = rng.normal(size=(6, 3))
    basis, _ = np.linalg.qr(jacobian, mode="complete")
    outside = basis[:, 3:]
    truth = np.linalg.pinv(jacobian)
    estimate = truth + 5.0 * rng.normal(size=(3, 3)) @ outside.T
    tight = 1e-4 * np.linalg.inv(jacobian.T @ jacobian)  # row covariance of rho J
    row = np.linalg.pinv(jacobian.T) @ tight @ np.linalg.pinv(jacobian) + 25.0 * outside @ outside.T
    covariance = np.stack([row] * 3)
    expected = math.sqrt(sum(np.trace(jacobian.T @ c @ jacobian) for c in covariance) / 3)
    assert motion_spread(estimate, covariance) == pytest.approx(expected, rel=0.05)
    pinv = np.linalg.pinv(estimate)
    naive = math.sqrt(sum(np.trace(pinv.T @ c @ pinv) for c in covariance) / 3)
    assert naive > 3 * expected


def test_motion_spread_is_the_posterior_rms_of_the_relative_motion_error():
    # rho ~ N(estimate, Sigma_k) per row: E ||(rho - estimate) Jh||_F^2 / m = spread^2.
    rng = np.random.default_rng(1)
    estimate = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    covariance = _random_covariances(rng, 3, 3, scale=1e-2)
    forward = np.linalg.pinv(estimate)
    roots = np.linalg.cholesky(covariance)
    n = 20000
    draws = estimate + np.einsum("kab,nkb->nka", roots, rng.standard_normal((n, 3, 3)))
    errors = np.linalg.norm((draws - estimate) @ forward, axis=(1, 2)) ** 2 / 3
    spread = motion_spread(estimate, covariance)
    standard_error = errors.std() / math.sqrt(n)
    assert abs(errors.mean() - spread**2) < 4 * standard_error


def test_step_motor_std_closed_form():
    diagonal = np.array([[1.0, 2.0, 3.0, 100.0, 100.0, 100.0],
                         [4.0, 5.0, 6.0, 100.0, 100.0, 100.0],
                         [7.0, 8.0, 9.0, 100.0, 100.0, 100.0]])
    covariance = np.stack([np.diag(row) for row in diagonal])
    # Only the position axes count: sum of their variances 45 over 3 axes.
    assert step_motor_std(covariance) == pytest.approx(1e-3 * math.sqrt(45.0 / 3))
    assert step_motor_std(covariance, step=2e-3) == pytest.approx(2e-3 * math.sqrt(15.0))
    assert step_motor_std(covariance[:, :3, :3]) == step_motor_std(covariance)
    # The norm of the motor error of a 1 mm move along axis a has variance
    # step^2 sum_k Sigma_k[a, a]; the value is the rms over the 3 axes.
    per_axis = [1e-6 * covariance[:, a, a].sum() for a in range(3)]
    assert step_motor_std(covariance) == pytest.approx(math.sqrt(np.mean(per_axis)))


def test_predictive_statistic_closed_form():
    estimate = np.array([[1.0, 0.0], [0.0, 2.0]])
    covariance = np.stack([np.diag([0.5, 0.0]), np.diag([0.0, 0.25])])
    chi = np.array([2.0, 1.0])
    u = np.array([3.0, 1.0])
    # Residuals 3 - 2 = 1 and 1 - 2 = -1; variances 0.1 + 4 * 0.5 and 0.2 + 0.25.
    expected = 1.0 / (0.1 + 2.0) + 1.0 / (0.2 + 0.25)
    value = predictive_statistic(estimate=estimate, row_covariance=covariance,
                                 noise_variance=[0.1, 0.2], u=u, chi_delta=chi)
    assert value == pytest.approx(expected)
    assert predictive_statistic(estimate=estimate, row_covariance=covariance,
                                noise_variance=0.1, u=u, chi_delta=chi) == pytest.approx(
        1.0 / 2.1 + 1.0 / 0.35)


@pytest.mark.parametrize("d", [3, 6])
def test_predictive_statistic_is_chi_square_with_m_dof_under_the_model(d):
    rng = np.random.default_rng(2)
    estimate = rng.normal(size=(3, d)) * 30.0
    covariance = _random_covariances(rng, 3, d, scale=10.0)
    noise_variance = np.array([1e-6, 4e-6, 9e-6])
    roots = np.linalg.cholesky(covariance)
    values = []
    for _ in range(4000):
        rho = estimate + np.einsum("kab,kb->ka", roots, rng.standard_normal((3, d)))
        chi = rng.normal(size=d) * 1e-3
        u = rho @ chi + np.sqrt(noise_variance) * rng.standard_normal(3)
        values.append(predictive_statistic(estimate=estimate, row_covariance=covariance,
                                           noise_variance=noise_variance, u=u, chi_delta=chi))
    values = np.array(values)
    # Mean 3 and variance 6 for chi-square with 3 dof.
    assert abs(values.mean() - 3.0) < 4 * math.sqrt(6.0 / values.size)
    assert np.mean(values <= chi2.ppf(0.9, 3)) == pytest.approx(0.9, abs=0.02)


@pytest.mark.parametrize("quantile", [0.5, 0.9, 0.95, 0.99])
@pytest.mark.parametrize("dof", [3, 4, 6, 9, 12, 18, 30, 60, 300])
def test_wilson_hilferty_within_one_percent_of_scipy(quantile, dof):
    exact = chi2.ppf(quantile, dof)
    assert chi_square_quantile(quantile, dof) == pytest.approx(exact, rel=0.01)


@pytest.mark.parametrize("dof", [6, 9, 18, 60])
def test_wilson_hilferty_at_the_far_tail(dof):
    assert chi_square_quantile(0.999, dof) == pytest.approx(chi2.ppf(0.999, dof), rel=0.01)


def _moves(rng, truth, n, sigma=SIGMA):
    """Moves of the model u = truth @ chi + N(0, sigma^2) with chi ~ 1 mm."""
    for _ in range(n):
        chi = rng.normal(size=truth.shape[1]) * 1e-3
        yield truth @ chi + sigma * rng.standard_normal(truth.shape[0]), chi


def test_a_collapsed_cloud_on_a_wrong_estimate_is_refused():
    # A cloud that has collapsed (covariance about 0, relative spread about 0)
    # on an estimate 30 % off. The spread alone would call it converged; the
    # moves it predicts are off by far more than their noise.
    rng = np.random.default_rng(3)
    truth = np.array([[400.0, -100.0, 50.0], [80.0, 300.0, -60.0], [-40.0, 90.0, 350.0]])
    wrong = truth * 1.3
    collapsed = np.broadcast_to(1e-12 * np.eye(3), (3, 3, 3))
    noise_variance = np.full(3, SIGMA**2)
    test = ConvergenceTest()
    checks = []
    for u, chi in _moves(rng, truth, 10):
        predictive = predictive_statistic(estimate=wrong, row_covariance=collapsed,
                                          noise_variance=noise_variance, u=u, chi_delta=chi)
        checks.append(test.check(estimate=wrong, row_covariance=collapsed,
                                 predictive=predictive))
    assert all(check.concentrated for check in checks)
    assert all(check.relative_spread < 1e-6 for check in checks)
    assert not any(check.predictive_ok for check in checks)
    assert not any(check.converged for check in checks) and not test.converged
    assert min(check.predictive for check in checks) > 10.0


def test_the_same_collapsed_cloud_on_the_truth_converges():
    rng = np.random.default_rng(3)
    truth = np.array([[400.0, -100.0, 50.0], [80.0, 300.0, -60.0], [-40.0, 90.0, 350.0]])
    collapsed = np.broadcast_to(1e-12 * np.eye(3), (3, 3, 3))
    test = ConvergenceTest()
    for u, chi in _moves(rng, truth, 3):
        predictive = predictive_statistic(estimate=truth, row_covariance=collapsed,
                                          noise_variance=np.full(3, SIGMA**2), u=u, chi_delta=chi)
        check = test.check(estimate=truth, row_covariance=collapsed, predictive=predictive)
    assert check.converged and check.predictive < 3.0


@pytest.mark.parametrize("patience", [1, 3, 5])
def test_a_correct_concentrated_posterior_converges_after_exactly_patience_updates(patience):
    estimate = np.diag([300.0, 400.0, 500.0])
    covariance = np.broadcast_to(np.eye(3), (3, 3, 3))    # relative spread about 0.003
    test = ConvergenceTest(patience=patience)
    for count in range(1, patience + 3):
        # Each predictive statistic at its mean m = 3: a calibrated model.
        check = test.check(estimate=estimate, row_covariance=covariance, predictive=3.0)
        assert check.concentrated and check.predictive_ok
        assert check.predictive == pytest.approx(1.0)
        assert check.converged == (count >= patience) == test.converged


def test_a_correct_posterior_on_simulated_moves_converges_at_the_third_update():
    rng = np.random.default_rng(4)
    truth = np.array([[400.0, -100.0, 50.0], [80.0, 300.0, -60.0], [-40.0, 90.0, 350.0]])
    covariance = np.broadcast_to(4.0 * np.eye(3), (3, 3, 3))
    estimate = truth + 2.0 * rng.standard_normal((3, 3))   # a draw's worth off: honest
    test = ConvergenceTest()
    verdicts = []
    for u, chi in _moves(rng, truth, 3):
        predictive = predictive_statistic(estimate=estimate, row_covariance=covariance,
                                          noise_variance=np.full(3, SIGMA**2), u=u, chi_delta=chi)
        verdicts.append(test.check(estimate=estimate, row_covariance=covariance,
                                   predictive=predictive).converged)
    assert verdicts == [False, False, True]


def test_the_streak_and_the_window():
    estimate = np.eye(3)
    narrow = np.broadcast_to(1e-4 * np.eye(3), (3, 3, 3))    # spread 0.01
    wide = np.broadcast_to(1.0 * np.eye(3), (3, 3, 3))       # spread 1
    test = ConvergenceTest(tolerance=0.1, patience=3, quantile=0.99)
    bound = chi_square_quantile(0.99, 9)
    for predictive in (3.0, 3.0, 3.0):
        test.check(estimate=estimate, row_covariance=narrow, predictive=predictive)
    assert test.converged
    # A wide posterior breaks the streak; three narrow ones are needed again.
    assert not test.check(estimate=estimate, row_covariance=wide, predictive=3.0).converged
    assert not test.check(estimate=estimate, row_covariance=narrow, predictive=3.0).converged
    assert not test.check(estimate=estimate, row_covariance=narrow, predictive=3.0).converged
    assert test.check(estimate=estimate, row_covariance=narrow, predictive=3.0).converged
    # A surprising move fails the window until it has left it (3 updates).
    surprise = bound - 6.0 + 0.01
    check = test.check(estimate=estimate, row_covariance=narrow, predictive=surprise)
    assert check.concentrated and not check.predictive_ok and not check.converged
    assert check.predictive == pytest.approx((6.0 + surprise) / 9)
    assert not test.check(estimate=estimate, row_covariance=narrow, predictive=3.0).converged
    assert not test.check(estimate=estimate, row_covariance=narrow, predictive=3.0).converged
    assert test.check(estimate=estimate, row_covariance=narrow, predictive=3.0).converged
    # At the bound itself the window passes.
    test.reset()
    assert not test.converged and test.last_check is None
    for predictive in (3.0, 3.0, bound - 6.0):
        check = test.check(estimate=estimate, row_covariance=narrow, predictive=predictive)
    assert check.converged


def test_the_first_checks_use_the_statistics_so_far():
    test = ConvergenceTest(patience=3)
    estimate, narrow = np.eye(3), np.broadcast_to(1e-4 * np.eye(3), (3, 3, 3))
    check = test.check(estimate=estimate, row_covariance=narrow, predictive=6.0)
    assert check.predictive == pytest.approx(2.0)
    assert check.predictive_ok == (6.0 <= chi_square_quantile(0.99, 3))
    check = test.check(estimate=estimate, row_covariance=narrow,
                       predictive=chi_square_quantile(0.99, 6))
    assert not check.predictive_ok and not check.converged


def test_check_record():
    test = ConvergenceTest()
    covariance = np.broadcast_to(1e-4 * np.eye(3), (3, 3, 3))
    check = test.check(estimate=np.eye(3), row_covariance=covariance, predictive=1.5)
    assert isinstance(check, ConvergenceCheck)
    assert check.relative_spread == pytest.approx(motion_spread(np.eye(3), covariance))
    assert check.step_motor_std_rad == pytest.approx(step_motor_std(covariance))
    assert check.predictive == pytest.approx(0.5)
    assert test.last_check is check
    with pytest.raises(AttributeError):
        check.converged = True


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(tolerance=0.0), "tolerance must be a finite number > 0, got 0.0"),
        (dict(tolerance=-1), "tolerance must be a finite number > 0, got -1"),
        (dict(tolerance=math.nan), "tolerance must be a finite number > 0, got nan"),
        (dict(tolerance="0.1"), "tolerance must be a finite number > 0, got '0.1'"),
        (dict(tolerance=True), "tolerance must be a finite number > 0, got True"),
        (dict(patience=0), "patience must be an integer >= 1, got 0"),
        (dict(patience=2.0), "patience must be an integer >= 1, got 2.0"),
        (dict(patience=True), "patience must be an integer >= 1, got True"),
        (dict(quantile=0.0), r"quantile must lie in \(0, 1\), got 0.0"),
        (dict(quantile=1.0), r"quantile must lie in \(0, 1\), got 1.0"),
        (dict(quantile="high"), "quantile must be a number, got 'high'"),
    ],
)
def test_bad_options_are_rejected(options, message):
    with pytest.raises(ValueError, match=message):
        ConvergenceTest(**options)


def test_bad_inputs_are_rejected():
    test = ConvergenceTest()
    estimate, covariance = np.eye(3), np.broadcast_to(np.eye(3), (3, 3, 3))
    with pytest.raises(ValueError, match="predictive must be a finite number >= 0, got -1.0"):
        test.check(estimate=estimate, row_covariance=covariance, predictive=-1.0)
    with pytest.raises(ValueError, match="predictive must be a finite number >= 0, got nan"):
        test.check(estimate=estimate, row_covariance=covariance, predictive=math.nan)
    with pytest.raises(ValueError, match=r"row_covariance must have shape \(3, 3, 3\)"):
        test.check(estimate=estimate, row_covariance=np.zeros((3, 6, 6)), predictive=1.0)
    assert test.last_check is None
    with pytest.raises(ValueError, match=r"row_covariance must have shape \(m, d, d\)"):
        motion_spread(estimate, np.eye(3))
    with pytest.raises(ValueError, match="estimate has non-finite"):
        motion_spread(np.full((3, 3), np.inf), covariance)
    with pytest.raises(ValueError, match="step must be finite and > 0, got 0"):
        step_motor_std(covariance, step=0)
    with pytest.raises(ValueError, match="noise_variance must be a number or 3 numbers"):
        predictive_statistic(estimate=estimate, row_covariance=covariance,
                             noise_variance=[1.0, 0.0, 1.0], u=np.zeros(3), chi_delta=np.ones(3))
    with pytest.raises(ValueError, match=r"chi_delta must be a finite array of shape \(3,\)"):
        predictive_statistic(estimate=estimate, row_covariance=covariance, noise_variance=1.0,
                             u=np.zeros(3), chi_delta=np.ones(6))
    with pytest.raises(ValueError, match="dof must be an integer >= 1, got 0"):
        chi_square_quantile(0.99, 0)
