"""The fused numba backend of ``InverseJacobianParticleFilter(backend="numba")``.

Private: use :class:`ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`
(``backend="numba"`` is its default). :class:`NumbaCloud` keeps the cloud
entry-major, an ``(m d, N)`` double buffer of the filter's dtype, with the
per-chunk scratch of the kernels, and runs one update as the fused parallel
passes of :mod:`ijpf_drake.core._filter_kernels`: weigh (predict and score
every particle, chunk maxima, sums and moments), combine (the weighted mean,
std, covariance and statistics), the resampling points and the resample-move.
Its Gaussian draws are counter-based, keyed by particle index and the seed of
the update (``stream + 2 t`` for update ``t``, see the filter), so a seed
gives the same result for any number of threads. ``"multinomial"`` and
``"residual"`` resampling draw their ancestors on the host from the filter's
``numpy.random.Generator`` (:mod:`ijpf_drake.core.resampling`).
"""

from __future__ import annotations

import numpy as np

from ijpf_drake.core import resampling
from ijpf_drake.core._numpy_backend import jitter_scale, kernel_root, store_constants


class NumbaCloud:
    """The numba filter's state: the cloud's double buffer, the kernels' scratch and
    the filter's constants (arguments as :class:`~ijpf_drake.core._numpy_backend.NumpyCloud`'s).

    The kernels module is imported in each method, not kept on ``self``, so that
    the filter stays deep-copyable (Drake copies it with its Context).
    """

    def __init__(self, *, shape, n_particles: int, dtype, weighting: str, likelihood: str,
                 jitter: str, scheme: str, log_scale: float, shrink: float,
                 jitter_factor: float, noise_ratio, floor, floor_variance):
        from ijpf_drake.core import _filter_kernels

        store_constants(self, shape=shape, n_particles=n_particles, weighting=weighting,
                        likelihood=likelihood, jitter=jitter, scheme=scheme,
                        log_scale=log_scale, shrink=shrink, jitter_factor=jitter_factor,
                        noise_ratio=noise_ratio, floor=floor, floor_variance=floor_variance)
        n = self._n
        md = self._m * self._d
        n_chunks = (n + _filter_kernels.CHUNK - 1) // _filter_kernels.CHUNK
        # Entry-major (m*d, N) double buffer.
        self._cloud = np.empty((md, n), dtype)
        self._spare = np.empty((md, n), dtype)
        self._kernel_mode = {"stratified": 0, "systematic": 1}.get(scheme, 2)
        # Per-motor weighting keeps one set of weights per row (motor).
        rows = (self._m,) if self._per_motor else ()
        self._loglik = np.empty(rows + (n,))
        self._wloc = np.empty(rows + (n,))
        self._cdfloc = np.empty(rows + (n,))
        self._chunk_max = np.empty(rows + (n_chunks,))
        self._factor = np.empty(rows + (n_chunks,))
        self._offset = np.empty(rows + (n_chunks,))
        self._ancestors = np.empty(rows + (n,), np.int64)
        if self._per_motor:
            self._chunk_sums = np.empty((n_chunks, self._m, 4))
            self._chunk_moments = np.empty((n_chunks, self._m, self._d * (self._d + 2)))
            self._root = np.zeros((self._m, self._d, self._d))
        else:
            self._chunk_sums = np.empty((n_chunks, 3 + 2 * self._m))
            self._chunk_moments = np.empty((n_chunks, 3, md))
        weight_rows = self._m if self._per_motor else 1
        self._totals = np.empty(weight_rows)
        self._systematic_u = np.zeros(weight_rows)
        self._points_below = np.empty((weight_rows, n), np.int64)

    def load(self, draws: np.ndarray) -> None:
        """Takes ``draws`` (N, m, d) as the cloud."""
        self._cloud[...] = draws.reshape(self._n, self._m * self._d).T

    def particles(self) -> np.ndarray:
        """The cloud, ``(N, m, d)`` (a view of the entry-major buffer)."""
        return self._cloud.T.reshape(self._n, self._m, self._d)

    def update(self, u: np.ndarray, chi: np.ndarray, rng: np.random.Generator, *, seed: int,
               estimate: np.ndarray, std: np.ndarray,
               cov: np.ndarray) -> tuple[float, float, float]:
        """One update, as :meth:`NumpyCloud.update <ijpf_drake.core._numpy_backend.NumpyCloud.update>`;
        ``seed`` keys the counter-based draws of the resampling points (``seed``) and
        of the move (``seed + 1``)."""
        if self._per_motor:
            return self._update_per_motor(u, chi, rng, seed, estimate, std, cov)
        return self._update_joint(u, chi, rng, seed, estimate, std)

    def _kernel_root(self, cov: np.ndarray) -> np.ndarray:
        from ijpf_drake.core import _filter_kernels as kernels

        if kernels.kernel_cholesky_rows(cov, self._jitter_factor**2, self._floor_variance,
                                        self._root):
            return self._root
        return kernel_root(cov, self._jitter_factor, self._floor_variance)

    def _update_per_motor(self, u, chi, rng, seed, estimate, std, cov):
        from ijpf_drake.core import _filter_kernels as kernels

        kernels.weigh_rows(self._cloud, u, chi, self._log_scale, self._noise_ratio, self._loglik,
                           self._wloc, self._cdfloc, self._chunk_max, self._chunk_sums,
                           self._chunk_moments)
        ess, mean_error, prediction_std = kernels.combine_rows(
            self._chunk_max, self._chunk_sums, self._chunk_moments, self._factor, self._offset,
            self._totals, estimate, cov, std)
        systematic_u = self._systematic_u
        mode = self._kernel_mode
        if mode == 1:
            systematic_u[:] = rng.random(self._m)
        elif mode == 2:
            chunk_of = np.arange(self._n) // kernels.CHUNK
            for k in range(self._m):
                weights = self._wloc[k] * self._factor[k, chunk_of]
                self._ancestors[k] = resampling.resample(self._scheme, weights, rng=rng)
        if mode != 2:
            kernels.points_below_rows(self._cdfloc, self._factor, self._offset, self._totals,
                                      mode, systematic_u, seed, self._points_below)
        kernels.resample_move_rows(
            self._cloud, self._spare, self._points_below, mode, self._ancestors, seed + 1,
            self._shrink, estimate, self._kernel_root(cov))
        self._cloud, self._spare = self._spare, self._cloud
        return ess, mean_error, prediction_std

    def _update_joint(self, u, chi, rng, seed, estimate, std):
        from ijpf_drake.core import _filter_kernels as kernels

        kernels.weigh(
            self._cloud,
            u,
            chi,
            self._log_scale,
            self._squared,
            self._noise_ratio,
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
            self._factor,
            self._offset,
            estimate,
            std,
        )
        mode = self._kernel_mode
        if mode == 2:
            chunk_of = np.arange(self._n) // kernels.CHUNK
            weights = self._wloc * self._factor[chunk_of]
            self._ancestors[:] = resampling.resample(self._scheme, weights, rng=rng)
        else:
            if mode == 1:
                self._systematic_u[0] = rng.random()
            self._totals[0] = total
            kernels.points_below_rows(self._cdfloc[np.newaxis], self._factor[np.newaxis],
                                      self._offset[np.newaxis], self._totals, mode,
                                      self._systematic_u, seed, self._points_below)
        kernels.resample_move(self._cloud, self._spare, self._points_below, mode,
                              self._ancestors, seed + 1, self._shrink, estimate,
                              jitter_scale(std, paper=self._paper_jitter,
                                           jitter_factor=self._jitter_factor, floor=self._floor,
                                           out=self._jitter_std))
        self._cloud, self._spare = self._spare, self._cloud
        return ess, mean_error, prediction_std
