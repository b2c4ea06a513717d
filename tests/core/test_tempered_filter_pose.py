"""The tempered filter on tall inverse Jacobians (task space "pose", d > m): the change of
variables of rho = pinv(J), the invariance of every Markov move, the estimate for
control, a pose problem identified, and the shapes refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ijpf_drake.core import _tempered_kernels as kernels
from ijpf_drake.core.forward import control_estimate, pinv_derivative
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.core.synthetic import forward_posterior, make_move_sequence, make_problem
from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter, _cholesky

SIGMA = 1e-4


def _bare_prior(mean, std) -> InverseJacobianPrior:
    """A prior of any shape (InverseJacobianPrior itself wants d = 3 or 6)."""
    prior = InverseJacobianPrior.__new__(InverseJacobianPrior)
    prior._mean, prior._std, prior._metadata = np.array(mean), np.array(std), None
    return prior


def _common(pf, statistics):
    """The kernels' shared arguments of the filter ``pf`` and ``statistics``."""
    return (pf._m, pf._d, pf._mu, pf._inv_var, pf._log_narrow, pf._log_wide, pf._inv_c2,
            pf._mixture, pf._learn, pf._log_lambda_max, pf._inv_noise_prior, pf._var_chi,
            pf._sigma2, *statistics)


def _statistics(u, chi):
    return chi.T @ chi, u.T @ chi, u.T @ u, float(len(u))


def _gaussian(points, inflation=1.2):
    """The centre and the lower root (and its inverse) of a Gaussian fitted to ``points``
    (size, n), inflated."""
    centre = points.mean(axis=1)
    root = _cholesky(inflation**2 * np.cov(points), np.full(points.shape[0], 1e-12))
    return centre, root, np.linalg.inv(root)


def _forward_points(x, m, d):
    """``(J, log lambda)`` of every particle of ``x`` (the mixture's coordinates)."""
    rho = x[: m * d].T.reshape(-1, m, d)
    jacobians = np.linalg.pinv(rho).reshape(-1, d * m).T
    return np.concatenate([jacobians, x[m * d:]])


@pytest.mark.parametrize("shape", [(3, 6), (2, 5), (1, 2), (3, 3)])
def test_the_pseudo_inverse_change_of_variables(shape):
    # |det d pinv(rho) / d rho| = det(rho rho^T)^-d, by central differences; the kernels'
    # proposal density carries that term; pinv_derivative is the inverse map's derivative.
    rng = np.random.default_rng(1)
    m, d = shape
    rho = rng.normal(size=shape)
    step = 1e-6
    numerical = np.empty((d * m, m * d))
    for e in range(m * d):
        shift = np.zeros(m * d)
        shift[e] = step
        numerical[:, e] = (np.linalg.pinv(rho + shift.reshape(m, d))
                           - np.linalg.pinv(rho - shift.reshape(m, d))).reshape(-1) / (2 * step)
    expected = -d * np.linalg.slogdet(rho @ rho.T)[1]
    assert np.linalg.slogdet(numerical)[1] == pytest.approx(expected, abs=1e-6)
    jacobian = np.linalg.pinv(rho)
    density = kernels._forward_proposal_density(
        jacobian, rho.reshape(-1), m, d, jacobian, np.eye(m), np.eye(d), np.empty((d, m)),
        np.empty((m, d)))
    assert density == pytest.approx(expected, abs=1e-9)  # its Gaussian form is 0 at its centre
    backward = np.empty((m * d, d * m))
    for e in range(d * m):
        shift = np.zeros(d * m)
        shift[e] = step
        backward[:, e] = (np.linalg.pinv(jacobian + shift.reshape(d, m))
                          - np.linalg.pinv(jacobian - shift.reshape(d, m))).reshape(-1) / (2 * step)
    assert np.allclose(pinv_derivative(jacobian, rho), backward, atol=1e-6)


def _grid_posterior(mu, std, u, chi, var, sigma2, size=701, width=6.0):
    """The exact posterior of a 1 x 2 inverse Jacobian (``J = rho^T / |rho|^2``) on a grid:
    the points (G, 2), their normalised density, the mean, the covariance and the estimate
    for control of the grid's E[J] and E[J J^T]."""
    axes = [np.linspace(mu[0, c] - width * std[0, c], mu[0, c] + width * std[0, c], size)
            for c in range(2)]
    rho = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    jacobian = rho / (rho**2).sum(axis=1, keepdims=True)  # (G, 2): J = pinv(rho), d x 1
    noise = sigma2 * jacobian[:, :, None] * jacobian[:, None, :] + np.diag(var)
    residual = chi[np.newaxis] - jacobian[:, np.newaxis, :] * u[np.newaxis, :, :]
    form = np.einsum("gkc,gcb,gkb->g", residual, np.linalg.inv(noise), residual)
    log_density = (-0.5 * (((rho - mu[0]) / std[0]) ** 2).sum(axis=1) - 0.5 * form
                   - 0.5 * len(u) * np.linalg.slogdet(noise)[1])
    density = np.exp(log_density - log_density.max())
    density /= density.sum()
    mean = density @ rho
    centred = rho - mean
    covariance = (centred * density[:, None]).T @ centred
    control = control_estimate((density @ jacobian)[:, None],
                               np.einsum("g,gc,gb->cb", density, jacobian, jacobian))
    return rho, density, mean, covariance, control


def _one_by_two(sigma2):
    rng = np.random.default_rng(7)
    mu, std = np.array([[1.5, -1.0]]), np.array([[0.3, 0.3]])
    truth = np.array([[1.75, -0.8]])
    u = rng.uniform(-0.3, 0.3, (4, 1))
    chi = u @ np.linalg.pinv(truth).T + 0.05 * rng.standard_normal((4, 2))
    return mu, std, u, chi, np.full(2, 0.05**2), sigma2


@pytest.mark.parametrize("sigma2", [0.0, 0.05**2])
def test_every_move_leaves_a_one_by_two_posterior_invariant(sigma2):
    # rho is 1 x 2 and J = pinv(rho) 2 x 1: the posterior is known on a grid. Particles
    # drawn from it stay distributed as it after many data-driven steps (rho = pinv(J),
    # det(rho rho^T)^-d = |rho|^-4 in the ratio), mixture steps (the prior, Gaussians in
    # rho and in J) and random walks; with the exponent -m of a square rho instead, the
    # mean moved by 22 standard errors (the test allows 10: the draws are correlated).
    mu, std, u, chi, var, sigma2 = _one_by_two(sigma2)
    grid, density, mean, covariance, _ = _grid_posterior(mu, std, u, chi, var, sigma2)
    rng = np.random.default_rng(8)
    n = 40_000
    cells = rng.choice(len(grid), size=n, p=density)
    spacing = grid[1, 1] - grid[0, 1], grid[701, 0] - grid[0, 0]
    x = (grid[cells] + (rng.random((n, 2)) - 0.5) * np.array(spacing[::-1])).T.copy()
    pf = TemperedInverseJacobianFilter(_bare_prior(mu, std), n_particles=2, sigma=math.sqrt(
        sigma2), chi_noise=0.05, learn_noise=False, defensive_fraction=0.0,
        rng=np.random.default_rng(0))
    statistics = _statistics(u, chi)
    common = _common(pf, statistics)
    logt = np.empty(n)
    kernels.log_target(x, *common, logt)
    accepted = np.empty(n, np.int8)
    driven = pf._data_driven(statistics[1], statistics[2])
    assert driven[2]  # the filter's step for d > m
    centre, root, root_inverse = _gaussian(x)
    laplace = _gaussian(_forward_points(x, 1, 2), inflation=2.0)
    forward = tuple(np.array([a, b]) for a, b in zip(_gaussian(_forward_points(x, 1, 2)),
                                                      laplace))
    walk = _cholesky(2.38**2 / 2 * np.cov(x), np.full(2, 1e-12))
    totals = np.zeros(3)
    for step in range(4):
        totals[0] += kernels.metropolis_forward(x, logt, *common, *driven, 10 + step, accepted)
        totals[1] += kernels.metropolis_mixture(x, logt, *common, 0.0, 5.0, pf._prior_constant,
                                                centre, root, root_inverse, *forward,
                                                20 + step, accepted)
        totals[2] += kernels.metropolis(x, logt, *common, False, centre, walk, root_inverse,
                                        30 + step, accepted)
    assert (totals > 0.2 * 4 * n).all(), totals / (4 * n)
    error = np.sqrt(np.diag(covariance) / n)
    assert (np.abs(x.mean(axis=1) - mean) < 5 * 2 * error).all()  # ~4x correlated draws
    assert np.allclose(np.cov(x), covariance, rtol=0.05, atol=0.05 * np.diag(covariance).max())


def test_the_filter_follows_the_exact_posterior_of_a_one_by_two_problem():
    # The whole filter (noise known, plain prior) on the grid's problem: the cloud's mean,
    # covariance and estimate for control match the grid's.
    mu, std, u, chi, var, sigma2 = _one_by_two(0.05**2)
    _, _, mean, covariance, control = _grid_posterior(mu, std, u, chi, var, sigma2)
    n = 20_000
    pf = TemperedInverseJacobianFilter(_bare_prior(mu, std), n_particles=n, sigma=0.05,
                                       chi_noise=0.05, learn_noise=False,
                                       defensive_fraction=0.0, rng=np.random.default_rng(9))
    for k in range(len(u)):
        record = pf.update(u[k], chi[k])
        assert record.effective_sample_size >= 0.5 * n * 0.99
    error = np.sqrt(np.diag(covariance) / (n / 2))
    assert (np.abs(pf.posterior_mean()[0] - mean) < 5 * error).all()
    assert np.allclose(pf.row_covariance()[0], covariance, rtol=0.08,
                       atol=0.08 * np.diag(covariance).max())
    assert np.allclose(pf.estimate(), control, rtol=0.02)
    fp = forward_posterior(_bare_prior(mu, std), u, chi, sigma=0.05, chi_noise=0.05,
                           rng=np.random.default_rng(10))
    assert fp.effective_sample_size > 10_000
    assert (np.abs(fp.mean[0] - mean) < 5 * np.sqrt(np.diag(covariance)
                                                     / fp.effective_sample_size)).all()
    assert np.allclose(fp.control, control, rtol=0.01)


def test_the_default_model_of_a_one_by_two_problem_matches_a_grid():
    # The filter's default model (the defensive prior, the noise scales learnt) with the
    # POM noise alone (sigma 0: each entry's scale integrates out on a grid of log lambda):
    # the grid in rho against forward_posterior (sampled in J) and the filter, both for the
    # posterior mean and the estimate for control.
    mu, std, u, chi, var, _ = _one_by_two(0.0)
    chi = chi.copy()
    chi[:, 1] += 0.08 * np.random.default_rng(1).standard_normal(len(u))  # a noisier entry
    axes = [np.linspace(mu[0, c] - 14 * std[0, c], mu[0, c] + 14 * std[0, c], 601)
            for c in range(2)]  # the wide prior's tails: 2.8 of its std
    rho = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    jacobian = rho / (rho**2).sum(axis=1, keepdims=True)
    squares = ((chi[np.newaxis] - jacobian[:, np.newaxis, :] * u[np.newaxis]) ** 2).sum(axis=1)
    quad = (((rho - mu[0]) / std[0]) ** 2).sum(axis=1)
    log_density = np.logaddexp(math.log(0.9) - 0.5 * quad,
                               math.log(0.1) - 2 * math.log(5.0) - 0.5 * quad / 25.0)
    log_scale = np.linspace(0.0, math.log(10.0), 121)
    for c in range(2):
        total = np.exp(log_scale)[np.newaxis] * var[c]
        for part in np.array_split(np.arange(len(rho)), 8):
            cell = (-log_scale / 0.5 - 0.5 * len(u) * np.log(total)
                    - 0.5 * squares[part, c, np.newaxis] / total)
            top = cell.max(axis=1, keepdims=True)
            log_density[part] += top[:, 0] + np.log(np.exp(cell - top).sum(axis=1))
    density = np.exp(log_density - log_density.max())
    density /= density.sum()
    mean = density @ rho
    spread = np.sqrt(density @ (rho - mean) ** 2)
    control = control_estimate((density @ jacobian)[:, None],
                               np.einsum("g,gc,gb->cb", density, jacobian, jacobian))
    model = dict(defensive_fraction=0.1, defensive_scale=5.0, noise_prior_scale=0.5)
    fp = forward_posterior(_bare_prior(mu, std), u, chi, sigma=0.0, chi_noise=0.05,
                           rng=np.random.default_rng(2), **model)
    plain = forward_posterior(_bare_prior(mu, std), u, chi, sigma=0.0, chi_noise=0.05,
                              rng=np.random.default_rng(2))
    assert fp.effective_sample_size > 5000
    assert (np.abs(fp.mean[0] - mean) < 5 * spread / math.sqrt(fp.effective_sample_size)).all()
    scale = np.abs(control).max()
    assert np.allclose(fp.control, control, rtol=0.0, atol=0.01 * scale)
    assert (np.abs(plain.mean[0] - mean) > 10 * spread / math.sqrt(fp.effective_sample_size)).any()
    n = 20_000
    pf = TemperedInverseJacobianFilter(_bare_prior(mu, std), n_particles=n, sigma=0.0,
                                       chi_noise=0.05, rng=np.random.default_rng(3))
    for k in range(len(u)):
        pf.update(u[k], chi[k])
    assert (np.abs(pf.posterior_mean()[0] - mean) < 5 * spread / math.sqrt(n / 2)).all()
    assert np.allclose(pf.estimate(), control, rtol=0.0, atol=0.02 * scale)


def _importance_reference(pf, problem, statistics, draws: int, rng):
    """Prior draws of ``pf``'s model (its mixture rows, its exponential noise scales),
    weighted by the likelihood of ``statistics``: the draws (D, draws), their normalised
    weights and effective sample size."""
    m, d = problem.prior.shape
    z = rng.standard_normal((m, draws, d))
    wide = rng.random((m, draws)) < pf._defensive_fraction
    scale = np.where(wide, pf._defensive_scale, 1.0)[..., np.newaxis]
    rows = (np.asarray(problem.prior.mean)[:, np.newaxis, :]
            + scale * z * np.asarray(problem.prior.std)[:, np.newaxis, :])
    x = np.empty((pf._size, draws))
    x[: m * d] = rows.transpose(0, 2, 1).reshape(m * d, draws)
    if pf._learn:
        top = -math.expm1(-pf._log_lambda_max * pf._inv_noise_prior)
        x[m * d:] = -np.log1p(-rng.random((d, draws)) * top) / pf._inv_noise_prior
    target, prior = np.empty(draws), np.empty(draws)
    kernels.log_target(x, *_common(pf, statistics), target)
    kernels.log_target(x, *_common(pf, (np.zeros((d, d)), np.zeros((m, d)), np.zeros((m, m)),
                                        0.0)), prior)
    log_w = target - prior
    w = np.exp(log_w - log_w.max())
    w /= w.sum()
    return x, w, 1.0 / float((w**2).sum())


def _start_from(pf, x, w):
    """Set ``pf``'s cloud to ``pf.n_particles`` systematic draws of the weighted ``x``."""
    n = pf.n_particles
    ancestors = np.minimum(np.searchsorted(np.cumsum(w), (np.arange(n) + 0.5) / n), len(w) - 1)
    pf._x[...] = x[:, ancestors]
    pf._log_w[...] = 0.0
    kernels.commit(pf._x, pf._log_w, np.zeros(n), 0.0, pf._w, pf._mean, pf._blocks, pf._d)
    kernels.fill_jacobians(pf._x, pf._m, pf._d, pf._jacobians)


@pytest.mark.parametrize("moves", [2, 4])
def test_the_resample_move_leaves_a_pose_posterior_invariant(moves):
    # A 3 x 6 problem with a noisy camera (the posterior moves a third to two thirds of
    # its std from the prior and shrinks its variance by up to 2.5 times), its posterior
    # by importance sampling from the prior: a cloud drawn from it stays distributed as it
    # after ten resample-moves (the data-driven step, partial with 2 moves, the mixture,
    # the random walk). With the exponent -m instead of -d in the change of variables
    # its mean moved by 17 (2 moves) and 9 (4 moves) of these standard errors.
    problem = make_problem(task_space="pose", condition_number=2.0, prior_std_factor=1.0,
                           noise_position_m=1e-3, noise_rotation_rad=2e-2,
                           rng=np.random.default_rng(3))
    u, chi = make_move_sequence(problem, moves, np.random.default_rng(4))
    statistics = _statistics(u, chi)
    n = 20_000
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=n, sigma=SIGMA,
                                       chi_noise=problem.noise_std, learn_noise=False,
                                       defensive_fraction=0.0, rng=np.random.default_rng(5))
    x, w, ess = _importance_reference(pf, problem, statistics, 400_000,
                                      np.random.default_rng(6))
    assert ess > 4000
    mean = x @ w
    variance = ((x - mean[:, None]) ** 2) @ w
    assert np.abs((mean - x.mean(axis=1)) / np.sqrt(variance)).max() > 0.6
    _start_from(pf, x, w)
    accepted = proposed = 0
    for _ in range(10):
        steps, taken = pf._resample_move(statistics)
        kernels.commit(pf._x, pf._log_w, np.zeros(n), 0.0, pf._w, pf._mean, pf._blocks, pf._d)
        proposed += steps
        accepted += taken
    assert accepted > 0.08 * proposed
    tolerance = np.sqrt(variance * (1.0 / ess + 2.0 / n))
    assert (np.abs(pf._x.mean(axis=1) - mean) < 4.5 * tolerance).all()
    assert np.allclose(pf._x.var(axis=1) / variance, 1.0, atol=0.12)


def test_the_partial_data_driven_step_leaves_its_posterior_invariant():
    # A 2 x 3 inverse Jacobian and one move: the step draws the part of J along that move
    # from the likelihood and keeps the rest (keep = I - P); its posterior by importance
    # sampling from the prior. It accepts about half its proposals (none when it does not
    # keep the rest) and leaves the posterior's moments where they are.
    problem = make_problem(task_space="position", n_motors=2, condition_number=2.0,
                           prior_std_factor=2.0, noise_position_m=5e-5,
                           rng=np.random.default_rng(3))
    u, chi = make_move_sequence(problem, 1, np.random.default_rng(4))
    statistics = _statistics(u, chi)
    n = 20_000
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=n, sigma=SIGMA,
                                       chi_noise=problem.noise_std, learn_noise=False,
                                       defensive_fraction=0.0, rng=np.random.default_rng(5))
    x, w, ess = _importance_reference(pf, problem, statistics, 1_000_000,
                                      np.random.default_rng(6))
    assert ess > 8000
    mean = x @ w
    variance = ((x - mean[:, None]) ** 2) @ w
    _start_from(pf, x, w)
    driven = pf._data_driven(statistics[1], statistics[2])
    assert driven[2] and np.linalg.matrix_rank(driven[3], tol=1e-6) == 1
    common = _common(pf, statistics)
    logt = np.empty(n)
    kernels.log_target(pf._x, *common, logt)
    accepted = np.empty(n, np.int8)
    total = sum(kernels.metropolis_forward(pf._x, logt, *common, *driven, 100 + step, accepted)
                for step in range(10))
    assert total > 0.35 * 10 * n
    tolerance = np.sqrt(variance * (1.0 / ess + 2.0 / n))
    assert (np.abs(pf._x.mean(axis=1) - mean) < 4.5 * tolerance).all()
    assert np.allclose(pf._x.var(axis=1) / variance, 1.0, atol=0.06)


def _objective(rho, jacobians, weights):
    identity = np.eye(rho.shape[0])
    return float(sum(w * np.sum((rho @ j - identity) ** 2) for j, w in zip(jacobians, weights)))


@pytest.mark.parametrize("spread", [0.3, 1e-4, 0.0])
def test_the_estimate_for_control_minimises_the_expected_motion_error(spread):
    # A weighted cloud of 3 x 6 forward Jacobians in mixed units (position rows 0.02 m/rad,
    # rotation rows 1 rad/rad), spread out, nearly a point (E[J J^T] conditioned 1e9 and
    # worse) and a single point (E[J J^T] of rank 3): the estimate attains the least
    # expected motion error, which least squares on the stacked problem finds by brute
    # force, and no perturbation improves on it; it follows a change of the units of chi
    # (rho -> rho S^-1); a point's estimate is a left inverse of its J, pinv(D^-1 J) D^-1.
    rng = np.random.default_rng(11)
    units = np.array([0.02, 0.02, 0.02, 1.0, 1.0, 1.0])[:, None]
    centre = units * rng.normal(size=(6, 3))
    jacobians = centre + spread * units * rng.normal(size=(40, 6, 3))
    weights = rng.uniform(0.5, 1.5, 40)
    weights /= weights.sum()
    mean = np.einsum("n,ncj->cj", weights, jacobians)
    second = np.einsum("n,ncj,nbj->cb", weights, jacobians, jacobians)
    estimate = control_estimate(mean, second)
    stacked = np.concatenate([math.sqrt(w) * j for j, w in zip(jacobians, weights)], axis=1)
    targets = np.concatenate([math.sqrt(w) * np.eye(3) for w in weights], axis=1)
    brute = np.linalg.lstsq(stacked.T, targets.T, rcond=None)[0].T
    best = _objective(brute, jacobians, weights)
    assert _objective(estimate, jacobians, weights) <= best + 1e-9 * max(best, 1.0)
    for _ in range(20):
        nudge = 1e-3 * np.abs(estimate).max() * rng.normal(size=estimate.shape)
        assert _objective(estimate + nudge, jacobians, weights) >= _objective(
            estimate, jacobians, weights)
    units = np.diag([1e3, 1e3, 1e3, 1.0, 1.0, 1.0])  # metres to millimetres
    assert np.allclose(control_estimate(units @ mean, units @ second @ units) @ units, estimate,
                       rtol=0.0, atol=1e-6 * np.abs(estimate).max())
    if spread == 0.0:
        scale = np.sqrt(np.diag(second))
        assert np.allclose(estimate @ centre, np.eye(3), atol=1e-9)
        assert np.allclose(estimate, np.linalg.pinv(centre / scale[:, None]) / scale, rtol=1e-8)
    with pytest.raises(ValueError, match="must be finite"):
        control_estimate(np.full((6, 3), np.nan), second)


def test_a_pose_problem_is_identified_with_few_particles():
    # Fails on the square-only filter (it refused the prior). 2,000 particles, ten moves:
    # the estimate for control within 5 % of the motions the hand can make, within 1.5
    # times the exact posterior's (importance sampling), the cloud never collapsed, and
    # the convergence test passes with the d = 6 predictive; the filter's estimate is
    # control_estimate of its own cloud.
    problem = make_problem(task_space="pose", condition_number=5.0,
                           noise_position_m=5e-5 * math.sqrt(0.2),
                           noise_rotation_rad=1e-3 * math.sqrt(0.2), rng=np.random.default_rng(3))
    u, chi = make_move_sequence(problem, 10, np.random.default_rng(4))
    n = 2000
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=n, sigma=SIGMA,
                                       chi_noise=problem.noise_std, rng=np.random.default_rng(5))
    converged = None
    for k in range(len(u)):
        record = pf.update(u[k], chi[k])
        assert record.effective_sample_size >= 0.5 * n * 0.99
        if converged is None and record.converged:
            converged = k + 1
    error = problem.relative_motion_error(pf.estimate())
    exact = problem.relative_motion_error(forward_posterior(
        problem.prior, u, chi, sigma=SIGMA, chi_noise=problem.noise_std,
        rng=np.random.default_rng(6)).control)
    assert error < 0.05 and error < 1.5 * exact
    assert converged is not None and record.predictive < 2.5
    jacobians = np.linalg.pinv(pf.particles)
    w = pf.weights
    assert np.allclose(pf.estimate(), control_estimate(
        np.einsum("n,ncj->cj", w, jacobians), np.einsum("n,ncj,nbj->cb", w, jacobians,
                                                         jacobians)), rtol=1e-6, atol=1e-9)
    assert pf.shape == (3, 6) and pf.particles.shape == (n, 3, 6)
    assert pf.row_covariance().shape == (3, 6, 6)
    assert pf.noise_scale().shape == (6,)
    assert pf.noise_variance().shape == (3,) and np.all(pf.noise_variance() > 0.0)
    mean, cov = pf.predictive(u[0])
    assert mean.shape == (6,) and np.all(np.linalg.eigvalsh(cov) > 0.0)


def test_a_two_by_six_problem_runs():
    problem = make_problem(task_space="pose", n_motors=2, condition_number=3.0,
                           noise_position_m=2.24e-5, noise_rotation_rad=4.5e-4,
                           rng=np.random.default_rng(12))
    u, chi = make_move_sequence(problem, 8, np.random.default_rng(13))
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=1000, sigma=SIGMA,
                                       chi_noise=problem.noise_std,
                                       rng=np.random.default_rng(14))
    for k in range(len(u)):
        pf.update(u[k], chi[k])
    assert problem.relative_motion_error(pf.estimate()) < 0.1


def test_shapes_that_are_not_supported_are_refused():
    problem = make_problem(task_space="pose", rng=np.random.default_rng(15))
    wide = InverseJacobianPrior(mean=np.ones((6, 3)), std=np.ones((6, 3)),
                                metadata=make_problem(rng=np.random.default_rng(0)).prior.metadata)
    with pytest.raises(ValueError, match=r"at most as many motors as task dimensions .* "
                                         r"got a prior of shape \(6, 3\)"):
        TemperedInverseJacobianFilter(wide, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="d = 6 > m = 3.*chi_noise must be > 0 on every entry"):
        TemperedInverseJacobianFilter(problem.prior, chi_noise=[1e-5] * 5 + [0.0],
                                      rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="chi_noise must be > 0 on every entry"):
        TemperedInverseJacobianFilter(problem.prior, rng=np.random.default_rng(0))
    u, chi = make_move_sequence(problem, 3, np.random.default_rng(16))
    with pytest.raises(ValueError, match="at most as many motors"):
        forward_posterior(wide, chi[:, :3], u, sigma=SIGMA, chi_noise=1e-5,
                          rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="d = 6 > m = 3"):
        forward_posterior(problem.prior, u, chi, sigma=SIGMA, chi_noise=[1e-5] * 5 + [0.0],
                          rng=np.random.default_rng(0))
