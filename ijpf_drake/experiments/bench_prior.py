"""Prior-sampling throughput (``ijpf bench prior``): quasi-static samples, or
contact-simulation grasps, per second and per core.

Usage::

    ijpf bench prior --samples 500000 --json
    ijpf bench prior --source contact_simulation --grasps 8 --workers 2 --json
    ijpf bench prior --source contact_simulation --grasps 64 --cluster local:8 --json

``--source quasi_static`` (default) times
:func:`ijpf_drake.prior_sampling.runner.sample_jacobians` into a fresh
temporary workdir, from reading the hand model out of the MultibodyPlant to
the finished prior (pseudo-inverses and moments included), so the time is
what ``ijpf prior sample --source quasi_static`` takes for the same
settings. ``--json`` prints ``{"source", "samples", "seconds",
"samples_per_s", "workers", "derivative", "contact_model", "chunk_size",
"acceptance_rate", "seconds_per_sample_per_core"}``.

``--source contact_simulation`` times the measurement of ``--grasps``
random grasps (:func:`ijpf_drake.prior_sampling.dynamic.random_grasps`, seed
``--grasp_seed``) in the contact simulation, what ``ijpf prior sample``
spends nearly all its time on, with nothing cached; ``--json`` prints
``{"source", "grasps", "usable", "seconds", "workers",
"seconds_per_grasp_per_core", "core_hours_per_500000_grasps"}``. A grasp
runs on one core, so ``seconds * min(workers, grasps) / grasps`` is the cost of one grasp
on one core (a little more than a grasp alone takes, for the start of the
worker processes and the last grasps' idle cores), and a prior of G grasps
on C cores takes about ``G * seconds_per_grasp_per_core / C`` seconds.

Both run on the local cores (``--workers``, default all) or on a Dask cluster
(``--cluster local:N``, ``--scheduler ADDRESS``: :mod:`ijpf_drake.cluster`),
whose worker threads are then the ``workers``.
"""

from __future__ import annotations

import os
import tempfile
import time

#: The paper's prior size, for the projection.
PAPER_SAMPLES = 500_000

#: The title of the results page.
TITLE = "Prior-sampling throughput"


def _cores(workers: int | None, executor) -> int:
    if executor is not None:
        return int(executor.cores)
    return workers if workers is not None else (os.cpu_count() or 1)


def bench_grasps(*, grasps: int = 8, grasp_seed: int = 1000, workers: int | None = None,
                 executor=None, progress: bool = True) -> dict:
    """Times the contact-simulation measurement of ``grasps`` random grasps (module
    docstring); returns the record ``--json`` prints.

    Raises:
        ValueError: ``grasps`` below 1.
    """
    from ijpf_drake.prior_sampling.dynamic import DynamicSamplerConfig, random_grasps
    from ijpf_drake.prior_sampling.validation import measure_grasps, usable_measurements

    if isinstance(grasps, bool) or grasps < 1:
        raise ValueError(f"grasps must be an integer >= 1, got {grasps!r}")
    chosen = random_grasps(grasps, seed=grasp_seed)
    start = time.perf_counter()
    measurements = measure_grasps(chosen, config=DynamicSamplerConfig(), workers=workers,
                                  executor=executor, progress=progress)
    seconds = time.perf_counter() - start
    cores = _cores(workers, executor)
    per_grasp = seconds * min(cores, len(chosen)) / len(chosen)
    return {"source": "contact_simulation", "grasps": len(chosen),
            "usable": len(usable_measurements(measurements)), "seconds": seconds,
            "workers": cores, "seconds_per_grasp_per_core": per_grasp,
            "core_hours_per_500000_grasps": per_grasp * PAPER_SAMPLES / 3600.0}


def bench_quasi_static(config, *, workers: int | None = None, executor=None,
                       progress: bool = True) -> dict:
    """Times :func:`~ijpf_drake.prior_sampling.runner.sample_jacobians` of ``config`` (a
    :class:`~ijpf_drake.prior_sampling.runner.PriorSamplingConfig`) into a fresh
    temporary workdir, both priors built (module docstring); returns the record
    ``--json`` prints."""
    from ijpf_drake.prior_sampling.runner import acceptance_counts, build_prior, sample_jacobians

    with tempfile.TemporaryDirectory(prefix="ijpf_bench_prior_") as workdir:
        start = time.perf_counter()
        jacobians = sample_jacobians(config, workdir=workdir, workers=workers,
                                     progress=progress, executor=executor)
        for task_space in ("position", "pose"):
            build_prior(jacobians, config=config, task_space=task_space)
        seconds = time.perf_counter() - start
        counts = acceptance_counts(config, workdir=workdir)
    cores = _cores(workers, executor)
    return {
        "source": "quasi_static",
        "samples": config.n_samples,
        "seconds": seconds,
        "samples_per_s": config.n_samples / seconds,
        "workers": cores,
        "derivative": config.derivative,
        "contact_model": config.quasi_static.contact_model,
        "chunk_size": config.chunk_size,
        "acceptance_rate": config.n_samples / counts["candidates"],
        "seconds_per_sample_per_core": seconds * cores / config.n_samples,
    }


def format_line(record: dict) -> str:
    """The one line the command prints for a record."""
    if record["source"] == "contact_simulation":
        return (f"{record['grasps']} grasps in {record['seconds']:.1f} s on "
                f"{record['workers']} workers: {record['seconds_per_grasp_per_core']:.2f} s per "
                f"grasp per core, {record['core_hours_per_500000_grasps']:.0f} core-hours for "
                "500,000 grasps")
    return (f"{record['samples']} samples in {record['seconds']:.1f} s: "
            f"{record['samples_per_s']:.0f} samples/s ({record['workers']} workers)")


def format_table(record: dict) -> str:
    """A record as a two-column Markdown table (a results page's)."""
    from ijpf_drake.experiments.common import markdown_table

    def cell(value):
        return f"{value:.4g}" if isinstance(value, float) else str(value)

    return markdown_table(["quantity", "value"], [[key, cell(value)]
                                                  for key, value in record.items()])
