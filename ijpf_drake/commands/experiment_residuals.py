"""Exploratory moves against the central-difference and secant Jacobians: residuals, bias, history."""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.commands import arguments_checked


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf experiment residuals``."""
    from ijpf_drake.experiments.residuals import DEFAULT_OBJECTS, DEFAULT_PATHS

    options.add_grasp_arguments(parser, seeds="1", objects=",".join(DEFAULT_OBJECTS),
                                paths=",".join(DEFAULT_PATHS), cross=False)
    parser.add_argument("--pair_seeds", action="store_true",
                        help="--seeds lists one seed per object/path pair, in order")
    parser.add_argument("--moves", type=int, default=20,
                        help="exploratory moves per recording (default: 20)")
    parser.add_argument("--dwells", default="0.25,0.5,1.0",
                        help="dwells of the noise-free recordings, s (default: 0.25,0.5,1.0)")
    parser.add_argument("--truth_step", type=float, default=None,
                        help="central-difference step, rad (default: the paper's 0.00025)")
    parser.add_argument("--from_json", default=None,
                        help="a residuals.json written before: fit it, simulate nothing")
    options.add_run_arguments(parser, out="out/experiments/residuals", figures=False,
                              replay=False)
    options.add_report_argument(parser, example="docs/results/residuals.md")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf experiment residuals``: 0 when every grasp ran, 1 when one
    failed."""
    from ijpf_drake.experiments import common, report, residuals

    dwells = options.parse_numbers("--dwells", args.dwells, float)
    command = common.invoked_command()
    results = residuals.run_residuals(
        objects=args.objects, paths=args.paths, seeds=options.parse_seeds(args.seeds),
        moves=args.moves, dwells=dwells, truth_step=args.truth_step, out=args.out,
        workers=args.workers, scenario_file=args.scenario_file,
        scenario_text=args.scenario_text, progress=not args.no_progress,
        command=command, from_json=args.from_json, pair_seeds=args.pair_seeds,
        on_checked=arguments_checked)
    print(results.tables)
    if args.report:
        page = report.write_page(args.report, title=residuals.TITLE, command=command,
                                 body=results.body)
        print(f"wrote {page}", file=sys.stderr)
    failed = [g for g in results.grasps if g.get("error")]
    for grasp in failed:
        print(f"{grasp['object']}/{grasp['path']} seed {grasp['seed']} failed: "
              f"{grasp['error']}", file=sys.stderr)
    return 0 if not failed else 1
