"""The paper's Table III: filter iterations per second, CPU and GPU."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ijpf_drake.commands import _experiment_options as options

#: The fixed caption of the figure on the results page.
CAPTION = "Filter iterations per second (log scale): ours next to the paper's Table III."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf experiment frequency``."""
    from ijpf_drake.experiments.frequency import IMPLEMENTATIONS

    parser.add_argument("--particles", type=int, default=10_000,
                        help="particles N (default: 10000, the paper's)")
    parser.add_argument("--iterations", type=int, default=10_000,
                        help="updates per timed run (default: 10000, the paper's)")
    parser.add_argument("--repeats", type=int, default=20,
                        help="timed runs per implementation (default: 20, the paper's)")
    parser.add_argument("--implementations", default="numba,torch-cuda",
                        help=f"comma-separated of {','.join(IMPLEMENTATIONS)} "
                             "(default: numba,torch-cuda)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--out", default="out/experiments/frequency",
                        help="output folder (default: out/experiments/frequency)")
    parser.add_argument("--no_figures", action="store_true", help="write no PNGs")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")
    options.add_report_argument(parser, example="docs/results/frequency.md")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf experiment frequency``."""
    from ijpf_drake.experiments import common, frequency, report

    command = common.invoked_command()
    results = frequency.run_frequency(
        particles=args.particles, iterations=args.iterations, repeats=args.repeats,
        implementations=args.implementations, seed=args.seed, out=args.out,
        progress=not args.no_progress, figures=not args.no_figures, command=command)
    print(results.tables)
    print(f"wrote {results.out}/summary.json and tables.md"
          + ("" if args.no_figures else f", figures in {results.out}/figures/"), file=sys.stderr)
    if args.report:
        figures = [] if args.no_figures else [
            (Path(results.out) / "figures" / "frequency.png", CAPTION)]
        page = report.write_page(args.report, title=frequency.TITLE, command=command,
                                 body=frequency.format_tables(results.records, command=None),
                                 figures=figures)
        print(f"wrote {page}", file=sys.stderr)
    return 0
