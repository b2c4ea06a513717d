"""Quasi-static prior-sampling throughput (samples per second)."""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.commands import executor_from_args
from ijpf_drake.core.records import dumps_strict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf bench prior``: those of the sampler (``ijpf prior sample``)
    and the benchmark's own."""
    options.add_sampling_arguments(parser)
    parser.set_defaults(samples=50_000)
    parser.add_argument("--source", choices=("quasi_static", "contact_simulation"),
                        default="quasi_static",
                        help="time quasi-static samples (default) or contact-simulation grasps")
    parser.add_argument("--grasps", type=int, default=8,
                        help="contact_simulation: grasps to measure (default 8)")
    parser.add_argument("--grasp_seed", type=int, default=1000,
                        help="contact_simulation: seed of the grasps (default 1000)")
    parser.add_argument("--json", action="store_true", help="print a JSON object")
    options.add_report_argument(parser, example="docs/results/bench_prior.md")


def run_cli(args: argparse.Namespace) -> int:
    """Runs the benchmark and prints the rate."""
    from ijpf_drake.experiments import bench_prior, common, report

    command = common.invoked_command()
    with executor_from_args(args) as executor:
        if args.source == "contact_simulation":
            record = bench_prior.bench_grasps(grasps=args.grasps, grasp_seed=args.grasp_seed,
                                              workers=args.workers, executor=executor,
                                              progress=not args.no_progress)
        else:
            record = bench_prior.bench_quasi_static(options.sampling_config(args),
                                                    workers=args.workers, executor=executor,
                                                    progress=not args.no_progress)
    print(dumps_strict(record) if args.json else bench_prior.format_line(record))
    if args.report:
        page = report.write_page(args.report, title=bench_prior.TITLE, command=command,
                                 body=bench_prior.format_table(record))
        print(f"wrote {page}", file=sys.stderr)
    return 0
