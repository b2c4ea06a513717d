"""Particle filter against Broyden, RLS and Kalman on the same grasps."""

from __future__ import annotations

import argparse
import json
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.commands import add_cluster_arguments, arguments_checked, executor_from_args

#: The fixed caption of the replay figure on the results page.
CAPTION = ("Relative and motion error against exploratory moves in the replay: thin lines one "
           "grasp, thick lines the median of each estimator.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf experiment convergence``."""
    from ijpf_drake.experiments.convergence import (
        DEFAULT_TRUTH,
        ESTIMATOR_NAMES,
        PAPER_TRUTH_STEP,
        TRUTH_KINDS,
    )

    options.add_grasp_arguments(parser, seeds="1")
    parser.add_argument("--estimators", default=",".join(ESTIMATOR_NAMES),
                        help=f"comma-separated (default: {','.join(ESTIMATOR_NAMES)})")
    parser.add_argument("--estimator_options", default="{}",
                        help='JSON {name: {option: value}} for the baselines, e.g. '
                             '\'{"rls": {"forgetting": 0.99}}\'')
    parser.add_argument("--record_moves", type=int, default=20,
                        help="length of the recorded exploration (default: 20)")
    parser.add_argument("--truth", choices=TRUTH_KINDS, default=DEFAULT_TRUTH,
                        help=f"the truth the targets use (default: {DEFAULT_TRUTH}; both are "
                             "reported)")
    parser.add_argument("--truth_step", type=float, default=PAPER_TRUTH_STEP,
                        help=f"central-difference motor step, rad (default: the paper's "
                             f"{PAPER_TRUTH_STEP})")
    parser.add_argument("--truth_settle_time", type=float, default=None,
                        help="hold time of each step, s (default: the scenario's control period)")
    parser.add_argument("--error_threshold", type=float, default=0.2,
                        help="relative error of 'moves to threshold' (default: 0.2)")
    parser.add_argument("--sweep", default="",
                        help="comma-separated k: also run the controller with each "
                             "estimator's estimate after k recorded moves (default: none)")
    options.add_run_arguments(parser, out="out/experiments/convergence")
    options.add_report_argument(parser, example="docs/results/convergence.md")
    add_cluster_arguments(parser)


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf experiment convergence``: 0 when every run ran, 1 when one
    failed."""
    from ijpf_drake.experiments import common, convergence, report

    try:
        estimator_options = json.loads(args.estimator_options)
    except json.JSONDecodeError as error:
        raise ValueError(f"--estimator_options must be JSON, got "
                         f"{args.estimator_options!r}: {error}") from error
    seeds = options.parse_seeds(args.seeds)
    sweep = options.parse_numbers("--sweep", args.sweep)
    command = common.invoked_command()
    with executor_from_args(args) as executor:
        results = convergence.run_convergence(
            objects=args.objects, paths=args.paths, seeds=seeds, out=args.out,
            workers=args.workers, estimators=args.estimators,
            estimator_options=estimator_options, record_moves=args.record_moves,
            truth=args.truth, truth_step=args.truth_step,
            truth_settle_time=args.truth_settle_time, error_threshold=args.error_threshold,
            sweep_moves=sweep, cross=args.cross, scenario_file=args.scenario_file,
            scenario_text=args.scenario_text, progress=not args.no_progress,
            figures=not args.no_figures, command=command, executor=executor,
            replay_html=args.replay,
            on_checked=arguments_checked)
    print(results.tables)
    print(f"wrote {results.out}/summary.json and tables.md"
          + ("" if args.no_figures else f", figures in {results.out}/figures/"), file=sys.stderr)
    if args.report:
        figures = [(path, CAPTION) for path in results.figures if path.name == "convergence.png"]
        page = report.write_page(args.report, title=convergence.TITLE, command=command,
                                 body=results.body, figures=figures)
        print(f"wrote {page}", file=sys.stderr)
    failed = [g for g in results.grasps if g["error"]] + [
        r for r in results.records if r.get("error")]
    for item in failed:
        print(f"{item['object']}/{item['path']} seed {item['seed']}"
              f"{' ' + item['estimator'] if 'estimator' in item else ''} failed: "
              f"{item['error']}", file=sys.stderr)
    return 0 if not failed else 1
