"""Every estimator against the exact posterior on 240 synthetic stress problems."""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.commands import arguments_checked
from ijpf_drake.core.records import dumps_strict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf bench identification``."""
    from ijpf_drake.experiments.bench_identification import ESTIMATORS

    parser.add_argument("--problems", type=int, default=240,
                        help="synthetic problems, half position, half pose (default 240)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the problems (default 0)")
    parser.add_argument("--moves", type=int, default=10,
                        help="moves after which the errors are compared (default 10)")
    parser.add_argument("--max_moves", type=int, default=20,
                        help="moves per problem, the convergence budget (default 20)")
    parser.add_argument("--replicates", type=int, default=1,
                        help="move sequences per problem (default 1; more: the errors are "
                             "also compared on average, within_1p5x_exact_on_average)")
    parser.add_argument("--particles", type=int, default=10_000,
                        help="particles of the particle filters (default 10,000)")
    parser.add_argument("--estimators", default=",".join(ESTIMATORS),
                        help=f"comma-separated subset of {','.join(ESTIMATORS)}")
    parser.add_argument("--threads", type=int, default=None,
                        help="numba threads (default: numba's)")
    parser.add_argument("--json", action="store_true", help="print JSON records")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")
    options.add_report_argument(parser, example="docs/results/identification_bench.md")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf bench identification``; ValueError for a bad option."""
    from ijpf_drake.experiments import bench_identification, common, report

    if args.threads is not None:
        from ijpf_drake.experiments.bench_filter import set_threads

        set_threads(args.threads)
    records = bench_identification.benchmark(
        problems=args.problems, seed=args.seed, moves=args.moves, max_moves=args.max_moves,
        n_particles=args.particles, estimators=options.parse_names(args.estimators),
        replicates=args.replicates,
        progress=not args.no_progress, on_checked=arguments_checked)
    command = common.invoked_command()
    print(dumps_strict(records, indent=2) if args.json
          else bench_identification.format_table(records, command=command))
    if args.report:
        page = report.write_page(args.report, title=bench_identification.TITLE,
                                 command=command,
                                 body=bench_identification.format_table(records, command=None))
        print(f"wrote {page}", file=sys.stderr)
    return 0
