"""Synthetic hand-object problems for tests and benchmarks (pure NumPy).

Recommended import::

    from ijpf_drake.core.synthetic import make_problem, make_move_sequence

A :class:`SyntheticProblem` is a linear hand-object system
``chi_delta = jacobian @ u + noise`` with a known true inverse Jacobian and an
:class:`~ijpf_drake.core.prior.InverseJacobianPrior` whose mean is off from
the truth; it stands in for a grasp when testing the particle filter and the
baseline estimators. ``u`` is an ``(m,)`` motor move in radians,
``chi_delta`` a ``(d,)`` task-space delta (metres, then radians for the
rotation-vector rows of task space ``"pose"``).

How :func:`make_problem` builds a problem (everything drawn from ``rng``,
in this order, so a seed fixes the problem):

1. **Jacobian.** Row scales ``scale`` are the reference noise levels of an
   AprilTag: :data:`REFERENCE_NOISE_POSITION_M` (5e-5 m) for position rows and
   :data:`REFERENCE_NOISE_ROTATION_RAD` (1e-3 rad) for rotation rows. In
   these noise-scaled units the Jacobian is ``U diag(s) V^T`` with ``U`` a
   random ``(d, m)`` matrix with orthonormal columns, ``V`` a random ``(m, m)``
   orthogonal matrix (both Haar-distributed, from QR of Gaussian matrices) and
   singular values ``s`` spaced geometrically from ``s_min`` up to
   ``condition_number * s_min``; then ``jacobian = diag(scale) U diag(s) V^T``.
   ``s_min`` is set so that a typical exploratory move of the reference
   amplitude (0.02 rad, per-motor rms ``0.02 / sqrt(3)``) moves the POM along
   the weakest direction by ``weakest_signal_to_noise`` reference noise
   standard deviations: ``s_min = weakest_signal_to_noise * sqrt(3) / 0.02``.

   ``condition_number`` is therefore exactly the condition number of the
   noise-scaled Jacobian ``diag(1 / scale) @ jacobian`` (the one that governs
   how hard the problem is); for task space ``"position"`` that is the
   condition number of ``jacobian`` itself. With the defaults the position
   singular values run from 0.035 m/rad (0.7 mm per 0.02 rad) to
   ``0.035 * condition_number`` m/rad: realistic for the Model O up to a
   condition number of about 5, larger than a real grasp beyond that (1.7
   m/rad at 50). That is the price of keeping the weakest direction
   observable under AprilTag noise; lower ``weakest_signal_to_noise`` for
   smaller gains and a weak direction that drowns in the noise. For task space
   ``"pose"`` the rotation rows come out about 20 times the position rows
   (roughly 0.5 to 2 rad/rad at condition number 5).

2. **Truth.** ``inverse_jacobian = pinv(jacobian)`` (Moore-Penrose), the
   paper's target.

3. **Prior.** Entrywise ``mean = truth * (1 + prior_mean_offset * r)`` with
   ``r = sign * magnitude``, signs +/-1 with equal probability and magnitudes
   uniform in [0.5, 1.5] (so the mean is off by ``prior_mean_offset``
   relative on average, between half and one and a half times that per
   entry). ``std = prior_std_factor * max(|mean - truth|, floor)`` with
   ``floor = 0.01 * max|truth|``, so every truth entry lies within
   ``1 / prior_std_factor`` standard deviations of its prior mean.

4. **Noise.** ``noise_std`` is ``noise_position_m`` for position rows and
   ``noise_rotation_rad`` for rotation rows (independent of the reference
   scales of step 1, so raising the noise lowers the signal-to-noise ratio).

The inverse Jacobian of a ``"pose"`` problem is not fully identifiable from
data: the data fix ``B @ jacobian = I`` (how a motion the hand can make maps
back to motors) but not what ``B`` does to deltas outside the range of the
Jacobian. Least-squares-type estimators fed noisy ``chi_delta`` converge to
the noise-weighted left inverse :attr:`SyntheticProblem.noise_weighted_inverse_jacobian`
rather than to ``pinv(jacobian)``; the two agree for ``"position"`` (square
Jacobian) and can differ by several times the norm of the truth for
``"pose"``. :meth:`SyntheticProblem.relative_motion_error` measures only the
identifiable part.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from ijpf_drake.core.forward import control_estimate, pinv_derivative
from ijpf_drake.core.pose import task_space_dimension
from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata

REFERENCE_NOISE_POSITION_M = 5e-5
"""Row scale of position rows (an AprilTag's 0.05 mm), metres."""

REFERENCE_NOISE_ROTATION_RAD = 1e-3
"""Row scale of rotation rows, radians."""

REFERENCE_AMPLITUDE_RAD = 0.02
"""Exploratory amplitude at which ``weakest_signal_to_noise`` is defined, radians."""

_UNITS = {
    "position": "rad/m",
    "pose": "rad/m (position columns), rad/rad (rotation columns)",
}


def _row_values(task_space: str, position_value: float, rotation_value: float) -> np.ndarray:
    dimension = task_space_dimension(task_space)
    values = np.full(dimension, float(position_value))
    values[3:] = rotation_value
    return values


@dataclasses.dataclass(frozen=True, eq=False)
class SyntheticProblem:
    """A linear hand-object system with a known inverse Jacobian.

    Attributes:
        jacobian: ``(d, m)`` motor-to-POM map (m/rad; rad/rad for rotation rows).
        inverse_jacobian: ``(m, d)`` ``pinv(jacobian)``, the truth to recover.
        prior: an :class:`InverseJacobianPrior` with its mean off from the
            truth and its std covering it.
        noise_std: ``(d,)`` standard deviation of the Gaussian noise added to
            each ``chi_delta`` entry.
        amplitude: exploratory move amplitude, radians (``u`` uniform in
            ``[-amplitude, amplitude]`` per motor).
    """

    jacobian: np.ndarray
    inverse_jacobian: np.ndarray
    prior: InverseJacobianPrior
    noise_std: np.ndarray
    amplitude: float

    @property
    def task_space(self) -> str:
        """``"position"`` or ``"pose"``."""
        return self.prior.task_space

    @property
    def n_motors(self) -> int:
        """m."""
        return self.jacobian.shape[1]

    @property
    def n_task(self) -> int:
        """d."""
        return self.jacobian.shape[0]

    @property
    def noise_weighted_inverse_jacobian(self) -> np.ndarray:
        """``(J^T S^-1 J)^-1 J^T S^-1`` with ``S = diag(noise_std**2)``, ``(m, d)``.

        The left inverse that least-squares regression of ``u`` on noisy
        ``chi_delta`` tends to (as the noise shrinks against the signal). It
        equals :attr:`inverse_jacobian` when ``d == m`` or the noise is
        isotropic. Raises ``ValueError`` if some ``noise_std`` is 0.
        """
        if not (self.noise_std > 0).all():
            raise ValueError(
                f"noise_std must be > 0 for a noise-weighted inverse, got {self.noise_std!r}"
            )
        return np.linalg.pinv(self.jacobian / self.noise_std[:, np.newaxis]) / self.noise_std

    def _check_estimate(self, estimate) -> np.ndarray:
        array = np.asarray(estimate, dtype=np.float64)
        if array.shape != self.inverse_jacobian.shape:
            raise ValueError(
                f"estimate has shape {array.shape!r}; expected {self.inverse_jacobian.shape!r}"
            )
        return array

    def relative_error(self, estimate) -> float:
        """``||estimate - inverse_jacobian||_F / ||inverse_jacobian||_F``."""
        estimate = self._check_estimate(estimate)
        truth = self.inverse_jacobian
        return float(np.linalg.norm(estimate - truth) / np.linalg.norm(truth))

    def relative_motion_error(self, estimate) -> float:
        """``||estimate @ jacobian - I||_F / sqrt(m)``: the identifiable error.

        The relative error of the motor move predicted for the POM deltas the
        hand can actually produce, ``(B - J^+) J`` against ``J^+ J = I``.
        """
        estimate = self._check_estimate(estimate)
        identity = np.eye(self.n_motors)
        return float(np.linalg.norm(estimate @ self.jacobian - identity) / math.sqrt(self.n_motors))

    def observe(self, u, rng: np.random.Generator) -> np.ndarray:
        """``chi_delta = jacobian @ u + noise`` for a given ``(m,)`` move ``u`` (rad).

        Raises:
            ValueError: ``u`` not a finite ``(m,)`` array, or ``rng`` not a
                ``np.random.Generator``.
        """
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.n_motors,) or not np.isfinite(u).all():
            raise ValueError(
                f"u must be a finite array of shape ({self.n_motors},), got {u.tolist()!r} "
                f"of shape {u.shape!r}"
            )
        _check_rng(rng)
        return self.jacobian @ u + self.noise_std * rng.standard_normal(self.n_task)

    def explore(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One random exploratory move of the paper's kind.

        Returns:
            ``(u, chi_delta)``: ``u ~ Uniform(-amplitude, amplitude)^m`` and
            its noisy observed task-space delta.
        """
        _check_rng(rng)
        u = rng.uniform(-self.amplitude, self.amplitude, self.n_motors)
        return u, self.observe(u, rng)


def _check_rng(rng) -> None:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")


def _check_number(value, *, name: str, minimum: float, inclusive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    below = value < minimum if inclusive else value <= minimum
    if not math.isfinite(value) or below:
        relation = ">=" if inclusive else ">"
        raise ValueError(f"{name} must be finite and {relation} {minimum!r}, got {value!r}")
    return value


def _random_orthonormal(rows: int, columns: int, rng: np.random.Generator) -> np.ndarray:
    """Haar-distributed ``(rows, columns)`` matrix with orthonormal columns."""
    gaussian = rng.standard_normal((rows, columns))
    q, r = np.linalg.qr(gaussian)
    return q * np.sign(np.diag(r))


def make_problem(
    *,
    task_space: str = "position",
    condition_number: float = 5.0,
    prior_mean_offset: float = 0.3,
    prior_std_factor: float = 2.0,
    noise_position_m: float = 5e-5,
    noise_rotation_rad: float = 1e-3,
    amplitude: float = 0.02,
    weakest_signal_to_noise: float = 8.0,
    n_motors: int = 3,
    rng: np.random.Generator,
) -> SyntheticProblem:
    """Draw a synthetic problem; the module docstring gives the construction.

    Args:
        task_space: ``"position"`` (d = 3) or ``"pose"`` (d = 6).
        condition_number: of the noise-scaled Jacobian, >= 1.
        prior_mean_offset: mean relative entrywise offset of the prior mean
            from the truth, >= 0.
        prior_std_factor: prior std over the offset, > 0 (the truth lies
            within ``1 / prior_std_factor`` std of the prior mean).
        noise_position_m, noise_rotation_rad: observation noise std, >= 0.
        amplitude: exploratory amplitude in radians, > 0.
        weakest_signal_to_noise: POM motion along the weakest direction for a
            typical 0.02 rad exploratory move, in reference noise std, > 0.
        n_motors: m, an integer from 1 to d.
        rng: the generator every draw comes from.

    Raises:
        ValueError: any argument out of range (the message shows it).
    """
    dimension = task_space_dimension(task_space)
    condition_number = _check_number(condition_number, name="condition_number", minimum=1.0)
    prior_mean_offset = _check_number(prior_mean_offset, name="prior_mean_offset", minimum=0.0)
    prior_std_factor = _check_number(
        prior_std_factor, name="prior_std_factor", minimum=0.0, inclusive=False
    )
    noise_position_m = _check_number(noise_position_m, name="noise_position_m", minimum=0.0)
    noise_rotation_rad = _check_number(noise_rotation_rad, name="noise_rotation_rad", minimum=0.0)
    amplitude = _check_number(amplitude, name="amplitude", minimum=0.0, inclusive=False)
    weakest_signal_to_noise = _check_number(
        weakest_signal_to_noise, name="weakest_signal_to_noise", minimum=0.0, inclusive=False
    )
    if (
        isinstance(n_motors, bool)
        or not isinstance(n_motors, (int, np.integer))
        or not 1 <= n_motors <= dimension
    ):
        raise ValueError(
            f"n_motors must be an integer from 1 to {dimension} for task space "
            f"{task_space!r}, got {n_motors!r}"
        )
    _check_rng(rng)

    scale = _row_values(task_space, REFERENCE_NOISE_POSITION_M, REFERENCE_NOISE_ROTATION_RAD)
    smallest = weakest_signal_to_noise * math.sqrt(3.0) / REFERENCE_AMPLITUDE_RAD
    singular_values = smallest * np.geomspace(condition_number, 1.0, n_motors)
    left = _random_orthonormal(dimension, n_motors, rng)
    right = _random_orthonormal(n_motors, n_motors, rng)
    jacobian = scale[:, np.newaxis] * ((left * singular_values) @ right.T)
    truth = np.linalg.pinv(jacobian)

    signs = rng.choice(np.array([-1.0, 1.0]), size=truth.shape)
    magnitudes = rng.uniform(0.5, 1.5, size=truth.shape)
    mean = truth * (1.0 + prior_mean_offset * signs * magnitudes)
    floor = 0.01 * np.abs(truth).max()
    std = prior_std_factor * np.maximum(np.abs(mean - truth), floor)
    parameters = {
        "condition_number": condition_number,
        "prior_mean_offset": prior_mean_offset,
        "prior_std_factor": prior_std_factor,
        "weakest_signal_to_noise": weakest_signal_to_noise,
        "n_motors": int(n_motors),
    }
    metadata = PriorMetadata(
        hand="synthetic",
        task_space=task_space,
        units=_UNITS[task_space],
        n_samples=0,
        perturbation_rad=0.0,
        method="ijpf_drake.core.synthetic.make_problem("
        + ", ".join(f"{key}={value!r}" for key, value in parameters.items())
        + ")",
        extra=parameters,
    )
    prior = InverseJacobianPrior(mean=mean, std=std, metadata=metadata)
    noise_std = _row_values(task_space, noise_position_m, noise_rotation_rad)
    for array in (jacobian, truth, noise_std):
        array.flags.writeable = False
    return SyntheticProblem(
        jacobian=jacobian,
        inverse_jacobian=truth,
        prior=prior,
        noise_std=noise_std,
        amplitude=amplitude,
    )


def make_move_sequence(
    problem: SyntheticProblem, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` precomputed exploratory moves.

    Same distribution as :meth:`SyntheticProblem.explore` (not the same
    numbers: all moves are drawn first, then all the noise).

    For benchmarks that must not time the simulation of the hand (the
    paper's Table III protocol).

    Returns:
        ``(u, chi_delta)`` of shapes ``(n, m)`` and ``(n, d)``.

    Raises:
        ValueError: ``n`` not an integer >= 1, or ``rng`` not a Generator.
    """
    if not isinstance(problem, SyntheticProblem):
        raise ValueError(f"problem must be a SyntheticProblem, got {problem!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    _check_rng(rng)
    u = rng.uniform(-problem.amplitude, problem.amplitude, (n, problem.n_motors))
    noise = rng.standard_normal((n, problem.n_task)) * problem.noise_std
    return u, u @ problem.jacobian.T + noise


def gaussian_posterior_mean(prior, u_moves, chi_moves, sigma: float) -> np.ndarray:
    """The exact posterior mean of ``rho`` under the filter's own model, ``(m, d)``.

    The model of the Gaussian likelihood: ``u = rho @ chi_delta + e`` with
    ``e ~ N(0, sigma^2 I)``, and the prior's independent Gaussian entries.
    Each row ``rho_k`` then has a Gaussian posterior; its mean solves
    ``(P_k + X^T X / sigma^2) rho_k = P_k mu_k + X^T u_k / sigma^2`` with
    ``P_k = diag(1 / std_k^2)`` and ``X`` the stacked ``chi_delta``. No
    estimator with this prior and likelihood does better on average, so the
    failure study (``ijpf bench filter --study``) reports it beside the
    particle filters as the information limit of each problem.

    Args:
        prior: an :class:`~ijpf_drake.core.prior.InverseJacobianPrior`.
        u_moves: ``(n, m)`` motor moves.
        chi_moves: ``(n, d)`` POM deltas.
        sigma: the likelihood's std in motor radians, > 0: one number, or
            ``m`` numbers (one per motor's row, e.g. with the POM noise
            propagated through the truth, ``sqrt(sigma^2 + truth_k^2 @
            noise^2)``).

    Raises:
        ValueError: shapes that do not match the prior, or ``sigma <= 0``.
    """
    mean = np.asarray(prior.mean, dtype=np.float64)
    std = np.asarray(prior.std, dtype=np.float64)
    m, d = mean.shape
    u_moves = np.asarray(u_moves, dtype=np.float64)
    chi_moves = np.asarray(chi_moves, dtype=np.float64)
    if u_moves.ndim != 2 or u_moves.shape[1] != m or chi_moves.shape != (u_moves.shape[0], d):
        raise ValueError(
            f"u_moves and chi_moves must have shapes (n, {m}) and (n, {d}), got "
            f"{u_moves.shape!r} and {chi_moves.shape!r}"
        )
    try:
        sigmas = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (m,))
    except (TypeError, ValueError) as error:
        raise ValueError(f"sigma must be a number or {m} numbers (one per motor), "
                         f"got {sigma!r}") from error
    if not (np.isfinite(sigmas).all() and (sigmas > 0).all()):
        raise ValueError(f"sigma must be finite and > 0, got {sigma!r}")
    out = np.empty((m, d))
    for k in range(m):
        gram = chi_moves.T @ chi_moves / sigmas[k] ** 2
        precision = np.diag(1.0 / std[k] ** 2)
        out[k] = np.linalg.solve(precision + gram,
                                 precision @ mean[k] + chi_moves.T @ u_moves[:, k] / sigmas[k]**2)
    return out


def _student_mixture(rng, centres, roots, shares, samples: int, dof: float):
    """``samples`` draws of the mixture of multivariate Student-t components (``centres``,
    Cholesky ``roots``, weights ``shares``, ``dof`` degrees of freedom), each component
    drawn its share of the samples, and the mixture's log density at every draw."""
    counts = [int(samples * share) for share in shares[:-1]]
    counts.append(samples - sum(counts))
    size = len(centres[0])
    points = np.concatenate([
        centres[c] + (rng.standard_normal((counts[c], size)) @ roots[c].T)
        / np.sqrt(rng.chisquare(dof, counts[c]) / dof)[:, np.newaxis]
        for c in range(len(shares))])
    log_q = np.logaddexp.reduce(
        [math.log(shares[c]) + _log_student(points, centres[c], roots[c], dof)
         for c in range(len(shares))], axis=0)
    return points, log_q


def _log_student(points: np.ndarray, centre: np.ndarray, root: np.ndarray, dof: float) -> np.ndarray:
    """Log density (up to the constant of ``dof`` and the size) of a multivariate t with
    scale ``root root^T`` at ``points`` (n, p)."""
    white = np.linalg.solve(root, (points - centre).T)
    size = points.shape[1]
    return (-0.5 * (dof + size) * np.log1p((white**2).sum(axis=0) / dof)
            - np.log(np.abs(np.diag(root))).sum())


def _propose_noise_scales(residual, var, motor_var, rng, *, prior_scale: float,
                          largest: float, grid: int = 48):
    """Noise scales ``lambda`` (n, d) for :func:`forward_posterior`'s samples, and the log
    density of their proposal (n,) in ``t = log lambda`` (the scales' prior is exact in
    ``t`` too, so no change of variables is needed).

    Each entry's ``t`` is drawn from its conditional posterior given the sample's ``rho``
    as it would be if the POM-delta noise were diagonal (``motor_var`` (n, d): the
    diagonal of ``sigma^2 J J^T``): on ``grid`` cells of ``[0, largest]``, the prior
    (exponential of mean ``prior_scale``) times ``prod_k N(residual_kc; 0, lambda var_c
    + motor_var_c)``, piecewise constant; a cell by its mass, then a uniform point in it.
    The importance weight then carries only the off-diagonal part of the noise.
    """
    n, moves, d = residual.shape
    width = largest / grid
    t = (np.arange(grid) + 0.5) * width  # cell centres
    square = (residual**2).sum(axis=1)  # (n, d)
    with np.errstate(all="ignore"):
        total = np.exp(t)[None, None, :] * var[None, :, None] + motor_var[:, :, None]
        log_cell = (-t / prior_scale - 0.5 * moves * np.log(total)
                    - 0.5 * square[:, :, None] / total)  # (n, d, grid)
    log_cell[~np.isfinite(log_cell)] = -np.inf
    top = log_cell.max(axis=2, keepdims=True)
    top[~np.isfinite(top)] = 0.0
    mass = np.exp(log_cell - top)
    mass_sum = mass.sum(axis=2, keepdims=True)
    mass = np.where(mass_sum > 0, mass / np.where(mass_sum > 0, mass_sum, 1.0), 1.0 / grid)
    cumulative = np.cumsum(mass, axis=2)
    draw = rng.random((n, d, 1))
    cell = np.minimum((cumulative < draw).sum(axis=2), grid - 1)  # (n, d)
    chosen = np.take_along_axis(mass, cell[:, :, None], axis=2)[:, :, 0]
    value = (cell + rng.random((n, d))) * width
    with np.errstate(divide="ignore"):
        log_q = (np.log(chosen) - math.log(width)).sum(axis=1)
    return np.exp(value), log_q


def _laplace(mean, std, u_moves, chi_moves, sigma2, var, start, iterations: int = 20):
    """The mode and inverse Hessian of the forward model's log posterior in ``rho``, by
    Gauss-Newton from ``start``: the likelihood is the Gaussian of ``J`` about the
    least-squares ``J`` with the precision ``S^-1 (x) sum u u^T`` (``S`` at the current
    ``J``), linearised by ``dJ = -J drho J``."""
    m, d = mean.shape
    suu = u_moves.T @ u_moves
    least_squares = np.linalg.lstsq(u_moves, chi_moves, rcond=None)[0].T  # (d, m)
    prior = 1.0 / std.reshape(-1) ** 2
    rho = np.array(start, dtype=np.float64)
    for _ in range(iterations):
        jacobian = np.linalg.inv(rho)
        noise = sigma2 * jacobian @ jacobian.T + np.diag(var)
        precision = np.kron(np.linalg.inv(noise), suu)
        linear = -np.kron(jacobian, jacobian.T)  # d vec_r(J) / d vec_r(rho)
        hessian = linear.T @ precision @ linear + np.diag(prior)
        gradient = (linear.T @ precision @ (least_squares - jacobian).reshape(-1)
                    - prior * (rho - mean).reshape(-1))
        step = np.linalg.solve(hessian, gradient)
        rho = rho + step.reshape(m, d)
        if np.abs(step).max() <= 1e-10 * np.abs(rho).max():
            break
    covariance = np.linalg.inv(hessian)
    return rho.reshape(-1), 0.5 * (covariance + covariance.T)


def _forward_weights(rho, jacobian, log_q, mean, std, u_moves, chi_moves, sigma2, var, rng,
                     defensive_fraction, defensive_scale, noise_prior_scale, noise_scale_max,
                     extra=None):
    """The normalised importance weights of :func:`forward_posterior`'s samples ``rho`` (n,
    m, d) with forward Jacobians ``jacobian`` (n, d, m) and proposal log density ``log_q``
    (n,), the noise scales drawn here where they are learnt; ``extra`` (n,), added to the
    log target: the change of variables of a sample drawn in ``J``."""
    d = mean.shape[1]
    quad = (((rho - mean) / std) ** 2).sum(axis=2)  # (n, m), per row
    if defensive_fraction > 0.0:
        log_p = np.logaddexp(math.log1p(-defensive_fraction) - 0.5 * quad,
                             math.log(defensive_fraction) - d * math.log(defensive_scale)
                             - 0.5 * quad / defensive_scale**2).sum(axis=1)
    else:
        log_p = -0.5 * quad.sum(axis=1)
    if extra is not None:
        log_p = log_p + extra
    with np.errstate(all="ignore"):
        residual = chi_moves[np.newaxis] - np.einsum("ncj,kj->nkc", jacobian, u_moves)
    if noise_prior_scale is None:
        scales = np.ones((rho.shape[0], d))
    else:
        with np.errstate(all="ignore"):
            motor_var = sigma2 * (jacobian**2).sum(axis=2)  # diag(sigma^2 J J^T), (n, d)
        scales, log_q_scales = _propose_noise_scales(
            residual, var, np.nan_to_num(motor_var, nan=0.0, posinf=0.0), rng,
            prior_scale=float(noise_prior_scale), largest=math.log(noise_scale_max))
        log_q = log_q_scales + log_q
        # The scales' prior (exponential in log lambda, cut at the largest scale).
        log_p = log_p - np.log(scales).sum(axis=1) / noise_prior_scale
    with np.errstate(all="ignore"):
        noise = (sigma2 * jacobian @ jacobian.transpose(0, 2, 1)
                 + scales[:, :, np.newaxis] * np.diag(var))
        sign, log_det = np.linalg.slogdet(noise)
        form = np.einsum("nkc,ncb,nkb->n", residual, np.linalg.inv(noise), residual)
    log_w = log_p - 0.5 * form - 0.5 * len(u_moves) * log_det - log_q
    log_w[~np.isfinite(log_w) | (sign <= 0)] = -np.inf
    log_w -= log_w.max()
    weights = np.exp(log_w)
    weights /= weights.sum()
    return weights


def _log_forward_posterior(jacobians, mean, std, u_moves, chi_moves, sigma2, var):
    """The log posterior density in ``J`` (n, d, m) of the forward model (up to a
    constant): the prior's Gaussian at ``rho = pinv(J)`` times ``|det drho/dJ| =
    det(J^T J)^-d``, times the likelihood; ``-inf`` where ``J`` has no full column rank."""
    d = jacobians.shape[1]
    with np.errstate(all="ignore"):
        gram = np.einsum("ncj,nck->njk", jacobians, jacobians)
        gram_sign, gram_log_det = np.linalg.slogdet(gram)
        rho = np.linalg.solve(gram, jacobians.transpose(0, 2, 1))
        noise = sigma2 * jacobians @ jacobians.transpose(0, 2, 1) + np.diag(var)
        sign, log_det = np.linalg.slogdet(noise)
        residual = chi_moves[np.newaxis] - np.einsum("ncj,kj->nkc", jacobians, u_moves)
        form = np.einsum("nkc,ncb,nkb->n", residual, np.linalg.inv(noise), residual)
        log_p = (-0.5 * (((rho - mean) / std) ** 2).sum(axis=(1, 2)) - d * gram_log_det
                 - 0.5 * form - 0.5 * len(u_moves) * log_det)
    log_p[~np.isfinite(log_p) | (sign <= 0) | (gram_sign <= 0)] = -np.inf
    return log_p, rho


def _laplace_forward(mean, std, u_moves, chi_moves, sigma2, var, starts, iterations: int = 50):
    """The mode and inverse Hessian of the forward model's log posterior in ``J`` (d, m),
    by Gauss-Newton with step halving from each of ``starts`` (the best mode is kept):
    the likelihood is Gaussian in ``J`` (precision ``S^-1 (x) sum u u^T``, ``S`` at the
    current ``J``), the prior linearised through :func:`~ijpf_drake.core.forward.pinv_derivative`."""
    m, d = mean.shape
    suu = u_moves.T @ u_moves
    suc = u_moves.T @ chi_moves
    prior = 1.0 / std.reshape(-1) ** 2

    def log_posterior(jacobian):
        return float(_log_forward_posterior(jacobian[np.newaxis], mean, std, u_moves,
                                            chi_moves, sigma2, var)[0][0])

    best = None
    for start in starts:
        jacobian = np.array(start, dtype=np.float64)
        value = log_posterior(jacobian)
        if not np.isfinite(value):
            continue
        for _ in range(iterations):
            rho = np.linalg.pinv(jacobian)
            inverse_noise = np.linalg.inv(sigma2 * jacobian @ jacobian.T + np.diag(var))
            linear = pinv_derivative(jacobian, rho)
            hessian = np.kron(inverse_noise, suu) + linear.T @ (prior[:, np.newaxis] * linear)
            gradient = ((inverse_noise @ (suc.T - jacobian @ suu)).reshape(-1)
                        - linear.T @ (prior * (rho - mean).reshape(-1)))
            step = np.linalg.solve(hessian, gradient).reshape(d, m)
            for _ in range(30):
                trial = log_posterior(jacobian + step)
                if trial >= value:
                    break
                step = 0.5 * step
            else:
                break
            jacobian, value = jacobian + step, trial
            if np.abs(step).max() <= 1e-10 * np.abs(jacobian).max():
                break
        if best is None or value > best[0]:
            best = (value, jacobian, hessian)
    if best is None:
        raise ValueError("the forward posterior found no start of finite density")
    covariance = np.linalg.inv(best[2])
    return best[1].reshape(-1), 0.5 * (covariance + covariance.T)


@dataclasses.dataclass(frozen=True)
class ForwardPosterior:
    """What :func:`forward_posterior` computes of the forward model's posterior.

    Attributes:
        mean: the posterior mean of ``rho``, ``(m, d)``.
        control: the estimate for control of the tempered filter,
            ``E[J]^T E[J J^T]^-1`` (``J = pinv(rho)``; for ``d > m``
            :func:`ijpf_drake.core.forward.control_estimate`), ``(m, d)``: the
            ``rho`` that minimises the posterior expected motion error ``E ||rho J
            - I||_F^2``; the same functional of the posterior as
            :meth:`ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter.estimate`
            (the Bayes estimate for the relative motion error, as ``mean`` is for
            the relative Frobenius error; the mean of a pose ``rho`` misses the
            motions the hand can make by several times this estimate's error).
        effective_sample_size: of the importance sampling.
    """

    mean: np.ndarray
    control: np.ndarray
    effective_sample_size: float


def _forward_posterior_tall(mean, std, prior, u_moves, chi_moves, sigma2, var, rng, *,
                            samples, inflation, dof, defensive_fraction, defensive_scale,
                            noise_prior_scale, noise_scale_max) -> ForwardPosterior:
    """:func:`forward_posterior` for ``d > m``, sampled in ``J``: a multivariate t mixture
    about the Laplace approximation in ``J`` (one per assignment of the rows to the narrow
    or the wide prior with a defensive prior, sharing 80 %; 20 % about the first, its scale
    three times), the density in ``rho`` carried to ``J`` by ``|det drho/dJ| = det(J^T
    J)^-d``."""
    m, d = mean.shape
    row_sigma = np.sqrt(sigma2 + mean**2 @ var)
    starts = [np.linalg.pinv(gaussian_posterior_mean(prior, u_moves, chi_moves, row_sigma)),
              np.linalg.pinv(mean)]
    if np.linalg.matrix_rank(u_moves) == m:
        starts.append(np.linalg.lstsq(u_moves, chi_moves, rcond=None)[0].T)
    assignments = (list(itertools.product((False, True), repeat=m)) if defensive_fraction > 0.0
                   else [(False,) * m])
    centres, roots = [], []
    for wide in assignments:
        scaled = std * np.where(wide, defensive_scale, 1.0)[:, np.newaxis]
        centre, cov = _laplace_forward(mean, scaled, u_moves, chi_moves, sigma2, var, starts)
        centres.append(centre)
        roots.append(inflation * np.linalg.cholesky(cov))
    centres.append(centres[0])
    roots.append(3.0 * roots[0])
    shares = [0.8 / len(assignments)] * len(assignments) + [0.2]
    points, log_q = _student_mixture(rng, centres, roots, shares, samples, dof)
    jacobian = points.reshape(-1, d, m)
    with np.errstate(all="ignore"):
        gram = np.einsum("ncj,nck->njk", jacobian, jacobian)
        sign, log_det_gram = np.linalg.slogdet(gram)
        rho = np.linalg.solve(gram, jacobian.transpose(0, 2, 1))
    extra = np.where(sign > 0, -d * log_det_gram, -np.inf)
    weights = _forward_weights(rho, jacobian, log_q, mean, std, u_moves, chi_moves, sigma2,
                               var, rng, defensive_fraction, defensive_scale, noise_prior_scale,
                               noise_scale_max, extra)
    used = weights > 0.0
    forward = np.einsum("n,ncj->cj", weights[used], jacobian[used])
    second = np.einsum("n,ncj,nbj->cb", weights[used], jacobian[used], jacobian[used])
    return ForwardPosterior(mean=np.einsum("n,nkc->kc", weights[used], rho[used]),
                            control=control_estimate(forward, second),
                            effective_sample_size=float(1.0 / (weights**2).sum()))


def forward_posterior_mean(prior, u_moves, chi_moves, *, sigma: float, chi_noise,
                           rng: np.random.Generator, samples: int = 200_000,
                           inflation: float | None = None, dof: float = 3.0):
    """``(mean (m, d), effective sample size)`` of :func:`forward_posterior` with the plain
    model (a Gaussian prior, the noise scales fixed at 1)."""
    posterior = forward_posterior(prior, u_moves, chi_moves, sigma=sigma, chi_noise=chi_noise,
                                  rng=rng, samples=samples, inflation=inflation, dof=dof)
    return posterior.mean, posterior.effective_sample_size


def forward_posterior(prior, u_moves, chi_moves, *, sigma: float, chi_noise,
                      rng: np.random.Generator, samples: int = 200_000,
                      inflation: float | None = None, dof: float = 3.0,
                      defensive_fraction: float = 0.0, defensive_scale: float = 5.0,
                      noise_prior_scale: float | None = None,
                      noise_scale_max: float = 10.0) -> ForwardPosterior:
    """The posterior of ``rho`` (``m <= d``) under the forward model, by importance sampling.

    The model of :func:`make_move_sequence` (and of the tempered filter):
    ``chi = J (u + e) + n``, ``J = pinv(rho)`` (``rho^-1`` for ``d = m``),
    ``e ~ N(0, sigma^2 I)``, ``n ~
    N(0, diag(lambda_c chi_noise_c^2))``. With the defaults it is the model
    that made the data: the prior's independent Gaussian entries and
    ``lambda = 1``. The tempered filter's own model is selected by its
    options: ``defensive_fraction`` > 0 makes each row's prior the mixture
    ``(1 - f) N(mu, std^2) + f N(mu, (defensive_scale std)^2)``, and
    ``noise_prior_scale`` (not None) learns each ``lambda_c`` in ``[1,
    noise_scale_max]`` with an exponential prior of that mean on ``log
    lambda_c``. Unlike :func:`gaussian_posterior_mean`, whose model regresses
    ``u`` on the noisy ``chi`` (and so shrinks ``rho`` wherever a move shifts
    the POM by about its noise), this is the exact posterior of a forward
    model; an estimator of that model is judged against it.

    For ``d = m`` the proposal for ``rho`` is a multivariate t (``dof``)
    mixture: 80 % about the Laplace approximation of the posterior
    (Gauss-Newton from the Gaussian-regression posterior mean, covariance
    inflated ``inflation^2``, 3 by default), 20 % about the prior (inflated
    alike); with a defensive prior the 80 % is shared by the Laplace
    approximations under each assignment of the rows to the narrow or the wide
    prior, and half of the 20 % is about the wide prior (inflated alike). For
    ``d > m`` (task space ``"pose"``) half of each move's constraints are
    curved in ``rho`` (``chi`` in its row space) and all are linear in ``J``,
    so the sample is drawn in ``J`` (:func:`_forward_posterior_tall`): the
    Laplace approximations there (Gauss-Newton with step halving from the
    best of the pseudo-inverses of the regression mean and of the prior mean
    and the least-squares ``J``; ``inflation`` 1.5 by default, for 18
    dimensions), the density in ``rho`` carried to ``J`` by ``|det drho/dJ| =
    det(J^T J)^-d``. The noise scales are drawn from their (nearly)
    conditional posterior given each sample's ``rho``
    (:func:`_propose_noise_scales`). The effective sample size says how well
    it covered the posterior.

    Raises:
        ValueError: a prior with more motors than task dimensions, shapes that do
        not match it, bad noise (for ``d > m`` every ``chi_noise`` entry must be
        > 0) or model options.
    """
    mean = np.asarray(prior.mean, dtype=np.float64)
    std = np.asarray(prior.std, dtype=np.float64)
    m, d = mean.shape
    if m > d:
        raise ValueError(f"the forward posterior needs at most as many motors as task "
                         f"dimensions (m <= d), got a prior of shape {mean.shape!r}")
    u_moves = np.asarray(u_moves, dtype=np.float64)
    chi_moves = np.asarray(chi_moves, dtype=np.float64)
    if u_moves.ndim != 2 or u_moves.shape[1] != m or chi_moves.shape != (u_moves.shape[0], d):
        raise ValueError(f"u_moves and chi_moves must have shapes (n, {m}) and (n, {d}), got "
                         f"{u_moves.shape!r} and {chi_moves.shape!r}")
    var = np.broadcast_to(np.asarray(chi_noise, dtype=np.float64), (d,)) ** 2
    sigma2 = float(sigma) ** 2
    if not (np.isfinite(var).all() and (var >= 0).all() and np.isfinite(sigma2)):
        raise ValueError(f"sigma and chi_noise must be finite and >= 0, got {sigma!r}, "
                         f"{chi_noise!r}")
    if sigma2 == 0.0 and not (var > 0).all():
        raise ValueError("with sigma 0, chi_noise must be > 0 on every entry")
    if d > m and not (var > 0).all():
        raise ValueError(f"with more task dimensions than motors (d = {d} > m = {m}), "
                         f"chi_noise must be > 0 on every entry")
    if not (0.0 <= defensive_fraction < 1.0) or not (defensive_scale > 1.0):
        raise ValueError(f"defensive_fraction must lie in [0, 1) and defensive_scale be > 1, "
                         f"got {defensive_fraction!r} and {defensive_scale!r}")
    if noise_prior_scale is not None and not (noise_prior_scale > 0 and noise_scale_max > 1):
        raise ValueError(f"noise_prior_scale must be > 0 and noise_scale_max > 1, got "
                         f"{noise_prior_scale!r} and {noise_scale_max!r}")
    _check_rng(rng)
    if d > m:
        return _forward_posterior_tall(
            mean, std, prior, u_moves, chi_moves, sigma2, var, rng, samples=samples,
            inflation=1.5 if inflation is None else inflation, dof=dof,
            defensive_fraction=defensive_fraction, defensive_scale=defensive_scale,
            noise_prior_scale=noise_prior_scale, noise_scale_max=noise_scale_max)
    inflation = 3.0 if inflation is None else inflation
    # The proposal's components: the Laplace approximation, the prior, the wide prior.
    row_sigma = np.sqrt(sigma2 + mean**2 @ var)
    start = gaussian_posterior_mean(prior, u_moves, chi_moves, row_sigma)
    centre, cov = _laplace(mean, std, u_moves, chi_moves, sigma2, var, start)
    roots = [inflation * np.linalg.cholesky(cov), inflation * np.diag(std.reshape(-1))]
    centres = [centre, mean.reshape(-1)]
    shares = [0.8, 0.2]
    if defensive_fraction > 0.0:
        # Each row's prior is narrow or wide: the Laplace approximation under each of the
        # 2^m assignments shares the Laplace component's 80 %, and the wide prior takes
        # half of the prior's 20 %.
        roots, centres = [], []
        for wide in itertools.product((False, True), repeat=m):
            scaled = std * np.where(wide, defensive_scale, 1.0)[:, np.newaxis]
            centre, cov = _laplace(mean, scaled, u_moves, chi_moves, sigma2, var, start)
            roots.append(inflation * np.linalg.cholesky(cov))
            centres.append(centre)
        prior_root = inflation * np.diag(std.reshape(-1))
        roots += [prior_root, defensive_scale * prior_root]
        centres += [mean.reshape(-1)] * 2
        shares = [0.8 / 2**m] * 2**m + [0.1, 0.1]
    points, log_q = _student_mixture(rng, centres, roots, shares, samples, dof)
    rho = points.reshape(-1, m, d)
    with np.errstate(all="ignore"):
        jacobian = np.linalg.inv(rho)
    weights = _forward_weights(rho, jacobian, log_q, mean, std, u_moves, chi_moves, sigma2, var,
                               rng, defensive_fraction, defensive_scale, noise_prior_scale,
                               noise_scale_max)
    used = weights > 0.0
    forward = np.einsum("n,ncj->cj", weights[used], jacobian[used])
    second = np.einsum("n,ncj,nbj->cb", weights[used], jacobian[used], jacobian[used])
    control = np.linalg.solve(second, forward).T
    return ForwardPosterior(mean=(weights @ points).reshape(m, d), control=control,
                            effective_sample_size=float(1.0 / (weights**2).sum()))
