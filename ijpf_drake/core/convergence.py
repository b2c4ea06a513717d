"""When an inverse-Jacobian estimate is good enough to control with (pure NumPy).

Recommended import::

    from ijpf_drake.core.convergence import ConvergenceTest, predictive_statistic

    test = ConvergenceTest()                       # tolerance 0.1, patience 3, quantile 0.99
    while not test.converged:
        u, chi_delta = explore()                   # a motor move (m,) rad and its POM delta (d,)
        predictive = predictive_statistic(         # BEFORE the move is folded in
            estimate=estimate, row_covariance=row_covariance,
            noise_variance=noise_variance, u=u, chi_delta=chi_delta)
        estimate, row_covariance = fold_in(u, chi_delta)
        check = test.check(estimate=estimate, row_covariance=row_covariance,
                           predictive=predictive)  # a ConvergenceCheck, for logging

Every estimator of the inverse Jacobian ``rho`` (``(m, d)``: m motors, d = 3
for task space ``"position"``, 6 for ``"pose"``; model ``u = rho @ chi_delta
+ noise``) shares this test: the particle filter and the classic baselines of
:mod:`ijpf_drake.core.estimators`. It needs three things from an estimator,
the same for all of them:

* ``estimate``: the ``(m, d)`` point estimate (a posterior mean);
* ``row_covariance``: ``(m, d, d)``, the posterior covariance ``Sigma_k`` of
  each row ``rho_k`` (the rows are treated as independent, which they are
  for the Gaussian model with independent motor noise);
* ``noise_variance``: ``(m,)``, the variance of each motor's noise
  ``u_k - rho_k @ chi_delta`` under the estimator's own noise model.

The numbers, in plain words:

``relative_spread`` (:func:`motion_spread`)
    How wrong, relative to its size, the motor move the estimate predicts for
    a motion the hand can make could still be, by the posterior's own
    account: ``sqrt(sum_k trace(Jh^T Sigma_k Jh) / m)`` with ``Jh =
    pinv(estimate)`` the forward Jacobian the estimate implies. It is the
    posterior rms of ``||(rho - estimate) Jh u|| / ||u||`` over moves ``u`` in
    random directions, i.e. the posterior spread of the identifiable
    ("motion") error :meth:`ijpf_drake.core.synthetic.SyntheticProblem.relative_motion_error`
    measures against the truth. Scale-free (no units; 0.1 means a control
    step could be 10 % off) and 0 for a point mass.
``step_motor_std_rad`` (:func:`step_motor_std`)
    The posterior's own uncertainty of the estimate in units a user can
    judge: the std (rad) of the motor error of a 1 mm POM move, rms over the
    three position axes.
``predictive``
    Whether the estimate predicts the moves it had not yet seen within their
    noise: each move's standardized squared one-step-ahead residual
    (:func:`predictive_statistic`) is chi-square with m degrees of freedom if
    the model (estimate, covariance and noise) is right; ``predictive`` is
    their mean over the last ``patience`` moves per degree of freedom, about
    1 when calibrated, far above 1 when the estimate is wrong or its
    covariance too small.

The rule (:class:`ConvergenceTest`): after each update the posterior is
*concentrated* if ``relative_spread < tolerance``; the window of the last
``patience`` predictive statistics *passes* if their sum is at most the
``quantile`` quantile of chi-square with ``m * patience`` degrees of freedom
(Wilson-Hilferty approximation, :func:`chi_square_quantile`; within 1 % of
the exact quantile for the defaults' 9 degrees of freedom). The estimator has
*converged* after ``patience`` consecutive concentrated updates whose window
passes; it turns false again the first time either fails.

Why a collapsed cloud cannot fool it. A shrinking spread alone says only
that the estimator has stopped listening: a particle cloud that has
collapsed on the wrong particle, or a Kalman filter told its noise is tiny,
is "concentrated" whatever the truth. But a concentrated posterior claims to
predict every new move to within the noise, ``noise_variance_k + chi^T
Sigma_k chi`` with ``Sigma_k`` about 0, so a wrong concentrated estimate
misses the next moves by many of its own standard deviations: the
predictive statistics are large and the window fails. Only a posterior that
is both narrow *and* right (or honest about being wide) passes both halves.
The check uses the residual of each move from *before* the move was folded
in: an estimate can always fit a move it has already seen.

What it cannot do: it trusts the noise model. A ``noise_variance`` far below
the real noise fails the predictive check on a good estimate (a sign to
raise ``sigma``); one far above it lets a poor estimate pass (the spread
half still holds it to ``tolerance``, but of a posterior that is itself too
wide then, so it converges late rather than wrong).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import statistics

import numpy as np

DEFAULT_TOLERANCE = 0.1
"""Default bound on the relative spread (:func:`motion_spread`)."""

DEFAULT_PATIENCE = 3
"""Default number of consecutive passing updates (the paper's three-iteration rule)."""

DEFAULT_QUANTILE = 0.99
"""Default chi-square quantile of the predictive check."""

DEFAULT_STEP_M = 1e-3
"""The POM move of :func:`step_motor_std`, metres (the paper's 1 mm)."""

_POSITION_AXES = 3


def _matrix(value, *, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from error
    if array.ndim != 2 or 0 in array.shape:
        raise ValueError(f"{name} must be a non-empty (m, d) array, got shape {array.shape!r}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} has non-finite entries: {array.tolist()!r}")
    return array


def _covariances(value, *, shape: tuple[int, int] | None = None) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"row_covariance must be an array of numbers, got {value!r}") from error
    if array.ndim != 3 or array.shape[1] != array.shape[2] or 0 in array.shape:
        raise ValueError(
            f"row_covariance must have shape (m, d, d), got shape {array.shape!r}")
    if shape is not None and array.shape != (shape[0], shape[1], shape[1]):
        raise ValueError(
            f"row_covariance must have shape ({shape[0]}, {shape[1]}, {shape[1]}) for an "
            f"estimate of shape {shape!r}, got shape {array.shape!r}")
    if not np.isfinite(array).all():
        raise ValueError(f"row_covariance has non-finite entries: {array.tolist()!r}")
    return array


def _right_inverse(estimate: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    m, d = estimate.shape
    if d == m:
        try:
            return np.linalg.inv(estimate)
        except np.linalg.LinAlgError:
            return np.linalg.pinv(estimate)
    try:
        weighted = np.linalg.solve(covariance.sum(axis=0), estimate.T)  # W^-1 B^T
        return weighted @ np.linalg.inv(estimate @ weighted)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(estimate)


def motion_spread(estimate, row_covariance) -> float:
    """The posterior std of the relative motor error of a move the hand can make.

    ``sqrt(sum_k trace(Jh^T Sigma_k Jh) / m)`` with ``Jh`` ``(d, m)`` a right
    inverse of the estimate (``estimate @ Jh = I``): for a motor move ``u`` in
    a random direction the hand moves the POM by about ``chi = Jh u``, and
    the row errors ``rho_k - estimate_k ~ N(0, Sigma_k)`` make the predicted
    move off by a relative rms of this value. Scale-free; 0 for a point mass.

    For ``d = m`` the right inverse is the inverse. For ``d > m`` (task space
    ``"pose"``) it is not unique, and ``pinv(estimate)`` would pick up the part
    of the estimate outside the range of the true Jacobian, where no data
    inform the posterior and its spread stays at the prior's; the right
    inverse used is the one of least posterior spread, ``Jh = W^-1 B^T (B W^-1
    B^T)^-1`` with ``W = sum_k Sigma_k`` (``pinv`` where ``W`` is singular),
    which follows the spread along the true Jacobian closely.

    Args:
        estimate: ``(m, d)``.
        row_covariance: ``(m, d, d)``, the covariance of each row.

    Raises:
        ValueError: shapes that do not match, or non-finite entries.
    """
    estimate = _matrix(estimate, name="estimate")
    covariance = _covariances(row_covariance, shape=estimate.shape)
    forward = _right_inverse(estimate, covariance)
    total = float(np.einsum("ca,kcb,ba->", forward, covariance, forward))
    return math.sqrt(max(total, 0.0) / estimate.shape[0])


def step_motor_std(row_covariance, *, step: float = DEFAULT_STEP_M) -> float:
    """The posterior std (rad) of the motor error of a ``step`` POM move.

    ``step * sqrt(sum_k trace(Sigma_k[:3, :3]) / 3)``: the rms over the three
    position axes (the first three entries of ``chi_delta``) of the norm of
    the motor error ``(rho - estimate) @ (step * e_axis)``. ``step`` defaults
    to 1 mm. Where d < 3 the rms is over the d axes there are.

    Raises:
        ValueError: ``row_covariance`` not ``(m, d, d)`` and finite, or ``step``
            not a finite number > 0.
    """
    covariance = _covariances(row_covariance)
    step = _positive(step, name="step")
    axes = min(_POSITION_AXES, covariance.shape[1])
    diagonal = np.diagonal(covariance, axis1=1, axis2=2)[:, :axes]
    return step * math.sqrt(max(float(diagonal.sum()), 0.0) / axes)


def predictive_statistic(*, estimate, row_covariance, noise_variance, u, chi_delta) -> float:
    """The standardized squared one-step-ahead residual of a move.

    ``sum_k (u_k - estimate_k @ chi)^2 / (noise_variance_k + chi @ Sigma_k @ chi)``,
    computed with the estimate and covariance from BEFORE the move is folded
    in. Chi-square with m degrees of freedom if the model is right (mean m).

    Args:
        estimate: ``(m, d)``; row_covariance: ``(m, d, d)``;
        noise_variance: ``(m,)`` (or a number for all motors), > 0;
        u: the motor move ``(m,)`` rad; chi_delta: its POM delta ``(d,)``.

    Raises:
        ValueError: shapes that do not match, non-finite entries, or a
            noise variance <= 0.
    """
    estimate = _matrix(estimate, name="estimate")
    m, d = estimate.shape
    covariance = _covariances(row_covariance, shape=estimate.shape)
    variance = np.broadcast_to(np.asarray(noise_variance, dtype=np.float64), (m,)) if np.ndim(
        noise_variance) == 0 else np.asarray(noise_variance, dtype=np.float64)
    if variance.shape != (m,) or not (np.isfinite(variance).all() and (variance > 0).all()):
        raise ValueError(
            f"noise_variance must be a number or {m} numbers, finite and > 0, got "
            f"{noise_variance!r}")
    vectors = []
    for name, value, size in (("u", u, m), ("chi_delta", chi_delta, d)):
        array = np.asarray(value, dtype=np.float64)
        if array.shape != (size,) or not np.isfinite(array).all():
            raise ValueError(f"{name} must be a finite array of shape ({size},), got {value!r}")
        vectors.append(array)
    u, chi = vectors
    residual = u - estimate @ chi
    predicted_variance = variance + np.einsum("c,kcb,b->k", chi, covariance, chi)
    return float(np.sum(residual**2 / predicted_variance))


def chi_square_quantile(quantile: float, dof: int) -> float:
    """The ``quantile`` quantile of chi-square with ``dof`` degrees of freedom.

    The Wilson-Hilferty approximation ``dof * (1 - 2 / (9 dof) + z sqrt(2 / (9
    dof)))^3`` with ``z`` the standard normal quantile (no SciPy at run time);
    within 1 % of the exact value for ``dof >= 3`` at quantiles 0.5 to 0.99,
    and for ``dof >= 6`` up to 0.999 (from 2.5 % at ``dof = 1``).
    """
    quantile = _probability(quantile)
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)) or dof < 1:
        raise ValueError(f"dof must be an integer >= 1, got {dof!r}")
    z = statistics.NormalDist().inv_cdf(quantile)
    factor = 2.0 / (9.0 * dof)
    return dof * max(1.0 - factor + z * math.sqrt(factor), 0.0) ** 3


def _positive(value, *, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return float(value)


def _probability(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"quantile must be a number, got {value!r}")
    if not 0.0 < value < 1.0:
        raise ValueError(f"quantile must lie in (0, 1), got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class ConvergenceCheck:
    """What one :meth:`ConvergenceTest.check` found.

    Attributes:
        relative_spread: :func:`motion_spread` of the updated posterior.
        predictive: the mean of the window's predictive statistics per degree
            of freedom (about 1 if calibrated).
        step_motor_std_rad: :func:`step_motor_std` of the updated posterior.
        concentrated: ``relative_spread < tolerance``.
        predictive_ok: the window's sum is at most the chi-square quantile
            (over the statistics so far while fewer than ``patience``).
        converged: ``patience`` consecutive concentrated updates, the
            window (full) passing.
    """

    relative_spread: float
    predictive: float
    step_motor_std_rad: float
    concentrated: bool
    predictive_ok: bool
    converged: bool


class ConvergenceTest:
    """The shared convergence rule (module docstring).

    Args:
        tolerance: bound on the relative spread, finite and > 0.
        patience: consecutive updates needed, an integer >= 1; also the
            length of the predictive window.
        quantile: of chi-square for the predictive check, in (0, 1).

    Raises:
        ValueError: an option out of range (the message shows it).
    """

    def __init__(
        self,
        *,
        tolerance: float = DEFAULT_TOLERANCE,
        patience: int = DEFAULT_PATIENCE,
        quantile: float = DEFAULT_QUANTILE,
    ) -> None:
        if isinstance(tolerance, bool) or not isinstance(
                tolerance, (int, float, np.integer, np.floating)) or not (
                math.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be a finite number > 0, got {tolerance!r}")
        if isinstance(patience, bool) or not isinstance(patience, (int, np.integer)) or (
                patience < 1):
            raise ValueError(f"patience must be an integer >= 1, got {patience!r}")
        self._tolerance = float(tolerance)
        self._patience = int(patience)
        self._quantile = _probability(quantile)
        self.reset()

    @property
    def tolerance(self) -> float:
        return self._tolerance

    @property
    def patience(self) -> int:
        return self._patience

    @property
    def quantile(self) -> float:
        return self._quantile

    @property
    def converged(self) -> bool:
        """The last check's verdict (False before the first)."""
        return self._last is not None and self._last.converged

    @property
    def last_check(self) -> ConvergenceCheck | None:
        """The last :class:`ConvergenceCheck` (None before the first)."""
        return self._last

    def reset(self) -> None:
        """Forget every check: the streak, the window and the verdict."""
        self._window: collections.deque[float] = collections.deque(maxlen=self._patience)
        self._streak = 0
        self._last: ConvergenceCheck | None = None

    def check(self, *, estimate, row_covariance, predictive, dof: int | None = None
              ) -> ConvergenceCheck:
        """Judge the posterior after one update.

        Args:
            estimate: the updated ``(m, d)`` estimate.
            row_covariance: its ``(m, d, d)`` row covariances.
            predictive: that update's standardised squared one-step-ahead
                residual (from before the update), finite and >= 0: the
                motor-space :func:`predictive_statistic` (``m`` degrees of
                freedom), or a filter's own, e.g. the POM-space one of the
                tempered filter (``d``).
            dof: the degrees of freedom of one ``predictive`` (None: ``m``);
                the same for every update.

        Raises:
            ValueError: shapes that do not match or a bad ``predictive``.
        """
        estimate = _matrix(estimate, name="estimate")
        covariance = _covariances(row_covariance, shape=estimate.shape)
        if isinstance(predictive, bool) or not isinstance(
                predictive, (int, float, np.integer, np.floating)) or not (
                math.isfinite(predictive) and predictive >= 0):
            raise ValueError(f"predictive must be a finite number >= 0, got {predictive!r}")
        m = estimate.shape[0] if dof is None else dof
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ValueError(f"dof must be an integer >= 1, got {dof!r}")
        spread = motion_spread(estimate, covariance)
        self._window.append(float(predictive))
        count = len(self._window)
        total = float(sum(self._window))
        predictive_ok = total <= chi_square_quantile(self._quantile, m * count)
        concentrated = spread < self._tolerance
        self._streak = self._streak + 1 if concentrated else 0
        converged = self._streak >= self._patience and count == self._patience and predictive_ok
        self._last = ConvergenceCheck(
            relative_spread=spread,
            predictive=total / (m * count),
            step_motor_std_rad=step_motor_std(covariance),
            concentrated=concentrated,
            predictive_ok=predictive_ok,
            converged=converged,
        )
        return self._last
