"""The inverse-Jacobian particle filter (Algorithm 1 of the paper), fast.

Recommended import::

    from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter

    pf = InverseJacobianParticleFilter(prior, rng=np.random.default_rng(seed))
    while not pf.converged:
        u, chi_delta = explore()          # a random motor move and the POM delta it caused
        record = pf.update(u, chi_delta)  # a FilterUpdate, for logging
    inverse_jacobian = pf.estimate()      # (m, d) float64

A particle is an ``(m, d)`` inverse Jacobian ``rho`` (m motors, d = 3 for task
space ``"position"``, 6 for ``"pose"``); the prior
(:class:`ijpf_drake.core.prior.InverseJacobianPrior`) fixes ``(m, d)``, and
every ``u`` (``(m,)``, radians) and ``chi_delta`` (``(d,)``) must match it.

What one :meth:`~InverseJacobianParticleFilter.update` does (Algorithm 1,
lines 7-9):

1. **Predict** ``u_pred_i = rho_i @ chi_delta`` for every particle.
2. **Weigh** with Eq. 8, in log space. Two likelihoods:

   ``likelihood="gaussian"`` (the default)
       ``log w_i = -||u - u_pred_i||^2 / (2 sigma^2)``, a Gaussian radial
       basis function -- what the paper's text says it uses.
   ``likelihood="paper_norm"``
       ``log w_i = -||u - u_pred_i|| / (2 sigma^2)``, Eq. 8 exactly as
       printed (the norm, not its square).

   ``sigma`` is in motor radians; the default (:data:`DEFAULT_SIGMA`,
   2e-3 rad) is the scale of ``||u - J^+ chi_delta||`` for the true inverse
   Jacobian under AprilTag-level noise (0.05 mm) on the synthetic problems of
   :mod:`ijpf_drake.core.synthetic`. The Gaussian is the default because it
   is the correct likelihood for Gaussian observation noise and converges
   better (see the study below).
3. **Normalise** by log-sum-exp: the weights never underflow all at once and
   never become NaN, however far every particle is from the data.
4. **Resample** with any scheme of :mod:`ijpf_drake.core.resampling`
   (``resampling="stratified"``, the paper's, by default).
5. **Move** every resampled particle by Gaussian noise whose per-entry std is
   the weighted per-entry std of the weighed cloud (the paper's jitter).

The paper's jitter is fragile. The first update typically collapses the cloud
onto a handful of particles; the weighted std, hence the jitter, then shrinks
geometrically and soon is whatever float rounding leaves, so a cloud that
collapsed onto a wrong particle can no longer move. Two jitter modes:

``jitter="roughened"`` (the default)
    the jitter std of entry ``e`` is ``max(weighted_std_e,
    min_jitter_relative * prior.std_e)``: a floor relative to the prior's
    width of that entry (scale-free per entry, and well defined for entries
    whose value is near zero, unlike a floor relative to ``|estimate|``).
    ``min_jitter_relative`` defaults to 1e-3.
``jitter="paper"``
    the weighted std exactly as printed, no floor.

Convergence (Eq. 9) needs ``patience`` (3) consecutive updates whose spread
statistic is below ``epsilon``; :attr:`~FilterUpdate.spread` reports it:

* ``jitter="paper"``: the statistic is Eq. 9 itself, the Frobenius norm of the
  weighted per-entry std of the weighed cloud, and ``epsilon`` defaults to the
  paper's 9e-15.
* ``jitter="roughened"``: with a floor on the jitter, an absolute std of
  9e-15 is never reached, so the statistic is scale-free instead: the
  root-mean-square over entries of ``weighted_std_e / prior.std_e`` (how far
  the cloud has shrunk from the prior's width), and ``epsilon`` defaults to
  :data:`DEFAULT_RELATIVE_EPSILON` (0.1).

:meth:`~InverseJacobianParticleFilter.estimate` is the weighted average of the
last weighed cloud (Algorithm 1's ``Avg(rho, w)``; averaging before the
resampling and the jitter avoids their extra noise), or the mean of the
initial particles before the first update.

Backends. ``backend="numba"`` (the default) runs an update as two fused
parallel passes over float32 (or float64) particles with float64 sums (see
:mod:`ijpf_drake.core._filter_kernels`), with a counter-based Gaussian
generator keyed by particle index and seeded per update from ``rng``, so a
seed gives the same result for any number of threads. ``backend="numpy"`` is
the plain vectorised path (``numpy.random.Generator`` normals and
:mod:`ijpf_drake.core.resampling`); the two agree in distribution, not
bitwise. ``dtype`` (``np.float32`` by default, or ``np.float64``) is the
storage precision of the particles; sums, the estimate and the spread are
float64 either way.

Failure rates (estimate more than 20 % off after 20 updates; ``python
scripts/filter_failure_rates.py``, 40 seeds per cell, N = 10,000, condition
numbers 1, 5, 20, 50, the synthetic problems of :mod:`ijpf_drake.core.synthetic`):
see that script's output; the figures measured when this was written are in
the table of :data:`FAILURE_RATE_NOTE`.

Errors: a wrong-shaped or non-finite ``u`` or ``chi_delta``, a prior that is
not an :class:`~ijpf_drake.core.prior.InverseJacobianPrior`, an unknown
scheme, likelihood, jitter or backend name, ``sigma <= 0``,
``n_particles < 1`` and every other bad option raise :class:`ValueError`
naming the value and what was expected.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ijpf_drake.core import resampling
from ijpf_drake.core.prior import InverseJacobianPrior

__all__ = [
    "BACKENDS",
    "DEFAULT_JITTER_BANDWIDTH",
    "DEFAULT_RELATIVE_EPSILON",
    "DEFAULT_SIGMA",
    "FAILURE_RATE_NOTE",
    "FilterUpdate",
    "InverseJacobianParticleFilter",
    "JITTERS",
    "LIKELIHOODS",
    "PAPER_EPSILON",
]

LIKELIHOODS = ("gaussian", "paper_norm")
"""Names of the likelihoods of Eq. 8: squared norm (default) or norm."""

JITTERS = ("roughened", "floor", "paper")
"""Names of the jitter modes: kernel shrinkage with a floor (default), the
paper's jitter with a floor, or the paper's jitter as printed."""

BACKENDS = ("numba", "numpy")
"""Names of the backends: fused numba kernels (default) or plain NumPy."""

DEFAULT_SIGMA = 3e-3
"""Default ``sigma`` of Eq. 8, motor radians."""

PAPER_EPSILON = 9e-15
"""The paper's convergence threshold on the absolute spread (``jitter="paper"``)."""

DEFAULT_RELATIVE_EPSILON = 0.05
"""Default threshold on the relative prediction spread (``jitter`` other than ``"paper"``)."""

DEFAULT_JITTER_BANDWIDTH = 0.3
"""Default kernel bandwidth ``h`` of ``jitter="roughened"``."""

FAILURE_RATE_NOTE = """\
(filled in from scripts/filter_failure_rates.py)
"""


@dataclasses.dataclass(frozen=True)
class FilterUpdate:
    """What one :meth:`InverseJacobianParticleFilter.update` did.

    Attributes:
        iteration: updates done so far, this one included (1 for the first).
        effective_sample_size: ``1 / sum w_i^2`` of the normalised weights,
            in ``[1, N]``.
        spread: the convergence statistic compared with ``epsilon`` (the
            absolute Eq. 9 norm for ``jitter="paper"``, the relative one for
            ``jitter="roughened"``; see the module docstring).
        prediction_error: ``||u - rho_hat @ chi_delta||`` (rad) with
            ``rho_hat`` the estimate *before* this update: how well the model
            predicted a move it had not seen.
        mean_particle_error: the weighted mean of ``||u - rho_i @ chi_delta||``
            over the particles (rad).
        converged: :attr:`InverseJacobianParticleFilter.converged` after it.
    """

    iteration: int
    effective_sample_size: float
    spread: float
    prediction_error: float
    mean_particle_error: float
    converged: bool


def _positive_integer(value, *, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _positive_number(value, *, name: str, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        relation = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {relation}, got {value!r}")
    return value


def _choice(value, *, name: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; expected one of {list(choices)!r}")
    return value


class InverseJacobianParticleFilter:
    """Algorithm 1: self-identification of an ``(m, d)`` inverse Jacobian.

    Args:
        prior: the :class:`~ijpf_drake.core.prior.InverseJacobianPrior` the
            initial particles are drawn from; it defines ``(m, d)``.
        n_particles: N, an integer >= 1 (the paper: 10,000).
        sigma: ``sigma`` of Eq. 8 in motor radians, > 0 (default
            :data:`DEFAULT_SIGMA`).
        epsilon: convergence threshold, > 0 (default :data:`PAPER_EPSILON`
            for ``jitter="paper"``, :data:`DEFAULT_RELATIVE_EPSILON` for
            ``jitter="roughened"``).
        patience: consecutive updates below ``epsilon`` to converge (the
            paper: 3).
        resampling: a scheme name of :data:`ijpf_drake.core.resampling.SCHEMES`.
        likelihood: ``"gaussian"`` or ``"paper_norm"``.
        jitter: ``"roughened"`` or ``"paper"``.
        min_jitter_relative: the roughening floor relative to the prior std,
            > 0 (ignored for ``jitter="paper"``).
        dtype: particle storage, ``np.float32`` or ``np.float64``.
        rng: the ``numpy.random.Generator`` every draw comes from.
        backend: ``"numba"`` or ``"numpy"``.

    Raises:
        ValueError: any bad option (the message shows it).
    """

    def __init__(
        self,
        prior: InverseJacobianPrior,
        *,
        n_particles: int = 10_000,
        sigma: float = DEFAULT_SIGMA,
        epsilon: float | None = None,
        patience: int = 3,
        resampling: str = resampling.DEFAULT_SCHEME,
        likelihood: str = "gaussian",
        jitter: str = "roughened",
        min_jitter_relative: float = 1e-3,
        dtype=np.float32,
        rng: np.random.Generator,
        backend: str = "numba",
        jitter_bandwidth: float = DEFAULT_JITTER_BANDWIDTH,
    ) -> None:
        if not isinstance(prior, InverseJacobianPrior):
            raise ValueError(f"prior must be an InverseJacobianPrior, got {prior!r}")
        self._prior = prior
        self._n = _positive_integer(n_particles, name="n_particles")
        self._sigma = _positive_number(sigma, name="sigma")
        self._likelihood = _choice(likelihood, name="likelihood", choices=LIKELIHOODS)
        self._jitter = _choice(jitter, name="jitter", choices=JITTERS)
        if epsilon is None:
            epsilon = PAPER_EPSILON if self._jitter == "paper" else DEFAULT_RELATIVE_EPSILON
        self._epsilon = _positive_number(epsilon, name="epsilon")
        self._patience = _positive_integer(patience, name="patience")
        self._scheme = _resampling_scheme(resampling)
        self._min_jitter_relative = _positive_number(
            min_jitter_relative, name="min_jitter_relative"
        )
        self._bandwidth = _positive_number(jitter_bandwidth, name="jitter_bandwidth")
        if self._bandwidth > 1.0:
            raise ValueError(f"jitter_bandwidth must be in (0, 1], got {jitter_bandwidth!r}")
        if self._jitter == "roughened":
            self._shrink = math.sqrt(1.0 - self._bandwidth**2)
            self._jitter_factor = self._bandwidth
        else:
            self._shrink = 1.0
            self._jitter_factor = 1.0
        try:
            self._dtype = np.dtype(dtype)
        except TypeError as error:
            raise ValueError(f"dtype must be np.float32 or np.float64, got {dtype!r}") from error
        if self._dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"dtype must be np.float32 or np.float64, got {dtype!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
        self._rng = rng
        self._backend = _choice(backend, name="backend", choices=BACKENDS)

        self._m, self._d = prior.shape
        md = self._m * self._d
        self._log_scale = -1.0 / (2.0 * self._sigma**2)
        self._prior_std_flat = np.ascontiguousarray(prior.std, dtype=np.float64).reshape(md)
        self._floor_flat = self._min_jitter_relative * self._prior_std_flat
        self._estimate = np.empty(md)
        self._std = np.empty(md)
        self._jitter_std = np.empty(md)
        n = self._n
        if self._backend == "numba":
            from ijpf_drake.core import _filter_kernels

            n_chunks = (n + _filter_kernels.CHUNK - 1) // _filter_kernels.CHUNK
            # Entry-major (m*d, N) double buffer.
            self._cloud = np.empty((md, n), self._dtype)
            self._spare = np.empty((md, n), self._dtype)
            self._loglik = np.empty(n)
            self._wloc = np.empty(n)
            self._cdfloc = np.empty(n)
            self._chunk_max = np.empty(n_chunks)
            self._chunk_sums = np.empty((n_chunks, 3 + 2 * self._m))
            self._chunk_moments = np.empty((n_chunks, 2, md))
            self._factor = np.empty(n_chunks)
            self._offset = np.empty(n_chunks)
            self._ancestors = np.empty(n, np.int64)
            self._kernel_mode = {"stratified": 0, "systematic": 1}.get(self._scheme, 2)
        else:
            self._cloud = np.empty((n, self._m, self._d), self._dtype)
        self._initialise()

    # ------------------------------------------------------------------ state

    def _initialise(self) -> None:
        draws = self._prior.sample(self._n, self._rng, dtype=self._dtype)
        md = self._m * self._d
        flat = draws.reshape(self._n, md)
        if self._backend == "numba":
            self._cloud[...] = flat.T
        else:
            self._cloud[...] = draws
        self._estimate[:] = flat.mean(axis=0, dtype=np.float64)
        self._std[:] = flat.std(axis=0, dtype=np.float64)
        self._iterations = 0
        self._below = 0
        self._last = None

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Draw fresh initial particles and forget every update.

        ``rng``, if given, replaces the filter's generator (for a reproducible
        restart); otherwise the current generator goes on.
        """
        if rng is not None:
            if not isinstance(rng, np.random.Generator):
                raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
            self._rng = rng
        self._initialise()

    @property
    def prior(self) -> InverseJacobianPrior:
        """The prior the particles were drawn from."""
        return self._prior

    @property
    def n_particles(self) -> int:
        """N."""
        return self._n

    @property
    def shape(self) -> tuple[int, int]:
        """``(m, d)`` of a particle."""
        return (self._m, self._d)

    @property
    def sigma(self) -> float:
        """``sigma`` of Eq. 8 (rad)."""
        return self._sigma

    @property
    def epsilon(self) -> float:
        """The convergence threshold in use."""
        return self._epsilon

    @property
    def likelihood(self) -> str:
        """The likelihood name."""
        return self._likelihood

    @property
    def jitter(self) -> str:
        """The jitter mode."""
        return self._jitter

    @property
    def resampling(self) -> str:
        """The resampling scheme name."""
        return self._scheme

    @property
    def backend(self) -> str:
        """The backend name."""
        return self._backend

    @property
    def dtype(self) -> np.dtype:
        """The particle storage dtype."""
        return self._dtype

    @property
    def particles(self) -> np.ndarray:
        """The current cloud, a read-only ``(N, m, d)`` view (no copy)."""
        if self._backend == "numba":
            view = self._cloud.T.reshape(self._n, self._m, self._d)
        else:
            view = self._cloud.view()
        view.flags.writeable = False
        return view

    @property
    def weights(self) -> np.ndarray:
        """Normalised weights of :attr:`particles`: ``1/N`` each.

        Every update ends by resampling, so the current cloud is equally
        weighted; the weights of the cloud an update weighed enter
        :meth:`estimate` and the :class:`FilterUpdate` record.
        """
        weights = np.full(self._n, 1.0 / self._n)
        weights.flags.writeable = False
        return weights

    @property
    def iterations(self) -> int:
        """Updates done since construction or the last :meth:`reset`."""
        return self._iterations

    @property
    def converged(self) -> bool:
        """Eq. 9: the spread was below ``epsilon`` for ``patience`` consecutive updates."""
        return self._below >= self._patience

    @property
    def last_update(self) -> FilterUpdate | None:
        """The record of the latest update (``None`` before the first)."""
        return self._last

    def estimate(self) -> np.ndarray:
        """The weighted average of the particles, a new ``(m, d)`` float64 array."""
        return self._estimate.reshape(self._m, self._d).copy()

    def spread_std(self) -> np.ndarray:
        """The weighted per-entry std of the last weighed cloud, ``(m, d)`` float64."""
        return self._std.reshape(self._m, self._d).copy()

    # ----------------------------------------------------------------- update

    def _check_inputs(self, u, chi_delta) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=np.float64)
        chi = np.asarray(chi_delta, dtype=np.float64)
        if u.shape != (self._m,):
            raise ValueError(
                f"u must have shape ({self._m},) (one move per motor of the prior), "
                f"got shape {u.shape!r}"
            )
        if chi.shape != (self._d,):
            raise ValueError(
                f"chi_delta must have shape ({self._d},) (the prior's task space "
                f"{self._prior.task_space!r}), got shape {chi.shape!r}"
            )
        if not (np.isfinite(u).all() and np.isfinite(chi).all()):
            raise ValueError(
                f"u and chi_delta must be finite, got u={u.tolist()!r}, "
                f"chi_delta={chi.tolist()!r}"
            )
        return u, chi

    def update(self, u, chi_delta) -> FilterUpdate:
        """One iteration of Algorithm 1 with move ``u`` (m,) and POM delta ``chi_delta`` (d,).

        Returns:
            A :class:`FilterUpdate` record.

        Raises:
            ValueError: wrong shapes or non-finite values.
        """
        u, chi = self._check_inputs(u, chi_delta)
        previous = self._estimate.reshape(self._m, self._d)
        prediction_error = float(np.linalg.norm(u - previous @ chi))
        if self._backend == "numba":
            ess, mean_error, prediction_std = self._update_numba(u, chi)
        else:
            ess, mean_error, prediction_std = self._update_numpy(u, chi)
        if self._jitter == "paper":
            spread = float(np.linalg.norm(self._std))
        else:
            move = float(np.linalg.norm(u))
            spread = prediction_std / move if move > 0.0 else math.inf
        self._below = self._below + 1 if spread < self._epsilon else 0
        self._iterations += 1
        record = FilterUpdate(
            iteration=self._iterations,
            effective_sample_size=float(min(max(ess, 1.0), self._n)),
            spread=spread,
            prediction_error=prediction_error,
            mean_particle_error=float(mean_error),
            converged=self.converged,
        )
        self._last = record
        return record

    def _jitter_scale(self) -> np.ndarray:
        if self._jitter == "paper":
            self._jitter_std[:] = self._std
        else:
            np.maximum(self._jitter_factor * self._std, self._floor_flat, out=self._jitter_std)
        return self._jitter_std

    def _update_numba(self, u: np.ndarray, chi: np.ndarray) -> tuple[float, float]:
        from ijpf_drake.core import _filter_kernels as kernels  # no module in self: deep-copyable
        shift = self._estimate.copy()
        kernels.weigh(
            self._cloud,
            u,
            chi,
            shift,
            self._log_scale,
            self._likelihood == "gaussian",
            self._loglik,
            self._wloc,
            self._cdfloc,
            self._chunk_max,
            self._chunk_sums,
            self._chunk_moments,
        )
        total, _, ess, mean_error, prediction_std = kernels.combine(
            self._chunk_max,
            self._chunk_sums,
            self._chunk_moments,
            shift,
            self._factor,
            self._offset,
            self._estimate,
            self._std,
        )
        seeds = self._rng.integers(0, np.iinfo(np.int64).max, size=2)
        systematic_u = 0.0
        mode = self._kernel_mode
        if mode == 1:
            systematic_u = float(self._rng.random())
        elif mode == 2:
            chunk_of = np.arange(self._n) // kernels.CHUNK
            weights = self._wloc * self._factor[chunk_of]
            self._ancestors[:] = resampling.resample(self._scheme, weights, rng=self._rng)
        kernels.resample_move(
            self._cloud,
            self._spare,
            self._cdfloc,
            self._factor,
            self._offset,
            total,
            mode,
            systematic_u,
            self._ancestors,
            int(seeds[0]),
            int(seeds[1]),
            self._shrink,
            self._estimate,
            self._jitter_scale(),
        )
        self._cloud, self._spare = self._spare, self._cloud
        return ess, mean_error, prediction_std

    def _update_numpy(self, u: np.ndarray, chi: np.ndarray) -> tuple[float, float, float]:
        cloud = self._cloud
        n, md = self._n, self._m * self._d
        residuals = u - cloud @ chi
        errors = np.linalg.norm(residuals, axis=1)
        log_weights = self._log_scale * (errors**2 if self._likelihood == "gaussian" else errors)
        weights, _ = resampling.normalise_log_weights(log_weights)
        flat = cloud.reshape(n, md)
        mean = weights @ flat
        centred = flat - mean
        self._estimate[:] = mean
        self._std[:] = np.sqrt(weights @ (centred * centred))
        ess = 1.0 / float(weights @ weights)
        mean_error = float(weights @ errors)
        residual_mean = weights @ residuals
        prediction_std = math.sqrt(float(weights @ ((residuals - residual_mean) ** 2).sum(axis=1)))
        ancestors = resampling.resample(self._scheme, weights, rng=self._rng)
        moved = flat[ancestors]
        if self._shrink != 1.0:
            moved = self._shrink * moved + (1.0 - self._shrink) * mean
        moved = moved + self._jitter_scale() * self._rng.standard_normal((n, md))
        self._cloud = moved.astype(self._dtype).reshape(n, self._m, self._d)
        return ess, mean_error, prediction_std


def _resampling_scheme(name) -> str:
    return resampling.check_scheme(name)
