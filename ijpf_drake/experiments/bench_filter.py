"""Particle-filter iterations per second against a filterpy reference.

Run it as ``ijpf bench filter`` (``--help`` lists the options)::

    ijpf bench filter                                   # the full table, about 5 minutes
    ijpf bench filter --particles 10000 --dims 3 --json # one cell, JSON records
    ijpf bench filter --backend torch --json            # the torch backend (GPU where there is one)
    ijpf bench filter --study                           # failure rates of the variants

The protocol is the paper's (Section IV-E): the moves are precomputed
(:func:`ijpf_drake.core.synthetic.make_move_sequence`), the clock starts
before the initial particles are drawn and stops when ``--iterations``
updates are complete, and the rate is iterations divided by that time; the
median and the spread (min, max and interquartile range) are over
``--repeats`` runs. The numba kernels are compiled before any timed run.

In the same run the same protocol times
:class:`ijpf_drake.core.reference_filter.ReferenceParticleFilter`, the filter a
user would write with NumPy and ``filterpy.monte_carlo.stratified_resample``.
It is slow, so it runs ``--reference_iterations`` updates (a rate is a rate;
the table says how many); ``speedup`` is the ratio of the two medians. By
default a run is the paper's 10,000 updates (2,000 for N = 100,000) and the
reference's 500 (20 for N = 100,000), which keeps the full default table to
a few minutes.

``--backend torch`` times the PyTorch backend on ``--device`` (``auto``: a CUDA
device where PyTorch sees one, else the CPU); on CUDA its update is compiled
and captured as a CUDA graph, and the graph is captured (and, the first
time in a process, the step compiled) by the warm-up outside the timed runs.
Each update reads its statistics back to the host, as the filter must to
report convergence, so the rate includes that round trip. Without PyTorch it
stops with a one-line error saying what to install.

``--json`` prints a list of records, one per (particles, dims), with the keys
``particles``, ``dims``, ``dtype``, ``backend``, ``device``, ``threads``, ``iterations``,
``repeats``, ``hz_median``, ``hz_min``, ``hz_max``, ``hz_iqr``,
``reference_iterations``, ``reference_hz_median``, ``reference_hz_min``,
``reference_hz_max``, ``reference_resampler`` and ``speedup``.

Threads: the numba kernels use numba's thread pool (OpenMP here), two
parallel regions per update (``--threads`` sets it, and PyTorch's CPU threads
for ``--backend torch``). On a machine that other jobs keep busy, a
region waits for its slowest thread, which may be descheduled for a whole
time slice: with a load of 9 on 2 cores the 2-thread filter fell to about
70 Hz while ``--threads 1`` still ran at about 1,000 Hz. Time on a quiet
machine, or pass ``--threads 1`` on a busy one.

``--study`` instead runs the failure-rate study of the jitter modes and
likelihoods on the synthetic problems (see :func:`failure_study`) and prints
its table (or JSON records with ``--json``).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from ijpf_drake.core.particle_filter import (
    DEFAULT_SIGMA,
    JITTERS,
    LIKELIHOODS,
    InverseJacobianParticleFilter,
)
from ijpf_drake.core.reference_filter import ReferenceParticleFilter
from ijpf_drake.core.synthetic import gaussian_posterior_mean, make_move_sequence, make_problem
from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter

_TASK_SPACE = {3: "position", 6: "pose"}


def _progress(total: int, disable: bool, description: str):
    from tqdm import tqdm

    return tqdm(total=total, disable=disable, file=sys.stderr, desc=description, leave=False)


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


def time_fast(problem, moves, *, n_particles: int, dtype, backend: str, seed: int,
              weighting: str = "per_motor", variant: str = "classic",
              device: str = "auto") -> float:
    """Seconds from before the initial particles are drawn to the last update.

    ``variant="classic"`` times the classic filter, Algorithm 1's
    with those options (``device`` for ``backend="torch"``); ``"tempered"``
    :class:`~ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter`
    (float64 numba, told the problem's POM noise; ``dtype``, ``backend``,
    ``device`` and ``weighting`` do not apply to it).
    """
    u_moves, chi_moves = moves
    start = time.perf_counter()
    if variant == "tempered":
        pf = TemperedInverseJacobianFilter(problem.prior, n_particles=n_particles,
                                           chi_noise=problem.noise_std,
                                           rng=np.random.default_rng(seed))
    else:
        pf = InverseJacobianParticleFilter(
            problem.prior,
            n_particles=n_particles,
            dtype=dtype,
            backend=backend,
            weighting=weighting,
            device=device,
            rng=np.random.default_rng(seed),
        )
    update = pf.update
    for k in range(u_moves.shape[0]):
        update(u_moves[k], chi_moves[k])
    return time.perf_counter() - start


def time_reference(problem, moves, *, n_particles: int, seed: int,
                   weighting: str = "per_motor") -> float:
    """The same protocol on the filterpy-style reference."""
    u_moves, chi_moves = moves
    start = time.perf_counter()
    pf = ReferenceParticleFilter(
        problem.prior,
        n_particles=n_particles,
        rng=np.random.default_rng(seed),
        use_filterpy=True,
        weighting=weighting,
    )
    for k in range(u_moves.shape[0]):
        pf.update(u_moves[k], chi_moves[k])
    return time.perf_counter() - start


def _rates(iterations: int, seconds: list[float]) -> dict[str, float]:
    hz = np.array([iterations / s for s in seconds])
    q1, q3 = np.percentile(hz, [25, 75])
    return {
        "median": float(np.median(hz)),
        "min": float(hz.min()),
        "max": float(hz.max()),
        "iqr": float(q3 - q1),
    }


def _warm_up(problem, dtype, backend: str, weighting: str = "per_motor",
             device: str = "auto", n_particles: int = 600) -> None:
    """Compile (or load from the cache) the kernels outside every timed region (the
    torch backend's at the timed N)."""
    u, chi = make_move_sequence(problem, 3, np.random.default_rng(1))
    tempered = TemperedInverseJacobianFilter(problem.prior, n_particles=600,
                                             chi_noise=problem.noise_std,
                                             rng=np.random.default_rng(1))
    for k in range(3):
        tempered.update(u[k], chi[k])
    for scheme in ("stratified",):
        pf = InverseJacobianParticleFilter(
            problem.prior, n_particles=n_particles, dtype=dtype, backend=backend, device=device,
            resampling=scheme, weighting=weighting, rng=np.random.default_rng(1),
        )
        for k in range(3):
            pf.update(u[k], chi[k])


def _device_and_threads(*, backend: str, variant: str, device: str) -> tuple[str, int | None]:
    """What the fast filter runs on (``"cpu"``, ``"cuda:0 (NVIDIA ...)"``) and its CPU
    threads (None on a GPU)."""
    if backend != "torch" or variant == "tempered":
        return "cpu", _threads() if backend == "numba" or variant == "tempered" else 1
    from ijpf_drake.core import _torch_backend

    resolved = _torch_backend.resolve_device(device)
    if resolved.type == "cuda":
        return _torch_backend.describe_device(str(resolved)), None
    return "cpu", _torch_backend.torch_threads()


def set_threads(threads: int, *, backend: str = "numba") -> None:
    """Sets numba's threads (and PyTorch's CPU threads for ``backend="torch"``).

    Raises:
        ValueError: ``threads`` outside 1..numba's maximum.
        ImportError: ``backend="torch"`` without PyTorch.
    """
    import numba

    if isinstance(threads, bool) or not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
        raise ValueError(f"threads must be from 1 to {numba.config.NUMBA_NUM_THREADS}, "
                         f"got {threads!r}")
    numba.set_num_threads(threads)
    if backend == "torch":
        from ijpf_drake.core import _torch_backend

        _torch_backend.import_torch().set_num_threads(threads)


def default_iterations(n_particles: int) -> int:
    """Updates per timed run when ``--iterations`` is not given."""
    return int(min(10_000, max(100, 200_000_000 // n_particles)))


def default_reference_iterations(n_particles: int) -> int:
    """Updates per timed reference run when ``--reference_iterations`` is not given."""
    return int(min(500, max(10, 2_000_000 // n_particles)))


def benchmark(*, particles=(1_000, 10_000, 100_000), dims=(3, 6), iterations: int | None = None,
              repeats: int = 5, reference_iterations: int | None = None,
              reference_repeats: int | None = None, variant: str = "classic",
              dtype="float32", backend: str = "numba", device: str = "auto",
              weighting: str = "per_motor", seed: int = 0, progress: bool = True) -> list[dict]:
    """Runs the timing table (module docstring); returns the JSON records, one per
    (particles, dims).

    ``iterations`` and ``reference_iterations`` None: :func:`default_iterations`
    and :func:`default_reference_iterations`; ``reference_repeats`` None: ``repeats``.

    Raises:
        ValueError: a count < 1 or a ``device`` without the torch backend.
        ImportError: ``backend="torch"`` without PyTorch.
    """
    particles, dims = list(particles), list(dims)
    for name, value in (("iterations", iterations), ("repeats", repeats),
                        ("reference_iterations", reference_iterations),
                        ("reference_repeats", reference_repeats)):
        if value is not None and value < 1:
            raise ValueError(f"{name} must be >= 1, got {value!r}")
    if not particles or any(n < 1 for n in particles):
        raise ValueError(f"particles must all be >= 1, got {particles!r}")
    unknown = [d for d in dims if d not in _TASK_SPACE]
    if unknown or not dims:
        raise ValueError(f"dims must be from {sorted(_TASK_SPACE)!r}, got {dims!r}")
    if variant not in ("classic", "tempered"):
        raise ValueError(f"variant must be 'classic' or 'tempered', got {variant!r}")
    if device != "auto" and (backend != "torch" or variant == "tempered"):
        raise ValueError(f"device {device} needs backend torch (and the classic "
                         f"variant); got backend {backend} and variant {variant}")
    reference_repeats = reference_repeats or repeats
    dtype = np.dtype(dtype)
    device_name, threads = _device_and_threads(backend=backend, variant=variant, device=device)
    cells = [(n, d) for n in particles for d in dims]
    records = []
    total = len(cells) * (repeats + reference_repeats)
    with _progress(total, not progress, "bench filter") as bar:
        for n, d in cells:
            cell_iterations = iterations or default_iterations(n)
            cell_reference_iterations = (reference_iterations
                                         or default_reference_iterations(n))
            rng = np.random.default_rng([seed, d])
            problem = make_problem(task_space=_TASK_SPACE[d], rng=rng)
            moves = make_move_sequence(problem, max(cell_iterations, cell_reference_iterations),
                                       rng)
            reference_moves = (moves[0][:cell_reference_iterations],
                               moves[1][:cell_reference_iterations])
            moves = (moves[0][:cell_iterations], moves[1][:cell_iterations])
            _warm_up(problem, dtype, backend, weighting, device,
                     n_particles=n if backend == "torch" else 600)
            fast = []
            for r in range(repeats):
                fast.append(time_fast(problem, moves, n_particles=n, dtype=dtype,
                                      backend=backend, seed=seed + r,
                                      weighting=weighting, variant=variant,
                                      device=device))
                bar.update(1)
            slow = []
            for r in range(reference_repeats):
                slow.append(time_reference(problem, reference_moves, n_particles=n,
                                           seed=seed + r, weighting=weighting))
                bar.update(1)
            fast_hz = _rates(cell_iterations, fast)
            slow_hz = _rates(reference_moves[0].shape[0], slow)
            resampler = ReferenceParticleFilter(
                problem.prior, n_particles=1, rng=np.random.default_rng(0), use_filterpy=True
            ).resampler
            records.append({
                "particles": n,
                "dims": d,
                "dtype": dtype.name,
                "variant": variant,
                "backend": backend,
                "device": device_name,
                "weighting": weighting,
                "threads": threads,
                "iterations": cell_iterations,
                "repeats": repeats,
                "hz_median": fast_hz["median"],
                "hz_min": fast_hz["min"],
                "hz_max": fast_hz["max"],
                "hz_iqr": fast_hz["iqr"],
                "reference_iterations": int(reference_moves[0].shape[0]),
                "reference_repeats": reference_repeats,
                "reference_hz_median": slow_hz["median"],
                "reference_hz_min": slow_hz["min"],
                "reference_hz_max": slow_hz["max"],
                "reference_resampler": resampler,
                "speedup": fast_hz["median"] / slow_hz["median"],
            })
    return records


def format_table(records: list[dict]) -> str:
    """The human-readable table of :func:`benchmark` records."""
    if not records:
        return "(no cells)"
    first = records[0]
    where = (f"{first['threads']} threads" if first["threads"] is not None
             else f"on {first['device']}")
    if first.get("variant") == "tempered":
        fast = f"TemperedInverseJacobianFilter (float64, {where})"
    else:
        fast = (f"InverseJacobianParticleFilter(backend={first['backend']!r}, "
                f"weighting={first['weighting']!r}, dtype={first['dtype']}, {where})")
    lines = [
        f"ijpf bench filter: iterations/s, median [min, max] over {first['repeats']} runs "
        f"({first['reference_repeats']} for the reference), clock from before the initial "
        "particles to the last update",
        f"fast = {fast}; reference = NumPy float64 + "
        f"{first['reference_resampler']} stratified_resample; 'its' = updates per run",
        "",
        f"{'N':>7} {'d':>2} | {'its':>6} {'fast Hz':>9} {'[min, max]':>21} | {'its':>4} "
        f"{'ref. Hz':>8} {'[min, max]':>17} | {'speed-up':>8}",
        "-" * 96,
    ]
    for r in records:
        lines.append(
            f"{r['particles']:>7} {r['dims']:>2} | {r['iterations']:>6} {r['hz_median']:>9.1f} "
            f"[{r['hz_min']:>8.1f}, {r['hz_max']:>8.1f}] | {r['reference_iterations']:>4} "
            f"{r['reference_hz_median']:>8.1f} [{r['reference_hz_min']:>6.1f}, "
            f"{r['reference_hz_max']:>6.1f}] | {r['speedup']:>7.1f}x"
        )
    return "\n".join(lines)


STUDY_CONDITION_NUMBERS = (1.0, 5.0, 20.0, 50.0)
FAILURE_THRESHOLD = 0.2


def _study_error(problem, estimate) -> float:
    if problem.task_space == "position":
        return problem.relative_error(estimate)
    return problem.relative_motion_error(estimate)


STUDY_VARIANTS = (
    [("per_motor", jitter, "gaussian") for jitter in JITTERS]
    + [("joint", jitter, likelihood) for jitter in JITTERS for likelihood in LIKELIHOODS]
)
"""(weighting, jitter, likelihood) of every filter in the study (per-motor
weights need the Gaussian likelihood)."""

EXACT_POSTERIOR = ("exact", "-", "gaussian")
"""The study's row for the exact Gaussian posterior mean (the information limit)."""


def failure_study(*, seeds: int, n_particles: int, updates: int, seed: int = 0,
                  sigma: float | None = None, progress: bool = False) -> list[dict]:
    """Failure rates of every filter variant on the synthetic problems.

    For each task space (position, pose), condition number (1, 5, 20, 50) and
    ``seeds`` problems (prior mean off by 30 %, AprilTag-level noise), every
    variant of :data:`STUDY_VARIANTS` runs ``updates`` updates on the same
    exploratory moves from the same initial seed; a run fails when its final
    estimate is more than :data:`FAILURE_THRESHOLD` (20 %) off: the relative
    Frobenius error for position, the relative motion error
    ``||rho J - I|| / sqrt(m)`` (the identifiable part) for pose. The row
    :data:`EXACT_POSTERIOR` is the exact Gaussian posterior mean of the same
    prior and data (:func:`ijpf_drake.core.synthetic.gaussian_posterior_mean`
    with the same ``sigma``): what no estimator beats on average. ``sigma``
    (default: the filter's default) applies to every variant. Returns one
    record per (task space, variant) with the failure rate, the fraction
    above 10 % (the issue's accuracy target), the median error, and the
    fraction that converged within ``updates``.

    Raises:
        ValueError: ``seeds``, ``n_particles`` or ``updates`` below 1.
    """
    for name, value in (("seeds", seeds), ("n_particles", n_particles), ("updates", updates)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    options = {} if sigma is None else {"sigma": sigma}
    likelihood_sigma = DEFAULT_SIGMA if sigma is None else sigma
    results: dict[tuple, list] = {}
    total = 2 * len(STUDY_CONDITION_NUMBERS) * seeds
    with _progress(total, not progress, "failure study") as bar:
        for task_space in ("position", "pose"):
            for condition_number in STUDY_CONDITION_NUMBERS:
                for index in range(seeds):
                    rng = np.random.default_rng([seed, int(condition_number), index,
                                                 len(task_space)])
                    problem = make_problem(task_space=task_space,
                                           condition_number=condition_number, rng=rng)
                    u_moves, chi_moves = make_move_sequence(problem, updates, rng)
                    for weighting, jitter, likelihood in STUDY_VARIANTS:
                        pf = InverseJacobianParticleFilter(
                            problem.prior, n_particles=n_particles, jitter=jitter,
                            likelihood=likelihood, weighting=weighting,
                            rng=np.random.default_rng([seed, index]), **options,
                        )
                        converged_at = None
                        for k in range(updates):
                            record = pf.update(u_moves[k], chi_moves[k])
                            if record.converged and converged_at is None:
                                converged_at = k + 1
                        error = _study_error(problem, pf.estimate())
                        results.setdefault((task_space, weighting, jitter, likelihood),
                                           []).append((error, converged_at))
                    exact = gaussian_posterior_mean(problem.prior, u_moves, chi_moves,
                                                    likelihood_sigma)
                    results.setdefault((task_space, *EXACT_POSTERIOR), []).append(
                        (_study_error(problem, exact), None))
                    bar.update(1)
    records = []
    for (task_space, weighting, jitter, likelihood), runs in results.items():
        errors = np.array([e for e, _ in runs])
        converged = [c for _, c in runs if c is not None]
        exact = (weighting, jitter, likelihood) == EXACT_POSTERIOR
        records.append({
            "task_space": task_space,
            "weighting": weighting,
            "jitter": jitter,
            "likelihood": likelihood,
            "runs": len(runs),
            "failure_rate": float(np.mean(~(errors <= FAILURE_THRESHOLD))),
            "above_10_percent": float(np.mean(~(errors <= 0.1))),
            "median_error": float(np.median(errors)),
            "converged_fraction": math.nan if exact else len(converged) / len(runs),
            "median_converged_at": float(np.median(converged)) if converged else math.nan,
        })
    return records


def format_study(records: list[dict], *, n_particles: int, updates: int,
                 sigma: float | None = None) -> str:
    """The human-readable table of :func:`failure_study` records."""
    sigma_text = "default sigma" if sigma is None else f"sigma = {sigma:g}"
    lines = [
        f"failure rate = fraction of runs whose estimate is > {FAILURE_THRESHOLD:.0%} off after "
        f"{updates} updates (N = {n_particles}, {sigma_text}, condition numbers "
        f"{', '.join(f'{c:g}' for c in STUDY_CONDITION_NUMBERS)}; pose: identifiable "
        "motion error); '> 10%' the fraction above the issue's target; weighting 'exact' is "
        "the exact Gaussian posterior mean of the same data (the information limit)",
        "",
        f"{'task space':<10} {'weighting':<9} {'jitter':<10} {'likelihood':<11} {'runs':>5} "
        f"{'failures':>9} {'> 10%':>7} {'median err':>10} {'converged':>9} {'at (median)':>11}",
        "-" * 100,
    ]
    for r in records:
        converged = ("-" if math.isnan(r["converged_fraction"])
                     else f"{r['converged_fraction']:.0%}")
        lines.append(
            f"{r['task_space']:<10} {r['weighting']:<9} {r['jitter']:<10} "
            f"{r['likelihood']:<11} {r['runs']:>5} {r['failure_rate']:>8.1%} "
            f"{r['above_10_percent']:>6.1%} {r['median_error']:>10.3f} {converged:>9} "
            f"{r['median_converged_at']:>11.1f}"
        )
    return "\n".join(lines)


def _number(value, digits: int) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(records: list[dict]) -> str:
    """:func:`benchmark` records as a Markdown table (a results page's)."""
    from ijpf_drake.experiments.common import markdown_table as table

    rows = [[r["particles"], r["dims"], r["variant"], r["backend"], r["device"], r["weighting"],
             r["dtype"], "-" if r["threads"] is None else r["threads"], r["iterations"],
             f"{_number(r['hz_median'], 1)} [{_number(r['hz_min'], 1)}, "
             f"{_number(r['hz_max'], 1)}]", r["reference_iterations"],
             f"{_number(r['reference_hz_median'], 1)} [{_number(r['reference_hz_min'], 1)}, "
             f"{_number(r['reference_hz_max'], 1)}]", f"{_number(r['speedup'], 1)}x"]
            for r in records]
    first = records[0] if records else {"repeats": "-", "reference_repeats": "-",
                                        "reference_resampler": "-"}
    return (f"Iterations per second, median [min, max] over {first['repeats']} runs "
            f"({first['reference_repeats']} for the reference, NumPy float64 with "
            f"{first['reference_resampler']} stratified_resample); the clock runs from before "
            "the initial particles are drawn to the last update.\n\n"
            + table(["N", "d", "variant", "backend", "device", "weighting", "dtype", "threads",
                     "updates", "Hz", "reference updates", "reference Hz", "speed-up"], rows))


def markdown_study(records: list[dict], *, n_particles: int, updates: int,
                   sigma: float | None = None) -> str:
    """:func:`failure_study` records as a Markdown table (a results page's)."""
    from ijpf_drake.experiments.common import markdown_table as table

    sigma_text = "the filter's default sigma" if sigma is None else f"sigma = {sigma:g}"
    rows = [[r["task_space"], r["weighting"], r["jitter"], r["likelihood"], r["runs"],
             f"{r['failure_rate']:.1%}", f"{r['above_10_percent']:.1%}",
             _number(r["median_error"], 3),
             "-" if not math.isfinite(r["converged_fraction"]) else f"{r['converged_fraction']:.0%}",
             _number(r["median_converged_at"], 1)] for r in records]
    return (f"Failure rate: the fraction of runs whose estimate is more than "
            f"{FAILURE_THRESHOLD:.0%} off after {updates} updates (N = {n_particles}, "
            f"{sigma_text}, condition numbers "
            f"{', '.join(f'{c:g}' for c in STUDY_CONDITION_NUMBERS)}; pose: the identifiable "
            "motion error). Weighting 'exact': the exact Gaussian posterior mean of the same "
            "data.\n\n"
            + table(["task space", "weighting", "jitter", "likelihood", "runs", "failures",
                     "> 10%", "median error", "converged", "at (median)"], rows))
