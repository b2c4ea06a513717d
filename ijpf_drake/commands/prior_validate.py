"""``ijpf prior validate``: score priors against Jacobians measured in the contact simulation.

Usage::

    ijpf prior validate [--prior FILE [FILE ...]] [--grasps N] [--seed S] [--json]
                        [--workers K] [--pad_stiction] [--save_measurements FILE]
                        [--measurements FILE] [--scheduler ADDRESS | --cluster local:N]

Measures ``--grasps`` grasps (:func:`ijpf_drake.prior_sampling.dynamic.random_grasps`,
cycling through the eight objects) in the full contact simulation, takes each
grasp's ``J+ = pinv(J)`` in the task space of each prior, and scores the
prior (:func:`ijpf_drake.prior_sampling.validation.score_prior`): keys
``grasps``, ``coverage_2std``, ``mean_relative_error`` and more. With one
prior ``--json`` prints one object; with several, a list. The measurements
can be saved and re-scored later (``--measurements``) without simulating;
``--pad_stiction`` measures them with the stiction contact model
(``HandSimulationConfig.pad_stiction``), which the saved file records.
Default prior: the shipped ``models/priors/model_o_position.npz``.

The grasps are measured on the local cores (``--workers``) or on a Dask
cluster (``--cluster local:N``, ``--scheduler ADDRESS``:
:mod:`ijpf_drake.cluster`), with the same results. Each finished grasp is
kept in ``<tmp>/ijpf_prior_chunks/validate_<grasps>_<seed>_<hash>.partial/``
(the hash covers the hand, objects and sampler settings) until all are, so
an interrupted run measures only the grasps it had not finished.
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import time

from ijpf_drake.commands import (
    add_cluster_arguments,
    add_switch,
    arguments_checked,
    checking,
    executor_from_args,
)
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.prior_sampling.dynamic import DynamicSamplerConfig, random_grasps
from ijpf_drake.prior_sampling.runner import default_output
from ijpf_drake.prior_sampling.validation import (
    load_measurements,
    measure_grasps,
    partial_measurements_folder,
    save_measurements,
    score_prior,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf prior validate``."""
    parser.add_argument("--prior", type=pathlib.Path, nargs="+", default=None,
                        help="prior .npz file(s) (default: models/priors/model_o_position.npz)")
    parser.add_argument("--grasps", type=int, default=200, help="grasps to measure (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the grasp variety (default 0)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: all local cores)")
    defaults = DynamicSamplerConfig()
    parser.add_argument("--perturbation", type=float, default=defaults.perturbation,
                        help=f"motor step in the simulation, rad (default {defaults.perturbation})")
    parser.add_argument("--settle_time", type=float, default=defaults.settle_time,
                        help=f"settling after each step, s (default {defaults.settle_time})")
    add_switch(parser, "pad_stiction", default=defaults.pad_stiction,
               help="measure with the stiction contact model (HandSimulationConfig."
                    "pad_stiction)")
    parser.add_argument("--save_measurements", type=pathlib.Path, default=None,
                        help="also write the measured Jacobians to this .npz")
    parser.add_argument("--measurements", type=pathlib.Path, default=None,
                        help="score these saved measurements instead of simulating")
    parser.add_argument("--json", action="store_true", help="print JSON")
    add_cluster_arguments(parser)
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")


def run_cli(args: argparse.Namespace) -> int:
    """Measures (or loads) the grasps and prints the scores."""
    paths = [default_output("position")] if args.prior is None else args.prior
    with checking():
        priors = [InverseJacobianPrior.load(path) for path in paths]
        measurements = (None if args.measurements is None
                        else load_measurements(args.measurements))
        config = DynamicSamplerConfig(perturbation=args.perturbation,
                                      settle_time=args.settle_time,
                                      pad_stiction=args.pad_stiction)
    start = time.perf_counter()
    if measurements is None:
        partial = partial_measurements_folder(args.grasps, args.seed, config)
        with executor_from_args(args) as executor:
            arguments_checked()
            measurements = measure_grasps(random_grasps(args.grasps, seed=args.seed),
                                          config=config, workers=args.workers,
                                          progress=not args.no_progress,
                                          executor=executor, cache_dir=partial)
        shutil.rmtree(partial, ignore_errors=True)
        if args.save_measurements is not None:
            save_measurements(args.save_measurements, measurements,
                              pad_stiction=config.pad_stiction)
    seconds = time.perf_counter() - start
    reports = []
    for path, prior in zip(paths, priors):
        report = {"prior": str(path), **score_prior(prior, measurements), "seconds": seconds}
        reports.append(report)
    if args.json:
        print(dumps_strict(reports[0] if len(reports) == 1 else reports))
    else:
        for report in reports:
            print(f"{report['prior']} ({report['task_space']}): {report['grasps']} grasps, "
                  f"coverage within 2 std {100 * report['coverage_2std']:.1f} %, "
                  f"mean relative error {report['mean_relative_error']:.3f}")
    return 0
