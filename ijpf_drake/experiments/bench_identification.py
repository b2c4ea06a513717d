"""The identification stress benchmark: every estimator against the exact posterior.

Run it as ``ijpf bench identification`` (``--help`` lists the options)::

    ijpf bench identification                       # 240 problems, the table
    ijpf bench identification --problems 40 --json  # JSON records, one per estimator

**The problems** (:func:`make_problems`; problem ``i`` of seed ``S`` is drawn
from ``numpy.random.default_rng([S, i])``, so a problem does not depend on how
many are run): :func:`ijpf_drake.core.synthetic.make_problem` problems,
alternately position (3 x 3) and pose (3 x 6), with

* the noise-scaled condition number log-uniform in [1, 1000];
* every entry of the truth ``D`` prior std from the prior mean, ``D`` uniform
  in [0.5, 6] (``prior_std_factor = 1 / D``; the mean is off by 30 %);
* the weakest direction's POM move of a typical 0.02 rad move log-uniform in
  [1, 8] reference noise std (0.05-0.4 mm), i.e. 2-18 times the noise;
* the POM-delta noise of the simulated camera: 0.05 mm and 1 mrad per
  sample, ten samples averaged per pose, the difference of two poses
  (:data:`CHI_NOISE_POSITION_M`, :data:`CHI_NOISE_ROTATION_RAD`);
* ``--max_moves`` (20) random moves of the paper's exploration (uniform, 0.02
  rad per motor), exact motor moves.

**The estimators** see the same moves and share one noise model, the truth's
(``sigma`` :data:`SIGMA`, the POM noise as above); all but the paper's are held
to the shared convergence test (:mod:`ijpf_drake.core.convergence`):

``particle_filter``
    the tempered filter, :class:`~ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter`
    (its estimate for control), on both task spaces.
``tempered_plain``
    the same filter with the model of the data: its noise scales fixed at 1
    and the plain Gaussian prior (no defensive part); what it scores against
    ``exact_forward`` is the sampler's own error.
``paper``
    Algorithm 1 as printed: :class:`~ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`
    with one weight per particle, the paper's jitter and Eq. 9 (epsilon
    9e-15), at the scenarios' ``sigma`` (2 mrad; it has no POM-noise term).
``broyden``, ``rls``, ``kalman``
    :func:`ijpf_drake.core.estimators.make_estimator`, from the prior (RLS and
    the Kalman filter with its covariance).
``exact``
    the exact Gaussian posterior mean of each row (Gaussian prior, the noise
    ``sigma^2 + truth_k^2 @ chi_noise^2`` of the truth), after each move: the
    information limit the others are measured against; it has no convergence
    rule.
``exact_forward``
    the exact posterior of the model that made the data: ``chi = J (u + e) +
    n``, ``J = pinv(rho)``, the prior's Gaussian, by importance sampling from
    the Laplace approximation (:func:`ijpf_drake.core.synthetic.forward_posterior`,
    in ``rho`` for position, in ``J`` for pose; ``min_ess`` is the smallest
    effective sample size of it). ``exact`` regresses ``u`` on the noisy
    ``chi``, a different model that shrinks ``rho`` wherever a move shifts
    the POM by about its noise; the tempered filter samples this one, so it
    is judged against both (``within_1p5x_exact_forward``,
    ``false_convergence_rate_forward``: the same tests against this
    reference).
``exact_default``
    the exact posterior of the default tempered filter's own model: the same
    forward model with its defensive prior mixture and learnt noise scales
    (:data:`FORWARD_MODELS`). The truths are not drawn from the prior (some lie
    6 prior std out), so no one posterior is "the" exact one: each filter is
    held to the exact posterior of the model it samples
    (``within_1p5x_own_model``, ``false_convergence_rate_own_model``:
    ``particle_filter`` against ``exact_default``, ``tempered_plain`` against
    ``exact_forward``), which checks the sampler, while ``median_error``
    against the truth compares the models.

Both forward references score the estimate for control ``E[J]^T E[J
J^T]^-1`` of their posterior (:func:`ijpf_drake.core.synthetic.forward_posterior`;
for pose the minimiser of least norm, :func:`ijpf_drake.core.forward.control_estimate`),
the functional the tempered filter reports, not the posterior mean (for a
pose ``rho`` the mean misses the motions the hand can make by several times
it).

**The error** of an estimate is the relative Frobenius error for position and
the relative motion error ``||B J - I||_F / sqrt(m)`` for pose (the
identifiable part; a pose inverse Jacobian is not identifiable outside the
range of ``J``).

**The record of each estimator** (``--json`` prints the list): ``estimator``,
``problems``, ``within_1p5x_exact`` (the fraction of problems whose error
after ``--moves`` (10) moves is at most 1.5 times the exact posterior's, or
within 0.005 of it), ``false_convergence_rate`` (the fraction declared
converged, at the first update that declared it, with an error more than
twice the exact posterior's after as many moves and above 0.01),
``converged_rate``, ``median_moves_to_converge`` (over the problems that
converged within ``--max_moves``; null if none), ``median_error`` (after
``--moves``), ``min_ess`` (the smallest effective sample size of any update,
particle filters and ``exact_forward``; null otherwise),
``within_1p5x_exact_forward`` and ``false_convergence_rate_forward`` (against
``exact_forward``; null where none),
``within_1p5x_own_model`` and ``false_convergence_rate_own_model`` (the particle
filters against the exact posterior of their own model; null for the others),
``particles`` (null for the others),
``updates_per_s`` (the updates of this run over their wall time, the
estimator's construction included) and ``by_task_space`` (the same numbers
for position and pose apart).

**How much of a miss is chance** (``--replicates R``, 1 by default): each
problem is also run on ``R - 1`` more move sequences (sequence ``r`` of problem
``i`` from ``default_rng([S, i, 1, r])``). The rates then count every run
(``runs``, ``problems`` times ``R``), and ``within_1p5x_exact_on_average``
is the fraction of problems whose error, averaged over their ``R``
sequences, is within 1.5x the exact posterior's average (null for ``R`` =
1). One run's error is a draw, and so is the exact posterior's: the
averaged rate tells an estimator that is worse from one that was unlucky.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ijpf_drake.core.estimators import make_estimator
from ijpf_drake.core.filters import make_filter
from ijpf_drake.core.synthetic import (
    forward_posterior,
    gaussian_posterior_mean,
    make_move_sequence,
    make_problem,
)
from ijpf_drake.core.tempered_filter import (
    DEFAULT_DEFENSIVE_FRACTION,
    DEFAULT_DEFENSIVE_SCALE,
    DEFAULT_NOISE_PRIOR_SCALE,
    DEFAULT_NOISE_SCALE_MAX,
)

ESTIMATORS = ("particle_filter", "tempered_plain", "paper", "broyden", "rls", "kalman", "exact",
              "exact_forward", "exact_default")
"""The estimators of the benchmark, in table order."""

SIGMA = 1e-4
"""The motors' noise in the estimators' model (rad): the synthetic moves are exact."""

PAPER_SIGMA = 2e-3
"""Algorithm 1's ``sigma`` (the scenarios' ``filter.sigma``)."""

CHI_NOISE_POSITION_M = 5e-5 * math.sqrt(2.0 / 10.0)
"""Noise std of a POM delta's position entries: 0.05 mm per sample, 10 averaged, two poses."""

CHI_NOISE_ROTATION_RAD = 1e-3 * math.sqrt(2.0 / 10.0)
"""Noise std of a POM delta's rotation entries."""

WITHIN_FACTOR = 1.5
FALSE_FACTOR = 2.0
_WITHIN_SLACK = 0.005
_FALSE_FLOOR = 0.01


FORWARD_MODELS = {
    "exact_forward": {},
    "exact_default": dict(defensive_fraction=DEFAULT_DEFENSIVE_FRACTION,
                          defensive_scale=DEFAULT_DEFENSIVE_SCALE,
                          noise_prior_scale=DEFAULT_NOISE_PRIOR_SCALE,
                          noise_scale_max=DEFAULT_NOISE_SCALE_MAX),
}
"""The forward models' exact posteriors (:func:`~ijpf_drake.core.synthetic.forward_posterior`
options): the data's own (``exact_forward``) and the default tempered filter's
(``exact_default``: its defensive prior and learnt noise scales)."""

OWN_MODEL = {"particle_filter": "exact_default", "tempered_plain": "exact_forward"}
"""The exact posterior of each particle filter's own model: what its ``*_own_model`` keys
measure the sampler against."""


def make_problems(n: int, seed: int) -> list:
    """The benchmark's ``n`` problems (see the module docstring)."""
    problems = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        task_space = "position" if i % 2 == 0 else "pose"
        distance = rng.uniform(0.5, 6.0)
        problems.append(make_problem(
            task_space=task_space,
            condition_number=float(10.0 ** rng.uniform(0.0, 3.0)),
            prior_std_factor=1.0 / distance,
            noise_position_m=CHI_NOISE_POSITION_M,
            noise_rotation_rad=CHI_NOISE_ROTATION_RAD,
            weakest_signal_to_noise=float(math.exp(rng.uniform(0.0, math.log(8.0)))),
            rng=rng))
    return problems


def error_of(problem, estimate) -> float:
    """The benchmark's error: relative (position) or relative motion (pose) error."""
    if problem.task_space == "position":
        return problem.relative_error(estimate)
    return problem.relative_motion_error(estimate)


def _truth_sigma(problem) -> np.ndarray:
    return np.sqrt(SIGMA**2 + problem.inverse_jacobian**2 @ problem.noise_std**2)


def _make(name: str, problem, *, n_particles: int, seed: int):
    rng = np.random.default_rng(seed)
    if name == "tempered_plain":  # the data's own model: how close the sampler comes
        from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter

        return TemperedInverseJacobianFilter(problem.prior, rng=rng, n_particles=n_particles,
                                             sigma=SIGMA, chi_noise=problem.noise_std,
                                             learn_noise=False, defensive_fraction=0.0)
    if name == "particle_filter":
        return make_filter("tempered", problem.prior, rng=rng, n_particles=n_particles,
                           sigma=SIGMA, chi_noise=problem.noise_std)
    if name == "paper":
        return make_filter("paper", problem.prior, rng=rng, n_particles=n_particles,
                           sigma=PAPER_SIGMA)
    return make_estimator(name, problem.prior, sigma=SIGMA, chi_noise=problem.noise_std)


def run_problem(problem, moves, *, estimators, n_particles: int, seed: int,
                timings: dict, compared_at: int | None = None) -> dict:
    """Every estimator on one problem's moves: their error curves and convergence.

    With a forward reference (``exact_forward``, ``exact_default``) among
    ``estimators``, its exact posterior is computed after ``compared_at`` moves and
    at every move where an estimator declared convergence: ``out[reference]``
    holds ``errors_at`` (move count to error) and ``min_ess`` (of its importance
    sampling).
    """
    u_moves, chi_moves = moves
    n_moves = u_moves.shape[0]
    out = {"task_space": problem.task_space}
    exact = [error_of(problem, gaussian_posterior_mean(
        problem.prior, u_moves[:k], chi_moves[:k], _truth_sigma(problem)))
        for k in range(1, n_moves + 1)]
    out["exact"] = {"errors": exact, "converged_at": None, "min_ess": None}
    for name in estimators:
        if name in ("exact", *FORWARD_MODELS):
            continue
        start = time.perf_counter()
        estimator = _make(name, problem, n_particles=n_particles, seed=seed)
        errors = []
        converged_at = None
        min_ess = math.inf
        for k in range(n_moves):
            record = estimator.update(u_moves[k], chi_moves[k])
            errors.append(error_of(problem, estimator.estimate()))
            if converged_at is None and estimator.converged:
                converged_at = k + 1
            ess = getattr(record, "effective_sample_size", None)
            if ess is not None:
                min_ess = min(min_ess, float(ess))
        elapsed = time.perf_counter() - start
        total = timings.setdefault(name, [0, 0.0])
        total[0] += n_moves
        total[1] += elapsed
        out[name] = {"errors": errors, "converged_at": converged_at,
                     "min_ess": None if math.isinf(min_ess) else min_ess}
    counts = {k for k in [compared_at] + [out[name]["converged_at"] for name in out
                                          if isinstance(out[name], dict) and name != "exact"]
              if k}
    for reference, model in FORWARD_MODELS.items():
        if reference not in estimators:
            continue
        errors_at, smallest = {}, math.inf
        for k in sorted(counts):
            posterior = forward_posterior(
                problem.prior, u_moves[:k], chi_moves[:k], sigma=SIGMA,
                chi_noise=problem.noise_std, rng=np.random.default_rng([seed, k]), **model)
            errors_at[k] = error_of(problem, posterior.control)
            smallest = min(smallest, posterior.effective_sample_size)
        out[reference] = {"errors_at": errors_at,
                          "min_ess": None if math.isinf(smallest) else smallest}
    return out


def _against(name: str, results: list[dict], *, moves: int, reference: str):
    """(problems, within, false) of ``name`` against ``reference`` (``exact`` or
    ``exact_forward``) over the results that have both."""
    n = within = false = 0
    for result in results:
        if name not in result or reference not in result:
            continue
        if reference == "exact":
            at = result["exact"]["errors"]
            reference_at = lambda k, at=at: at[k - 1]  # noqa: E731
        else:
            table = result[reference]["errors_at"]
            reference_at = table.get
        mine = result[name]
        error = _error_at(mine, moves)
        reference_error = reference_at(moves)
        n += 1
        within += error <= max(WITHIN_FACTOR * reference_error, reference_error + _WITHIN_SLACK)
        converged = mine.get("converged_at")
        if converged is not None:
            false += mine["errors"][converged - 1] > max(FALSE_FACTOR * reference_at(converged),
                                                         _FALSE_FLOOR)
    return n, within, false


def _error_at(entry: dict, moves: int) -> float:
    return entry["errors"][moves - 1] if "errors" in entry else entry["errors_at"][moves]


def _within_on_average(name: str, results: list[dict], *, moves: int):
    """The fraction of problems whose error after ``moves``, averaged over the problem's
    move sequences (``--replicates``), is within 1.5x the exact posterior's average;
    None with one sequence a problem."""
    errors: dict = {}
    for result in results:
        mine = _error_at(result[name], moves)
        exact = result["exact"]["errors"][moves - 1]
        errors.setdefault(result["problem"], []).append((mine, exact))
    if not errors or max(len(pairs) for pairs in errors.values()) < 2:
        return None
    within = 0
    for pairs in errors.values():
        mine, exact = np.mean(pairs, axis=0)
        within += mine <= max(WITHIN_FACTOR * exact, exact + _WITHIN_SLACK)
    return within / len(errors)


def _summarise(name: str, results: list[dict], *, moves: int) -> dict:
    within = false = converged = 0
    to_converge = []
    errors = []
    min_ess = None
    results = [result for result in results if name in result]
    for result in results:
        exact = result["exact"]["errors"]
        mine = result[name]
        if name in FORWARD_MODELS:
            error = mine["errors_at"][moves]
            errors.append(error)
            reference = exact[moves - 1]
            within += error <= max(WITHIN_FACTOR * reference, reference + _WITHIN_SLACK)
            if mine["min_ess"] is not None:
                min_ess = mine["min_ess"] if min_ess is None else min(min_ess, mine["min_ess"])
            continue
        error = mine["errors"][moves - 1]
        errors.append(error)
        reference = exact[moves - 1]
        within += error <= max(WITHIN_FACTOR * reference, reference + _WITHIN_SLACK)
        at = mine["converged_at"]
        if at is not None:
            converged += 1
            to_converge.append(at)
            wrong = mine["errors"][at - 1]
            false += wrong > max(FALSE_FACTOR * exact[at - 1], _FALSE_FLOOR)
        if mine["min_ess"] is not None:
            min_ess = mine["min_ess"] if min_ess is None else min(min_ess, mine["min_ess"])
    n = len(results)
    problems = len({result["problem"] for result in results})
    has_rule = name not in ("exact", *FORWARD_MODELS)
    forward_n, forward_within, forward_false = _against(name, results, moves=moves,
                                                        reference="exact_forward")
    own_n = own_within = own_false = 0
    if name in OWN_MODEL:
        own_n, own_within, own_false = _against(name, results, moves=moves,
                                                reference=OWN_MODEL[name])
    return {
        "problems": problems,
        "runs": n,
        "within_1p5x_exact": within / n if n else None,
        "within_1p5x_exact_on_average": _within_on_average(name, results, moves=moves),
        "false_convergence_rate": (false / n) if (n and has_rule) else None,
        "converged_rate": (converged / n) if (n and has_rule) else None,
        "median_moves_to_converge": float(np.median(to_converge)) if to_converge else None,
        "median_error": float(np.median(errors)) if errors else None,
        "min_ess": min_ess,
        "within_1p5x_exact_forward": (forward_within / forward_n
                                      if forward_n and name != "exact_forward" else None),
        "false_convergence_rate_forward": (forward_false / forward_n
                                           if forward_n and has_rule else None),
        "within_1p5x_own_model": own_within / own_n if own_n else None,
        "false_convergence_rate_own_model": own_false / own_n if own_n else None,
    }


def benchmark(*, problems: int = 240, seed: int = 0, moves: int = 10, max_moves: int = 20,
              n_particles: int = 10_000, estimators=ESTIMATORS, replicates: int = 1,
              progress: bool = True, on_checked=None) -> list[dict]:
    """Run the benchmark; returns one record per estimator (module docstring).

    ``replicates`` move sequences per problem (the first is the one of
    ``replicates=1``): the rates count every problem and sequence, and
    ``within_1p5x_exact_on_average`` compares errors averaged over a problem's
    sequences.

    ``on_checked`` (no arguments) is called once the options are checked, before any
    problem runs (the command layer's ``arguments_checked``: an error after it is a fault).
    """
    for name, value in (("problems", problems), ("moves", moves), ("max_moves", max_moves),
                        ("n_particles", n_particles), ("replicates", replicates)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if moves > max_moves:
        raise ValueError(f"moves ({moves!r}) must be at most max_moves ({max_moves!r})")
    unknown = [name for name in estimators if name not in ESTIMATORS]
    if unknown or not estimators:
        raise ValueError(f"unknown estimators {unknown!r}; expected names from "
                         f"{list(ESTIMATORS)!r}")
    if on_checked is not None:
        on_checked()
    from tqdm import tqdm

    timings: dict = {}
    results = []
    runs = [(i, problem, r) for i, problem in enumerate(make_problems(problems, seed))
            for r in range(replicates)]
    for i, problem, r in tqdm(runs, disable=not progress, desc="bench identification"):
        move_rng = np.random.default_rng([seed, i, 1] if r == 0 else [seed, i, 1, r])
        sequence = make_move_sequence(problem, max_moves, move_rng)
        result = run_problem(problem, sequence, estimators=estimators, n_particles=n_particles,
                             seed=seed * 100_003 + i + 1_000_003 * r, timings=timings,
                             compared_at=moves)
        results.append({**result, "problem": i, "replicate": r})
    records = []
    for name in estimators:
        record = {"estimator": name, "replicates": replicates,
                  **_summarise(name, results, moves=moves)}
        record["particles"] = (n_particles if name in ("particle_filter", "tempered_plain", "paper")
                               else None)
        count, seconds = timings.get(name, (0, 0.0))
        record["updates_per_s"] = count / seconds if seconds > 0 else None
        record["by_task_space"] = {
            space: _summarise(name, [r for r in results if r["task_space"] == space], moves=moves)
            for space in ("position", "pose")}
        records.append(record)
    return records


def _cell(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


#: The title of the results page.
TITLE = "The identification stress benchmark"


def format_table(records: list[dict], *, command: str | None) -> str:
    """The records as a Markdown table (both task spaces, then each); ``command=None``:
    without the line naming the command (a results page has it)."""
    lines = [] if command is None else [f"`{command}`", ""]
    lines += ["| estimator | problems | within 1.5x exact | false convergence | "
             "within 1.5x forward | false conv. (forward) | within 1.5x own model | "
             "false conv. (own model) | converged | median moves | median error | min ESS | "
             "updates/s |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for record in records:
        lines.append(
            f"| {record['estimator']} | {record['problems']} | "
            f"{_cell(record['within_1p5x_exact'], '.1%')} | "
            f"{_cell(record['false_convergence_rate'], '.1%')} | "
            f"{_cell(record['within_1p5x_exact_forward'], '.1%')} | "
            f"{_cell(record['false_convergence_rate_forward'], '.1%')} | "
            f"{_cell(record['within_1p5x_own_model'], '.1%')} | "
            f"{_cell(record['false_convergence_rate_own_model'], '.1%')} | "
            f"{_cell(record['converged_rate'], '.1%')} | "
            f"{_cell(record['median_moves_to_converge'], '.1f')} | "
            f"{_cell(record['median_error'], '.3f')} | {_cell(record['min_ess'], '.0f')} | "
            f"{_cell(record['updates_per_s'], '.0f')} |")
    if records and records[0].get("replicates", 1) > 1:
        count = records[0]["replicates"]
        lines += ["", f"{count} move sequences per problem ({records[0]['runs']} runs of each "
                  "estimator): within 1.5x the exact posterior's error in each run, and with "
                  "the errors averaged over a problem's sequences:", "",
                  "| estimator | within 1.5x exact (each run) | within 1.5x exact (on average) |",
                  "| --- | --- | --- |"]
        for record in records:
            lines.append(f"| {record['estimator']} | {_cell(record['within_1p5x_exact'], '.1%')} "
                         f"| {_cell(record['within_1p5x_exact_on_average'], '.1%')} |")
    for space in ("position", "pose"):
        lines += ["", f"{space}:", "",
                  "| estimator | within 1.5x exact | false convergence | converged | "
                  "median moves | median error |", "| --- | --- | --- | --- | --- | --- |"]
        for record in records:
            part = record["by_task_space"][space]
            lines.append(
                f"| {record['estimator']} | {_cell(part['within_1p5x_exact'], '.1%')} | "
                f"{_cell(part['false_convergence_rate'], '.1%')} | "
                f"{_cell(part['converged_rate'], '.1%')} | "
                f"{_cell(part['median_moves_to_converge'], '.1f')} | "
                f"{_cell(part['median_error'], '.3f')} |")
    return "\n".join(lines)
