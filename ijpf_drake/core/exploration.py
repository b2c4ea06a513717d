"""Exploratory motor moves for self-identification (pure NumPy).

Recommended import::

    from ijpf_drake.core.exploration import check_strategy, draw_move

    move = draw_move(
        "information", amplitude=0.02, n_motors=3, rng=rng,
        estimate=filter.estimate(), row_covariance=filter.row_covariance(),
        noise_variance=filter.noise_variance(), feasible=keep_inside_limits)

Each exploratory move ``u`` (m,) of the motors (rad) shows the filter one
more pair ``(u, chi_delta)``, from which it learns ``rho`` (m, d) in
``u = rho @ chi_delta``. Two strategies (:data:`STRATEGIES`, checked by
:func:`check_strategy`) choose ``u``:

``"random"`` (the paper's, and the default)
    ``u ~ Uniform(-amplitude, amplitude)^m``, one ``rng.uniform`` call of
    size m, then ``feasible`` (:func:`random_move`). It ignores what the
    filter knows.
``"orthogonal"``
    :func:`orthogonal_move`: a random direction at full amplitude (its
    largest ``|component|`` equals ``amplitude``) orthogonal to the
    ``previous`` moves of its block; a block is m moves, so each block spans
    the motor space in m orthogonal directions (the columns of a Haar-random
    orthogonal matrix, drawn one at a time). Random uniform moves can leave
    one motor almost still for several moves; the posterior then learns
    nothing about its column and mispredicts the first move that uses it.
``"information"``
    :func:`choose_move`: ``candidates`` moves are drawn uniformly in
    ``[-amplitude, amplitude]^m`` and, by default (``scale_to_amplitude``),
    scaled so that their largest ``|component|`` equals ``amplitude``; each
    is passed through ``feasible`` and scored by :func:`information_gain`;
    the highest score wins (the first of equal ones).

Why the scaling: the score of ``c u`` grows with ``|c|`` (a larger move
moves the POM further against the same noise), so the largest moves within
the amplitude are always preferred; scaling puts every candidate on the
boundary of the amplitude cube, so the ``candidates`` draws are spent on
choosing a *direction*. ``scale_to_amplitude=False`` scores the raw uniform
draws instead (magnitude and direction both chosen from what was drawn).
:func:`choose_move` with ``candidates=1`` is a random direction at full
amplitude: the control that separates what the larger move gains from what
the choice of direction gains (:func:`compare_strategies` reports it).

The score (:func:`information_gain`) is the exact expected information
gain of a linear-Gaussian update of each row ``rho_k`` of the inverse
Jacobian, summed over the rows. The predicted POM move of ``u`` is
``chi = pinv(estimate) @ u`` (d,); the filter will then see
``u_k = rho_k . chi + e_k`` with ``e_k ~ N(0, s_k^2)`` (``s_k^2`` the
likelihood's per-motor variance, ``noise_variance``), and if ``rho_k`` is
``N(., Sigma_k)`` (``row_covariance[k]``) the mutual information between
``rho_k`` and ``u_k`` is::

    I_k(u) = 0.5 * log(1 + chi^T Sigma_k chi / s_k^2),    score(u) = sum_k I_k(u)

(nats). A direction the posterior already knows (small ``chi^T Sigma_k chi``)
scores low; one it does not know scores high. For a particle filter
``Sigma_k`` is the weighted covariance of the particles' rows, so this is the
predictive variance of ``rho_i,k . chi`` across particles relative to the
noise.

``feasible`` (a function ``move -> move``) is applied to each candidate the
way a random move is kept inside the motor limits (the self-identification
system reflects a component that would leave the excursion box and limits,
then clips); alternatively ``bounds=(low, high)`` bounds the move itself:
components outside are reflected (sign flipped), then clipped.

:func:`compare_strategies` runs both on the problems of
:mod:`ijpf_drake.core.synthetic` with an exact Bayesian linear-regression
posterior per row (:func:`run_exploration`) and reports the relative error
after k moves; ``python scripts/compare_exploration.py`` prints its table.
On task space ``"position"`` (50 problems, seed 0) ``"information"`` about
halves random's median error after 3 and 5 moves at condition numbers 1, 10
and 100 (0.072 / 0.037 / 0.026 against 0.131 / 0.096 / 0.087 after 3), and a
random direction at full amplitude gains about a third of that. On
``"pose"`` (``--task_space pose``) it wins at condition number 1, about ties
random after 10 moves at 10 (0.083 against 0.086, behind a random direction
at full amplitude, 0.060) and loses at 100 (0.121 against 0.078): ``chi`` is
predicted with ``pinv(estimate)``, which lies in the estimate's row space,
and while that is off from the range of the true Jacobian the score chases
directions the POM cannot move in (scored with the true ``chi = J u`` it
wins there too). ``"random"`` stays the default: it is the paper's, and it
needs nothing from the estimator.

Raises:
    ValueError: an unknown strategy name, a bad shape, a non-finite value, a
    non-positive amplitude, noise variance or number of candidates, or an
    ``rng`` that is not a ``numpy.random.Generator`` (the message shows the
    value).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

STRATEGIES = ("random", "information", "orthogonal")
"""Names of the exploration strategies; ``"random"`` is the paper's."""

PATTERNS = ("walk", "return", "cycle")
"""Where each exploratory move starts (the self-identification system's
``exploration.pattern``): ``"walk"`` (the paper's) from wherever the last move
left the motors, a random walk within the excursion box; ``"return"``
alternates a move out from the initial goals (chosen by the strategy) with the
move back to them, so every move the filter sees is taken about one pose
(the way the secant truth is measured) and reverses the one before it;
``"cycle"`` visits m vertices about the initial goals (m the number of motors,
each vertex drawn by the strategy as a move from the initial goals) and then
returns, so of every m + 1 moves the first m point in m independent
directions (the return pattern shows each direction twice, out and back)."""

DEFAULT_CANDIDATES = 32
"""Candidate moves scored by ``"information"`` per exploratory move."""


def check_strategy(name) -> str:
    """``name`` if it is one of :data:`STRATEGIES`, else ``ValueError``."""
    if not isinstance(name, str) or name not in STRATEGIES:
        raise ValueError(f"unknown exploration strategy {name!r}; expected one of {STRATEGIES!r}")
    return name


def check_pattern(name) -> str:
    """``name`` if it is one of :data:`PATTERNS`, else ``ValueError``."""
    if not isinstance(name, str) or name not in PATTERNS:
        raise ValueError(f"unknown exploration pattern {name!r}; expected one of {PATTERNS!r}")
    return name


def check_candidates(candidates) -> int:
    """``candidates`` as an int if it is an integer >= 1, else ``ValueError``."""
    if (isinstance(candidates, bool) or not isinstance(candidates, (int, np.integer))
            or candidates < 1):
        raise ValueError(f"candidates must be an integer >= 1, got {candidates!r}")
    return int(candidates)


def _check_amplitude(amplitude) -> float:
    if isinstance(amplitude, bool) or not isinstance(
            amplitude, (int, float, np.integer, np.floating)) or not (
            math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be a positive number, got {amplitude!r}")
    return float(amplitude)


def _check_rng(rng) -> None:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")


def _finite_array(value, *, name: str, ndim: int) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from error
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {array.shape!r}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} has non-finite entries: {array.tolist()!r}")
    return array


def _check_posterior(estimate, row_covariance, noise_variance):
    estimate = _finite_array(estimate, name="estimate", ndim=2)
    n_motors, n_task = estimate.shape
    row_covariance = _finite_array(row_covariance, name="row_covariance", ndim=3)
    if row_covariance.shape != (n_motors, n_task, n_task):
        raise ValueError(f"row_covariance must have shape {(n_motors, n_task, n_task)!r} for an "
                         f"estimate of shape {estimate.shape!r}, got {row_covariance.shape!r}")
    noise_variance = _finite_array(noise_variance, name="noise_variance", ndim=1)
    if noise_variance.shape != (n_motors,) or not (noise_variance > 0).all():
        raise ValueError(f"noise_variance must be {n_motors} positive numbers, got "
                         f"{noise_variance.tolist()!r}")
    return estimate, row_covariance, noise_variance


def information_gain(*, estimate, row_covariance, noise_variance, moves) -> np.ndarray:
    """Expected information gain (nats) of each candidate move; the module docstring's formula.

    Args:
        estimate: ``(m, d)`` current inverse-Jacobian estimate ``rho``.
        row_covariance: ``(m, d, d)`` posterior covariance of each row ``rho_k``.
        noise_variance: ``(m,)`` per-motor likelihood variance ``s_k^2``, > 0.
        moves: ``(K, m)`` candidate motor moves (rad).

    Returns:
        ``(K,)`` scores ``sum_k 0.5 log(1 + chi^T Sigma_k chi / s_k^2)`` with
        ``chi = pinv(estimate) @ u``. A quadratic form below 0 (a covariance
        that is not quite positive semi-definite) counts as 0.
    """
    estimate, row_covariance, noise_variance = _check_posterior(
        estimate, row_covariance, noise_variance)
    moves = _finite_array(moves, name="moves", ndim=2)
    if moves.shape[1] != estimate.shape[0]:
        raise ValueError(f"moves must have shape (K, {estimate.shape[0]}), got {moves.shape!r}")
    chi = moves @ np.linalg.pinv(estimate).T  # (K, d)
    spread = np.einsum("ki,mij,kj->km", chi, row_covariance, chi)  # (K, m)
    return 0.5 * np.log1p(np.maximum(spread, 0.0) / noise_variance).sum(axis=1)


def keep_within(move, *, low, high) -> np.ndarray:
    """``move`` with components outside ``[low, high]`` reflected (sign flipped), then clipped."""
    move = np.array(move, dtype=np.float64)
    low = np.asarray(low, dtype=np.float64)
    high = np.asarray(high, dtype=np.float64)
    if np.any(low > high):
        raise ValueError(f"bounds must have low <= high, got low={low!r}, high={high!r}")
    outside = (move < low) | (move > high)
    move[outside] = -move[outside]
    return np.clip(move, low, high)


def _feasibility(feasible, bounds) -> Callable[[np.ndarray], np.ndarray]:
    if feasible is not None and bounds is not None:
        raise ValueError(f"give feasible or bounds, not both; got feasible={feasible!r}, "
                         f"bounds={bounds!r}")
    if feasible is not None:
        if not callable(feasible):
            raise ValueError(f"feasible must be a function move -> move, got {feasible!r}")
        return feasible
    if bounds is not None:
        try:
            low, high = bounds
        except (TypeError, ValueError) as error:
            raise ValueError(f"bounds must be a pair (low, high), got {bounds!r}") from error
        return lambda move: keep_within(move, low=low, high=high)
    return lambda move: move


def random_move(*, amplitude: float, n_motors: int, rng: np.random.Generator,
                feasible: Callable | None = None, bounds=None) -> np.ndarray:
    """The paper's move: ``feasible(rng.uniform(-amplitude, amplitude, size=n_motors))``."""
    amplitude = _check_amplitude(amplitude)
    _check_rng(rng)
    keep = _feasibility(feasible, bounds)
    return np.asarray(keep(rng.uniform(-amplitude, amplitude, size=int(n_motors))),
                      dtype=np.float64)


def orthogonal_move(*, amplitude: float, n_motors: int, rng: np.random.Generator,
                    previous=(), feasible: Callable | None = None, bounds=None) -> np.ndarray:
    """A random direction orthogonal to ``previous``, scaled to ``amplitude``, then ``feasible``.

    One ``rng.standard_normal(n_motors)`` draw, projected onto the orthogonal
    complement of the span of the rows of ``previous`` (``(k, n_motors)``, k <
    n_motors: the moves of the current block so far) and scaled so that its
    largest ``|component|`` is ``amplitude``. Drawn this way, the k-th moves of
    a block are the directions of a Haar-random orthogonal matrix's columns.
    """
    amplitude = _check_amplitude(amplitude)
    _check_rng(rng)
    n_motors = int(n_motors)
    previous = np.asarray(previous, dtype=np.float64).reshape(-1, n_motors)
    if len(previous) >= n_motors:
        raise ValueError(f"previous must hold fewer than n_motors = {n_motors} moves (a block), "
                         f"got {len(previous)}")
    direction = rng.standard_normal(n_motors)
    if len(previous):
        basis = np.linalg.qr(previous.T)[0]  # (n_motors, k), orthonormal
        direction = direction - basis @ (basis.T @ direction)
    largest = np.abs(direction).max()
    if largest == 0:  # probability 0: a draw within the span of previous
        direction, largest = np.eye(n_motors)[len(previous)], 1.0
    keep = _feasibility(feasible, bounds)
    return np.asarray(keep(direction * (amplitude / largest)), dtype=np.float64)


def next_block(block, move, n_motors: int) -> list:
    """The "orthogonal" strategy's block after ``move``: ``block`` with ``move`` added,
    or empty once it holds ``n_motors`` moves (the next move starts a new block)."""
    return [] if len(block) + 1 == int(n_motors) else [*block, move]


def candidate_moves(*, amplitude: float, n_motors: int, candidates: int,
                    rng: np.random.Generator, scale_to_amplitude: bool = True) -> np.ndarray:
    """``(candidates, n_motors)`` uniform draws in ``[-amplitude, amplitude]^m`` (one rng call).

    With ``scale_to_amplitude`` each is scaled so that its largest
    ``|component|`` is ``amplitude`` (an all-zero draw, of probability 0, is
    left as it is).
    """
    amplitude = _check_amplitude(amplitude)
    candidates = check_candidates(candidates)
    _check_rng(rng)
    moves = rng.uniform(-amplitude, amplitude, size=(candidates, int(n_motors)))
    if scale_to_amplitude:
        largest = np.abs(moves).max(axis=1, keepdims=True)
        moves = np.where(largest > 0, moves * (amplitude / np.where(largest > 0, largest, 1.0)),
                         moves)
    return moves


def choose_move(*, estimate, row_covariance, noise_variance, amplitude: float,
                rng: np.random.Generator, candidates: int = DEFAULT_CANDIDATES,
                scale_to_amplitude: bool = True, feasible: Callable | None = None,
                bounds=None) -> np.ndarray:
    """The most informative of ``candidates`` feasible moves (``"information"``).

    Args:
        estimate, row_covariance, noise_variance: the posterior, as for
            :func:`information_gain`.
        amplitude: largest ``|component|`` of a move (rad), > 0.
        rng: draws the candidates (:func:`candidate_moves`).
        candidates: how many moves are scored, >= 1.
        scale_to_amplitude: scale each candidate to full amplitude (module
            docstring: why).
        feasible: ``move -> move``, applied to each candidate before scoring
            (the motor limits); or ``bounds=(low, high)`` on the move
            (:func:`keep_within`); neither: the candidates as drawn.

    Returns:
        ``(m,)`` the feasible candidate with the highest score (the first of
        equal ones).
    """
    estimate, row_covariance, noise_variance = _check_posterior(
        estimate, row_covariance, noise_variance)
    keep = _feasibility(feasible, bounds)
    drawn = candidate_moves(amplitude=amplitude, n_motors=estimate.shape[0],
                            candidates=candidates, rng=rng,
                            scale_to_amplitude=scale_to_amplitude)
    moves = np.array([np.asarray(keep(move), dtype=np.float64) for move in drawn])
    scores = information_gain(estimate=estimate, row_covariance=row_covariance,
                              noise_variance=noise_variance, moves=moves)
    return moves[int(np.argmax(scores))]


def draw_move(strategy: str, *, amplitude: float, n_motors: int, rng: np.random.Generator,
              feasible: Callable | None = None, bounds=None, estimate=None,
              row_covariance=None, noise_variance=None, candidates: int = DEFAULT_CANDIDATES,
              scale_to_amplitude: bool = True, previous=()) -> np.ndarray:
    """One exploratory move by the strategy called ``strategy`` (:data:`STRATEGIES`).

    ``"random"`` and ``"orthogonal"`` ignore the posterior arguments;
    ``"orthogonal"`` takes ``previous``, the moves of its block so far (see
    :func:`orthogonal_move`); ``"information"`` needs ``estimate``,
    ``row_covariance`` and ``noise_variance`` (``n_motors`` must match the
    estimate).
    """
    strategy = check_strategy(strategy)
    if strategy == "random":
        return random_move(amplitude=amplitude, n_motors=n_motors, rng=rng, feasible=feasible,
                           bounds=bounds)
    if strategy == "orthogonal":
        return orthogonal_move(amplitude=amplitude, n_motors=n_motors, rng=rng,
                               previous=previous, feasible=feasible, bounds=bounds)
    if estimate is None or row_covariance is None or noise_variance is None:
        raise ValueError("strategy 'information' needs estimate, row_covariance and "
                         f"noise_variance, got estimate={estimate!r}, row_covariance="
                         f"{row_covariance!r}, noise_variance={noise_variance!r}")
    if np.shape(estimate)[0] != n_motors:
        raise ValueError(f"estimate has shape {np.shape(estimate)!r}, not {n_motors!r} rows")
    return choose_move(estimate=estimate, row_covariance=row_covariance,
                       noise_variance=noise_variance, amplitude=amplitude, rng=rng,
                       candidates=candidates, scale_to_amplitude=scale_to_amplitude,
                       feasible=feasible, bounds=bounds)


# ------------------------------------------------------ synthetic comparison
def run_exploration(problem, *, strategy: str, n_moves: int, move_rng: np.random.Generator,
                    noise_rng: np.random.Generator, candidates: int = DEFAULT_CANDIDATES,
                    scale_to_amplitude: bool = True) -> np.ndarray:
    """Errors of an exact Bayesian linear-regression posterior after each of ``n_moves`` moves.

    ``problem`` is a :class:`~ijpf_drake.core.synthetic.SyntheticProblem`.
    Each row ``rho_k`` starts from ``N(prior.mean[k], diag(prior.std[k]^2))``;
    a move ``u`` (by ``strategy``, amplitude ``problem.amplitude``, drawn from
    ``move_rng``) is observed as ``chi = problem.observe(u, noise_rng)`` and
    each row is updated by the conjugate Gaussian update for
    ``u_k = rho_k . chi + e_k``, ``e_k ~ N(0, s_k^2)`` with
    ``s_k^2 = sum_c mean_kc^2 noise_std_c^2`` at the current posterior mean
    (the POM noise reaching the motor through the row; needs noise > 0). The
    information strategy scores with that posterior and those ``s_k^2``.

    Returns:
        ``(n_moves,)`` the error of the posterior mean after each move:
        :meth:`~ijpf_drake.core.synthetic.SyntheticProblem.relative_error` for
        task space ``"position"``, ``relative_motion_error`` (the
        identifiable part) for ``"pose"``.
    """
    strategy = check_strategy(strategy)
    noise_variance_c = np.asarray(problem.noise_std, dtype=np.float64) ** 2
    if not (noise_variance_c > 0).all():
        raise ValueError(f"the problem's noise_std must be > 0, got {problem.noise_std!r}")
    mean = np.array(problem.prior.mean, dtype=np.float64)
    covariance = np.array([np.diag(row ** 2) for row in np.asarray(problem.prior.std)])
    error = (problem.relative_error if problem.task_space == "position"
             else problem.relative_motion_error)
    errors = np.empty(int(n_moves))
    block = []  # "orthogonal": the moves of the current block
    for index in range(int(n_moves)):
        noise_variance = mean ** 2 @ noise_variance_c
        move = draw_move(strategy, amplitude=problem.amplitude, n_motors=problem.n_motors,
                         rng=move_rng, estimate=mean, row_covariance=covariance,
                         noise_variance=noise_variance, candidates=candidates,
                         scale_to_amplitude=scale_to_amplitude, previous=block)
        block = next_block(block, move, problem.n_motors)
        chi = problem.observe(move, noise_rng)
        projected = covariance @ chi  # (m, d)
        innovation_variance = projected @ chi + noise_variance  # (m,)
        gain = projected / innovation_variance[:, np.newaxis]
        mean = mean + gain * (move - mean @ chi)[:, np.newaxis]
        covariance = covariance - gain[:, :, np.newaxis] * projected[:, np.newaxis, :]
        covariance = 0.5 * (covariance + covariance.transpose(0, 2, 1))
        errors[index] = error(mean)
    return errors


COMPARED = (
    ("random", dict(strategy="random")),
    ("information", dict(strategy="information")),
    ("information unscaled", dict(strategy="information", scale_to_amplitude=False)),
    ("full-amplitude random direction", dict(strategy="information", candidates=1)),
    ("orthogonal", dict(strategy="orthogonal")),
)
"""What :func:`compare_strategies` runs: label -> :func:`run_exploration` options."""


def compare_strategies(*, task_space: str = "position",
                       condition_numbers: Sequence[float] = (1.0, 10.0, 100.0),
                       moves: Sequence[int] = (3, 5, 10), n_problems: int = 50,
                       seed: int = 0, candidates: int = DEFAULT_CANDIDATES) -> list[dict]:
    """Median and mean error after k moves of each of :data:`COMPARED`, per condition number.

    Problem ``i`` of condition number ``c`` is ``make_problem(task_space,
    condition_number=c, rng=default_rng([seed, i]))`` (so the same problems
    at every ``c`` up to their conditioning); every strategy sees the same
    observation noise stream (``default_rng([seed, i, 2])``) and draws its
    moves from ``default_rng([seed, i, 1])``.

    Returns:
        One dict per (condition number, label): ``condition_number``,
        ``strategy`` (the label), ``median`` and ``mean`` (dicts k -> error),
        and ``beats_random`` (k -> fraction of problems where this error is
        below random's).
    """
    from ijpf_drake.core.synthetic import make_problem

    moves = [int(k) for k in moves]
    if not moves or min(moves) < 1:
        raise ValueError(f"moves must be integers >= 1, got {moves!r}")
    if isinstance(n_problems, bool) or not isinstance(n_problems, (int, np.integer)) or (
            n_problems < 1):
        raise ValueError(f"n_problems must be an integer >= 1, got {n_problems!r}")
    rows = []
    for condition_number in condition_numbers:
        errors = {label: np.empty((n_problems, max(moves))) for label, _ in COMPARED}
        for index in range(n_problems):
            problem = make_problem(task_space=task_space, condition_number=condition_number,
                                   rng=np.random.default_rng([seed, index]))
            for label, options in COMPARED:
                options = dict(options)
                options.setdefault("candidates", candidates)
                errors[label][index] = run_exploration(
                    problem, n_moves=max(moves), move_rng=np.random.default_rng([seed, index, 1]),
                    noise_rng=np.random.default_rng([seed, index, 2]), **options)
        for label, _ in COMPARED:
            after = {k: errors[label][:, k - 1] for k in moves}
            rows.append(dict(
                condition_number=float(condition_number), strategy=label,
                median={k: float(np.median(value)) for k, value in after.items()},
                mean={k: float(np.mean(value)) for k, value in after.items()},
                beats_random={k: float(np.mean(value < errors["random"][:, k - 1]))
                              for k, value in after.items()}))
    return rows


def format_comparison(rows: list[dict]) -> str:
    """:func:`compare_strategies`' rows as a plain-text table."""
    moves = list(rows[0]["median"])
    header = ["cond", "strategy"] + [f"k={k} median (mean)" for k in moves] + [
        f"k={k} < random" for k in moves]
    lines = ["  ".join(header)]
    for row in rows:
        cells = [f"{row['condition_number']:g}", row["strategy"]]
        cells += [f"{row['median'][k]:.4f} ({row['mean'][k]:.4f})" for k in moves]
        cells += [f"{row['beats_random'][k]:.2f}" for k in moves]
        lines.append("  ".join(cells))
    return "\n".join(lines)
