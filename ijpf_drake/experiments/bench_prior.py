"""Quasi-static prior-sampling throughput (``ijpf bench prior``).

Usage::

    ijpf bench prior --samples 500000 --json

Times :func:`ijpf_drake.prior_sampling.runner.sample_jacobians` into a fresh
temporary workdir, from reading the hand model out of the MultibodyPlant to
the finished prior (pseudo-inverses and moments included), so the time is
what ``ijpf prior sample`` takes for the same settings. ``--json`` prints
``{"samples", "seconds", "samples_per_s", "workers", "derivative",
"contact_model", "chunk_size", "acceptance_rate"}``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

from ijpf_drake.prior_sampling.runner import acceptance_counts, build_prior, sample_jacobians
from ijpf_drake.prior_sampling.sample_cli import add_sampling_arguments, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf bench prior``."""
    add_sampling_arguments(parser)
    parser.set_defaults(samples=50_000)
    parser.add_argument("--json", action="store_true", help="print a JSON object")


def run_cli(args: argparse.Namespace) -> int:
    """Runs the benchmark and prints the rate."""
    config = config_from_args(args)
    with tempfile.TemporaryDirectory(prefix="ijpf_bench_prior_") as workdir:
        start = time.perf_counter()
        jacobians = sample_jacobians(config, workdir=workdir, workers=args.workers,
                                     progress=not args.no_progress)
        for task_space in ("position", "pose"):
            build_prior(jacobians, config=config, task_space=task_space)
        seconds = time.perf_counter() - start
        counts = acceptance_counts(config, workdir=workdir)
    record = {
        "samples": config.n_samples,
        "seconds": seconds,
        "samples_per_s": config.n_samples / seconds,
        "workers": args.workers if args.workers is not None else os.cpu_count(),
        "derivative": config.derivative,
        "contact_model": config.quasi_static.contact_model,
        "chunk_size": config.chunk_size,
        "acceptance_rate": config.n_samples / counts["candidates"],
    }
    if args.json:
        print(json.dumps(record))
    else:
        print(f"{record['samples']} samples in {seconds:.1f} s: "
              f"{record['samples_per_s']:.0f} samples/s ({record['workers']} workers)")
    return 0
