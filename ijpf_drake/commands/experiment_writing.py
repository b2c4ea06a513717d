"""The paper's writing tests in simulation: Table II, waypoint error, iterations, Fig. 4/5.

Before the runs start, each pair's path is checked against its object's reach
(:mod:`ijpf_drake.commands._reach_check`): a warning line on stderr for a path
that leaves the reach box or whose reach is unknown; ``--strict`` refuses
(exit status 2) instead. ``--fit_reach`` first fits each pair's path to that
reach (its size and its place in the writing plane); the results page lists
every pair's path as it ran.

``--oracle`` starts every run from its grasp's own inverse Jacobian, refined by
RLS along the path (:func:`ijpf_drake.experiments.writing.oracle_overrides`): a
run that then stops short fails on the grasp's reach, not on the identification.
"""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.commands import (
    add_cluster_arguments,
    arguments_checked,
    checking,
    executor_from_args,
)
from ijpf_drake.commands._reach_check import add_reach_arguments, check_scenarios, fit_scenarios

#: What the title of an ``--oracle`` page adds.
ORACLE_TITLE = ": every run from its grasp's own inverse Jacobian (--oracle)"

#: What the title of a ``--fit_reach`` page adds.
FIT_TITLE = ": every path fitted to its grasp's reach (--fit_reach)"

#: The fixed caption of each combined figure on the results page.
CAPTIONS = {
    "writing.png": "Goal path (red) and the POM's path (green) of every pair, all seeds "
                   "overlaid.",
    "fig4_icra.png": "The layout of the paper's Fig. 4: the letters I, C, R and A.",
    "fig5_shapes.png": "The layout of the paper's Fig. 5: the hearts, the star and the "
                       "brushing pattern.",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf experiment writing``."""
    options.add_grasp_arguments(parser, seeds="3")
    options.add_run_arguments(parser, out="out/experiments/writing")
    options.add_report_argument(parser, example="docs/results/writing.md")
    add_cluster_arguments(parser)
    add_reach_arguments(parser)
    parser.add_argument("--oracle", action="store_true",
                        help="start every run from its grasp's own inverse Jacobian, "
                             "refined by RLS along the path, no re-identification: what the "
                             "grasps can write whatever the identification (task space "
                             "position)")


def check_reach(args: argparse.Namespace) -> dict:
    """The reach fit (``--fit_reach``) and check of every pair's path (module doc);
    the scenarios are built as :func:`ijpf_drake.experiments.writing.run_writing`
    builds them (bad input raises ``UsageError``). Returns the fitted paths'
    overrides, ``{(object, path): overrides}``, for the pairs whose path the fit
    changed."""
    from ijpf_drake.experiments import common

    with checking():
        pairs = common.resolve_pairs(args.objects, args.paths, cross=args.cross)
        seed = common.resolve_seeds(options.parse_seeds(args.seeds))[0]
        scenarios = [common.build_scenario(object_name=name, path_name=path, seed=seed,
                                           scenario_file=args.scenario_file,
                                           scenario_text=args.scenario_text)
                     for name, path in pairs]
        prog = "ijpf experiment writing"
        scenarios, fitted = fit_scenarios(scenarios, args, prog=prog)
        check_scenarios(scenarios, args, prog=prog)
        return {pair: fit for pair, fit in zip(pairs, fitted, strict=True) if fit is not None}


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf experiment writing``: 0 when every run ran, 1 when one failed."""
    from ijpf_drake.experiments import common, report, writing

    seeds = options.parse_seeds(args.seeds)
    path_overrides = check_reach(args)
    command = common.invoked_command()
    with executor_from_args(args) as executor:
        results = writing.run_writing(
            objects=args.objects, paths=args.paths, seeds=seeds, out=args.out,
            workers=args.workers, cross=args.cross, scenario_file=args.scenario_file,
            scenario_text=args.scenario_text, progress=not args.no_progress,
            figures=not args.no_figures, command=command, executor=executor,
            replay_html=args.replay, oracle=args.oracle, path_overrides=path_overrides,
            on_checked=arguments_checked)
    print(results.tables)
    print(f"wrote {results.out}/summary.json and tables.md"
          + ("" if args.no_figures else f", figures in {results.out}/figures/"), file=sys.stderr)
    if args.report:
        figures = [(path, CAPTIONS[path.name]) for path in results.figures
                   if path.name in CAPTIONS]
        title = (writing.TITLE + (ORACLE_TITLE if args.oracle else "")
                 + (FIT_TITLE if args.fit_reach else ""))
        page = report.write_page(args.report, title=title, command=command,
                                 body=results.body, figures=figures)
        print(f"wrote {page}", file=sys.stderr)
    failed = [r for r in results.records if r["error"]]
    for record in failed:
        print(f"run {record['object']}/{record['path']} seed {record['seed']} failed: "
              f"{record['error']}", file=sys.stderr)
    return 0 if not failed else 1
