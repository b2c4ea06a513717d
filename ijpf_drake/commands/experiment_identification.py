"""Every estimator on recorded exploration of the simulated hand, against both truths."""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import _experiment_options as options
from ijpf_drake.core.records import dumps_strict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf experiment identification``."""
    from ijpf_drake.experiments.identification_replay import DEFAULT_RECORDINGS, ESTIMATORS

    parser.add_argument("--recordings", default=str(DEFAULT_RECORDINGS),
                        help="residuals.json of `ijpf experiment residuals` (default: the "
                             "shipped docs/results/data/residuals.json, 8 grasps)")
    parser.add_argument("--recording", default="recorded",
                        help="which recording of each grasp (default: recorded, the noisy one)")
    parser.add_argument("--truth", choices=["secant", "central"], default="secant",
                        help="the truth of the tables (default: secant; the other in brackets)")
    parser.add_argument("--moves", default="5,10,20",
                        help="comma-separated move counts to report (default: 5,10,20)")
    parser.add_argument("--estimators", default=",".join(ESTIMATORS),
                        help=f"comma-separated subset of {','.join(ESTIMATORS)}")
    parser.add_argument("--prior", default=None, help="prior .npz (default: the shipped one)")
    parser.add_argument("--json", action="store_true", help="print the records as JSON")
    options.add_report_argument(parser, example="docs/results/identification.md")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ijpf experiment identification``; ValueError for bad input."""
    from ijpf_drake.experiments import common, identification_replay, report

    moves = tuple(options.parse_numbers("--moves", args.moves))
    estimators = options.parse_names(args.estimators)
    results = identification_replay.replay(
        args.recordings, recording=args.recording, truth=args.truth, moves=moves,
        estimators=estimators, prior_file=args.prior)
    command = common.invoked_command()
    if args.json:
        print(dumps_strict(results, indent=2))
    else:
        print(identification_replay.format_tables(results, moves=moves, estimators=estimators,
                                                  truth=args.truth, command=command))
    if args.report:
        body = identification_replay.format_tables(results, moves=moves, estimators=estimators,
                                                   truth=args.truth, command=None)
        page = report.write_page(args.report, title=identification_replay.TITLE,
                                 command=command, body=body)
        print(f"wrote {page}", file=sys.stderr)
    return 0
