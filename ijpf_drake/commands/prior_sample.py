"""Sample the Model O inverse-Jacobian prior from the plant (``ijpf prior sample``).

Usage::

    ijpf prior sample [--task_space position|pose] [--source contact_simulation|quasi_static]
                      [--grasps G] [--grasp_seed S] [--measurements FILE]
                      [--samples N] [--seed S] [--out FILE] [--workdir DIR] [--workers K]
                      [--derivative finite_difference|implicit] [--chunk_size C]
                      [--statistic central90|robust|moments] [--passive_joints off|on]
                      [--calibration_grasps G] [--objects NAME,...]
                      [--scheduler ADDRESS | --cluster local:N]

Writes the :class:`ijpf_drake.core.prior.InverseJacobianPrior` ``.npz``
(``--out``; by default the shipped ``models/priors/model_o_<task space>.npz``
for the contact simulation and ``out/priors/model_o_<task
space>_quasi_static.npz`` for the quasi-static model) from one of two sources:

``--source contact_simulation`` (the default, the shipped priors)
    ``--grasps`` random grasps of the eight objects (of those named by
    ``--objects`` only, for a per-object prior)
    (:func:`ijpf_drake.prior_sampling.dynamic.random_grasps` with
    ``--grasp_seed``, 1000 by default, disjoint from ``ijpf prior validate``'s
    seed 0) in the MultibodyPlant contact simulation, each Jacobian measured
    by central differences of 5 mrad motor steps. The measurements are kept
    in ``--measurements`` (default: a file under ``<tmp>/ijpf_prior_chunks``
    named by the settings and a hash of the hand, object and grasp
    parameters, :func:`default_measurements`): a second run, e.g.
    for the other task space, reuses them instead of simulating again.
    While they are measured, each finished grasp is kept in
    ``<measurements>.partial/``, so an interrupted run measures only the
    grasps it had not finished.
``--source quasi_static``
    ``--samples`` hand-object systems of the quasi-static model of
    :mod:`ijpf_drake.prior_sampling.quasi_static` (the paper's 500,000
    samples by default); ``--passive_joints on`` also models the fingers'
    passive swivel and lateral joints (``QuasiStaticConfig.passive_joints``,
    the compliant contact model only); ``--calibration_grasps G`` draws the
    joint angles, tensions and POM within the ranges of ``G`` grasps of
    the contact simulation (seed ``--grasp_seed``, kept in
    ``--measurements`` like the other source's;
    :func:`ijpf_drake.prior_sampling.validation.calibrate_quasi_static`)
    instead of the paper's whole ranges. The chunks go to
``--workdir`` (default ``<tmp>/ijpf_prior_chunks/<hash of the settings>``): a
rerun with the same settings resumes an interrupted run, and the two task
spaces share one set of chunks (the second command only takes the
pseudo-inverses). The recorded ``method`` holds the canonical command line.

The chunks (grasps, or quasi-static chunks) run on the local cores
(``--workers``), or on a Dask cluster: ``--cluster local:N`` (a
``LocalCluster`` of N processes) or ``--scheduler ADDRESS``
(:mod:`ijpf_drake.cluster`); the results, and so the prior, are the same.
"""

from __future__ import annotations

import argparse
import pathlib
import time

from ijpf_drake.commands import (
    UsageError,
    add_cluster_arguments,
    add_switch,
    arguments_checked,
    checking,
    executor_from_args,
)
from ijpf_drake.core.prior import PRIOR_STATISTICS
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.prior_sampling.dynamic import DynamicSamplerConfig
from ijpf_drake.prior_sampling.quasi_static import CONTACT_MODELS, QuasiStaticConfig
from ijpf_drake.prior_sampling.runner import (
    DERIVATIVES,
    HANDS,
    PAPER_PERTURBATION,
    PriorSamplingConfig,
    acceptance_counts,
    build_prior,
    default_output,
    default_workdir,
    sample_jacobians,
)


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
    defaults = QuasiStaticConfig()
    parser.add_argument("--contact_model", choices=CONTACT_MODELS,
                        default=defaults.contact_model,
                        help="fingertip contact model of the quasi-static equilibrium")
    parser.add_argument("--contact_stiffness", type=float, default=defaults.contact_stiffness,
                        help="compliant model: translational stiffness of each fingertip "
                             f"contact, N/m (default {defaults.contact_stiffness:g})")
    parser.add_argument("--contact_rotational_stiffness", type=float,
                        default=defaults.contact_rotational_stiffness,
                        help="compliant model: rotational stiffness of each fingertip "
                             f"contact, N m/rad (default {defaults.contact_rotational_stiffness:g})")
    parser.add_argument("--passive_joints", choices=PASSIVE_JOINTS, default="off",
                        help="compliant model: also model the fingers' passive swivel and "
                             "lateral joints and their springs (on), or hold them at their "
                             "nominal angle (off, default)")
    parser.add_argument("--chunk_size", type=int, default=10_000,
                        help="samples per chunk file (default 10000)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: all local cores)")
    add_cluster_arguments(parser)
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")


PASSIVE_JOINTS = ("off", "on")
"""The values of ``--passive_joints`` (``QuasiStaticConfig.passive_joints`` False, True)."""


def config_from_args(args: argparse.Namespace) -> PriorSamplingConfig:
    """The :class:`PriorSamplingConfig` of parsed arguments (ValueError on bad values)."""
    return PriorSamplingConfig(
        hand=args.hand, n_samples=args.samples, seed=args.seed,
        perturbation=args.perturbation, derivative=args.derivative,
        chunk_size=args.chunk_size,
        quasi_static=QuasiStaticConfig(
            contact_model=args.contact_model, contact_stiffness=args.contact_stiffness,
            contact_rotational_stiffness=args.contact_rotational_stiffness,
            passive_joints=args.passive_joints == "on"))


def canonical_command(args: argparse.Namespace, task_space: str) -> str:
    """The command line that reproduces the prior (paths and workers left out)."""
    options = " --passive_joints on" if args.passive_joints == "on" else ""
    if args.calibration_grasps:
        options += (f" --calibration_grasps {args.calibration_grasps} "
                    f"--grasp_seed {args.grasp_seed}")
        options += _objects_option(args)
        options += _pad_stiction_option(args)
    return (f"ijpf prior sample --task_space {task_space} --samples {args.samples} "
            f"--seed {args.seed} --perturbation {args.perturbation!r} "
            f"--derivative {args.derivative} --contact_model {args.contact_model} "
            f"--contact_stiffness {args.contact_stiffness!r} "
            f"--contact_rotational_stiffness {args.contact_rotational_stiffness!r}{options} "
            f"--chunk_size {args.chunk_size} --statistic {args.statistic} "
            "--source quasi_static")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ijpf prior sample``."""
    parser.add_argument("--task_space", choices=["position", "pose"], default="position",
                        help="position (3 x 3 inverse Jacobians) or pose (3 x 6)")
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help="the prior .npz (default: models/priors/model_o_<task space>.npz, "
                             "the shipped prior, for the contact simulation; "
                             "out/priors/model_o_<task space>_quasi_static.npz for quasi_static)")
    parser.add_argument("--workdir", type=pathlib.Path, default=None,
                        help="chunk folder (default <tmp>/ijpf_prior_chunks/<settings hash>)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")
    parser.add_argument("--source", choices=SOURCES, default=SOURCES[0],
                        help="contact_simulation (random grasps measured in the "
                             "MultibodyPlant simulation, default) or quasi_static (the "
                             "sampled quasi-static model)")
    parser.add_argument("--grasps", type=int, default=300,
                        help="contact_simulation: grasps to measure (default 300)")
    parser.add_argument("--grasp_seed", type=int, default=1000,
                        help="contact_simulation: seed of the grasp variety (default 1000)")
    parser.add_argument("--objects", default=None,
                        help="contact_simulation (and quasi_static's calibration): measure "
                             "grasps of these objects only, comma-separated (default: all "
                             "eight); a per-object prior")
    parser.add_argument("--measurements", type=pathlib.Path, default=None,
                        help="contact_simulation (and quasi_static's calibration): load the "
                             "measurements from this .npz if it exists, else measure and "
                             "write them there")
    add_switch(parser, "pad_stiction", default=DynamicSamplerConfig().pad_stiction,
               help="contact_simulation (and quasi_static's calibration): measure with the "
                    "stiction contact model (HandSimulationConfig.pad_stiction)")
    parser.add_argument("--calibration_grasps", type=int, default=0,
                        help="quasi_static: draw the joint angles, tensions and POM within "
                             "the ranges of this many contact-simulation grasps (seed "
                             "--grasp_seed; 0, the default, samples the paper's whole "
                             "ranges)")
    parser.add_argument("--statistic", choices=PRIOR_STATISTICS, default="central90",
                        help="per-entry centre and spread of the samples: median and the "
                             "central 90%% interval's half-width / 1.645 (central90, "
                             "default: mean +/- 2 std then covers at least 90%% of other "
                             "grasps' entries), median and 1.4826 MAD (robust; too narrow "
                             "for that), or mean and std (moments, the paper's; dominated "
                             "by the pseudo-inverses of nearly singular Jacobians)")
    add_sampling_arguments(parser)


SOURCES = ("contact_simulation", "quasi_static")
"""Where ``ijpf prior sample`` gets its Jacobians (see the module doc)."""


def default_measurements(args: argparse.Namespace, grasps: int | None = None) -> pathlib.Path:
    """``<tmp>/ijpf_prior_chunks/contact_simulation_<grasps>_<seed>_<hash>.npz``
    (``grasps`` defaults to ``args.grasps``); the hash covers every hand, object
    and grasp parameter (and so the model files, which are generated from
    them), so that a changed hand is measured afresh."""
    import hashlib
    import tempfile

    from ijpf_drake.sim import HandSimulationConfig
    from ijpf_drake.sim.model_o_parameters import MODEL_O
    from ijpf_drake.sim.objects import CATALOGUE

    catalogue = [(spec.name, spec.description) for spec in CATALOGUE]
    text = repr((MODEL_O, catalogue, HandSimulationConfig(), _sampler_config(args)))
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    grasps = args.grasps if grasps is None else grasps
    objects = "" if _objects(args) is None else "_" + "-".join(_objects(args))
    name = f"contact_simulation_{grasps}_{args.grasp_seed}{objects}_{digest}.npz"
    return pathlib.Path(tempfile.gettempdir()) / "ijpf_prior_chunks" / name


def _sampler_config(args: argparse.Namespace) -> DynamicSamplerConfig:
    """The contact simulation's measurement settings of ``--pad_stiction``."""
    return DynamicSamplerConfig(pad_stiction=args.pad_stiction)


def _objects(args: argparse.Namespace) -> tuple[str, ...] | None:
    """``--objects`` as a tuple of names (None: every object)."""
    return None if args.objects is None else tuple(
        name.strip() for name in args.objects.split(","))


def _objects_option(args: argparse.Namespace) -> str:
    """``--objects`` as the recorded commands write it ("" for every object)."""
    return "" if _objects(args) is None else f" --objects {','.join(_objects(args))}"


def _pad_stiction_option(args: argparse.Namespace) -> str:
    """The stiction option as the recorded commands write it: "" for the
    default (on), ``--no_pad_stiction`` without it."""
    return "" if args.pad_stiction else " --no_pad_stiction"


def _grasp_measurements(args: argparse.Namespace, grasps: int, option: str, executor=None):
    """``grasps`` contact-simulation measurements of ``random_grasps(grasps,
    seed=--grasp_seed, objects=--objects)``: loaded from ``--measurements`` (or
    the default file of :func:`default_measurements`) if it exists (the
    number of measurements must match, and with ``--objects`` their objects
    too), else measured (on ``executor``, None: the local cores; each
    finished grasp kept in ``<path>.partial/`` until all are) and written
    there. Returns ``(measurements, path, how)``."""
    import shutil

    from ijpf_drake.prior_sampling.dynamic import random_grasps
    from ijpf_drake.prior_sampling.validation import (
        load_measurements,
        measure_grasps,
        measured_with_pad_stiction,
        save_measurements,
    )

    wanted = random_grasps(grasps, seed=args.grasp_seed, objects=_objects(args))
    path = (args.measurements if args.measurements is not None
            else default_measurements(args, grasps))
    if path.exists():
        measurements = load_measurements(path)
        if len(measurements) != grasps:
            raise UsageError(f"{path} holds {len(measurements)!r} measurements, not the "
                             f"{grasps!r} of {option}; remove it or pass --measurements")
        objects = _objects(args)
        others = sorted({m.grasp.object_name for m in measurements} - set(objects or ()))
        if objects is not None and others:
            raise UsageError(f"{path} holds measurements of {others!r}, objects that "
                             f"--objects {args.objects} leaves out; remove it or pass "
                             "--measurements")
        measured = measured_with_pad_stiction(path)
        if measured != args.pad_stiction:
            raise UsageError(
                f"{path} was measured {'with' if measured else 'without'} the stiction "
                f"contact model, this run is {'with' if args.pad_stiction else 'without'} "
                f"it ({'--pad_stiction' if args.pad_stiction else '--no_pad_stiction'}); "
                "remove it or pass --measurements")
        return measurements, path, f"loaded {path}"
    partial = path.with_name(path.name + ".partial")
    arguments_checked()
    measurements = measure_grasps(wanted,
                                  config=_sampler_config(args), workers=args.workers,
                                  progress=not args.no_progress, executor=executor,
                                  cache_dir=partial)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_measurements(path, measurements, pad_stiction=args.pad_stiction)
    shutil.rmtree(partial, ignore_errors=True)
    return measurements, path, f"measured into {path}"


def _run_contact_simulation(args: argparse.Namespace, out: pathlib.Path, executor=None) -> int:
    from ijpf_drake.prior_sampling.validation import prior_from_measurements

    config = _sampler_config(args)
    start = time.perf_counter()
    measurements, path, how = _grasp_measurements(args, args.grasps, "--grasps", executor)
    seconds = time.perf_counter() - start
    command = (f"ijpf prior sample --task_space {args.task_space} --source contact_simulation "
               f"--grasps {args.grasps} --grasp_seed {args.grasp_seed} "
               f"--statistic {args.statistic}{_objects_option(args)}"
               f"{_pad_stiction_option(args)}")
    prior = prior_from_measurements(measurements, task_space=args.task_space, config=config,
                                    seed=args.grasp_seed, statistic=args.statistic,
                                    command=command)
    out.parent.mkdir(parents=True, exist_ok=True)
    prior.save(out)
    summary = {"out": str(out), "measurements": str(path), "task_space": args.task_space,
               "source": "contact_simulation", "grasps": args.grasps,
               "samples": prior.metadata.n_samples, "seconds": seconds,
               "mean": prior.mean.tolist(), "std": prior.std.tolist()}
    if args.json:
        print(dumps_strict(summary))
    else:
        print(f"wrote {out} ({prior!r}) from {prior.metadata.n_samples} of {args.grasps} "
              f"grasps in {seconds:.1f} s; {how}")
    return 0


def _calibrated(args: argparse.Namespace, config: PriorSamplingConfig, model, executor=None):
    """``config`` with its quasi-static sampling ranges calibrated on
    ``--calibration_grasps`` contact-simulation grasps (seed ``--grasp_seed``)
    for the hand ``model``, and the metadata that records it."""
    import dataclasses

    from ijpf_drake.prior_sampling.validation import (
        calibrate_quasi_static,
        usable_measurements,
    )

    grasps = args.calibration_grasps
    measurements, path, how = _grasp_measurements(args, grasps, "--calibration_grasps",
                                                  executor)
    if not args.no_progress:
        print(f"calibration: {how}")
    calibrated = calibrate_quasi_static(measurements, model=model, base=config.quasi_static)
    extra = {"calibration": {"grasps_measured": grasps, "grasp_seed": args.grasp_seed,
                             "objects": None if _objects(args) is None else list(_objects(args)),
                             "grasps_used": len(usable_measurements(measurements)),
                             "measurements": str(path)}}
    return dataclasses.replace(config, quasi_static=calibrated), extra


def _check(args: argparse.Namespace) -> None:
    """Raises UsageError naming the first option that does not fit the others."""
    if args.source == "contact_simulation":
        if args.calibration_grasps:
            raise UsageError("--calibration_grasps calibrates --source quasi_static; "
                             "the contact_simulation source measures --grasps itself")
        if isinstance(args.grasps, bool) or args.grasps < 2:
            raise UsageError(f"--grasps must be an integer >= 2, got {args.grasps!r}")
        return
    if args.objects is not None and not args.calibration_grasps:
        raise UsageError("--objects selects the contact simulation's grasps: use it with "
                         "--source contact_simulation or with --calibration_grasps")
    grasps = args.calibration_grasps
    if isinstance(grasps, bool) or grasps < 0 or grasps == 1:
        raise UsageError(
            f"--calibration_grasps must be 0 (no calibration) or an integer >= 2, got {grasps!r}")


def run_cli(args: argparse.Namespace) -> int:
    """Samples (or resumes) and writes the prior."""
    with checking():
        _check(args)
        out = args.out if args.out is not None else default_output(args.task_space, args.source)
        config = config_from_args(args) if args.source == "quasi_static" else None
    with executor_from_args(args) as executor:
        if args.source == "contact_simulation":
            return _run_contact_simulation(args, out, executor)
        return _run_quasi_static(args, config, out, executor)


def _run_quasi_static(args: argparse.Namespace, config: PriorSamplingConfig,
                      out: pathlib.Path, executor=None) -> int:
    """``--source quasi_static``: samples (or resumes) on ``executor`` and writes the prior."""
    start = time.perf_counter()
    calibration = {}
    model = None  # sample_jacobians reads the hand from the plant itself
    if args.calibration_grasps:
        from ijpf_drake.prior_sampling.hand_model import LoadModelOHandModel

        model = LoadModelOHandModel()
        config, calibration = _calibrated(args, config, model, executor)
    workdir = args.workdir if args.workdir is not None else default_workdir(config)
    arguments_checked()
    jacobians = sample_jacobians(config, workdir=workdir, workers=args.workers,
                                 progress=not args.no_progress, model=model,
                                 executor=executor)
    seconds = time.perf_counter() - start
    counts = acceptance_counts(config, workdir=workdir)
    prior = build_prior(jacobians, config=config, task_space=args.task_space,
                        command=canonical_command(args, args.task_space),
                        statistic=args.statistic,
                        extra={"candidates": counts["candidates"],
                               "rejected_derivative": counts["rejected_derivative"],
                               **calibration})
    out.parent.mkdir(parents=True, exist_ok=True)
    prior.save(out)
    summary = {"out": str(out), "workdir": str(workdir), "task_space": args.task_space,
               "samples": prior.metadata.n_samples, "seconds": seconds,
               "acceptance_rate": config.n_samples / counts["candidates"],
               "mean": prior.mean.tolist(), "std": prior.std.tolist()}
    if args.json:
        print(dumps_strict(summary))
    else:
        print(f"wrote {out} ({prior!r}) in {seconds:.1f} s; chunks in {workdir}")
    return 0
