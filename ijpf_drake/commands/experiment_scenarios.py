"""Every named scenario of a scenario file, one run each: the scenarios page."""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import (
    UsageError,
    add_cluster_arguments,
    arguments_checked,
    executor_from_args,
)
from ijpf_drake.commands import _experiment_options as options


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf experiment scenarios``."""
    parser.add_argument("--scenario_file", default=None,
                        help="the scenario file (default: diagrams/simulation.yaml)")
    parser.add_argument("--names", default=None,
                        help="scenarios to run, comma-separated (default: all of the file)")
    parser.add_argument("--scenario_text", default="{}",
                        help="YAML overrides for every run, e.g. '{random_seed: 3}'")
    parser.add_argument("--out", default="out/experiments/scenarios",
                        help="output folder (default: out/experiments/scenarios)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: one per core)")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")
    options.add_report_argument(parser, example="docs/results/scenarios.md")
    add_cluster_arguments(parser)


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf experiment scenarios``: 0 when every run ran, 1 when one
    raised."""
    from ijpf_drake.experiments import common, report, scenarios

    names = None if args.names is None else list(options.parse_names(args.names))
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    command = common.invoked_command()
    with executor_from_args(args) as executor:
        # A ValueError is bad input until the scenarios are checked (arguments_checked).
        results = scenarios.run_scenarios(
            scenario_file=args.scenario_file, names=names, scenario_text=args.scenario_text,
            out=args.out, workers=args.workers, progress=not args.no_progress,
            executor=executor, command=command, on_checked=arguments_checked)
    print(results.tables)
    print(f"wrote {results.out}/summary.json and tables.md", file=sys.stderr)
    if args.report:
        page = report.write_page(args.report, title=scenarios.TITLE, command=command,
                                 body=results.body)
        print(f"wrote {page}", file=sys.stderr)
    failed = [record for record in results.records if record["error"]]
    for record in failed:
        print(f"scenario {record['scenario']} raised: {record['error']}", file=sys.stderr)
    return 0 if not failed else 1
