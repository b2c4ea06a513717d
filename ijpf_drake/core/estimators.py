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
  spread, and the numbers of the convergence test);
* ``estimate()`` returns a copy of the current ``(m, d)`` estimate;
* ``row_covariance()`` ``(m, d, d)``: the covariance of each row of the
  estimate under the estimator's own model; ``noise_variance()`` ``(m,)``:
  the variance of each motor's noise it assumes;
* ``converged``: by :class:`~ijpf_drake.core.convergence.ConvergenceTest`
  (``convergence="posterior"``, the default): the posterior is concentrated
  (relative spread below ``tolerance``, default 0.1) for ``patience``
  updates (default 3) and it predicted those moves within their noise; the
  same test the particle filter is held to (see
  :mod:`ijpf_drake.core.convergence`). ``convergence="relative_change"`` is
  the older rule: ``||B_new - B_old||_F / ||B_old||_F`` below ``tolerance``
  (default 1e-2) for ``patience`` consecutive updates, which a Broyden
  estimator with a small step or an RLS with a large memory meets whatever
  its error. Either turns false again if a later update fails it;
* ``iterations`` counts updates; ``reset(initial=None)`` starts over (from a
  new initial estimate of the same shape if given).

The noise model, the same for all three (and the particle filter's): ``u_k -
B_k chi_delta`` has the variance ``sigma^2 + sum_c B_kc^2 chi_noise_c^2``
(``sigma`` the motors' own noise, rad, default :data:`DEFAULT_SIGMA` like the
scenarios' filter; ``chi_noise`` the std of each entry of the POM delta's
noise, default 0), evaluated at the current estimate.

The estimators (``e = u - B chi`` is the a-priori prediction error, ``B_k``
row k, ``s_k^2`` its noise variance):

:class:`BroydenEstimator`
    Broyden's secant update, ``B <- B + step * e chi^T / (chi^T chi)``. No
    memory beyond ``B``: each update makes ``B`` fit the latest move (fully
    for ``step = 1``), so measurement noise keeps it moving; it corrects
    ``B`` only along the directions of ``chi`` seen, and an ill-conditioned
    Jacobian's weak directions are seen rarely, so it is slow there. Its
    covariance is that of a linear estimator with Broyden's gain ``K = step
    chi / (chi^T chi)``, ``P_k <- (I - K chi^T) P_k (I - K chi^T)^T + s_k^2 K
    K^T`` (exact for the model), started from the prior's: it stays at about
    ``s_k^2 / |chi|^2`` along the latest moves, so Broyden concentrates only
    where the noise is small against the moves.
:class:`RecursiveLeastSquaresEstimator`
    Exponentially weighted least squares, one matrix ``P_k`` per row:
    ``g = P_k chi / (lambda + chi^T P_k chi)``, ``B_k <- B_k + e_k g``,
    ``P_k <- (P_k - P_k chi chi^T P_k / (lambda + chi^T P_k chi)) / lambda``.
    ``P_k`` is in units of the noise variance (``row_covariance = s_k^2
    P_k``). Started from a prior (``initial_std``, what
    :func:`make_estimator` does: ``P_k = diag(std_k^2) / s_k^2``) with
    ``forgetting = 1`` and ``chi_noise = 0`` it is the exact Gaussian
    posterior mean, the same as the Kalman filter's; with a large
    ``initial_covariance`` shared by the rows (the classic form) it is batch
    least squares of ``u`` on ``chi_delta``, ridge-regularised towards the
    initial estimate with weight ``1 / initial_covariance``.
:class:`KalmanEstimator`
    A Kalman filter on ``B`` with a random-walk model, one ``(d, d)`` block
    per row (the rows stay independent: the motors' noises are): the block
    grows by ``process_noise**2`` per update, and the measurement is ``u_k =
    B_k chi + v_k`` with ``v_k`` of variance ``s_k^2`` (or
    ``measurement_noise**2`` if given). Starting from a prior's per-entry std
    it is Bayesian linear regression with that prior (for ``process_noise =
    0``).

:func:`make_estimator` builds one by name (:data:`ESTIMATORS`) from an
:class:`~ijpf_drake.core.prior.InverseJacobianPrior`: the initial estimate is
``prior.mean`` and, for all three, the initial covariance is the prior's
(``initial_std = prior.std``), so a comparison is fair when they are also
given the filter's ``sigma`` and ``chi_noise`` and the same moves.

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

from ijpf_drake.core.convergence import (
    DEFAULT_PATIENCE,
    DEFAULT_QUANTILE,
    DEFAULT_TOLERANCE,
    ConvergenceCheck,
    ConvergenceTest,
    predictive_statistic,
)
from ijpf_drake.core.prior import InverseJacobianPrior

DEFAULT_SIGMA = 0.002
"""Default motor noise ``sigma``, radians (the scenarios' filter's)."""

CONVERGENCE_RULES = ("posterior", "relative_change")
"""Names of the convergence rules (module docstring); the first is the default."""

DEFAULT_RELATIVE_CHANGE_TOLERANCE = 1e-2
"""Default ``tolerance`` of ``convergence="relative_change"``."""

DEFAULT_RLS_INITIAL_COVARIANCE = 1e8
"""RLS's ``initial_covariance`` when neither it nor ``initial_std`` is given."""


@dataclasses.dataclass(frozen=True)
class EstimatorUpdate:
    """What one ``update`` did.

    Attributes:
        iteration: number of updates so far, including this one.
        prediction_error: ``||u - B chi_delta||`` with ``B`` from before the
            update, radians.
        relative_change: ``||B_new - B_old||_F / ||B_old||_F`` (``inf`` if
            ``B_old`` is zero and the estimate moved).
        spread: the estimator's own scalar uncertainty, as before the shared
            test existed: for Broyden the relative change; for RLS
            ``sqrt(mean_k trace(P_k))`` (``sqrt(trace(P))`` when the rows
            share one ``P``); for the Kalman filter the norm of the per-entry
            posterior std.
        relative_spread: :func:`~ijpf_drake.core.convergence.motion_spread`
            of the updated estimate and :meth:`~InverseJacobianEstimator.row_covariance`.
        predictive: the mean per degree of freedom of the predictive
            statistics of the last ``patience`` moves (about 1 if the model
            is calibrated); see :mod:`ijpf_drake.core.convergence`.
        step_motor_std_rad: the posterior std (rad) of the motor error of a
            1 mm POM move.

    The last three are computed under either convergence rule.
    """

    iteration: int
    prediction_error: float
    relative_change: float
    spread: float
    relative_spread: float
    predictive: float
    step_motor_std_rad: float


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


def _entry_array(value, *, name: str, shape: tuple[int, int], allow_zero: bool) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a number or a {shape!r} array, got {value!r}") from error
    if array.ndim == 0:
        array = np.full(shape, float(array))
    if array.shape != shape:
        raise ValueError(f"{name} must be a number or a {shape!r} array, got shape {array.shape!r}")
    bad = ~np.isfinite(array) | ((array < 0) if allow_zero else (array <= 0))
    if bad.any():
        relation = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {relation} everywhere, got {array.tolist()!r}")
    return array


def _chi_noise(value, n_task: int) -> np.ndarray:
    try:
        noise = np.broadcast_to(np.asarray(value, dtype=np.float64), (n_task,)).copy()
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"chi_noise must be a number or {n_task} numbers (one per entry of chi_delta), "
            f"got {value!r}") from error
    if not (np.isfinite(noise).all() and (noise >= 0.0).all()):
        raise ValueError(f"chi_noise must be finite and >= 0, got {value!r}")
    return noise


def _diagonal_blocks(std: np.ndarray) -> np.ndarray:
    """``(m, d)`` per-entry std -> ``(m, d, d)`` diagonal covariance blocks."""
    m, d = std.shape
    blocks = np.zeros((m, d, d))
    blocks[:, np.arange(d), np.arange(d)] = std**2
    return blocks


def _symmetric(blocks: np.ndarray) -> np.ndarray:
    return 0.5 * (blocks + np.swapaxes(blocks, 1, 2))


class InverseJacobianEstimator(abc.ABC):
    """Common machinery of the baselines (abstract: use a subclass).

    Args:
        initial: ``(m, d)`` initial estimate of the inverse Jacobian.
        sigma: the motors' noise std, radians, > 0.
        chi_noise: std of the noise on each entry of ``chi_delta``, a number
            or ``d`` numbers, >= 0 (module docstring: the noise model).
        convergence: a name of :data:`CONVERGENCE_RULES`.
        tolerance: ``"posterior"``: bound on the relative spread (default
            0.1); ``"relative_change"``: bound on the relative change
            (default 1e-2).
        patience: consecutive passing updates needed for ``converged``.
        quantile: of chi-square for the predictive check (``"posterior"``).
    """

    name = "base"

    def __init__(
        self,
        initial,
        *,
        sigma: float = DEFAULT_SIGMA,
        chi_noise=0.0,
        convergence: str = "posterior",
        tolerance: float | None = None,
        patience: int = DEFAULT_PATIENCE,
        quantile: float = DEFAULT_QUANTILE,
    ) -> None:
        self._initial = _as_initial(initial)
        self._sigma = _check_number(sigma, name="sigma", low=0.0, low_open=True)
        self._chi_noise = _chi_noise(chi_noise, self._initial.shape[1])
        if not isinstance(convergence, str) or convergence not in CONVERGENCE_RULES:
            raise ValueError(
                f"convergence must be one of {list(CONVERGENCE_RULES)!r}, got {convergence!r}")
        self._convergence = convergence
        if tolerance is None:
            tolerance = (DEFAULT_TOLERANCE if convergence == "posterior"
                         else DEFAULT_RELATIVE_CHANGE_TOLERANCE)
        self._tolerance = _check_number(tolerance, name="tolerance", low=0.0, low_open=True)
        if (
            isinstance(patience, bool)
            or not isinstance(patience, (int, np.integer))
            or patience < 1
        ):
            raise ValueError(f"patience must be an integer >= 1, got {patience!r}")
        self._patience = int(patience)
        # Under "relative_change" the shared test still reports its numbers
        # (with its own default tolerance); only its verdict is unused.
        self._test = ConvergenceTest(
            tolerance=self._tolerance if convergence == "posterior" else DEFAULT_TOLERANCE,
            patience=self._patience, quantile=quantile)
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
    def sigma(self) -> float:
        """The motors' noise std (rad)."""
        return self._sigma

    @property
    def chi_noise(self) -> np.ndarray:
        """A copy of the ``(d,)`` std of the noise on ``chi_delta``."""
        return self._chi_noise.copy()

    @property
    def convergence(self) -> str:
        """The convergence rule's name (:data:`CONVERGENCE_RULES`)."""
        return self._convergence

    @property
    def tolerance(self) -> float:
        """The convergence rule's tolerance (on the relative spread or the relative change)."""
        return self._tolerance

    @property
    def patience(self) -> int:
        """Consecutive passing updates the convergence rule needs."""
        return self._patience

    @property
    def iterations(self) -> int:
        """Number of updates since construction or the last ``reset``."""
        return self._iterations

    @property
    def converged(self) -> bool:
        """The convergence rule's verdict after the last update (module docstring)."""
        if self._convergence == "posterior":
            return self._test.converged
        return self._small_streak >= self._patience

    @property
    def last_check(self) -> ConvergenceCheck | None:
        """The shared test's last :class:`~ijpf_drake.core.convergence.ConvergenceCheck`."""
        return self._test.last_check

    def estimate(self) -> np.ndarray:
        """A copy of the current ``(m, d)`` estimate."""
        return self._estimate.copy()

    def noise_variance(self) -> np.ndarray:
        """``(m,)``: ``sigma^2 + sum_c B_kc^2 chi_noise_c^2`` at the current estimate."""
        return self._sigma**2 + self._estimate**2 @ self._chi_noise**2

    @abc.abstractmethod
    def row_covariance(self) -> np.ndarray:
        """``(m, d, d)`` float64: the covariance of each row of the current estimate."""

    def _predictive_row_covariance(self) -> np.ndarray:
        """The row covariance a new move is predicted with (before its update)."""
        return self.row_covariance()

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
        self._test.reset()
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
        predictive = predictive_statistic(
            estimate=previous, row_covariance=self._predictive_row_covariance(),
            noise_variance=self.noise_variance(), u=u, chi_delta=chi_delta)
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
        check = self._test.check(
            estimate=updated, row_covariance=self.row_covariance(), predictive=predictive)
        if spread is None:
            spread = relative_change
        return EstimatorUpdate(
            iteration=self._iterations,
            prediction_error=prediction_error,
            relative_change=relative_change,
            spread=float(spread),
            relative_spread=check.relative_spread,
            predictive=check.predictive,
            step_motor_std_rad=check.step_motor_std_rad,
        )

    @abc.abstractmethod
    def _step(self, u: np.ndarray, chi_delta: np.ndarray) -> tuple[np.ndarray, float | None]:
        """Return the updated estimate and the spread (``None``: use the relative change).

        Called with the estimate from before the update in ``self._estimate``
        (so ``noise_variance()`` is at it); updates the covariances; must
        raise before changing any state.
        """


class BroydenEstimator(InverseJacobianEstimator):
    """Broyden's secant update on the inverse Jacobian.

    ``B <- B + step * (u - B chi) chi^T / (chi^T chi)``.

    Args:
        initial: ``(m, d)`` initial estimate.
        step: relaxation factor in (0, 2) (1 = the classic update, which
            makes ``B`` reproduce the latest move exactly; smaller averages
            the noise at the cost of speed).
        initial_std: per-entry std of ``initial``, a number or ``(m, d)``
            array, > 0, where the covariance of the estimate starts (module
            docstring); :func:`make_estimator` passes ``prior.std``. None:
            every entry the rms of ``initial``'s entries (1 if all are 0), a
            vague start. It does not change the estimate, only
            :meth:`row_covariance` and so the convergence test.
        sigma, chi_noise, convergence, tolerance, patience, quantile: see
            :class:`InverseJacobianEstimator`.
    """

    name = "broyden"

    def __init__(self, initial, *, step: float = 1.0, initial_std=None, **options):
        self._step_size = _check_number(
            step, name="step", low=0.0, high=2.0, low_open=True, high_open=True
        )
        shape = _as_initial(initial).shape
        self._initial_std = (None if initial_std is None else _entry_array(
            initial_std, name="initial_std", shape=shape, allow_zero=False))
        super().__init__(initial, **options)

    def row_covariance(self) -> np.ndarray:
        """``(m, d, d)``: the Joseph-form covariance of Broyden's estimate (module docstring)."""
        return self._covariance.copy()

    def _reset_state(self) -> None:
        std = self._initial_std
        if std is None:
            rms = float(np.sqrt(np.mean(self._initial**2)))
            std = np.full(self.shape, rms if rms > 0 else 1.0)
        self._covariance = _diagonal_blocks(std)

    def _step(self, u, chi_delta):
        squared_norm = float(chi_delta @ chi_delta)
        if squared_norm == 0.0:
            raise ValueError(
                f"chi_delta is zero ({chi_delta.tolist()!r}); Broyden's update divides by "
                "chi_delta^T chi_delta and needs a POM change"
            )
        error = u - self._estimate @ chi_delta
        gain = (self._step_size / squared_norm) * chi_delta
        reduction = np.eye(self.n_task) - np.outer(gain, chi_delta)
        covariance = reduction @ self._covariance @ reduction.T + self.noise_variance()[
            :, np.newaxis, np.newaxis] * np.outer(gain, gain)
        self._covariance = _symmetric(covariance)
        return self._estimate + np.outer(error, gain), None


class RecursiveLeastSquaresEstimator(InverseJacobianEstimator):
    """Recursive least squares with a forgetting factor on the inverse Jacobian.

    One matrix ``P_k`` per row, in units of the noise variance (the row's
    covariance is ``noise_variance_k * P_k``). The classic form shares one
    ``P`` by all rows (``initial_covariance`` a number or a ``(d, d)``
    matrix); a prior with per-entry variances needs one per row
    (``initial_std``, or ``(m, d, d)`` matrices).

    Args:
        initial: ``(m, d)`` initial estimate.
        forgetting: lambda in (0, 1]; 1 for a fixed grasp (batch least
            squares), 0.95-0.99 to track a grasp that changes slowly. Below 1,
            ``P`` grows without bound in directions that are never excited.
        initial_covariance: ``P`` at the start: a number (times the identity)
            or a symmetric positive-definite ``(d, d)`` matrix shared by the
            rows, or ``(m, d, d)`` such matrices, one per row, in
            (task-space unit)^-2. Large means "trust the data": the estimate
            is pulled towards ``initial`` with weight ``1 / initial_covariance``.
            The default (:data:`DEFAULT_RLS_INITIAL_COVARIANCE`, 1e8, used
            when neither this nor ``initial_std`` is given) is large against
            the ``chi_delta chi_delta^T`` of sub-millimetre moves (1e-8 to
            1e-6 m^2).
        initial_std: per-entry prior std of ``initial``, a number or ``(m,
            d)`` array, > 0, instead of ``initial_covariance``: ``P_k =
            diag(initial_std_k^2) / noise_variance_k`` (at the initial
            estimate), which makes RLS with ``forgetting = 1`` the Gaussian
            posterior of that prior (what :func:`make_estimator` passes:
            ``prior.std``).
        max_covariance: ``None`` (classic RLS) or a bound on each ``P_k``'s
            eigenvalues, applied after every update: with forgetting, ``P``
            then stops growing in directions the moves do not excite
            (covariance windup, which makes one unusual move swing the
            estimate), while the excited directions still forget. Set it
            above their steady state ``(1 - forgetting) / |x|^2`` (``x`` the
            regressor of a typical move), or the bound is active everywhere
            and the update is a constant-gain (normalised LMS) one.
        sigma, chi_noise, convergence, tolerance, patience, quantile: see
            :class:`InverseJacobianEstimator`.

    Raises:
        ValueError: a bad option, or both ``initial_covariance`` and
            ``initial_std``.
    """

    name = "rls"

    def __init__(
        self,
        initial,
        *,
        forgetting: float = 1.0,
        initial_covariance=None,
        initial_std=None,
        max_covariance: float | None = None,
        **options,
    ):
        self._forgetting = _check_number(
            forgetting, name="forgetting", low=0.0, high=1.0, low_open=True
        )
        self._max_covariance = (None if max_covariance is None else _check_number(
            max_covariance, name="max_covariance", low=0.0, low_open=True))
        shape = _as_initial(initial).shape
        if initial_covariance is not None and initial_std is not None:
            raise ValueError(
                "give initial_covariance or initial_std, not both; got initial_covariance="
                f"{initial_covariance!r} and initial_std={initial_std!r}")
        self._initial_std = (None if initial_std is None else _entry_array(
            initial_std, name="initial_std", shape=shape, allow_zero=False))
        self._shared = initial_std is None and np.ndim(
            DEFAULT_RLS_INITIAL_COVARIANCE if initial_covariance is None else initial_covariance
        ) in (0, 2)
        self._initial_covariance = (None if initial_std is not None else _rls_covariance(
            DEFAULT_RLS_INITIAL_COVARIANCE if initial_covariance is None else initial_covariance,
            shape=shape))
        super().__init__(initial, **options)

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the RLS matrix: ``(d, d)`` ``P`` if the rows share one, else ``(m, d, d)``."""
        return self._covariance[0].copy() if self._shared else self._covariance.copy()

    def row_covariance(self) -> np.ndarray:
        """``(m, d, d)``: ``noise_variance_k * P_k``."""
        return self.noise_variance()[:, np.newaxis, np.newaxis] * self._covariance

    def _reset_state(self) -> None:
        if self._initial_std is not None:
            self._covariance = _diagonal_blocks(self._initial_std) / self.noise_variance()[
                :, np.newaxis, np.newaxis]
        else:
            self._covariance = self._initial_covariance.copy()

    def _step(self, u, chi_delta):
        covariance = self._covariance
        projected = covariance @ chi_delta                       # (m, d)
        denominator = self._forgetting + projected @ chi_delta   # (m,)
        gain = projected / denominator[:, np.newaxis]
        error = u - self._estimate @ chi_delta
        updated = self._estimate + error[:, np.newaxis] * gain
        covariance = (covariance - projected[:, :, np.newaxis] * gain[:, np.newaxis, :]) / (
            self._forgetting)
        covariance = _symmetric(covariance)
        if self._max_covariance is not None:
            values, vectors = np.linalg.eigh(covariance)
            over = values[:, -1] > self._max_covariance
            if over.any():
                clipped = np.minimum(values[over], self._max_covariance)
                covariance[over] = (vectors[over] * clipped[:, np.newaxis, :]) @ np.swapaxes(
                    vectors[over], 1, 2)
        self._covariance = covariance
        mean_trace = float(np.trace(covariance, axis1=1, axis2=2).mean())
        return updated, math.sqrt(max(mean_trace, 0.0))


def _rls_covariance(value, *, shape: tuple[int, int]) -> np.ndarray:
    """``initial_covariance`` (number, ``(d, d)`` or ``(m, d, d)``) -> ``(m, d, d)``, validated."""
    n_motors, n_task = shape
    if np.ndim(value) == 0:
        number = _check_number(value, name="initial_covariance", low=0.0, low_open=True)
        return np.broadcast_to(number * np.eye(n_task), (n_motors, n_task, n_task)).copy()
    try:
        covariance = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"initial_covariance must be an array of numbers, got {value!r}") from error
    if covariance.shape == (n_task, n_task):
        covariance = np.broadcast_to(covariance, (n_motors, n_task, n_task)).copy()
    if covariance.shape != (n_motors, n_task, n_task):
        raise ValueError(
            f"initial_covariance must be a number, a ({n_task}, {n_task}) matrix or "
            f"({n_motors}, {n_task}, {n_task}) matrices, got shape {np.shape(value)!r}"
        )
    if not np.isfinite(covariance).all() or not np.allclose(
            covariance, np.swapaxes(covariance, 1, 2)):
        raise ValueError(
            f"initial_covariance must be finite and symmetric, got {np.asarray(value).tolist()!r}"
        )
    eigenvalues = np.linalg.eigvalsh(covariance)
    if eigenvalues.min() <= 0:
        raise ValueError(
            "initial_covariance must be positive definite, got eigenvalues "
            f"{eigenvalues.tolist()!r}"
        )
    return covariance


class KalmanEstimator(InverseJacobianEstimator):
    """Kalman filter on ``B`` with a random-walk model, one block per row.

    Args:
        initial: ``(m, d)`` initial estimate (the state mean).
        initial_std: initial per-entry std of ``B``, a number or ``(m, d)``
            array, > 0 (from a prior: ``prior.std``). The initial covariance
            is diagonal.
        process_noise: per-update random-walk std of each entry, a number or
            ``(m, d)`` array, >= 0 (0 for a fixed grasp).
        measurement_noise: None (the default): each motor's measurement
            variance is the noise model's, ``sigma^2 + sum_c B_kc^2
            chi_noise_c^2`` at the estimate before the update. A number > 0
            overrides it: the std of every motor's measurement noise (the
            same units as ``u``), and then :meth:`noise_variance` is its square.
        sigma, chi_noise, convergence, tolerance, patience, quantile: see
            :class:`InverseJacobianEstimator`.
    """

    name = "kalman"

    def __init__(
        self,
        initial,
        *,
        initial_std,
        process_noise=0.0,
        measurement_noise: float | None = None,
        **options,
    ):
        shape = _as_initial(initial).shape
        self._initial_std = _entry_array(
            initial_std, name="initial_std", shape=shape, allow_zero=False
        )
        self._process_variance = (
            _entry_array(process_noise, name="process_noise", shape=shape, allow_zero=True) ** 2
        )
        self._measurement_variance = (None if measurement_noise is None else _check_number(
            measurement_noise, name="measurement_noise", low=0.0, low_open=True) ** 2)
        super().__init__(initial, **options)

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the ``(m d, m d)`` state covariance (row-major ``vec(B)``, block diagonal)."""
        n_motors, n_task = self.shape
        full = np.zeros((n_motors * n_task, n_motors * n_task))
        for k in range(n_motors):
            full[k * n_task:(k + 1) * n_task, k * n_task:(k + 1) * n_task] = self._blocks[k]
        return full

    @property
    def entry_std(self) -> np.ndarray:
        """Current per-entry posterior std of ``B``, ``(m, d)``."""
        return np.sqrt(np.clip(np.diagonal(self._blocks, axis1=1, axis2=2), 0.0, None))

    def noise_variance(self) -> np.ndarray:
        """``(m,)``: the noise model's at the current estimate, or ``measurement_noise**2``."""
        if self._measurement_variance is not None:
            return np.full(self.n_motors, self._measurement_variance)
        return super().noise_variance()

    def row_covariance(self) -> np.ndarray:
        """``(m, d, d)``: the posterior blocks."""
        return self._blocks.copy()

    def _predictive_row_covariance(self) -> np.ndarray:
        return self._blocks + _diagonal_blocks(np.sqrt(self._process_variance))

    def _reset_state(self) -> None:
        self._blocks = _diagonal_blocks(self._initial_std)

    def _step(self, u, chi_delta):
        variance = self.noise_variance()
        covariance = self._predictive_row_covariance()
        cross = covariance @ chi_delta                            # (m, d)
        innovation_variance = cross @ chi_delta + variance        # (m,)
        gain = cross / innovation_variance[:, np.newaxis]         # (m, d)
        innovation = u - self._estimate @ chi_delta
        state = self._estimate + innovation[:, np.newaxis] * gain
        # Joseph form keeps each block symmetric positive semi-definite.
        reduction = np.eye(self.n_task) - gain[:, :, np.newaxis] * chi_delta   # (m, d, d)
        covariance = reduction @ covariance @ np.swapaxes(reduction, 1, 2) + variance[
            :, np.newaxis, np.newaxis] * (gain[:, :, np.newaxis] * gain[:, np.newaxis, :])
        self._blocks = _symmetric(covariance)
        spread = math.sqrt(max(float(np.trace(self._blocks, axis1=1, axis2=2).sum()), 0.0))
        return state, spread


ESTIMATORS: dict[str, type[InverseJacobianEstimator]] = {
    "broyden": BroydenEstimator,
    "rls": RecursiveLeastSquaresEstimator,
    "kalman": KalmanEstimator,
}
"""Estimator name -> class, for :func:`make_estimator`."""


def make_estimator(name: str, prior: InverseJacobianPrior, **options) -> InverseJacobianEstimator:
    """Build the estimator called ``name`` starting from ``prior``.

    The initial estimate is ``prior.mean`` and the initial covariance the
    prior's: ``initial_std = prior.std`` unless ``options`` gives one (or,
    for ``"rls"``, an ``initial_covariance``: the classic, prior-free RLS).
    ``options`` are the class's keyword arguments (``step``, ``forgetting``,
    ``initial_covariance``, ``max_covariance``, ``process_noise``,
    ``measurement_noise``, and the common ``sigma``, ``chi_noise``,
    ``convergence``, ``tolerance``, ``patience``, ``quantile``). The
    convergence rule is ``"posterior"``, the test the particle filter shares,
    unless ``options`` names another. For a fair comparison with the filter
    pass its ``sigma`` and ``chi_noise``.

    Raises:
        ValueError: unknown ``name`` (the message lists :data:`ESTIMATORS`),
            ``prior`` not an :class:`InverseJacobianPrior`, or a bad option.
    """
    if not isinstance(name, str) or name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r}; expected one of {sorted(ESTIMATORS)!r}")
    if not isinstance(prior, InverseJacobianPrior):
        raise ValueError(f"prior must be an InverseJacobianPrior, got {prior!r}")
    if not (name == "rls" and "initial_covariance" in options):
        options.setdefault("initial_std", prior.std)
    options.setdefault("convergence", "posterior")
    return ESTIMATORS[name](prior.mean, **options)
