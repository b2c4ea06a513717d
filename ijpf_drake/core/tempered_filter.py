"""Self-identification by adaptive tempering with resample-move (``filter.variant: tempered``).

Recommended import::

    from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter

    pf = TemperedInverseJacobianFilter(prior, chi_noise=2.24e-5, rng=np.random.default_rng(seed))
    while not pf.converged:
        u, chi_delta = explore()          # a motor move and the POM delta it caused
        record = pf.update(u, chi_delta)  # a FilterUpdate
    inverse_jacobian = pf.estimate()      # (m, d) float64, for control

It estimates what Algorithm 1 of the paper estimates
(:class:`ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`, kept
for the paper's behaviour and as the Diagram's default): a static ``(m, d)``
inverse Jacobian ``rho`` from exploratory moves. It does so as a sequential
Monte Carlo sampler for a static parameter (IBIS, the resample-move scheme of
Chopin 2002, with the adaptive tempering of the ``particles`` library's
``smc_samplers``), which neither collapses nor stops learning. Task space
``"position"`` (``d = m = 3``) and ``"pose"`` (``d = 6``, three motors; any
``m <= d``): the forward Jacobian is ``J = pinv(rho)``, so a prior with more
motors than task dimensions is refused.

**The model is the forward one, with the noise where it is.** A commanded
move ``u`` (the regressor) moves the POM by ``chi_delta = J (u + e) + n``
with ``J = pinv(rho)`` (``rho^-1`` for ``d = m``), the motors' own noise
``e ~ N(0, sigma^2 I)`` and the
POM's ``n ~ N(0, diag(lambda_c var_c))``: each particle's POM delta has the
covariance ``sigma^2 J J^T + diag(lambda_c var_c)``, so the motors' noise
moves the POM along the directions the hand moves it in and a weak
direction gets little of it (carried through one fixed Jacobian onto every
entry instead, it drowned the weak directions of a grasp with large gains:
``test_the_motors_noise_does_not_drown_a_weak_direction``). ``var_c`` is the POM delta's noise variance, ``chi_noise_c^2``
(about ``2 / k`` times one POM sample's when each pose is the mean of ``k``
samples; the Diagram derives it from the POM source and
``exploration.average_samples``). ``lambda_c`` is
a learnt scale, in ``[1, noise_scale_max]`` (10: a plant that misses by more
is a model that is wrong, which the predictive check must see), with an
exponential prior on ``log lambda_c`` (mean ``noise_prior_scale``, 0.5): the
plant's own unrepeatability on top of the camera's. Algorithm 1's likelihood,
RLS and the Kalman filter regress ``u`` on the noisy ``chi_delta`` instead,
which shrinks the inverse Jacobian wherever a move shifts the POM by about
its noise (across the Model O's fingers and along its palm normal):
``ijpf experiment identification`` measures the difference on recorded
exploration of the simulated hand.

**The prior can be wrong.** By default (``defensive_fraction`` 0.1,
``defensive_scale`` 5) the prior of each row is the mixture ``0.9 N(mu,
std^2) + 0.1 N(mu, (5 std)^2)``: the initial particles are drawn from it and
every move step targets it, so a grasp whose truth is 6 std from the prior
mean (1.2 std of the wide part) is reached, at the price of a slightly wider
posterior while the data are few. ``defensive_fraction=0`` is the plain
Gaussian prior.

**An update never collapses the cloud.** The new move's log likelihood
``l_i`` is added in stages, ``log w_i += delta l_i``, with each exponent
``delta`` the largest (bisection in ``log delta``) that keeps the effective
sample size at or above ``ess_fraction * N`` (N/2 by default); whenever a
stage stops short of the whole move, or the weights accumulated over updates
fall below that size, the cloud is resampled (systematic) and every particle
is moved by ``move_steps`` (3) Metropolis-Hastings steps whose target is the
posterior given *all* moves so far (the current stage's at its exponent).
For ``d = m``, once there are enough moves, the first and third steps draw
``J`` from the likelihood's own Gaussian (least squares of ``chi_delta`` on
``u``) and propose ``rho = J^-1``, with the change of variables in the
Hastings ratio; the second proposes from a Gaussian fitted to the weighted
cloud; before that, one independence step and random walks scaled from the
cloud's covariance (``2.38 / sqrt(D)``).

**A pose (``d > m``) moves otherwise.** Each move's ``d`` constraints are
linear in ``J`` (``J u = chi``), but in ``rho`` only ``m`` of them are
(``rho chi = u``): the rest say that ``chi`` lies in the row space of
``rho``, a curved set, on which a Gaussian step in ``rho`` lands rarely,
and the prior (Gaussian in ``rho``, heavy-tailed in ``J``) is no Gaussian in
24 dimensions. So the steps cycle through three kinds
(:mod:`~ijpf_drake.core._tempered_kernels` derives each Hastings ratio): the
data-driven step from the first move on (``suu`` singular: it draws the part
of ``J`` the moves have seen and keeps the rest, proposing ``rho =
pinv(J)`` with the change of variables ``|det dJ/drho| = det(rho
rho^T)^-d``); an independence step from an even mixture of the prior, the
cloud's Gaussian in ``rho``, its Gaussian in ``(J, log lambda)`` and the
Laplace approximation of the target in ``J`` (Gauss-Newton from the cloud's
mean and the least-squares ``J``); and a random walk in ``rho``.
``ijpf bench identification`` judges the result against the exact
posterior of the pose problems (``exact_forward``).

The likelihood of all moves costs O(d m^2)
per particle, whatever their number, because it depends on the data only
through sufficient statistics (sums of ``chi chi^T``, ``u chi^T`` and ``u
u^T``; :mod:`ijpf_drake.core._tempered_kernels`). A move that 50 stages
cannot fold in (the Metropolis steps no longer spread the cloud) is folded
in whole; :attr:`FilterUpdate.effective_sample_size` then shows the cost.

**Converged means good enough to control with.** The shared test of
:mod:`ijpf_drake.core.convergence`: the posterior's relative motion spread
(the std of the relative motor error of a move the hand can make) is below
``tolerance`` *and* the one-step-ahead posterior predictive of the last
``patience`` POM moves held them within their noise (a chi-square check with
``d`` degrees of freedom a move), for ``patience`` updates in a row. A cloud
concentrated on a wrong estimate fails the second half.
:class:`~ijpf_drake.core.particle_filter.FilterUpdate` reports both numbers
and the posterior std of the motor error of a 1 mm step.

:meth:`~TemperedInverseJacobianFilter.estimate` is the estimate for control,
``E[J]^T E[J J^T]^-1`` (the ``rho`` of least posterior expected motion
error; for ``d > m`` the minimiser of least norm, :func:`~ijpf_drake.core.forward.control_estimate`);
:meth:`posterior_mean` is the posterior mean of ``rho``,
:meth:`row_covariance` the posterior covariance of each row,
:meth:`noise_scale` the learnt ``lambda``, and :meth:`noise_variance` the
POM noise carried to each motor, which active exploration
(:mod:`ijpf_drake.core.exploration`) weighs a move against.

Cost: an update that needs no stage is a few passes over the particles
(their forward Jacobians are cached); one that does costs a bisection (about
14 passes) and ``move_steps`` Metropolis passes per stage (for a pose,
with general ``6 x 6`` kernels and a Gauss-Newton solve per stage, several
times a position's). ``ijpf bench filter --variant tempered --dims 3 6``
times it and ``ijpf bench identification`` judges it against the exact
posterior.
"""

from __future__ import annotations

import math

import numpy as np

from ijpf_drake.core import _tempered_kernels as kernels
from ijpf_drake.core.convergence import (
    DEFAULT_PATIENCE,
    DEFAULT_QUANTILE,
    DEFAULT_TOLERANCE,
    ConvergenceTest,
)
from ijpf_drake.core.estimators import DEFAULT_SIGMA
from ijpf_drake.core.forward import control_estimate, pinv_derivative
from ijpf_drake.core.particle_filter import (
    FilterUpdate,
    _chi_noise,
    _positive_integer,
    _positive_number,
    check_move,
)
from ijpf_drake.core.prior import InverseJacobianPrior

DEFAULT_ESS_FRACTION = 0.5
"""The effective sample size each tempering stage keeps, over N."""

DEFAULT_MOVE_STEPS = 3
"""Metropolis-Hastings steps after each resampling."""

DEFAULT_DEFENSIVE_FRACTION = 0.1
"""Weight of the wide component of the defensive prior mixture."""

DEFAULT_DEFENSIVE_SCALE = 5.0
"""Std of the wide component, in prior std."""

DEFAULT_NOISE_PRIOR_SCALE = 0.5
"""Prior mean of the log of a POM entry's noise variance scale (exponential)."""

DEFAULT_NOISE_SCALE_MAX = 10.0
"""The largest learnt scale of a POM entry's noise variance (std up to 3.2 times): a plant
whose moves miss by more than that is a model that is wrong, which the predictive check
must see rather than the noise absorb."""

_BISECTION_STEPS = 14
_SMALLEST_EXPONENT = 1e-10
_MAX_STAGES = 50
_PROPOSAL_INFLATION = 1.2
_LAPLACE_STEPS = 10
_LAPLACE_HALVINGS = 20


def _fraction(value, *, name: str, allow_zero: bool) -> float:
    value = _positive_number(value, name=name, allow_zero=allow_zero)
    if value >= 1.0:
        raise ValueError(f"{name} must be below 1, got {value!r}")
    return value


def _cholesky(cov: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """A lower-triangular root of ``cov + diag(floor)``, repaired if not positive definite."""
    matrix = 0.5 * (cov + cov.T) + np.diag(floor)
    try:
        return np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(matrix)
        values = np.maximum(values, max(float(values.max()), 1e-300) * 1e-12)
        return np.linalg.cholesky((vectors * values) @ vectors.T)


class TemperedInverseJacobianFilter:
    """The posterior over an ``(m, d)`` inverse Jacobian by tempered resample-move.

    Args:
        prior: the :class:`~ijpf_drake.core.prior.InverseJacobianPrior` (its
            mean and std are those of the narrow mixture component).
        n_particles: N, an integer >= 2.
        sigma: the motors' noise std (rad), >= 0, carried to the POM through
            each particle's forward Jacobian.
        chi_noise: the POM delta's noise std per entry of ``chi_delta`` (a
            number or ``d`` numbers, >= 0); every entry's must be positive
            where ``sigma`` is 0 or ``d > m``.
        learn_noise: learn a scale ``lambda_c`` in ``[1, noise_scale_max]`` of
            each entry's noise variance (the plant's unrepeatability on top
            of the POM's noise); False keeps ``lambda_c = 1``.
        noise_prior_scale: the prior mean of ``log lambda_c`` (exponential), > 0.
        noise_scale_max: the largest noise variance scale, > 1.
        ess_fraction: the effective sample size each stage keeps, in (0, 1).
        move_steps: Metropolis-Hastings steps per resampling, >= 1.
        defensive_fraction: weight of the wide prior component, in [0, 1).
        defensive_scale: its std in prior std, > 1.
        tolerance, patience, quantile: the convergence test's
            (:class:`~ijpf_drake.core.convergence.ConvergenceTest`).
        rng: the ``numpy.random.Generator`` every draw comes from.

    Raises:
        ValueError: any bad option (the message shows it); a prior with more motors
            than task dimensions; for ``d > m``, a ``chi_noise`` of 0 on some entry (the
            motors' noise ``sigma^2 J J^T`` has rank ``m``, so the POM delta's covariance
            would be singular).
    """

    def __init__(
        self,
        prior: InverseJacobianPrior,
        *,
        n_particles: int = 10_000,
        sigma: float = DEFAULT_SIGMA,
        chi_noise=0.0,
        learn_noise: bool = True,
        noise_prior_scale: float = DEFAULT_NOISE_PRIOR_SCALE,
        noise_scale_max: float = DEFAULT_NOISE_SCALE_MAX,
        ess_fraction: float = DEFAULT_ESS_FRACTION,
        move_steps: int = DEFAULT_MOVE_STEPS,
        defensive_fraction: float = DEFAULT_DEFENSIVE_FRACTION,
        defensive_scale: float = DEFAULT_DEFENSIVE_SCALE,
        tolerance: float = DEFAULT_TOLERANCE,
        patience: int = DEFAULT_PATIENCE,
        quantile: float = DEFAULT_QUANTILE,
        rng: np.random.Generator,
    ) -> None:
        if not isinstance(prior, InverseJacobianPrior):
            raise ValueError(f"prior must be an InverseJacobianPrior, got {prior!r}")
        self._prior = prior
        self._m, self._d = prior.shape
        if self._m > self._d:
            raise ValueError(f"the tempered filter's forward model needs at most as many motors "
                             f"as task dimensions (m <= d: J = pinv(rho) needs a full-row-rank "
                             f"rho), got a prior of shape {prior.shape!r}")
        self._n = _positive_integer(n_particles, name="n_particles")
        if self._n < 2:
            raise ValueError(f"n_particles must be >= 2, got {n_particles!r}")
        self._sigma = _positive_number(sigma, name="sigma", allow_zero=True)
        self._chi_noise = _chi_noise(chi_noise, self._d)
        if not isinstance(learn_noise, (bool, np.bool_)):
            raise ValueError(f"learn_noise must be True or False, got {learn_noise!r}")
        self._learn = bool(learn_noise)
        self._inv_noise_prior = 1.0 / _positive_number(noise_prior_scale,
                                                        name="noise_prior_scale")
        self._noise_scale_max = _positive_number(noise_scale_max, name="noise_scale_max")
        if self._noise_scale_max <= 1.0:
            raise ValueError(f"noise_scale_max must be > 1, got {noise_scale_max!r}")
        self._ess_fraction = _fraction(ess_fraction, name="ess_fraction", allow_zero=False)
        self._move_steps = _positive_integer(move_steps, name="move_steps")
        self._defensive_fraction = _fraction(
            defensive_fraction, name="defensive_fraction", allow_zero=True)
        self._defensive_scale = _positive_number(defensive_scale, name="defensive_scale")
        if self._defensive_scale <= 1.0:
            raise ValueError(f"defensive_scale must be > 1, got {defensive_scale!r}")
        self._test = ConvergenceTest(tolerance=tolerance, patience=patience, quantile=quantile)
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
        self._rng = rng

        m, d, n = self._m, self._d, self._n
        self._var_chi = self._chi_noise**2
        self._sigma2 = self._sigma**2
        if self._sigma2 == 0.0 and not (self._var_chi > 0.0).all():
            raise ValueError(
                f"the POM delta's noise must be positive: with sigma 0, chi_noise must be > 0 "
                f"on every entry, got {self._chi_noise.tolist()!r}")
        if d > m and not (self._var_chi > 0.0).all():
            raise ValueError(
                f"the POM delta's noise must be positive: with more task dimensions than motors "
                f"(d = {d} > m = {m}) the motors' noise sigma^2 J J^T has rank {m}, so "
                f"chi_noise must be > 0 on every entry, got {self._chi_noise.tolist()!r}")
        self._size = m * d + (d if self._learn else 0)
        self._mu = np.ascontiguousarray(prior.mean, dtype=np.float64).reshape(-1)
        self._inv_var = np.ascontiguousarray(1.0 / prior.std**2, dtype=np.float64).reshape(-1)
        eps = self._defensive_fraction
        scale = self._defensive_scale
        self._mixture = eps > 0.0
        self._log_narrow = math.log(1.0 - eps)
        self._log_wide = (math.log(eps) - d * math.log(scale)) if eps > 0.0 else -math.inf
        self._inv_c2 = 1.0 / scale**2
        self._log_lambda_max = math.log(self._noise_scale_max)
        # The proposal's floor: a millionth of the prior std per entry (squared).
        self._floor = np.concatenate([1e-12 / self._inv_var, np.full(self._size - m * d, 1e-12)])
        self._forward_floor = None  # the same in (J, log lambda), d > m: _forward_cloud
        self._no_keep = np.zeros((m, m))
        # What _log_prior leaves out of the normalised prior density (metropolis_mixture).
        self._prior_constant = float(-np.log(prior.std).sum() - 0.5 * m * d * math.log(2 * math.pi))
        if self._learn:
            self._prior_constant += d * (math.log(self._inv_noise_prior) - math.log(
                -math.expm1(-self._log_lambda_max * self._inv_noise_prior)))
        self._x = np.empty((self._size, n))  # entry-major (the kernels' layout)
        self._jacobians = np.empty((d * m, n))  # each particle's pinv(rho), cached
        self._spare = np.empty((self._size, n))
        self._log_w = np.zeros(n)
        self._w = np.empty(n)
        self._inc = np.empty(n)
        self._logt = np.empty(n)
        self._ancestors = np.empty(n, np.int64)
        self._accepted = np.empty(n, np.int8)
        self._mean = np.empty(self._size)
        self._blocks = np.empty((m, d, d))
        self._initialise()

    # ------------------------------------------------------------------ state

    def _initialise(self) -> None:
        m, n, d = self._m, self._n, self._d
        z = self._rng.standard_normal((m, n, d))
        wide = self._rng.random((m, n)) < self._defensive_fraction
        scale = np.where(wide, self._defensive_scale, 1.0)[..., np.newaxis]
        mean = np.asarray(self._prior.mean)[:, np.newaxis, :]
        draws = mean + scale * z * np.asarray(self._prior.std)[:, np.newaxis, :]
        self._x[: m * d] = draws.transpose(0, 2, 1).reshape(m * d, n)
        if self._learn:  # the exponential prior, cut at the largest scale
            top = 1.0 - math.exp(-self._log_lambda_max * self._inv_noise_prior)
            uniform = self._rng.random((d, n)) * top
            self._x[m * d:] = -np.log1p(-uniform) / self._inv_noise_prior
        self._log_w[...] = 0.0
        self._inc[...] = 0.0
        kernels.fill_jacobians(self._x, m, d, self._jacobians)
        self._scc = np.zeros((d, d))
        self._suc = np.zeros((m, d))
        self._suu = np.zeros((m, m))
        self._st = 0.0
        self._iterations = 0
        self._last = None
        self._test.reset()
        kernels.commit(self._x, self._log_w, self._inc, 0.0, self._w, self._mean,
                       self._blocks, d)
        self._refresh_estimate()

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Draw fresh initial particles and forget every move (``rng`` replaces the generator)."""
        if rng is not None:
            if not isinstance(rng, np.random.Generator):
                raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
            self._rng = rng
        self._initialise()

    # ------------------------------------------------------------- properties

    @property
    def prior(self) -> InverseJacobianPrior:
        """The prior (the narrow component of the mixture)."""
        return self._prior

    @property
    def n_particles(self) -> int:
        """N."""
        return self._n

    @property
    def shape(self) -> tuple[int, int]:
        """``(m, d)``."""
        return (self._m, self._d)

    @property
    def sigma(self) -> float:
        """The motors' noise std (rad)."""
        return self._sigma

    @property
    def chi_noise(self) -> np.ndarray:
        """The POM delta's noise std per entry of ``chi_delta``, ``(d,)``."""
        return self._chi_noise.copy()

    @property
    def iterations(self) -> int:
        """Updates done since construction or the last :meth:`reset`."""
        return self._iterations

    @property
    def converged(self) -> bool:
        """The shared test of :mod:`ijpf_drake.core.convergence` passed."""
        return self._test.converged

    @property
    def last_update(self) -> FilterUpdate | None:
        """The record of the latest update (``None`` before the first)."""
        return self._last

    @property
    def particles(self) -> np.ndarray:
        """The current cloud's inverse Jacobians, a new ``(N, m, d)`` array (weights: :attr:`weights`)."""
        m, d = self._m, self._d
        return self._x[: m * d].T.reshape(self._n, m, d).copy()

    @property
    def weights(self) -> np.ndarray:
        """The normalised weights of :attr:`particles`, a new ``(N,)`` array."""
        return self._w.copy()

    def estimate(self) -> np.ndarray:
        """The estimate for control, a new ``(m, d)`` float64 array.

        The ``rho`` that minimises the posterior expected motion error ``E ||rho
        J - I||_F^2``, ``E[J]^T E[J J^T]^-1`` (``J = pinv(rho_i)``; for ``d > m``
        the minimiser of least norm,
        :func:`~ijpf_drake.core.forward.control_estimate`): the posterior mean of
        ``rho`` itself is ruled by the heavy tail that an uncertain weak direction
        gives an inverse (for a pose it misses the motions the hand can make by
        several times this estimate's error).
        """
        return self._estimate.copy()

    def posterior_mean(self) -> np.ndarray:
        """The posterior mean of ``rho``, a new ``(m, d)`` float64 array."""
        return self._mean[: self._m * self._d].reshape(self._m, self._d).copy()

    def _refresh_estimate(self) -> None:
        m, d = self._m, self._d
        mean = np.empty((d, m))
        second = np.empty((d, d))
        if not kernels.forward_moments(self._jacobians, self._w, m, d, mean, second):
            self._estimate = self.posterior_mean()
            return
        if d > m:
            self._estimate = control_estimate(mean, second)
            return
        ridge = 1e-12 * max(float(np.trace(second)), 1e-300) * np.eye(d)
        self._estimate = np.linalg.solve(second + ridge, mean).T

    def row_covariance(self) -> np.ndarray:
        """The posterior covariance of each row, a new ``(m, d, d)`` float64 array."""
        return self._blocks.copy()

    def noise_scale(self) -> np.ndarray:
        """The posterior mean of each entry's noise variance scale ``lambda_c``, ``(d,)``."""
        if not self._learn:
            return np.ones(self._d)
        return np.exp(self._x[self._m * self._d:]) @ self._w

    def noise_variance(self) -> np.ndarray:
        """The POM noise carried to the motors through the estimate, per motor, ``(m,)``:
        ``sigma^2 + sum_c rho_kc^2 lambda_c var_c`` (what active exploration weighs a move
        against)."""
        variance = self.noise_scale() * self._var_chi
        return (self._sigma2 + (self.estimate() ** 2) @ variance
                + np.einsum("kcc,c->k", self._blocks, variance))

    # ----------------------------------------------------------------- update

    def predictive(self, u) -> tuple[np.ndarray, np.ndarray]:
        """The posterior predictive of the POM move of a motor move ``u`` (m,): its mean
        ``(d,)`` and covariance ``(d, d)`` (the particles' spread plus the noise)."""
        u = np.asarray(u, dtype=np.float64)
        mean = np.empty(self._d)
        cov = np.empty((self._d, self._d))
        noise = np.empty((self._d, self._d))
        kernels.predict(self._x, self._jacobians, self._w, self._m, self._d, self._learn,
                        self._var_chi, self._sigma2, u, mean, cov, noise)
        return mean, cov + noise

    def update(self, u, chi_delta, *, weight: float = 1.0) -> FilterUpdate:
        """Fold in one move ``u`` (m,) and the POM delta ``chi_delta`` (d,) it caused.

        ``weight`` in (0, 1] is how many moves of the filter's noise this one counts
        as: its likelihood is raised to ``weight`` (a power likelihood), which is
        the likelihood of a POM delta whose noise variance is ``1 / weight`` times
        ``chi_noise^2`` (exactly in its residual term while the motors' ``sigma``
        is small against the POM's noise): the controller's ``refine_options:
        {weight: w}``.

        Returns:
            A :class:`~ijpf_drake.core.particle_filter.FilterUpdate`.

        Raises:
            ValueError: wrong shapes, non-finite values or a weight outside (0, 1].
        """
        if isinstance(weight, bool) or not isinstance(weight, (int, float, np.floating)) or not (
                0.0 < weight <= 1.0):
            raise ValueError(f"weight must be a number in (0, 1] (the move's share of a move "
                             f"of the filter's noise), got {weight!r}")
        u, chi = check_move(u, chi_delta, prior=self._prior)
        previous = self.estimate()
        residual = u - previous @ chi
        mean, cov = self.predictive(u)
        miss = chi - mean
        predictive = float(miss @ np.linalg.solve(cov, miss))
        ess, stages, proposed, accepted = self._fold(u, chi, float(weight))
        self._refresh_estimate()
        self._iterations += 1
        check = self._test.check(estimate=self.estimate(), row_covariance=self._blocks,
                                 predictive=predictive, dof=self._d)
        record = FilterUpdate(
            iteration=self._iterations,
            effective_sample_size=float(min(max(ess, 1.0), self._n)),
            spread=check.relative_spread,
            prediction_error=math.sqrt(float(residual @ residual)),
            mean_particle_error=math.sqrt(float(miss @ miss)),
            converged=check.converged,
            relative_spread=check.relative_spread,
            predictive=check.predictive,
            step_motor_std_rad=check.step_motor_std_rad,
            stages=stages,
            acceptance=(accepted / proposed) if proposed else None,
        )
        self._last = record
        return record

    def forget(self, factor: float) -> float:
        """Discount every move seen so far by ``factor`` in (0, 1]: a Jacobian that drifts.

        The posterior becomes ``prior * likelihood^factor`` of the moves so far (the
        exponential forgetting of the sufficient statistics, the usual stand-in for a
        random-walk transition of a static parameter: a memory of about ``1 / (1 -
        factor)`` moves), so the next moves can pull the estimate to where the
        Jacobian has gone. The likelihood is linear in the statistics, so the cloud is
        reweighted exactly, by ``likelihood_i^(factor - 1)``; where that leaves the
        effective sample size below its target, the cloud is resampled and moved
        against the discounted posterior. Returns the effective sample size after it
        (N where nothing was seen yet or ``factor`` is 1).

        Raises:
            ValueError: ``factor`` not a number in (0, 1].
        """
        if isinstance(factor, bool) or not isinstance(factor, (int, float, np.floating)) or not (
                0.0 < factor <= 1.0):
            raise ValueError(f"factor must be a number in (0, 1], got {factor!r}")
        if factor == 1.0 or self._st == 0.0:
            return float(self._n)
        common = (self._m, self._d, self._mu, self._inv_var, self._log_narrow, self._log_wide,
                  self._inv_c2, self._mixture, self._learn, self._log_lambda_max,
                  self._inv_noise_prior, self._var_chi, self._sigma2)
        d, m = self._d, self._m
        kernels.log_target(self._x, *common, self._scc, self._suc, self._suu, self._st,
                           self._inc)
        kernels.log_target(self._x, *common, np.zeros((d, d)), np.zeros((m, d)),
                           np.zeros((m, m)), 0.0, self._logt)
        self._inc -= self._logt  # each particle's log likelihood of the moves so far
        self._scc *= factor
        self._suc *= factor
        self._suu *= factor
        self._st *= factor
        ess = kernels.commit(self._x, self._log_w, self._inc, float(factor) - 1.0, self._w,
                             self._mean, self._blocks, d)
        if ess < self._ess_fraction * self._n:
            self._resample_move((self._scc, self._suc, self._suu, self._st))
            ess = kernels.commit(self._x, self._log_w, np.zeros(self._n), 0.0, self._w,
                                 self._mean, self._blocks, d)
        self._inc[:] = 0.0
        self._refresh_estimate()
        return float(ess)

    def _statistics(self, u: np.ndarray, chi: np.ndarray, phi: float):
        return (self._scc + phi * np.outer(chi, chi), self._suc + phi * np.outer(u, chi),
                self._suu + phi * np.outer(u, u), self._st + phi)

    def _fold(self, u: np.ndarray, chi: np.ndarray, weight: float = 1.0):
        """Fold one move in, its likelihood raised to ``weight``; returns (smallest ESS,
        stages, proposed, accepted).

        Leaves the normalised weights, the mean and the row covariances up to date.
        """
        x, log_w, inc = self._x, self._log_w, self._inc
        m, d = self._m, self._d
        target = self._ess_fraction * self._n

        def increment():  # each particle's log likelihood of the move, raised to weight
            kernels.increment(x, self._jacobians, m, d, self._learn, self._var_chi,
                              self._sigma2, u, chi, inc)
            if weight != 1.0:
                inc[:] *= weight

        increment()
        phi = 0.0
        smallest = float(self._n)
        stages = proposed = accepted = 0
        while True:
            remaining = 1.0 - phi
            ess = kernels.ess_after(log_w, inc, remaining)
            if ess >= target:
                kernels.commit(x, log_w, inc, remaining, self._w, self._mean, self._blocks, d)
                smallest = min(smallest, ess)
                break
            # A move the cloud cannot follow in _MAX_STAGES stages (its Metropolis moves
            # no longer spread it) is folded in whole: the ESS this costs is reported.
            last = stages + 1 >= _MAX_STAGES
            delta = remaining if last else self._bisect(log_w, inc, remaining, target)
            smallest = min(smallest, kernels.commit(x, log_w, inc, delta, self._w, self._mean,
                                                    self._blocks, d))
            phi = 1.0 if last else min(1.0, phi + delta)
            stages += 1
            proposed_now, accepted_now = self._resample_move(
                self._statistics(u, chi, weight * phi))
            proposed += proposed_now
            accepted += accepted_now
            if phi >= 1.0:  # the move is in (folded whole, or by rounding): refresh the moments
                inc[:] = 0.0
            else:
                increment()
        self._scc += weight * np.outer(chi, chi)
        self._suc += weight * np.outer(u, chi)
        self._suu += weight * np.outer(u, u)
        self._st += weight
        return smallest, stages, proposed, accepted

    @staticmethod
    def _bisect(log_w, inc, remaining: float, target: float) -> float:
        """The largest exponent in (0, remaining) whose ESS is at least ``target`` (bisection
        in ``log delta``; the lower end, whose ESS is at least the target, is returned)."""
        low = math.log(_SMALLEST_EXPONENT)
        high = math.log(remaining)
        if kernels.ess_after(log_w, inc, _SMALLEST_EXPONENT) < target:
            return _SMALLEST_EXPONENT
        for _ in range(_BISECTION_STEPS):
            middle = 0.5 * (low + high)
            if kernels.ess_after(log_w, inc, math.exp(middle)) >= target:
                low = middle
            else:
                high = middle
        return math.exp(low)

    def _forward_cloud(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The weighted mean and covariance of the cloud read as ``y = (J, log lambda)``
        (:func:`~ijpf_drake.core._tempered_kernels.metropolis_mixture`'s coordinates, from the
        cached forward Jacobians; a singular particle weighs nothing) and the proposal's floor
        there."""
        m, d = self._m, self._d
        jacobians = self._jacobians
        usable = ~np.isnan(jacobians[0])
        w = np.where(usable, self._w, 0.0)
        w /= w.sum()
        y = np.concatenate([np.where(usable, jacobians, 0.0), self._x[m * d:]])
        centre = y @ w
        cov = np.empty((self._size, self._size))
        kernels.full_covariance(y, w, centre, cov)
        if self._forward_floor is None:  # a millionth of the prior mean's J per task row
            rows = (np.linalg.pinv(np.asarray(self._prior.mean)) ** 2).mean(axis=1)
            self._forward_floor = np.concatenate([1e-12 * np.repeat(rows, m),
                                                  np.full(self._size - m * d, 1e-12)])
        return centre, cov, self._forward_floor

    def _log_target_forward(self, jacobian: np.ndarray, log_lambda: np.ndarray, statistics):
        """The log target in ``J`` (d, m) at the noise scales ``log_lambda`` (the filter's
        up to a constant, times ``|det drho/dJ| = det(J^T J)^-d``), its gradient (d, m) and
        Gauss-Newton Hessian (d m, d m); None where ``J`` has no full column rank."""
        m, d = self._m, self._d
        scc, suc, suu, st = statistics
        if not np.isfinite(jacobian).all():
            return None
        gram = jacobian.T @ jacobian
        sign, log_det_gram = np.linalg.slogdet(gram)
        noise = self._sigma2 * jacobian @ jacobian.T + np.diag(np.exp(log_lambda) * self._var_chi)
        noise_sign, log_det_noise = np.linalg.slogdet(noise)
        if sign <= 0 or noise_sign <= 0 or not np.isfinite(log_det_gram + log_det_noise):
            return None
        rho = np.linalg.solve(gram, jacobian.T)
        inverse_noise = np.linalg.inv(noise)
        residual = scc - jacobian @ suc - suc.T @ jacobian.T + jacobian @ suu @ jacobian.T
        value = (-0.5 * float(np.sum(inverse_noise * residual)) - 0.5 * st * log_det_noise
                 - d * log_det_gram)
        # The prior of each row: its two components, weighted by their responsibilities.
        quad = (((rho.reshape(-1) - self._mu) ** 2) * self._inv_var).reshape(m, d).sum(axis=1)
        narrow = self._log_narrow - 0.5 * quad
        wide = self._log_wide - 0.5 * quad * self._inv_c2
        value += float(np.logaddexp(narrow, wide).sum())
        if not np.isfinite(value):
            return None
        share = np.exp(narrow - np.logaddexp(narrow, wide))
        precision = (np.repeat(share + (1.0 - share) * self._inv_c2, d) * self._inv_var)
        linear = pinv_derivative(jacobian, rho)
        gradient = (inverse_noise @ (suc.T - jacobian @ suu) - 2.0 * d * rho.T
                    - (linear.T @ (precision * (rho.reshape(-1) - self._mu))).reshape(d, m))
        hessian = np.kron(inverse_noise, suu) + linear.T @ (precision[:, np.newaxis] * linear)
        return value, gradient, hessian

    def _laplace(self, statistics, starts, log_lambda):
        """The Laplace approximation in ``J`` of the target of ``statistics`` at the noise
        scales ``log_lambda`` (the cloud's mean): the mode (d m,) by Gauss-Newton with step
        halving from the best of ``starts`` and the inverse of its Gauss-Newton Hessian;
        None if no start has a finite target."""
        m, d = self._m, self._d
        best = None
        for start in starts:
            at = self._log_target_forward(start, log_lambda, statistics)
            if at is not None and np.isfinite(at[0]) and (best is None or at[0] > best[1][0]):
                best = (start, at)
        if best is None:
            return None
        jacobian, (value, gradient, hessian) = best
        for _ in range(_LAPLACE_STEPS):
            try:
                step = np.linalg.solve(hessian, gradient.reshape(-1)).reshape(d, m)
            except np.linalg.LinAlgError:
                break
            for _ in range(_LAPLACE_HALVINGS):
                trial = self._log_target_forward(jacobian + step, log_lambda, statistics)
                if trial is not None and trial[0] >= value:
                    break
                step = 0.5 * step
            else:
                break
            jacobian = jacobian + step
            value, gradient, hessian = trial
            if np.abs(step).max() <= 1e-8 * np.abs(jacobian).max():
                break
        try:
            covariance = np.linalg.inv(hessian)
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(covariance).all():
            return None
        return jacobian.reshape(-1).copy(), 0.5 * (covariance + covariance.T)

    def _forward_components(self, statistics, starts, centre, cov, floor):
        """The Gaussians in ``(J, log lambda)`` of
        :func:`~ijpf_drake.core._tempered_kernels.metropolis_mixture`: the cloud's
        (``centre``, ``cov``) and, where :meth:`_laplace` finds one, the Laplace
        approximation of the target in ``J`` with the cloud's ``log lambda``; their centres
        (K, D), roots (K, D, D) and the roots' inverses, all inflated ``1.2^2``."""
        count = self._m * self._d
        centres = [centre]
        covariances = [cov]
        log_lambda = centre[count:] if self._learn else np.zeros(self._d)
        laplace = self._laplace(statistics, starts, log_lambda)
        if laplace is not None:
            mode, covariance = laplace
            joint = np.zeros_like(cov)
            joint[:count, :count] = covariance
            joint[count:, count:] = cov[count:, count:]
            centres.append(np.concatenate([mode, centre[count:]]))
            covariances.append(joint)
        roots = np.array([_cholesky(_PROPOSAL_INFLATION**2 * c, floor) for c in covariances])
        return np.array(centres), roots, np.linalg.inv(roots)

    def _resample_move(self, statistics) -> tuple[int, int]:
        """Resample by the weights and move every particle ``move_steps`` times against the
        posterior of ``statistics``; the weights and the mean must be current.

        For ``d > m`` the independence step proposes from an even mixture of the prior,
        the cloud's Gaussian in ``rho``, its Gaussian in ``(J, log lambda)`` and the
        Laplace approximation of the target in ``J``
        (:func:`~ijpf_drake.core._tempered_kernels.metropolis_mixture`)."""
        x = self._x
        centre = self._mean.copy()
        cov = np.empty((self._size, self._size))
        kernels.full_covariance(x, self._w, centre, cov)
        root = _cholesky(_PROPOSAL_INFLATION**2 * cov, self._floor)
        root_inverse = np.linalg.inv(root)
        walk = _cholesky((2.38**2 / self._size) * cov, self._floor)
        if self._d > self._m:
            forward_centre, forward_cov, forward_floor = self._forward_cloud()
            starts = [forward_centre[: self._m * self._d].reshape(self._d, self._m)]
        kernels.systematic(self._w, float(self._rng.random()), self._ancestors)
        kernels.gather(x, self._ancestors, self._spare)
        self._log_w[...] = 0.0
        scc, suc, suu, st = statistics
        common = (self._m, self._d, self._mu, self._inv_var, self._log_narrow, self._log_wide,
                  self._inv_c2, self._mixture, self._learn, self._log_lambda_max,
                  self._inv_noise_prior, self._var_chi, self._sigma2, scc, suc, suu, st)
        kernels.log_target(x, *common, self._logt)
        driven = self._data_driven(suc, suu)
        if self._d > self._m:
            if driven is not None and np.abs(driven[3]).max() < 1e-8:
                starts.append(driven[0])
            forward = self._forward_components(statistics, starts, forward_centre, forward_cov,
                                               forward_floor)
        accepted = 0
        for step in range(self._move_steps):
            seed = int(self._rng.integers(0, 2**62))
            if self._d > self._m:  # the data-driven step, the mixture, a random walk, ...
                kind = step % 3
                if kind == 0 and driven is not None:
                    accepted += kernels.metropolis_forward(
                        x, self._logt, *common, *driven, seed, self._accepted)
                elif kind == 2:
                    accepted += kernels.metropolis(x, self._logt, *common, False, centre, walk,
                                                   root_inverse, seed, self._accepted)
                else:
                    accepted += kernels.metropolis_mixture(
                        x, self._logt, *common, self._defensive_fraction,
                        self._defensive_scale, self._prior_constant, centre, root,
                        root_inverse, *forward, seed, self._accepted)
                continue
            if driven is not None and step % 2 == 0:
                accepted += kernels.metropolis_forward(
                    x, self._logt, *common, *driven, seed, self._accepted)
                continue
            independent = step == (1 if driven is not None else 0)
            accepted += kernels.metropolis(
                x, self._logt, *common, independent, centre, root if independent else walk,
                root_inverse, seed, self._accepted)
        kernels.fill_jacobians(x, self._m, self._d, self._jacobians)
        return self._move_steps * self._n, accepted

    def _data_driven(self, suc: np.ndarray, suu: np.ndarray):
        """The arguments ``centre, root, partial, keep`` of
        :func:`~ijpf_drake.core._tempered_kernels.metropolis_forward`: the least-squares
        forward Jacobian (d, m) and a root of ``suu^-1`` (m, m, lower triangular), or
        None while too few moves make ``suu`` invertible; for ``d > m`` from the first
        move on, with ``suu^+`` (``root`` full) and the projector ``keep`` onto the motor
        moves not seen yet."""
        if self._d > self._m:
            values, vectors = np.linalg.eigh(0.5 * (suu + suu.T))
            seen = values > 1e-12 * max(float(values.max()), 0.0)
            if not seen.any() or not np.isfinite(values).all():
                return None
            basis = vectors[:, seen]
            root = np.zeros((self._m, self._m))
            root[:, : basis.shape[1]] = basis / np.sqrt(values[seen])
            inverse = root @ root.T
            keep = np.eye(self._m) - basis @ basis.T
            return np.ascontiguousarray(suc.T @ inverse), root, True, keep
        try:
            inverse = np.linalg.inv(suu)
            root = np.linalg.cholesky(0.5 * (inverse + inverse.T))
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(root).all() or np.linalg.cond(suu) > 1e12:
            return None
        return np.ascontiguousarray(suc.T @ inverse), root, False, self._no_keep
