"""Particle-filter iterations per second against a filterpy reference."""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.core.records import dumps_strict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf bench filter``."""
    from ijpf_drake.core.particle_filter import BACKENDS, DEVICES, WEIGHTINGS

    parser.add_argument("--particles", type=int, nargs="+", default=[1_000, 10_000, 100_000],
                        help="particle counts N (default: 1000 10000 100000)")
    parser.add_argument("--dims", type=int, nargs="+", default=[3, 6], choices=[3, 6],
                        help="task-space dimensions d (default: 3 6)")
    parser.add_argument("--iterations", type=int, default=None,
                        help="updates per timed run (default: the paper's 10000, "
                             "2000 for N = 100000 to keep the full run short)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per cell (default: 5)")
    parser.add_argument("--reference_iterations", type=int, default=None,
                        help="updates per timed run of the slow reference "
                             "(default: 500, 20 for N = 100000)")
    parser.add_argument("--reference_repeats", type=int, default=None,
                        help="timed runs of the reference (default: --repeats)")
    parser.add_argument("--variant", choices=["classic", "tempered"], default="classic",
                        help="the fast filter: classic (Algorithm 1's filter with "
                             "--weighting, --dtype, --backend) or tempered "
                             "(core/tempered_filter.py, the Diagram's default filter); "
                             "default classic")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32",
                        help="particle storage of the fast filter (default: float32)")
    parser.add_argument("--backend", choices=list(BACKENDS), default="numba",
                        help="backend of the fast filter (default: numba; torch needs the "
                             "gpu extra)")
    parser.add_argument("--device", choices=list(DEVICES), default="auto",
                        help="device of --backend torch: auto (CUDA where PyTorch sees it, "
                             "else the CPU), cpu or cuda (default: auto)")
    parser.add_argument("--weighting", choices=list(WEIGHTINGS), default="per_motor",
                        help="weighting of the fast filter (default: per_motor; joint is "
                             "Algorithm 1 as printed, one weight per particle)")
    parser.add_argument("--threads", type=int, default=None,
                        help="numba threads, and PyTorch's CPU threads for --backend torch "
                             "(default: one per core); 1 is much faster on a machine that "
                             "other jobs keep busy")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--json", action="store_true", help="print JSON records instead of a table")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--study", action="store_true",
                        help="run the failure-rate study of jitter modes and likelihoods instead")
    parser.add_argument("--study_seeds", type=int, default=25,
                        help="problems per (task space, condition number) in --study (default: 25)")
    parser.add_argument("--study_particles", type=int, default=10_000,
                        help="particles in --study (default: 10000)")
    parser.add_argument("--study_updates", type=int, default=20,
                        help="updates per run in --study (default: 20)")
    parser.add_argument("--study_sigma", type=float, default=None,
                        help="sigma of every variant in --study (default: the filter's, 3e-3 rad)")
    options.add_report_argument(parser, example="docs/results/bench_filter.md")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf bench filter``.

    Raises:
        ValueError: a bad option, or ``--backend torch`` without PyTorch (bad input).
    """
    try:
        return _run(args)
    except ImportError as error:  # PyTorch asked for and missing: the message says what to install
        raise ValueError(str(error)) from error


def _run(args: argparse.Namespace) -> int:
    from ijpf_drake.experiments import bench_filter, common, report

    if args.threads is not None:
        bench_filter.set_threads(args.threads, backend=args.backend)
    command = common.invoked_command()
    if args.study:
        records = bench_filter.failure_study(
            seeds=args.study_seeds, n_particles=args.study_particles,
            updates=args.study_updates, seed=args.seed, sigma=args.study_sigma,
            progress=not args.no_progress)
        study = dict(n_particles=args.study_particles, updates=args.study_updates,
                     sigma=args.study_sigma)
        print(dumps_strict(records, indent=2) if args.json
              else bench_filter.format_study(records, **study))
        title, body = "Failure rates of the particle-filter variants", \
            bench_filter.markdown_study(records, **study)
    else:
        records = bench_filter.benchmark(
            particles=args.particles, dims=args.dims, iterations=args.iterations,
            repeats=args.repeats, reference_iterations=args.reference_iterations,
            reference_repeats=args.reference_repeats, variant=args.variant,
            dtype=args.dtype, backend=args.backend, device=args.device,
            weighting=args.weighting, seed=args.seed, progress=not args.no_progress)
        print(dumps_strict(records, indent=2) if args.json
              else bench_filter.format_table(records))
        title, body = ("Particle-filter iterations per second",
                       bench_filter.markdown_table(records))
    if args.report:
        page = report.write_page(args.report, title=title, command=command, body=body)
        print(f"wrote {page}", file=sys.stderr)
    return 0
