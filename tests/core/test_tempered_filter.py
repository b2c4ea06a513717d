"""The tempered resample-move filter: tempering, invariance, tails, honesty, options."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ijpf_drake.core import _tempered_kernels as kernels
from ijpf_drake.core.filters import VARIANTS, make_filter
from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter
from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata
from ijpf_drake.core.synthetic import gaussian_posterior_mean, make_move_sequence, make_problem
from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter

NOISE = 2.24e-5


def _problem(seed=0, **options):
    options.setdefault("noise_position_m", NOISE)
    return make_problem(rng=np.random.default_rng(seed), **options)


def _truth_sigma(problem, sigma):
    return np.sqrt(sigma**2 + problem.inverse_jacobian**2 @ problem.noise_std**2)


def _posterior_moments(prior, u, chi, sigmas):
    """The exact Gaussian posterior of each row: means (m, d) and covariances (m, d, d)."""
    mean = np.asarray(prior.mean)
    std = np.asarray(prior.std)
    m, d = mean.shape
    means = np.empty((m, d))
    covariances = np.empty((m, d, d))
    for k in range(m):
        precision = np.diag(1.0 / std[k] ** 2) + chi.T @ chi / sigmas[k] ** 2
        covariances[k] = np.linalg.inv(precision)
        means[k] = covariances[k] @ (mean[k] / std[k] ** 2 + chi.T @ u[:, k] / sigmas[k] ** 2)
    return means, covariances


def test_tempering_keeps_the_effective_sample_size_at_its_target():
    problem = _problem(1, condition_number=10.0)
    u, chi = make_move_sequence(problem, 12, np.random.default_rng(2))
    n = 4000
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=n, sigma=1e-4,
                                       chi_noise=problem.noise_std, ess_fraction=0.5,
                                       rng=np.random.default_rng(3))
    stages = 0
    for k in range(len(u)):
        record = pf.update(u[k], chi[k])
        assert record.effective_sample_size >= 0.5 * n * 0.99
        stages += record.stages
    # The first move alone would have collapsed a plain reweighting of the prior cloud.
    plain = InverseJacobianParticleFilter(problem.prior, n_particles=n, sigma=1e-4,
                                          chi_noise=problem.noise_std, weighting="per_motor",
                                          rng=np.random.default_rng(3))
    assert plain.update(u[0], chi[0]).effective_sample_size < 0.05 * n
    assert stages >= 3


def _grid_posterior(mu, std, u, chi, var, sigma2=0.0):
    """The exact posterior of a 1 x 1 inverse Jacobian ``rho`` (``chi = (u + e) / rho + n``,
    ``e`` of variance ``sigma2``, ``n`` of ``var``) on a fine grid: the grid, its normalised
    density and the first two moments."""
    grid = np.linspace(mu - 8 * std, mu + 8 * std, 200_001)
    grid = grid[np.abs(grid) > 1e-9]
    log_density = -0.5 * ((grid - mu) / std) ** 2
    total = var + sigma2 / grid**2
    for move, delta in zip(u, chi):
        log_density += -0.5 * (delta - move / grid) ** 2 / total - 0.5 * np.log(total)
    density = np.exp(log_density - log_density.max())
    density /= density.sum()
    mean = float(grid @ density)
    return grid, density, mean, float(((grid - mean) ** 2) @ density)


def _one_by_one_filter(mu, std, noise, *, seed, n=20_000):
    """The plain-model filter (noise known, no defensive part) of a 1 x 1 ``rho`` with
    the prior ``N(mu, std^2)``."""
    prior = InverseJacobianPrior.__new__(InverseJacobianPrior)
    prior._mean, prior._std, prior._metadata = np.array([[mu]]), np.array([[std]]), None
    return TemperedInverseJacobianFilter(prior, n_particles=n, chi_noise=noise, sigma=0.0,
                                         learn_noise=False, defensive_fraction=0.0,
                                         rng=np.random.default_rng(seed))


def _assert_moments(pf, grid, density):
    """The cloud's mean and variance are those of ``density`` on ``grid`` (normalised here)."""
    density = density / density.sum()
    mean = float(grid @ density)
    variance = float(((grid - mean) ** 2) @ density)
    assert abs(pf.posterior_mean()[0, 0] - mean) < 5 * math.sqrt(variance / (pf.n_particles / 2))
    assert abs(pf.row_covariance()[0, 0, 0] / variance - 1.0) < 0.08
    return variance


@pytest.mark.parametrize("sigma2", [0.0, 0.1**2])
def test_the_metropolis_move_leaves_the_exact_posterior_invariant(sigma2):
    # rho is 1 x 1, J = 1 / rho: the posterior of the forward model is known on a grid,
    # with the POM noise alone (sigma2 = 0) and with the motors' noise carried through J.
    # Particles drawn from it stay distributed as it after many moves of both kinds.
    rng = np.random.default_rng(7)
    mu, std, var = 2.0, 0.6, 0.05**2
    truth = 2.4
    u = rng.uniform(-0.2, 0.2, 6)
    chi = u / truth + 0.05 * rng.standard_normal(6)
    grid, density, mean, variance = _grid_posterior(mu, std, u, chi, var, sigma2)
    n = 40_000
    x = rng.choice(grid, size=n, p=density)[np.newaxis, :].copy()
    statistics = (np.array([[chi @ chi]]), np.array([[u @ chi]]), np.array([[u @ u]]),
                  float(len(u)))
    common = (1, 1, np.array([mu]), np.array([1 / std**2]), 0.0, -np.inf, 1.0, False, False,
              0.0, 1.0, np.array([var]), sigma2, *statistics)
    logt = np.empty(n)
    kernels.log_target(x, *common, logt)
    accepted = np.empty(n, np.int8)
    proposal = np.array([[1.2 * math.sqrt(variance)]])
    walk = np.array([[2.38 * math.sqrt(variance)]])
    total = 0
    for step in range(6):
        independent = step % 3 == 0
        total += kernels.metropolis(x, logt, *common, independent, np.array([mean]),
                                    proposal if independent else walk, 1 / proposal,
                                    100 + step, accepted)
    assert total > 0.3 * 6 * n
    assert abs(x.mean() - mean) < 5 * math.sqrt(variance / n)
    assert abs(x.var() / variance - 1.0) < 0.04


@pytest.mark.parametrize("sigma", [0.0, 0.1])
def test_the_filter_follows_the_exact_posterior_of_a_one_by_one_problem(sigma):
    # With the noise known and the plain Gaussian prior, the cloud's mean and variance
    # after several moves match the grid posterior of the forward model (the POM noise
    # alone, and with the motors' noise carried through J).
    rng = np.random.default_rng(4)
    mu, std, noise = 2.0, 0.6, 0.05
    truth = 2.5
    u = rng.uniform(-0.2, 0.2, 8)
    chi = u / truth + noise * rng.standard_normal(8)
    prior = InverseJacobianPrior.__new__(InverseJacobianPrior)
    prior._mean = np.array([[mu]])
    prior._std = np.array([[std]])
    prior._metadata = None
    n = 20_000
    pf = TemperedInverseJacobianFilter(prior, n_particles=n, sigma=sigma, chi_noise=noise,
                                       learn_noise=False, defensive_fraction=0.0,
                                       rng=np.random.default_rng(6))
    for k in range(len(u)):
        record = pf.update(np.array([u[k]]), np.array([chi[k]]))
        assert record.effective_sample_size >= 0.5 * n * 0.99
    _, _, mean, variance = _grid_posterior(mu, std, u, chi, noise**2, sigma**2)
    assert abs(pf.posterior_mean()[0, 0] - mean) < 5 * math.sqrt(variance / (n / 2))
    assert abs(pf.row_covariance()[0, 0, 0] / variance - 1.0) < 0.08


def test_forgetting_follows_the_discounted_posterior_of_a_one_by_one_problem():
    # After 8 moves, forget(0.5), then 4 more: the target is prior * L(first 8)^0.5 *
    # L(last 4), whose moments are known on a grid (the likelihood is linear in the
    # sufficient statistics, so the reweighting is exact).
    rng = np.random.default_rng(4)
    mu, std, noise = 2.0, 0.6, 0.05
    u = rng.uniform(-0.2, 0.2, 12)
    chi = u / np.r_[np.full(8, 2.5), np.full(4, 1.8)] + noise * rng.standard_normal(12)
    n = 20_000
    pf = _one_by_one_filter(mu, std, noise, seed=6, n=n)
    assert pf.forget(0.5) == n  # nothing to forget yet
    for k in range(8):
        pf.update(np.array([u[k]]), np.array([chi[k]]))
    assert pf.forget(0.5) >= 0.5 * n * 0.99
    for k in range(8, 12):
        pf.update(np.array([u[k]]), np.array([chi[k]]))
    grid, first, _, _ = _grid_posterior(mu, std, u[:8], chi[:8], noise**2)
    _, last, _, _ = _grid_posterior(mu, std, u[8:], chi[8:], noise**2)
    prior_density = np.exp(-0.5 * ((grid - mu) / std) ** 2)
    _assert_moments(pf, grid, np.sqrt(first / prior_density) * last)  # p^.5 L8^.5 * p L4 / p


def test_a_weighted_move_counts_as_a_move_of_larger_noise():
    # Four moves of the filter's noise, then four whose noise std is twice it, folded
    # with weight 1/4: the target is the grid posterior with each move's own noise
    # (the power likelihood is that Gaussian's where the noise scale is not learnt).
    rng = np.random.default_rng(5)
    mu, std, noise = 2.0, 0.6, 0.05
    u = rng.uniform(-0.2, 0.2, 8)
    scale = np.r_[np.ones(4), np.full(4, 2.0)]
    chi = u / 2.5 + scale * noise * rng.standard_normal(8)
    pf = _one_by_one_filter(mu, std, noise, seed=8)
    for k in range(8):
        pf.update(np.array([u[k]]), np.array([chi[k]]), weight=1.0 / scale[k] ** 2)
    grid, first, _, _ = _grid_posterior(mu, std, u[:4], chi[:4], noise**2)
    _, last, _, _ = _grid_posterior(mu, std, u[4:], chi[4:], 4.0 * noise**2)
    variance = _assert_moments(pf, grid, first * last / np.exp(-0.5 * ((grid - mu) / std) ** 2))
    # The same moves at full weight give a narrower posterior: the weight is used.
    _, full, _, _ = _grid_posterior(mu, std, u, chi, noise**2)
    full_variance = float(((grid - float(grid @ full)) ** 2) @ full)
    assert full_variance < 0.8 * variance
    for weight in (0.0, 1.5, -1.0, True, "1"):
        with pytest.raises(ValueError, match="weight must be a number in"):
            pf.update(np.array([u[0]]), np.array([chi[0]]), weight=weight)


def test_forgetting_tracks_a_jacobian_that_changes():
    # One motor's column of J doubles after 15 moves (its tendon's stiffness changed):
    # seven moves later a filter that forgets (0.8 a move) is much closer to the new
    # inverse Jacobian than one that does not; forget(1) changes nothing.
    problem = _problem(2, condition_number=5.0)
    changed = problem.jacobian.copy()
    changed[:, 0] *= 2.0
    target = np.linalg.inv(changed)
    errors = {}
    for factor in (1.0, 0.8):
        pf = TemperedInverseJacobianFilter(problem.prior, n_particles=2000, chi_noise=NOISE,
                                           rng=np.random.default_rng(1))
        moves = np.random.default_rng(5)
        for k in range(22):
            u = moves.uniform(-0.02, 0.02, 3)
            jacobian = problem.jacobian if k < 15 else changed
            assert pf.forget(factor) >= 0.5 * 2000 * 0.99
            pf.update(u, jacobian @ u + NOISE * moves.standard_normal(3))
        errors[factor] = np.linalg.norm(pf.estimate() - target) / np.linalg.norm(target)
    assert errors[0.8] < 0.6 * errors[1.0]
    for bad in (0.0, 1.5, True, "0.9"):
        with pytest.raises(ValueError, match=r"factor must be a number in \(0, 1\]"):
            pf.forget(bad)


def test_a_truth_six_prior_std_out_is_reached():
    problem = _problem(8, condition_number=5.0, prior_std_factor=1.0 / 6.0)
    u, chi = make_move_sequence(problem, 15, np.random.default_rng(9))
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=10_000, sigma=1e-4,
                                       chi_noise=problem.noise_std, rng=np.random.default_rng(10))
    for k in range(len(u)):
        pf.update(u[k], chi[k])
    exact = gaussian_posterior_mean(problem.prior, u, chi, _truth_sigma(problem, 1e-4))
    error = problem.relative_error(pf.estimate())
    assert error < 0.1
    assert error < 0.6 * problem.relative_error(exact)  # the Gaussian prior holds it back
    assert problem.relative_error(problem.prior.mean) > 0.2


def test_the_defensive_prior_costs_little_near_the_prior_mean():
    errors = {}
    for fraction in (0.0, 0.1):
        values = []
        for seed in range(3):
            problem = _problem(20 + seed, condition_number=5.0, prior_std_factor=2.0)
            u, chi = make_move_sequence(problem, 10, np.random.default_rng(seed))
            pf = TemperedInverseJacobianFilter(problem.prior, n_particles=5000, sigma=1e-4,
                                               chi_noise=problem.noise_std,
                                               defensive_fraction=fraction,
                                               rng=np.random.default_rng(seed))
            for k in range(len(u)):
                pf.update(u[k], chi[k])
            values.append(problem.relative_error(pf.estimate()))
        errors[fraction] = np.median(values)
    assert errors[0.1] < 1.5 * errors[0.0] + 0.01


def test_a_concentrated_wrong_posterior_does_not_converge():
    # A prior far narrower than its error: the cloud is concentrated from the
    # start, but it mispredicts every move, and the predictive check refuses it.
    problem = _problem(11, condition_number=3.0)
    wrong = InverseJacobianPrior(mean=1.3 * problem.inverse_jacobian,
                                 std=1e-4 * np.abs(problem.inverse_jacobian) + 1e-6,
                                 metadata=problem.prior.metadata)
    u, chi = make_move_sequence(problem, 10, np.random.default_rng(12))
    pf = TemperedInverseJacobianFilter(wrong, n_particles=2000, sigma=1e-4,
                                       chi_noise=problem.noise_std, defensive_fraction=0.0,
                                       rng=np.random.default_rng(13))
    for k in range(len(u)):
        record = pf.update(u[k], chi[k])
        assert record.relative_spread < 0.1
        assert not record.converged
    assert record.predictive > 10.0


def test_a_correct_posterior_converges_and_reports_its_uncertainty():
    problem = _problem(14, condition_number=3.0)
    u, chi = make_move_sequence(problem, 20, np.random.default_rng(15))
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=5000, sigma=1e-4,
                                       chi_noise=problem.noise_std, rng=np.random.default_rng(16))
    for k in range(len(u)):
        record = pf.update(u[k], chi[k])
        if record.converged:
            break
    assert pf.converged
    assert record.relative_spread < 0.1 and record.predictive < 2.5
    assert problem.relative_error(pf.estimate()) < 0.15
    assert record.step_motor_std_rad > 0.0
    assert pf.row_covariance().shape == (3, 3, 3)
    assert pf.noise_variance().shape == (3,) and np.all(pf.noise_variance() > 1e-8)


def test_a_seed_gives_the_same_result_and_reset_starts_over():
    problem = _problem(21)
    u, chi = make_move_sequence(problem, 5, np.random.default_rng(22))

    def run():
        pf = TemperedInverseJacobianFilter(problem.prior, n_particles=1000,
                                           chi_noise=problem.noise_std,
                                           rng=np.random.default_rng(23))
        for k in range(len(u)):
            pf.update(u[k], chi[k])
        return pf

    first, second = run(), run()
    assert np.array_equal(first.estimate(), second.estimate())
    first.reset(np.random.default_rng(23))
    assert first.iterations == 0 and not first.converged and first.last_update is None
    for k in range(len(u)):
        first.update(u[k], chi[k])
    assert np.array_equal(first.estimate(), second.estimate())
    assert first.particles.shape == (1000, 3, 3)
    assert first.weights.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("options, message", [
    (dict(n_particles=1), "n_particles"),
    (dict(sigma=0.0), "sigma"),
    (dict(chi_noise=-1.0), "chi_noise"),
    (dict(chi_noise=[1.0, 2.0]), "chi_noise"),
    (dict(ess_fraction=1.0), "ess_fraction"),
    (dict(move_steps=0), "move_steps"),
    (dict(defensive_fraction=1.0), "defensive_fraction"),
    (dict(defensive_scale=1.0), "defensive_scale"),
    (dict(tolerance=0.0), "tolerance"),
])
def test_bad_options_are_rejected(options, message):
    problem = _problem(24)
    with pytest.raises(ValueError, match=message):
        TemperedInverseJacobianFilter(problem.prior, rng=np.random.default_rng(0), **options)


def test_bad_moves_are_rejected():
    problem = _problem(25)
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=100,
                                       rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="u must have shape"):
        pf.update(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="chi_delta must have shape"):
        pf.update(np.zeros(3), np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        pf.update(np.array([np.nan, 0.0, 0.0]), np.zeros(3))


def test_the_kernels_agree_with_plain_numpy():
    rng = np.random.default_rng(26)
    values = np.exp(rng.uniform(-700, 700, 1000))
    assert np.allclose([kernels.fast_log(v) for v in values], np.log(values), rtol=1e-12)
    m, d, n = 3, 3, 5000
    size = m * d + d
    x = rng.normal(size=(size, n))
    log_w = rng.normal(size=n)
    inc = rng.normal(size=n)
    w = np.empty(n)
    mean = np.empty(size)
    blocks = np.empty((m, d, d))
    expected_log_w = log_w + 0.7 * inc
    weights = np.exp(expected_log_w - expected_log_w.max())
    weights /= weights.sum()
    ess = kernels.commit(x, log_w, inc, 0.7, w, mean, blocks, d)
    assert np.allclose(w, weights, rtol=1e-12)
    assert ess == pytest.approx(1.0 / np.sum(weights**2), rel=1e-12)
    assert np.allclose(mean, x @ weights)
    centred = x - (x @ weights)[:, np.newaxis]
    full = (centred * weights) @ centred.T
    for k in range(m):
        assert np.allclose(blocks[k], full[k * d:(k + 1) * d, k * d:(k + 1) * d])
    cov = np.empty((size, size))
    kernels.full_covariance(x, weights, x @ weights, cov)
    assert np.allclose(cov, full)
    assert kernels.ess_after(log_w, inc, 0.0) == pytest.approx(ess, rel=1e-12)
    ancestors = np.empty(n, np.int64)
    kernels.systematic(weights, 0.5, ancestors)
    counts = np.bincount(ancestors, minlength=n)
    assert np.all(np.abs(counts - n * weights) <= 1.0 + 1e-9)
    # The forward Jacobian of a particle: the pseudo-inverse, also for a 3 x 6 rho.
    for shape in ((3, 3), (3, 6)):
        rho = rng.normal(size=shape)
        jacobian = np.empty(shape[::-1])
        gram = np.empty((3, 6))
        assert kernels.forward_jacobian(rho.reshape(-1), 3, shape[1], jacobian, gram)
        assert np.allclose(jacobian, np.linalg.pinv(rho))
    assert not kernels.forward_jacobian(np.zeros(9), 3, 3, np.empty((3, 3)), np.empty((3, 6)))


def test_the_factory_builds_every_variant_and_names_a_wrong_option():
    problem = _problem(27)
    for variant in VARIANTS:
        pf = make_filter(variant, problem.prior, rng=np.random.default_rng(0), n_particles=200)
        pf.update(np.full(3, 0.01), problem.jacobian @ np.full(3, 0.01))
    paper = make_filter("paper", problem.prior, rng=np.random.default_rng(0), n_particles=200)
    assert paper.weighting == "joint" and paper.jitter == "paper"
    with pytest.raises(ValueError, match="does not take the options \\['jitter'\\]"):
        make_filter("tempered", problem.prior, rng=np.random.default_rng(0), jitter="paper")
    with pytest.raises(ValueError, match="unknown filter variant 'fast'"):
        make_filter("fast", problem.prior, rng=np.random.default_rng(0))


def test_the_prior_metadata_is_kept():
    problem = _problem(28)
    pf = TemperedInverseJacobianFilter(problem.prior, n_particles=10,
                                       rng=np.random.default_rng(0))
    assert isinstance(pf.prior.metadata, PriorMetadata)
    assert pf.shape == (3, 3) and pf.n_particles == 10


def test_a_singular_particle_is_left_out_not_propagated_as_nan():
    rng = np.random.default_rng(29)
    m = d = 3
    n = 64
    x = rng.normal(size=(m * d + d, n))
    x[: m * d, 5] = 0.0  # rho = 0: no forward Jacobian
    x[m * d:] = 0.0
    jacobians = np.empty((d * m, n))
    kernels.fill_jacobians(x, m, d, jacobians)
    assert np.isnan(jacobians[:, 5]).all() and np.isfinite(np.delete(jacobians, 5, axis=1)).all()
    inc = np.empty(n)
    u, chi = np.full(3, 0.01), np.full(3, 1e-4)
    for sigma2 in (0.0, 1e-8):
        kernels.increment(x, jacobians, m, d, True, np.full(d, 1e-8), sigma2, u, chi, inc)
        assert inc[5] == -np.inf and np.isfinite(np.delete(inc, 5)).all()
        mean, cov, noise = np.empty(d), np.empty((d, d)), np.empty((d, d))
        assert kernels.predict(x, jacobians, np.full(n, 1.0 / n), m, d, True, np.full(d, 1e-8),
                               sigma2, u, mean, cov, noise)
        assert np.isfinite(mean).all() and np.isfinite(cov).all() and np.isfinite(noise).all()
    moments, second = np.empty((d, m)), np.empty((d, d))
    assert kernels.forward_moments(jacobians, np.full(n, 1.0 / n), m, d, moments, second)
    assert np.isfinite(moments).all()


def test_the_full_noise_likelihood_agrees_with_plain_numpy():
    # The motors' noise carried through each particle's J: every move's POM delta is
    # N(J u, sigma^2 J J^T + diag(lambda var)); the statistics give the same log target.
    rng = np.random.default_rng(41)
    m = d = 3
    n = 16
    sigma2, var = 1e-6, np.array([4e-10, 9e-10, 2.5e-9])
    x = np.concatenate([(np.eye(3).reshape(-1)[:, None] * 30.0 + rng.normal(size=(9, n))),
                        rng.uniform(0.0, 1.0, (d, n))])
    u = rng.uniform(-0.02, 0.02, (7, m))
    chi = rng.normal(scale=3e-4, size=(7, d))
    statistics = (chi.T @ chi, u.T @ chi, u.T @ u, 7.0)
    mu, inv_var = np.full(9, 30.0), np.full(9, 1e-2)
    common = (m, d, mu, inv_var, 0.0, -np.inf, 1.0, False, True, 2.3, 2.0, var,
              sigma2, *statistics)
    logt = np.empty(n)
    kernels.log_target(x, *common, logt)
    expected = np.empty(n)
    for i in range(n):
        rho = x[:9, i].reshape(3, 3)
        jacobian = np.linalg.inv(rho)
        noise = sigma2 * jacobian @ jacobian.T + np.diag(np.exp(x[9:, i]) * var)
        residuals = chi - u @ jacobian.T
        expected[i] = (-0.5 * np.sum((rho.reshape(-1) - mu) ** 2 * 1e-2) - 2.0 * x[9:, i].sum()
                       - 0.5 * np.einsum("kc,cb,kb->", residuals, np.linalg.inv(noise), residuals)
                       - 0.5 * 7 * np.linalg.slogdet(noise)[1])
    assert np.allclose(logt - logt[0], expected - expected[0], rtol=1e-9, atol=1e-6)
    jacobians = np.empty((d * m, n))
    kernels.fill_jacobians(x, m, d, jacobians)
    inc = np.empty(n)
    kernels.increment(x, jacobians, m, d, True, var, sigma2, u[0], chi[0], inc)
    one = (chi[:1].T @ chi[:1], np.outer(u[0], chi[0]), np.outer(u[0], u[0]), 1.0)
    single = np.empty(n)
    kernels.log_target(x, *common[:13], *one, single)
    prior_only = np.empty(n)
    kernels.log_target(x, *common[:13], np.zeros((d, d)), np.zeros((m, d)), np.zeros((m, m)), 0.0,
                       prior_only)
    assert np.allclose(inc - inc[0], (single - prior_only) - (single - prior_only)[0], atol=1e-8)


def test_the_motors_noise_does_not_drown_a_weak_direction():
    # Large gains (up to 80 times the weakest): the motors' 0.1 mrad moves the POM by
    # far more than its noise along the strong direction only. Carried through the prior
    # mean's J onto every POM entry (the first version), it drowned the weak direction:
    # seed 31 ended at 0.049 where the exact posterior is at 0.009.
    for seed in range(30, 36):
        problem = _problem(seed, condition_number=80.0, prior_std_factor=1.4,
                           weakest_signal_to_noise=8.0)
        u, chi = make_move_sequence(problem, 10, np.random.default_rng(seed + 100))
        pf = TemperedInverseJacobianFilter(problem.prior, n_particles=4000, sigma=1e-4,
                                           chi_noise=problem.noise_std,
                                           rng=np.random.default_rng(seed + 200))
        for k in range(len(u)):
            pf.update(u[k], chi[k])
        exact = problem.relative_error(gaussian_posterior_mean(
            problem.prior, u, chi, _truth_sigma(problem, 1e-4)))
        assert problem.relative_error(pf.estimate()) <= max(2.0 * exact, exact + 0.02), seed


@pytest.mark.parametrize("learn", [True, False])
def test_the_predictive_and_forward_moments_agree_with_plain_numpy(learn):
    # The d = m = 3 passes, a singular particle among them (weight dropped).
    rng = np.random.default_rng(43)
    n = 2000
    x = np.concatenate([np.eye(3).reshape(-1)[:, None] * 30.0 + rng.normal(size=(9, n)),
                        rng.uniform(0.0, 2.0, (3, n))])
    x[:9, 11] = 0.0
    jacobians = np.empty((9, n))
    kernels.fill_jacobians(x, 3, 3, jacobians)
    w = rng.uniform(0.5, 1.5, n)
    w /= w.sum()
    u = rng.uniform(-0.02, 0.02, 3)
    var, sigma2 = np.array([4e-10, 9e-10, 2.5e-9]), 1e-6
    mean, cov, noise = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    assert kernels.predict(x, jacobians, w, 3, 3, learn, var, sigma2, u, mean, cov, noise)
    keep = np.isfinite(jacobians[0])
    weights = w[keep] / w[keep].sum()
    jac = jacobians[:, keep].T.reshape(-1, 3, 3)
    moves = jac @ u
    expected_mean = weights @ moves
    centred = moves - expected_mean
    scales = np.exp(x[9:, keep]).T if learn else np.ones((keep.sum(), 3))
    expected_noise = (sigma2 * np.einsum("n,ncj,nbj->cb", weights, jac, jac)
                      + np.diag(weights @ (scales * var)))
    assert np.allclose(mean, expected_mean, rtol=1e-10)
    assert np.allclose(cov, (centred * weights[:, None]).T @ centred, rtol=1e-8, atol=1e-20)
    assert np.allclose(noise, expected_noise, rtol=1e-10)
    first, second = np.empty((3, 3)), np.empty((3, 3))
    assert kernels.forward_moments(jacobians, w, 3, 3, first, second)
    assert np.allclose(first, np.einsum("n,ncj->cj", weights, jac), rtol=1e-10)
    assert np.allclose(second, np.einsum("n,ncj,nbj->cb", weights, jac, jac), rtol=1e-10)
