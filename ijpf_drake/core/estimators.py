"""Baseline model-free estimators of the inverse Jacobian (pure NumPy).

Recommended import::

    from ijpf_drake.core.estimators import make_estimator

    estimator = make_estimator("rls", prior)          # or "broyden", "kalman"
    while not estimator.converged:
        u, chi_delta = explore()                       # a move and its POM delta
        record = estimator.update(u, chi_delta)
    inverse_jacobian = estimator.estimate()            # (m, d)

These are the classic estimators of uncalibrated visual servoing, here
estimating the *inverse* Jacobian ``B`` (``u = B @ chi_delta``, shape
``(m, d)``) directly, like the particle filter: the regressor is the POM
change ``chi_delta`` (d,) and the target the motor move ``u`` (m,), so the
roles of ``dq`` and ``dy`` in the usual forward formulas are swapped. They
share the particle filter's interface:

* ``update(u, chi_delta)`` folds in one exploratory move and returns an
  :class:`EstimatorUpdate` (iteration, prediction error, relative change,
  spread);
* ``estimate()`` returns a copy of the current ``(m, d)`` estimate;
* ``converged``: the relative change ``||B_new - B_old||_F / ||B_old||_F``
  was below ``tolerance`` for ``patience`` consecutive updates (defaults 1e-2
  and 3, like the paper's three-iteration rule); it turns false again if a
  later update moves the estimate by more;
* ``iterations`` counts updates; ``reset(initial=None)`` starts over (from a
  new initial estimate of the same shape if given).

The estimators (``e = u - B chi`` is the a-priori prediction error):

:class:`BroydenEstimator`
    Broyden's secant update, ``B <- B + step * e chi^T / (chi^T chi)``. No
    memory beyond ``B``: each update makes ``B`` fit the latest move (fully
    for ``step = 1``), so measurement noise keeps it moving; it corrects
    ``B`` only along the directions of ``chi`` seen, and an ill-conditioned
    Jacobian's weak directions are seen rarely, so it is slow there.
:class:`RecursiveLeastSquaresEstimator`
    Exponentially weighted least squares: ``k = P chi / (lambda + chi^T P chi)``,
    ``B <- B + e k^T``, ``P <- (P - P chi chi^T P / (lambda + chi^T P chi)) / lambda``.
    With ``forgetting = 1`` and a large ``initial_covariance`` it is batch
    least squares of ``u`` on ``chi_delta``, ridge-regularised towards the
    initial estimate with weight ``1 / initial_covariance``.
:class:`KalmanEstimator`
    A Kalman filter on ``vec(B)`` (row-major) with a random-walk model: the
    state covariance grows by ``process_noise**2`` per update, and the
    measurement is ``u = (I_m kron chi^T) vec(B) + v`` with ``v`` of std
    ``measurement_noise``. Starting from a prior's per-entry std it is
    Bayesian linear regression with that prior (for ``process_noise = 0``).

:func:`make_estimator` builds one by name (:data:`ESTIMATORS`) from an
:class:`~ijpf_drake.core.prior.InverseJacobianPrior`: the initial estimate is
``prior.mean``, and the Kalman filter's initial std is ``prior.std``.

Caveat for task space ``"pose"`` (d = 6 > m): the data determine only
``B @ J = I``; what ``B`` does outside the range of ``J`` is set by the
initial estimate and by the noise, so no estimator here converges to
``pinv(J)`` under anisotropic noise (see :mod:`ijpf_drake.core.synthetic`).
"""

from __future__ import annotations

import abc
import dataclasses
import math

import numpy as np

from ijpf_drake.core.prior import InverseJacobianPrior


@dataclasses.dataclass(frozen=True)
class EstimatorUpdate:
    """What one ``update`` did.

    Attributes:
        iteration: number of updates so far, including this one.
        prediction_error: ``||u - B chi_delta||`` with ``B`` from before the
            update, radians.
        relative_change: ``||B_new - B_old||_F / ||B_old||_F`` (``inf`` if
            ``B_old`` is zero and the estimate moved).
        spread: the estimator's scalar uncertainty: for Broyden the relative
            change (it has no uncertainty model); for RLS ``sqrt(trace(P))``;
            for the Kalman filter the norm of the per-entry posterior std.
    """

    iteration: int
    prediction_error: float
    relative_change: float
    spread: float


def _check_number(
    value,
    *,
    name: str,
    low: float,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``float(value)`` if finite and within the interval, else raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    ok = math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low)
    ok = ok and (value < high if high_open else value <= high)
    if not ok:
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        raise ValueError(
            f"{name} must be finite and in {left}{low!r}, {high!r}{right}, got {value!r}"
        )
    return value


def _as_initial(initial) -> np.ndarray:
    try:
        array = np.array(initial, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"initial must be an array of numbers, got {initial!r}") from error
    if array.ndim != 2 or 0 in array.shape:
        raise ValueError(
            f"initial must be a non-empty (n_motors, n_task) array, got shape {array.shape!r}"
        )
    if not np.isfinite(array).all():
        raise ValueError(f"initial has non-finite entries: {array.tolist()!r}")
    return array


class InverseJacobianEstimator(abc.ABC):
    """Common machinery of the baselines (abstract: use a subclass).

    Args:
        initial: ``(m, d)`` initial estimate of the inverse Jacobian.
        tolerance: relative change below which an update counts as small.
        patience: consecutive small updates needed for ``converged``.
    """

    name = "base"

    def __init__(self, initial, *, tolerance: float = 1e-2, patience: int = 3) -> None:
        self._initial = _as_initial(initial)
        self._tolerance = _check_number(tolerance, name="tolerance", low=0.0, low_open=True)
        if (
            isinstance(patience, bool)
            or not isinstance(patience, (int, np.integer))
            or patience < 1
        ):
            raise ValueError(f"patience must be an integer >= 1, got {patience!r}")
        self._patience = int(patience)
        self.reset()

    @property
    def shape(self) -> tuple[int, int]:
        """``(m, d)``."""
        return self._initial.shape

    @property
    def n_motors(self) -> int:
        """m."""
        return self._initial.shape[0]

    @property
    def n_task(self) -> int:
        """d."""
        return self._initial.shape[1]

    @property
    def iterations(self) -> int:
        """Number of updates since construction or the last ``reset``."""
        return self._iterations

    @property
    def converged(self) -> bool:
        """Relative change below ``tolerance`` for the last ``patience`` updates."""
        return self._small_streak >= self._patience

    def estimate(self) -> np.ndarray:
        """A copy of the current ``(m, d)`` estimate."""
        return self._estimate.copy()

    def reset(self, initial=None) -> None:
        """Start over from ``initial`` (same shape) or the original initial estimate."""
        if initial is not None:
            initial = _as_initial(initial)
            if initial.shape != self._initial.shape:
                raise ValueError(
                    f"initial has shape {initial.shape!r}; this estimator is "
                    f"{self._initial.shape!r}"
                )
            self._initial = initial
        self._estimate = self._initial.copy()
        self._iterations = 0
        self._small_streak = 0
        self._reset_state()

    @abc.abstractmethod
    def _reset_state(self) -> None:
        """Reset subclass state (covariances); the estimate is already reset."""

    def _check_move(self, u, chi_delta) -> tuple[np.ndarray, np.ndarray]:
        checked = []
        for name, value, size in (("u", u, self.n_motors), ("chi_delta", chi_delta, self.n_task)):
            try:
                array = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as error:
                raise ValueError(f"{name} must be an array of numbers, got {value!r}") from error
            if array.shape != (size,):
                raise ValueError(f"{name} must have shape ({size},), got shape {array.shape!r}")
            if not np.isfinite(array).all():
                raise ValueError(f"{name} has non-finite entries: {array.tolist()!r}")
            checked.append(array)
        return checked[0], checked[1]

    def update(self, u, chi_delta) -> EstimatorUpdate:
        """Fold in one move ``u`` (m,) rad and its observed POM delta ``chi_delta`` (d,).

        Raises:
            ValueError: wrong shapes or non-finite entries (naming the
                argument and the expected shape), or an input the estimator
                cannot use (Broyden: ``chi_delta`` all zero).
        """
        u, chi_delta = self._check_move(u, chi_delta)
        previous = self._estimate
        prediction_error = float(np.linalg.norm(u - previous @ chi_delta))
        updated, spread = self._step(u, chi_delta)
        change = float(np.linalg.norm(updated - previous))
        scale = float(np.linalg.norm(previous))
        if scale > 0:
            relative_change = change / scale
        else:
            relative_change = math.inf if change > 0 else 0.0
        self._estimate = updated
        self._iterations += 1
        self._small_streak = self._small_streak + 1 if relative_change < self._tolerance else 0
        if spread is None:
            spread = relative_change
        return EstimatorUpdate(
            iteration=self._iterations,
            prediction_error=prediction_error,
            relative_change=relative_change,
            spread=float(spread),
        )

    @abc.abstractmethod
    def _step(self, u: np.ndarray, chi_delta: np.ndarray) -> tuple[np.ndarray, float | None]:
        """Return the updated estimate and the spread (``None``: use the relative change)."""


class BroydenEstimator(InverseJacobianEstimator):
    """Broyden's secant update on the inverse Jacobian.

    ``B <- B + step * (u - B chi) chi^T / (chi^T chi)``.

    Args:
        initial: ``(m, d)`` initial estimate.
        step: relaxation factor in (0, 2) (1 = the classic update, which
            makes ``B`` reproduce the latest move exactly; smaller averages
            the noise at the cost of speed).
        tolerance, patience: the convergence rule (module docstring).
    """

    name = "broyden"

    def __init__(self, initial, *, step: float = 1.0, tolerance: float = 1e-2, patience: int = 3):
        self._step_size = _check_number(
            step, name="step", low=0.0, high=2.0, low_open=True, high_open=True
        )
        super().__init__(initial, tolerance=tolerance, patience=patience)

    def _reset_state(self) -> None:
        """Broyden keeps no state beyond the estimate."""

    def _step(self, u, chi_delta):
        squared_norm = float(chi_delta @ chi_delta)
        if squared_norm == 0.0:
            raise ValueError(
                f"chi_delta is zero ({chi_delta.tolist()!r}); Broyden's update divides by "
                "chi_delta^T chi_delta and needs a POM change"
            )
        error = u - self._estimate @ chi_delta
        return self._estimate + (self._step_size / squared_norm) * np.outer(error, chi_delta), None


class RecursiveLeastSquaresEstimator(InverseJacobianEstimator):
    """Recursive least squares with a forgetting factor on the inverse Jacobian.

    Args:
        initial: ``(m, d)`` initial estimate.
        forgetting: lambda in (0, 1]; 1 for a fixed grasp (batch least
            squares), 0.95-0.99 to track a grasp that changes slowly. Below 1,
            ``P`` grows without bound in directions that are never excited.
        initial_covariance: ``P`` at the start: a number (times the identity)
            or a symmetric positive-definite ``(d, d)`` matrix, in
            (task-space unit)^-2. Large means "trust the data": the estimate
            is pulled towards ``initial`` with weight ``1 / initial_covariance``.
            The default 1e8 is large against the ``chi_delta chi_delta^T`` of
            sub-millimetre moves (1e-8 to 1e-6 m^2).
        max_covariance: ``None`` (classic RLS) or a bound on ``P``'s
            eigenvalues, applied after every update: with forgetting, ``P``
            then stops growing in directions the moves do not excite
            (covariance windup, which makes one unusual move swing the
            estimate), while the excited directions still forget. Set it
            above their steady state ``(1 - forgetting) / |x|^2`` (``x`` the
            regressor of a typical move), or the bound is active everywhere
            and the update is a constant-gain (normalised LMS) one.
        tolerance, patience: the convergence rule (module docstring).
    """

    name = "rls"

    def __init__(
        self,
        initial,
        *,
        forgetting: float = 1.0,
        initial_covariance=1e8,
        max_covariance: float | None = None,
        tolerance: float = 1e-2,
        patience: int = 3,
    ):
        self._forgetting = _check_number(
            forgetting, name="forgetting", low=0.0, high=1.0, low_open=True
        )
        self._max_covariance = (None if max_covariance is None else _check_number(
            max_covariance, name="max_covariance", low=0.0, low_open=True))
        n_task = _as_initial(initial).shape[1]
        if np.ndim(initial_covariance) == 0:
            value = _check_number(
                initial_covariance, name="initial_covariance", low=0.0, low_open=True
            )
            covariance = value * np.eye(n_task)
        else:
            covariance = np.array(initial_covariance, dtype=np.float64)
            if covariance.shape != (n_task, n_task):
                raise ValueError(
                    f"initial_covariance must be a number or a ({n_task}, {n_task}) matrix, "
                    f"got shape {covariance.shape!r}"
                )
            if not np.isfinite(covariance).all() or not np.allclose(covariance, covariance.T):
                raise ValueError(
                    f"initial_covariance must be finite and symmetric, got {covariance.tolist()!r}"
                )
            if np.linalg.eigvalsh(covariance).min() <= 0:
                raise ValueError(
                    "initial_covariance must be positive definite, got eigenvalues "
                    f"{np.linalg.eigvalsh(covariance).tolist()!r}"
                )
        self._initial_covariance = covariance
        super().__init__(initial, tolerance=tolerance, patience=patience)

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the current ``(d, d)`` RLS matrix ``P``."""
        return self._covariance.copy()

    def _reset_state(self) -> None:
        self._covariance = self._initial_covariance.copy()

    def _step(self, u, chi_delta):
        covariance = self._covariance
        projected = covariance @ chi_delta
        denominator = self._forgetting + float(chi_delta @ projected)
        gain = projected / denominator
        error = u - self._estimate @ chi_delta
        updated = self._estimate + np.outer(error, gain)
        covariance = (covariance - np.outer(projected, gain)) / self._forgetting
        covariance = 0.5 * (covariance + covariance.T)
        if self._max_covariance is not None:
            values, vectors = np.linalg.eigh(covariance)
            if values[-1] > self._max_covariance:
                covariance = (vectors * np.minimum(values, self._max_covariance)) @ vectors.T
        self._covariance = covariance
        return updated, math.sqrt(max(float(np.trace(self._covariance)), 0.0))


def _entry_array(value, *, name: str, shape: tuple[int, int], allow_zero: bool) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.ndim == 0:
        array = np.full(shape, float(array))
    if array.shape != shape:
        raise ValueError(f"{name} must be a number or a {shape!r} array, got shape {array.shape!r}")
    bad = ~np.isfinite(array) | ((array < 0) if allow_zero else (array <= 0))
    if bad.any():
        relation = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {relation} everywhere, got {array.tolist()!r}")
    return array


class KalmanEstimator(InverseJacobianEstimator):
    """Kalman filter on ``vec(B)`` with a random-walk model.

    Args:
        initial: ``(m, d)`` initial estimate (the state mean).
        initial_std: initial per-entry std of ``B``, a number or ``(m, d)``
            array, > 0 (from a prior: ``prior.std``). The initial covariance
            is diagonal.
        process_noise: per-update random-walk std of each entry, a number or
            ``(m, d)`` array, >= 0 (0 for a fixed grasp).
        measurement_noise: std of the motor-move "measurement" noise, radians,
            > 0. The real noise is in ``chi_delta`` and reaches ``u`` as
            ``B @ noise`` (about 1e-3 rad for AprilTag noise on the synthetic
            problems); the default 3e-4 rad trusts the data a little more,
            which on the synthetic benchmark problems
            (:mod:`ijpf_drake.core.synthetic`) converged as fast as 1e-3 for
            task space "position" and faster for "pose".
        tolerance, patience: the convergence rule (module docstring).
    """

    name = "kalman"

    def __init__(
        self,
        initial,
        *,
        initial_std,
        process_noise=0.0,
        measurement_noise: float = 3e-4,
        tolerance: float = 1e-2,
        patience: int = 3,
    ):
        shape = _as_initial(initial).shape
        self._initial_std = _entry_array(
            initial_std, name="initial_std", shape=shape, allow_zero=False
        )
        self._process_variance = (
            _entry_array(process_noise, name="process_noise", shape=shape, allow_zero=True) ** 2
        ).ravel()
        self._measurement_variance = (
            _check_number(measurement_noise, name="measurement_noise", low=0.0, low_open=True) ** 2
        )
        super().__init__(initial, tolerance=tolerance, patience=patience)

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the ``(m d, m d)`` state covariance (row-major ``vec(B)``)."""
        return self._covariance.copy()

    @property
    def entry_std(self) -> np.ndarray:
        """Current per-entry posterior std of ``B``, ``(m, d)``."""
        return np.sqrt(np.clip(np.diag(self._covariance), 0.0, None)).reshape(self.shape)

    def _reset_state(self) -> None:
        self._covariance = np.diag(self._initial_std.ravel() ** 2)

    def _step(self, u, chi_delta):
        n_motors, n_task = self.shape
        covariance = self._covariance + np.diag(self._process_variance)
        observation = np.kron(np.eye(n_motors), chi_delta[np.newaxis, :])
        innovation = u - self._estimate @ chi_delta
        cross = covariance @ observation.T
        innovation_covariance = observation @ cross + self._measurement_variance * np.eye(n_motors)
        gain = np.linalg.solve(innovation_covariance, cross.T).T
        state = self._estimate.ravel() + gain @ innovation
        # Joseph form keeps the covariance symmetric positive semi-definite.
        reduction = np.eye(n_motors * n_task) - gain @ observation
        covariance = reduction @ covariance @ reduction.T + self._measurement_variance * (
            gain @ gain.T
        )
        self._covariance = 0.5 * (covariance + covariance.T)
        spread = math.sqrt(max(float(np.trace(self._covariance)), 0.0))
        return state.reshape(n_motors, n_task), spread


ESTIMATORS: dict[str, type[InverseJacobianEstimator]] = {
    "broyden": BroydenEstimator,
    "rls": RecursiveLeastSquaresEstimator,
    "kalman": KalmanEstimator,
}
"""Estimator name -> class, for :func:`make_estimator`."""


def make_estimator(name: str, prior: InverseJacobianPrior, **options) -> InverseJacobianEstimator:
    """Build the estimator called ``name`` starting from ``prior``.

    The initial estimate is ``prior.mean``; ``"kalman"`` also takes
    ``initial_std = prior.std`` unless ``options`` gives one. ``options`` are
    the class's keyword arguments (``step``, ``forgetting``,
    ``initial_covariance``, ``process_noise``, ``measurement_noise``,
    ``tolerance``, ``patience``).

    Raises:
        ValueError: unknown ``name`` (the message lists :data:`ESTIMATORS`),
            ``prior`` not an :class:`InverseJacobianPrior`, or a bad option.
    """
    if not isinstance(name, str) or name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r}; expected one of {sorted(ESTIMATORS)!r}")
    if not isinstance(prior, InverseJacobianPrior):
        raise ValueError(f"prior must be an InverseJacobianPrior, got {prior!r}")
    if name == "kalman":
        options.setdefault("initial_std", prior.std)
    return ESTIMATORS[name](prior.mean, **options)
