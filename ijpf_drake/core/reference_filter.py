"""A straightforward reference implementation of the particle filter.

Recommended import::

    from ijpf_drake.core.reference_filter import ReferenceParticleFilter

:class:`ReferenceParticleFilter` is Algorithm 1 written the way a user would
write it first: float64 NumPy for the prediction and the weights, and
``filterpy.monte_carlo.stratified_resample`` (a Python ``while`` loop) for the
resampling. It has two uses:

* the baseline of ``ijpf bench filter``, which reports the speed-up of
  :class:`~ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`
  over it side by side;
* with ``loops=True``, a slow, obviously correct version for the tests: the
  prediction, the weights, the weighted moments and the move are explicit
  Python loops over particles and entries (use a small N).

It implements the same options as the fast filter (``likelihood``,
``jitter``, ``sigma``, ``min_jitter_relative``, ``jitter_bandwidth``,
``weighting``) with the same meaning, but only stratified resampling, only float64, and no
convergence test. Its random numbers come from the ``rng`` it is given:
filterpy draws its stratified uniforms from the global ``numpy.random``
state, so they are supplied here through a local copy of filterpy's
algorithm fed by ``rng`` when ``use_filterpy=False`` (the default for the
tests), and filterpy itself is called only by the benchmark. When filterpy is
not installed the local copy is used and :attr:`resampler` says so.
"""

from __future__ import annotations

import math

import numpy as np

from ijpf_drake.core.prior import InverseJacobianPrior

__all__ = ["ReferenceParticleFilter", "stratified_resample_loop"]


def stratified_resample_loop(weights: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """filterpy's ``stratified_resample`` with the uniforms passed in.

    ``weights`` must be normalised; ``uniforms`` are N values in [0, 1).
    """
    n = len(weights)
    positions = (uniforms + np.arange(n)) / n
    indexes = np.zeros(n, dtype=np.int64)
    cumulative_sum = np.cumsum(weights)
    cumulative_sum[-1] = 1.0
    i, j = 0, 0
    while i < n:
        if positions[i] < cumulative_sum[j]:
            indexes[i] = j
            i += 1
        else:
            j += 1
    return indexes


class ReferenceParticleFilter:
    """The reference filter; see the module docstring.

    Args:
        prior: the prior; defines ``(m, d)``.
        n_particles: N >= 1.
        sigma, likelihood, jitter, min_jitter_relative, jitter_bandwidth,
            weighting: as for
            :class:`~ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`
            (``weighting=None``: ``"per_motor"`` for the Gaussian likelihood,
            ``"joint"`` for the norm).
        rng: the generator for every draw.
        loops: explicit Python loops everywhere (slow; for the tests).
        use_filterpy: resample with filterpy's own function (global
            ``numpy.random`` uniforms, not reproducible); for the benchmark.

    Raises:
        ValueError: a bad option.
    """

    def __init__(
        self,
        prior: InverseJacobianPrior,
        *,
        n_particles: int = 10_000,
        sigma: float = 3e-3,
        likelihood: str = "gaussian",
        jitter: str = "roughened",
        min_jitter_relative: float = 1e-3,
        jitter_bandwidth: float = 0.3,
        rng: np.random.Generator,
        loops: bool = False,
        use_filterpy: bool = False,
        weighting: str | None = None,
    ) -> None:
        if not isinstance(prior, InverseJacobianPrior):
            raise ValueError(f"prior must be an InverseJacobianPrior, got {prior!r}")
        if isinstance(n_particles, bool) or not isinstance(n_particles, (int, np.integer)) or n_particles < 1:
            raise ValueError(f"n_particles must be an integer >= 1, got {n_particles!r}")
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma must be finite and > 0, got {sigma!r}")
        if likelihood not in ("gaussian", "paper_norm"):
            raise ValueError(f"unknown likelihood {likelihood!r}; expected 'gaussian' or 'paper_norm'")
        if jitter not in ("roughened", "floor", "paper"):
            raise ValueError(f"unknown jitter {jitter!r}; expected 'roughened', 'floor' or 'paper'")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
        if weighting is None:
            weighting = "per_motor" if likelihood == "gaussian" else "joint"
        if weighting not in ("per_motor", "joint"):
            raise ValueError(f"unknown weighting {weighting!r}; expected 'per_motor' or 'joint'")
        if weighting == "per_motor" and likelihood != "gaussian":
            raise ValueError("weighting='per_motor' needs likelihood='gaussian'")
        self.weighting = weighting
        self.prior = prior
        self.n = int(n_particles)
        self.m, self.d = prior.shape
        self.sigma = float(sigma)
        self.likelihood = likelihood
        self.jitter = jitter
        self.floor = min_jitter_relative * np.asarray(prior.std, dtype=np.float64)
        self.bandwidth = float(jitter_bandwidth)
        self.rng = rng
        self.loops = bool(loops)
        self._filterpy = None
        if use_filterpy:
            try:
                from filterpy.monte_carlo import stratified_resample
            except ImportError:
                stratified_resample = None
            self._filterpy = stratified_resample
        self.resampler = "filterpy" if self._filterpy is not None else "loop copy of filterpy"
        self.particles = prior.sample(self.n, rng)
        self.weights = np.full(self.n, 1.0 / self.n)
        self.mean = self.particles.mean(axis=0)
        self.std = self.particles.std(axis=0)
        self.covariance = None
        self.effective_sample_size = float(self.n)

    def estimate(self) -> np.ndarray:
        """The weighted mean of the last weighed cloud, (m, d)."""
        return self.mean.copy()

    def _log_weights(self, u: np.ndarray, chi: np.ndarray) -> np.ndarray:
        scale = 1.0 / (2.0 * self.sigma**2)
        if not self.loops:
            errors = np.linalg.norm(u - self.particles @ chi, axis=1)
            return -scale * (errors**2 if self.likelihood == "gaussian" else errors)
        log_w = np.empty(self.n)
        for i in range(self.n):
            squared = 0.0
            for k in range(self.m):
                predicted = 0.0
                for c in range(self.d):
                    predicted += self.particles[i, k, c] * chi[c]
                squared += (u[k] - predicted) ** 2
            log_w[i] = -scale * (squared if self.likelihood == "gaussian" else math.sqrt(squared))
        return log_w

    def _moments(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not self.loops:
            mean = np.einsum("n,nmd->md", w, self.particles)
            var = np.einsum("n,nmd->md", w, (self.particles - mean) ** 2)
            return mean, np.sqrt(var)
        mean = np.zeros((self.m, self.d))
        var = np.zeros((self.m, self.d))
        for i in range(self.n):
            mean += w[i] * self.particles[i]
        for i in range(self.n):
            var += w[i] * (self.particles[i] - mean) ** 2
        return mean, np.sqrt(var)

    def _resample(self, w: np.ndarray) -> np.ndarray:
        if self._filterpy is not None:
            return self._filterpy(w)
        return stratified_resample_loop(w, self.rng.random(self.n))

    def _update_per_motor(self, u: np.ndarray, chi: np.ndarray) -> None:
        """Each motor's row weighed, resampled and moved on its own."""
        scale = 1.0 / (2.0 * self.sigma**2)
        n, m, d = self.n, self.m, self.d
        if self.loops:
            log_w = np.empty((m, n))
            for i in range(n):
                for k in range(m):
                    predicted = 0.0
                    for c in range(d):
                        predicted += self.particles[i, k, c] * chi[c]
                    log_w[k, i] = -scale * (u[k] - predicted) ** 2
        else:
            log_w = -scale * ((u - self.particles @ chi) ** 2).T
        w = np.exp(log_w - log_w.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        self.weights = w
        self.effective_sample_size = float(np.min(1.0 / np.sum(w**2, axis=1)))
        mean = np.zeros((m, d))
        covariance = np.zeros((m, d, d))
        if self.loops:
            for k in range(m):
                for i in range(n):
                    mean[k] += w[k, i] * self.particles[i, k]
                for i in range(n):
                    delta = self.particles[i, k] - mean[k]
                    covariance[k] += w[k, i] * np.outer(delta, delta)
        else:
            mean = np.einsum("kn,nkd->kd", w, self.particles)
            centred = self.particles - mean
            covariance = np.einsum("kn,nka,nkb->kab", w, centred, centred)
        self.mean = mean
        self.covariance = covariance
        self.std = np.sqrt(np.einsum("kaa->ka", covariance))
        if self.jitter == "roughened":
            shrink = math.sqrt(1.0 - self.bandwidth**2)
            factor = self.bandwidth**2
        else:
            shrink, factor = 1.0, 1.0
        floor = np.zeros((m, d)) if self.jitter == "paper" else self.floor
        moved = np.empty_like(self.particles)
        for k in range(m):
            ancestors = self._resample(w[k])
            kernel = factor * covariance[k] + np.diag(floor[k] ** 2)
            values, vectors = np.linalg.eigh(kernel)
            root = (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T
            noise = self.rng.standard_normal((n, d))
            moved[:, k] = (shrink * self.particles[ancestors, k] + (1.0 - shrink) * mean[k]
                           + noise @ root.T)
        self.particles = moved

    def update(self, u, chi_delta) -> None:
        """One iteration of Algorithm 1 (per motor row with ``weighting="per_motor"``)."""
        u = np.asarray(u, dtype=np.float64)
        chi = np.asarray(chi_delta, dtype=np.float64)
        if u.shape != (self.m,) or chi.shape != (self.d,):
            raise ValueError(
                f"u and chi_delta must have shapes ({self.m},) and ({self.d},), "
                f"got {u.shape!r} and {chi.shape!r}"
            )
        if not (np.isfinite(u).all() and np.isfinite(chi).all()):
            raise ValueError(f"u and chi_delta must be finite, got {u!r} and {chi!r}")
        if self.weighting == "per_motor":
            self._update_per_motor(u, chi)
            return
        log_w = self._log_weights(u, chi)
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        self.weights = w
        self.effective_sample_size = 1.0 / float(np.sum(w**2))
        self.mean, self.std = self._moments(w)
        ancestors = self._resample(w)
        if self.jitter == "paper":
            shrink, scale = 1.0, self.std
        elif self.jitter == "floor":
            shrink, scale = 1.0, np.maximum(self.std, self.floor)
        else:
            shrink = math.sqrt(1.0 - self.bandwidth**2)
            scale = np.maximum(self.bandwidth * self.std, self.floor)
        noise = self.rng.standard_normal((self.n, self.m, self.d))
        if not self.loops:
            self.particles = (
                shrink * self.particles[ancestors] + (1.0 - shrink) * self.mean + scale * noise
            )
            return
        moved = np.empty_like(self.particles)
        for j in range(self.n):
            for k in range(self.m):
                for c in range(self.d):
                    moved[j, k, c] = (
                        shrink * self.particles[ancestors[j], k, c]
                        + (1.0 - shrink) * self.mean[k, c]
                        + scale[k, c] * noise[j, k, c]
                    )
        self.particles = moved
