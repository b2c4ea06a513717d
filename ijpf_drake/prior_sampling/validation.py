"""Validate a prior against inverse Jacobians measured in the contact simulation.

Recommended use::

    from ijpf_drake.prior_sampling.validation import measure_grasps, score_prior

    measurements = measure_grasps(random_grasps(200, seed=0), config=DynamicSamplerConfig())
    report = score_prior(prior, measurements)   # {"grasps", "coverage_2std", ...}

Scores (:func:`score_prior`), over the measured grasps that closed and held:

* ``coverage_2std``: the fraction of the ``3 x d`` entries of the measured
  ``J+ = pinv(J)`` that lie within the prior's ``mean +/- 2 std``, averaged
  over the grasps;
* ``mean_relative_error``: ``|J+ - mean|_F / |J+|_F``, averaged over the grasps
  (how far the prior mean is from each grasp's truth);
* ``median_relative_error``, and ``coverage_per_entry`` (the ``3 x d``
  fraction of grasps covered, entry by entry).

:func:`measure_grasps` runs :func:`ijpf_drake.prior_sampling.dynamic.measure_dynamic_jacobian`
on a ``concurrent.futures`` executor (default: a ``ProcessPoolExecutor`` over
the local cores), with a progress bar, and returns the measurements in the
order of the grasps.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import os
from pathlib import Path

import numpy as np

from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.prior_sampling.dynamic import (
    DynamicGrasp,
    DynamicMeasurement,
    DynamicSamplerConfig,
    measure_dynamic_jacobian,
)
from ijpf_drake.prior_sampling.hand_model import HandModel
from ijpf_drake.prior_sampling.quasi_static import QuasiStaticConfig


def measure_grasps(grasps: list[DynamicGrasp], *, config: DynamicSamplerConfig,
                   executor=None, workers: int | None = None, progress: bool = True,
                   cache_dir=None) -> list[DynamicMeasurement]:
    """Measures every grasp (see the module doc); the result is in the grasps' order.

    Args:
        grasps, config: what to measure and how.
        executor: a ``concurrent.futures`` executor (not shut down here, e.g. a
            Dask cluster's, :func:`ijpf_drake.cluster.open_executor`); None: a
            ``ProcessPoolExecutor`` over ``workers`` processes (default: the
            local cores).
        progress: show a ``tqdm`` progress bar.
        cache_dir: a folder that keeps each finished measurement
            (``grasp_<i>.npz``, with its grasp and ``config``): a run that is
            interrupted and started again with the same folder measures only
            the grasps not there yet. The measurements come back to this
            process and are written here, so workers need no shared disk.

    Raises:
        ValueError: no grasps, ``workers < 1``.
        ChunkFailed: a grasp whose measurement raised (on every try, on a
            cluster), named with its index and object.
    """
    from ijpf_drake.cluster import chunk_failure

    grasps = list(grasps)
    if not grasps:
        raise ValueError("grasps must hold at least one DynamicGrasp, got an empty list")
    results: list[DynamicMeasurement | None] = [None] * len(grasps)
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        cache_dir.mkdir(parents=True, exist_ok=True)
        for index, grasp in enumerate(grasps):
            results[index] = _load_cached(cache_dir, index, grasp, config)
    pending = [index for index, result in enumerate(results) if result is None]
    owned = None
    if executor is None and pending:
        count = (os.cpu_count() or 1) if workers is None else workers
        if count < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        owned = concurrent.futures.ProcessPoolExecutor(max_workers=min(count, len(pending)))
        executor = owned
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(grasps), unit="grasp", desc="validate",
                   initial=len(grasps) - len(pending))
    futures = {}
    try:
        futures = {executor.submit(measure_dynamic_jacobian, grasps[index], config=config): index
                   for index in pending}
        for future in concurrent.futures.as_completed(futures):
            index = futures[future]
            try:
                results[index] = future.result()
            except Exception as error:
                raise chunk_failure(f"grasp {index} ({grasps[index].object_name}, {grasps[index]!r})",
                                    error, executor) from error
            if cache_dir is not None:
                _save_cached(cache_dir, index, results[index], config)
            if bar is not None:
                bar.update(1)
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    finally:
        if bar is not None:
            bar.close()
        if owned is not None:
            owned.shutdown(wait=True, cancel_futures=True)
    return results


def partial_measurements_folder(grasps: int, seed: int, config: DynamicSamplerConfig) -> Path:
    """Where the finished grasps of ``ijpf prior validate`` wait until all are measured:
    ``<tmp>/ijpf_prior_chunks/validate_<grasps>_<seed>_<hash>.partial``, the hash over the
    hand, objects and sampler settings."""
    import hashlib
    import tempfile

    from ijpf_drake.sim import HandSimulationConfig
    from ijpf_drake.sim.model_o_parameters import MODEL_O
    from ijpf_drake.sim.objects import CATALOGUE

    catalogue = [(spec.name, spec.description) for spec in CATALOGUE]
    text = repr((MODEL_O, catalogue, HandSimulationConfig(), config))
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    return (Path(tempfile.gettempdir()) / "ijpf_prior_chunks"
            / f"validate_{grasps}_{seed}_{digest}.partial")


def _cached_path(cache_dir: Path, index: int) -> Path:
    return cache_dir / f"grasp_{index:06d}.npz"


def _save_cached(cache_dir: Path, index: int, measurement: DynamicMeasurement,
                 config: DynamicSamplerConfig) -> None:
    """One measurement, atomically (a temporary file, then a rename), with its config."""
    path = _cached_path(cache_dir, index)
    temporary = path.with_suffix(".partial")
    with open(temporary, "wb") as handle:
        save_measurements(handle, [measurement], pad_stiction=config.pad_stiction,
                          extra={"config": repr(config)})
    os.replace(temporary, path)


def _load_cached(cache_dir: Path, index: int, grasp: DynamicGrasp,
                 config: DynamicSamplerConfig) -> DynamicMeasurement | None:
    """The cached measurement of grasp ``index`` if it is this grasp's with this config."""
    path = _cached_path(cache_dir, index)
    if not path.exists():
        return None
    try:
        with np.load(path) as data:
            if str(data["config"]) != repr(config):
                return None
        (measurement,) = load_measurements(path)
    except (OSError, ValueError, KeyError, SyntaxError):
        return None
    return measurement if measurement.grasp == grasp else None


def score_prior(prior: InverseJacobianPrior, measurements: list[DynamicMeasurement]) -> dict:
    """Coverage and error of ``prior`` on the measured grasps (see the module doc).

    Raises:
        ValueError: no measurement closed and held its object.
    """
    usable = usable_measurements(measurements)
    if not usable:
        raise ValueError(
            f"none of the {len(measurements)!r} measured grasps closed and held its object")
    truths = np.stack([m.inverse(prior.task_space) for m in usable])
    prior.check_shape(n_motors=truths.shape[1], n_task=truths.shape[2])
    inside = np.abs(truths - prior.mean) <= 2.0 * prior.std
    errors = (np.linalg.norm(truths - prior.mean, axis=(1, 2))
              / np.linalg.norm(truths, axis=(1, 2)))
    per_object = {}
    for measurement, covered, error in zip(usable, inside, errors):
        entry = per_object.setdefault(measurement.grasp.object_name,
                                      {"grasps": 0, "coverage_2std": 0.0,
                                       "mean_relative_error": 0.0})
        entry["grasps"] += 1
        entry["coverage_2std"] += float(covered.mean())
        entry["mean_relative_error"] += float(error)
    for entry in per_object.values():
        entry["coverage_2std"] /= entry["grasps"]
        entry["mean_relative_error"] /= entry["grasps"]
    return {
        "task_space": prior.task_space,
        "grasps": len(usable),
        "grasps_measured": len(measurements),
        "coverage_2std": float(inside.mean()),
        "coverage_per_entry": inside.mean(axis=0).tolist(),
        "mean_relative_error": float(errors.mean()),
        "median_relative_error": float(np.median(errors)),
        "per_object": per_object,
    }


def usable_measurements(measurements: list[DynamicMeasurement]) -> list[DynamicMeasurement]:
    """The measurements whose grasp closed, held its object and gave a finite Jacobian."""
    return [m for m in measurements
            if m.closed and m.held and np.isfinite(m.jacobian).all()]


def prior_from_measurements(measurements: list[DynamicMeasurement], *, task_space: str,
                            config: DynamicSamplerConfig, seed: int,
                            statistic: str = "central90", command: str = "",
                            extra: dict | None = None) -> InverseJacobianPrior:
    """The prior of the ``pinv`` of measured contact-simulation Jacobians.

    Only :func:`usable_measurements` count; ``metadata.extra`` records how many
    grasps were measured and kept, per object, and the sampler settings.

    Raises:
        ValueError: fewer than two usable measurements.
    """
    from ijpf_drake.core.prior import PriorMetadata
    from ijpf_drake.prior_sampling.runner import UNITS

    usable = usable_measurements(measurements)
    if len(usable) < 2:
        raise ValueError(
            f"a prior needs at least 2 grasps that closed and held their object; "
            f"{len(usable)!r} of the {len(measurements)!r} measured did")
    samples = np.stack([m.inverse(task_space) for m in usable])
    objects = collections.Counter(measurement.grasp.object_name for measurement in usable)
    method = (f"ijpf_drake.prior_sampling: central differences of +/-{config.perturbation!r} "
              f"rad per motor in the MultibodyPlant contact simulation of random grasps "
              f"(random_grasps seed {seed!r}); J+ = pinv(J); per-entry {statistic} statistic")
    if command:
        method += f"; command: {command}"
    metadata = PriorMetadata(
        hand="yale_model_o", task_space=task_space, units=UNITS[task_space],
        n_samples=len(usable), perturbation_rad=config.perturbation, method=method,
        extra={"source": "contact_simulation", "grasps_measured": len(measurements),
               "grasps_per_object": dict(objects), "seed": seed,
               "sampler": {"perturbation": config.perturbation,
                           "settle_time": config.settle_time,
                           "exploration_settle_time": config.exploration_settle_time},
               **(extra or {})})
    return InverseJacobianPrior.from_samples(samples, metadata=metadata, statistic=statistic)


CALIBRATION_JOINT_MARGIN = 0.05
"""How far (rad) :func:`calibrate_quasi_static` widens the measured joint
angles' range on either side (within the joint limits): other grasps than
the calibration's reach a little further."""


def calibrate_quasi_static(measurements: list[DynamicMeasurement], *, model: HandModel,
                           base: QuasiStaticConfig | None = None,
                           joint_margin: float = CALIBRATION_JOINT_MARGIN) -> QuasiStaticConfig:
    """The quasi-static sampling ranges of the grasps the contact simulation makes.

    The paper samples every joint angle over its whole range and the POM
    anywhere in the camera's view; the simulated hand grasps the eight
    objects with nearly straight fingers (0-0.46 rad of 1.75), 49-199 N of
    tendon tension and the POM on the tag 42-82 mm in front of the camera
    (seed 1000's 300 grasps), and over the whole ranges the model's inverse
    Jacobians have another shape (``models/priors/README.md``). This
    returns ``base`` with

    * ``joint_ranges``: each finger joint's measured range, widened by
      ``joint_margin`` on either side and kept within the joint limits;
    * ``tension_range``: the measured tensions' range (N);
    * ``pom_box``: the box of the measured POM positions (camera frame, m),

    over the :func:`usable_measurements`.

    Raises:
        ValueError: fewer than two usable measurements, or a negative margin.
    """
    usable = usable_measurements(measurements)
    if len(usable) < 2:
        raise ValueError(
            f"calibration needs at least 2 grasps that closed and held their object; "
            f"{len(usable)!r} of the {len(measurements)!r} measured did")
    if not joint_margin >= 0.0:
        raise ValueError(f"joint_margin must be >= 0 (rad), got {joint_margin!r}")
    base = QuasiStaticConfig() if base is None else base
    angles = np.stack([m.joint_angles for m in usable])
    low = np.maximum(model.lower, angles.min(axis=0) - joint_margin)
    high = np.minimum(model.upper, angles.max(axis=0) + joint_margin)
    tensions = np.stack([m.tendon_tensions for m in usable])
    positions = np.stack([m.pom_pose[:3] for m in usable])

    def nested(array: np.ndarray) -> tuple:
        return tuple(nested(row) for row in array) if array.ndim > 1 else tuple(
            float(value) for value in array)

    return dataclasses.replace(
        base, joint_ranges=(nested(low), nested(high)),
        tension_range=(float(tensions.min()), float(tensions.max())),
        pom_box=(nested(positions.min(axis=0)), nested(positions.max(axis=0))))


def save_measurements(path, measurements: list[DynamicMeasurement], *,
                      pad_stiction: bool, extra: dict | None = None) -> None:
    """Stores the measured Jacobians and their grasps as ``.npz`` (for
    re-scoring), and whether they were measured with the stiction contact
    model (:func:`measured_with_pad_stiction`); ``extra`` adds arrays."""
    grasps = [m.grasp for m in measurements]
    np.savez(
        path,
        **{key: np.asarray(value) for key, value in (extra or {}).items()},
        pad_stiction=np.array(bool(pad_stiction)),
        jacobians=np.stack([m.jacobian for m in measurements]),
        pom_poses=np.stack([m.pom_pose for m in measurements]),
        motor_goals=np.stack([m.motor_goals for m in measurements]),
        joint_angles=np.stack([m.joint_angles for m in measurements]),
        tendon_tensions=np.stack([m.tendon_tensions for m in measurements]),
        drift=np.stack([m.drift for m in measurements]),
        closed=np.array([m.closed for m in measurements]),
        held=np.array([m.held for m in measurements]),
        object_names=np.array([g.object_name for g in grasps]),
        tension_scales=np.array([g.tension_scale for g in grasps]),
        close_speeds=np.array([g.close_speed for g in grasps]),
        explorations=np.array([repr(g.exploration) for g in grasps]),
    )


def measured_with_pad_stiction(path) -> bool:
    """Whether the measurements in ``path`` were taken with the stiction
    contact model (files written before it was recorded: no)."""
    with np.load(path) as data:
        return bool(data["pad_stiction"]) if "pad_stiction" in data.files else False


def load_measurements(path) -> list[DynamicMeasurement]:
    """Reads :func:`save_measurements` output."""
    import ast

    with np.load(path) as data:
        count = data["jacobians"].shape[0]
        return [
            DynamicMeasurement(
                grasp=DynamicGrasp(
                    object_name=str(data["object_names"][i]),
                    tension_scale=float(data["tension_scales"][i]),
                    close_speed=float(data["close_speeds"][i]),
                    exploration=ast.literal_eval(str(data["explorations"][i]))),
                jacobian=data["jacobians"][i], pom_pose=data["pom_poses"][i],
                motor_goals=data["motor_goals"][i], tendon_tensions=data["tendon_tensions"][i],
                joint_angles=data["joint_angles"][i], drift=data["drift"][i],
                closed=bool(data["closed"][i]), held=bool(data["held"][i]))
            for i in range(count)
        ]
