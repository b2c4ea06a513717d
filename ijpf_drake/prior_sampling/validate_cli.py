"""Validate priors against the contact simulation (``ijpf prior validate``).

Usage::

    ijpf prior validate [--prior FILE [FILE ...]] [--grasps N] [--seed S] [--json]
                        [--workers K] [--pad-stiction] [--save-measurements FILE]
                        [--measurements FILE] [--scheduler ADDRESS | --cluster local:N]

Measures ``--grasps`` grasps (:func:`ijpf_drake.prior_sampling.dynamic.random_grasps`,
cycling through the eight objects) in the full contact simulation, takes each
grasp's ``J+ = pinv(J)`` in the task space of each prior, and scores the
prior (:func:`ijpf_drake.prior_sampling.validation.score_prior`): keys
``grasps``, ``coverage_2std``, ``mean_relative_error`` and more. With one
prior ``--json`` prints one object; with several, a list. The measurements
can be saved and re-scored later (``--measurements``) without simulating;
``--pad-stiction`` measures them with the stiction contact model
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
import json
import pathlib
import time

from ijpf_drake import cluster
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.prior_sampling.dynamic import DynamicSamplerConfig, random_grasps
from ijpf_drake.prior_sampling.validation import (
    load_measurements,
    measure_grasps,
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
    parser.add_argument("--settle-time", type=float, default=defaults.settle_time,
                        help=f"settling after each step, s (default {defaults.settle_time})")
    parser.add_argument("--pad-stiction", "--pad_stiction", dest="pad_stiction",
                        action=argparse.BooleanOptionalAction, default=defaults.pad_stiction,
                        help="measure with the stiction contact model (HandSimulationConfig."
                             "pad_stiction; default on, --no-pad-stiction without it)")
    parser.add_argument("--save-measurements", type=pathlib.Path, default=None,
                        help="also write the measured Jacobians to this .npz")
    parser.add_argument("--measurements", type=pathlib.Path, default=None,
                        help="score these saved measurements instead of simulating")
    parser.add_argument("--json", action="store_true", help="print JSON")
    cluster.add_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def partial_folder(grasps: int, seed: int, config: DynamicSamplerConfig) -> pathlib.Path:
    """Where the finished grasps of a run wait until all are measured (module doc)."""
    import hashlib
    import tempfile

    from ijpf_drake.sim import HandSimulationConfig
    from ijpf_drake.sim.model_o_parameters import MODEL_O
    from ijpf_drake.sim.objects import CATALOGUE

    catalogue = [(spec.name, spec.description) for spec in CATALOGUE]
    text = repr((MODEL_O, catalogue, HandSimulationConfig(), config))
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    return (pathlib.Path(tempfile.gettempdir()) / "ijpf_prior_chunks"
            / f"validate_{grasps}_{seed}_{digest}.partial")


def run_cli(args: argparse.Namespace) -> int:
    """Measures (or loads) the grasps and prints the scores."""
    if args.prior is None:
        from ijpf_drake.prior_sampling.sample_cli import default_output

        paths = [default_output("position")]
    else:
        paths = args.prior
    priors = [InverseJacobianPrior.load(path) for path in paths]
    start = time.perf_counter()
    if args.measurements is not None:
        measurements = load_measurements(args.measurements)
    else:
        config = DynamicSamplerConfig(perturbation=args.perturbation,
                                      settle_time=args.settle_time,
                                      pad_stiction=args.pad_stiction)
        import shutil

        partial = partial_folder(args.grasps, args.seed, config)
        with cluster.executor_from_args(args) as executor:
            measurements = measure_grasps(random_grasps(args.grasps, seed=args.seed),
                                          config=config, workers=args.workers,
                                          progress=not args.no_progress, executor=executor,
                                          cache_dir=partial)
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
        print(json.dumps(reports[0] if len(reports) == 1 else reports))
    else:
        for report in reports:
            print(f"{report['prior']} ({report['task_space']}): {report['grasps']} grasps, "
                  f"coverage within 2 std {100 * report['coverage_2std']:.1f} %, "
                  f"mean relative error {report['mean_relative_error']:.3f}")
    return 0
