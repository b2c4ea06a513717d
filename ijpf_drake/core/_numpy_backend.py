"""The plain NumPy backend of ``InverseJacobianParticleFilter(backend="numpy")``.

Private: use :class:`ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`
with ``backend="numpy"``. :class:`NumpyCloud` keeps the cloud as an ``(N, m,
d)`` array of the filter's dtype and runs one update of Algorithm 1 (predict,
weigh in log space, normalise, resample with :mod:`ijpf_drake.core.resampling`,
move with ``numpy.random.Generator`` normals) as vectorised NumPy, for the
joint weighting and the per-motor one. It is the obviously-correct path the
fused numba backend (:mod:`ijpf_drake.core._numba_backend`) and the torch
backend (:mod:`ijpf_drake.core._torch_backend`) are checked against; they
agree in distribution, not bitwise.

:func:`jitter_scale` and :func:`kernel_root` are the move's scales, shared
with the numba backend.
"""

from __future__ import annotations

import math

import numpy as np

from ijpf_drake.core import resampling


def jitter_scale(std: np.ndarray, *, paper: bool, jitter_factor: float, floor: np.ndarray,
                 out: np.ndarray) -> np.ndarray:
    """The per-entry std of the joint move, into ``out`` (m d,): the weighted std for
    the paper's jitter, else ``max(jitter_factor * std, floor)``."""
    if paper:
        out[:] = std
    else:
        np.maximum(jitter_factor * std, floor, out=out)
    return out


def kernel_root(cov: np.ndarray, jitter_factor: float, floor_variance: np.ndarray) -> np.ndarray:
    """A square root ``L_k`` (``L_k L_k^T = K_k``) of each row's kernel covariance, (m, d, d).

    ``K_k`` is ``jitter_factor^2 Sigma_k + floor_variance_k`` (``h^2 Sigma_k +
    diag(floor_k^2)`` for ``"roughened"``, ``Sigma_k + diag(floor_k^2)`` for
    ``"floor"``, ``Sigma_k`` for ``"paper"``): the lower-triangular Cholesky
    factor; where ``K_k`` is only semi-definite (a collapsed row without the
    floor), that of the nearest positive-definite matrix (eigenvalues clipped
    at 1e-12 of the largest, or zero if all are).
    """
    kernel = jitter_factor**2 * cov + floor_variance
    try:
        return np.linalg.cholesky(kernel)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(kernel)
        top = np.max(values, axis=-1, keepdims=True)
        if np.all(top <= 0.0):
            return np.zeros_like(kernel)
        clipped = np.maximum(values, 1e-12 * np.maximum(top, 1e-300))
        repaired = (vectors * clipped[:, np.newaxis, :]) @ vectors.transpose(0, 2, 1)
        return np.linalg.cholesky(0.5 * (repaired + repaired.transpose(0, 2, 1)))


def store_constants(cloud, *, shape, n_particles: int, weighting: str, likelihood: str,
                    jitter: str, scheme: str, log_scale: float, shrink: float,
                    jitter_factor: float, noise_ratio, floor, floor_variance) -> None:
    """Keeps the filter's constants on a backend's cloud (arguments as :class:`NumpyCloud`'s),
    as every backend names them."""
    cloud._m, cloud._d = shape
    cloud._n = int(n_particles)
    cloud._per_motor = weighting == "per_motor"
    cloud._squared = likelihood == "gaussian"
    cloud._paper_jitter = jitter == "paper"
    cloud._scheme = scheme
    cloud._log_scale = log_scale
    cloud._shrink = shrink
    cloud._jitter_factor = jitter_factor
    cloud._noise_ratio = noise_ratio
    cloud._floor = floor
    cloud._floor_variance = floor_variance
    cloud._jitter_std = np.empty(cloud._m * cloud._d)


class NumpyCloud:
    """The NumPy filter's state: the ``(N, m, d)`` cloud and the filter's constants.

    Args:
        shape: ``(m, d)``; n_particles: N; dtype: ``np.float32`` or ``np.float64``.
        weighting, likelihood, jitter, scheme: the filter's names.
        log_scale, shrink, jitter_factor: the filter's scalars.
        noise_ratio: (d,) ``(chi_noise / sigma)^2``.
        floor: (m d,) the jitter floor; floor_variance: (m, d, d).
    """

    def __init__(self, *, shape, n_particles: int, dtype, weighting: str, likelihood: str,
                 jitter: str, scheme: str, log_scale: float, shrink: float,
                 jitter_factor: float, noise_ratio, floor, floor_variance):
        self._dtype = np.dtype(dtype)
        store_constants(self, shape=shape, n_particles=n_particles, weighting=weighting,
                        likelihood=likelihood, jitter=jitter, scheme=scheme,
                        log_scale=log_scale, shrink=shrink, jitter_factor=jitter_factor,
                        noise_ratio=noise_ratio, floor=floor, floor_variance=floor_variance)
        self._cloud = np.empty((self._n, self._m, self._d), self._dtype)

    def load(self, draws: np.ndarray) -> None:
        """Takes ``draws`` (N, m, d) as the cloud."""
        self._cloud[...] = draws

    def particles(self) -> np.ndarray:
        """The cloud, ``(N, m, d)`` (a view)."""
        return self._cloud.view()

    def update(self, u: np.ndarray, chi: np.ndarray, rng: np.random.Generator, *,
               estimate: np.ndarray, std: np.ndarray,
               cov: np.ndarray) -> tuple[float, float, float]:
        """One update with move ``u`` and POM delta ``chi``, drawing from ``rng``.

        Writes the weighed cloud's mean into ``estimate`` (m d,), its per-entry
        std into ``std`` and (per-motor weighting) each row's covariance into
        ``cov`` (m, d, d); returns ``(ess, mean_error, prediction_std)``.
        """
        if self._per_motor:
            return self._update_per_motor(u, chi, rng, estimate, std, cov)
        return self._update_joint(u, chi, rng, estimate, std)

    def _update_per_motor(self, u, chi, rng, estimate, std, cov):
        cloud = self._cloud.astype(np.float64)
        n, m = self._n, self._m
        residuals = u - cloud @ chi
        log_likelihood = self._log_scale * residuals**2
        if self._noise_ratio.any():
            factors = 1.0 + (cloud**2) @ self._noise_ratio
            log_likelihood = log_likelihood / factors - 0.5 * np.log(factors)
        weights = np.empty((m, n))
        for k in range(m):
            weights[k], _ = resampling.normalise_log_weights(log_likelihood[:, k])
        mean = np.einsum("kn,nkd->kd", weights, cloud)
        centred = cloud - mean
        cov[...] = np.einsum("kn,nka,nkb->kab", weights, centred, centred)
        estimate[:] = mean.reshape(-1)
        std[:] = np.sqrt(np.einsum("kaa->ka", cov)).reshape(-1)
        ess = float(np.min(1.0 / np.einsum("kn,kn->k", weights, weights)))
        first = np.einsum("kn,nk->k", weights, residuals)
        second = np.einsum("kn,nk->k", weights, residuals**2)
        mean_error = math.sqrt(float(second.sum()))
        prediction_std = math.sqrt(float(np.clip(second - first**2, 0.0, None).sum()))
        moved = np.empty_like(cloud)
        for k in range(m):
            ancestors = resampling.resample(self._scheme, weights[k], rng=rng)
            moved[:, k] = cloud[ancestors, k]
        if self._shrink != 1.0:
            moved = self._shrink * moved + (1.0 - self._shrink) * mean
        noise = rng.standard_normal(moved.shape)
        root = kernel_root(cov, self._jitter_factor, self._floor_variance)
        moved += np.einsum("nkb,kab->nka", noise, root)
        self._cloud = moved.astype(self._dtype)
        return ess, mean_error, prediction_std

    def _update_joint(self, u, chi, rng, estimate, std):
        cloud = self._cloud
        n, md = self._n, self._m * self._d
        residuals = u - cloud @ chi
        errors = np.linalg.norm(residuals, axis=1)
        if self._noise_ratio.any():
            factors = 1.0 + (cloud.astype(np.float64) ** 2) @ self._noise_ratio
            log_weights = (self._log_scale * (residuals**2 / factors).sum(axis=1)
                           - 0.5 * np.log(factors).sum(axis=1))
        else:
            log_weights = self._log_scale * (errors**2 if self._squared else errors)
        weights, _ = resampling.normalise_log_weights(log_weights)
        flat = cloud.reshape(n, md)
        mean = weights @ flat
        centred = flat - mean
        estimate[:] = mean
        std[:] = np.sqrt(weights @ (centred * centred))
        ess = 1.0 / float(weights @ weights)
        mean_error = float(weights @ errors)
        residual_mean = weights @ residuals
        prediction_std = math.sqrt(float(weights @ ((residuals - residual_mean) ** 2).sum(axis=1)))
        ancestors = resampling.resample(self._scheme, weights, rng=rng)
        moved = flat[ancestors]
        if self._shrink != 1.0:
            moved = self._shrink * moved + (1.0 - self._shrink) * mean
        scale = jitter_scale(std, paper=self._paper_jitter, jitter_factor=self._jitter_factor,
                             floor=self._floor, out=self._jitter_std)
        moved = moved + scale * rng.standard_normal((n, md))
        self._cloud = moved.astype(self._dtype).reshape(n, self._m, self._d)
        return ess, mean_error, prediction_std
