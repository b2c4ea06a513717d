"""Sample the Model O inverse-Jacobian prior (``ijpf prior sample``).

Usage::

    ijpf prior sample [--task-space position|pose] [--samples N] [--seed S]
                      [--out FILE] [--workdir DIR] [--workers K]
                      [--derivative finite_difference|implicit] [--chunk-size C]

Writes the :class:`ijpf_drake.core.prior.InverseJacobianPrior` ``.npz``
(default ``models/priors/model_o_<task space>.npz``). The chunks go to
``--workdir`` (default ``<tmp>/ijpf_prior_chunks/<hash of the settings>``): a
rerun with the same settings resumes an interrupted run, and the two task
spaces share one set of chunks (the second command only takes the
pseudo-inverses). The recorded ``method`` holds the canonical command line.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from ijpf_drake.prior_sampling.quasi_static import CONTACT_MODELS, QuasiStaticConfig
from ijpf_drake.prior_sampling.runner import (
    DERIVATIVES,
    HANDS,
    PAPER_PERTURBATION,
    PriorSamplingConfig,
    acceptance_counts,
    build_prior,
    default_workdir,
    sample_jacobians,
)


def default_output(task_space: str) -> pathlib.Path:
    """``models/priors/model_o_<task_space>.npz`` in this repository."""
    from ijpf_drake.sim.objects import MODELS_DIR

    return MODELS_DIR / "priors" / f"model_o_{task_space}.npz"


def add_sampling_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that define a run (shared with ``ijpf bench prior``)."""
    parser.add_argument("--hand", default=HANDS[0], help=f"hand design (default {HANDS[0]})")
    parser.add_argument("--samples", type=int, default=500_000,
                        help="hand-object systems to sample (default 500000, the paper's)")
    parser.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    parser.add_argument("--perturbation", type=float, default=PAPER_PERTURBATION,
                        help=f"finite-difference step per motor, rad (default {PAPER_PERTURBATION})")
    parser.add_argument("--derivative", choices=DERIVATIVES, default="finite_difference",
                        help="finite differences (the paper's) or the implicit-function theorem")
    parser.add_argument("--contact-model", choices=CONTACT_MODELS,
                        default=QuasiStaticConfig().contact_model,
                        help="fingertip contact model of the quasi-static equilibrium")
    parser.add_argument("--chunk-size", type=int, default=10_000,
                        help="samples per chunk file (default 10000)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: all local cores)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> PriorSamplingConfig:
    """The :class:`PriorSamplingConfig` of parsed arguments (ValueError on bad values)."""
    return PriorSamplingConfig(
        hand=args.hand, n_samples=args.samples, seed=args.seed,
        perturbation=args.perturbation, derivative=args.derivative,
        chunk_size=args.chunk_size,
        quasi_static=QuasiStaticConfig(contact_model=args.contact_model))


def canonical_command(args: argparse.Namespace, task_space: str) -> str:
    """The command line that reproduces the prior (paths and workers left out)."""
    return (f"ijpf prior sample --task-space {task_space} --samples {args.samples} "
            f"--seed {args.seed} --perturbation {args.perturbation!r} "
            f"--derivative {args.derivative} --contact-model {args.contact_model} "
            f"--chunk-size {args.chunk_size}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf prior sample``."""
    parser.add_argument("--task-space", choices=["position", "pose"], default="position",
                        help="position (3 x 3 inverse Jacobians) or pose (3 x 6)")
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help="the prior .npz (default models/priors/model_o_<task space>.npz)")
    parser.add_argument("--workdir", type=pathlib.Path, default=None,
                        help="chunk folder (default <tmp>/ijpf_prior_chunks/<settings hash>)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")
    add_sampling_arguments(parser)


def run_cli(args: argparse.Namespace) -> int:
    """Samples (or resumes) and writes the prior."""
    config = config_from_args(args)
    workdir = args.workdir if args.workdir is not None else default_workdir(config)
    out = args.out if args.out is not None else default_output(args.task_space)
    start = time.perf_counter()
    jacobians = sample_jacobians(config, workdir=workdir, workers=args.workers,
                                 progress=not args.no_progress)
    seconds = time.perf_counter() - start
    counts = acceptance_counts(config, workdir=workdir)
    prior = build_prior(jacobians, config=config, task_space=args.task_space,
                        command=canonical_command(args, args.task_space),
                        extra={"candidates": counts["candidates"],
                               "rejected_derivative": counts["rejected_derivative"]})
    out.parent.mkdir(parents=True, exist_ok=True)
    prior.save(out)
    summary = {"out": str(out), "workdir": str(workdir), "task_space": args.task_space,
               "samples": prior.metadata.n_samples, "seconds": seconds,
               "acceptance_rate": config.n_samples / counts["candidates"],
               "mean": prior.mean.tolist(), "std": prior.std.tolist()}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {out} ({prior!r}) in {seconds:.1f} s; chunks in {workdir}")
    return 0
