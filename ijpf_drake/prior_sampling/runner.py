"""Chunked, resumable, parallel prior sampling (``ijpf prior sample``).

Recommended use::

    from ijpf_drake.prior_sampling.runner import (
        PriorSamplingConfig, sample_jacobians, build_prior)

    config = PriorSamplingConfig(n_samples=500_000, seed=0)
    jacobians = sample_jacobians(config, workdir="/tmp/prior_chunks")   # (n, 6, 3)
    prior = build_prior(jacobians, config=config, task_space="position")
    prior.save("models/priors/model_o_position.npz")

How a run is organised:

* The ``n_samples`` are split into chunks of ``chunk_size``; chunk ``k`` draws
  from ``np.random.default_rng(SeedSequence(seed).spawn(...)[k])`` (the
  child ``SeedSequence(seed, spawn_key=(k,))``), so the result depends only
  on ``(config, seed)``: not on the number of workers, nor on the order the
  chunks finish in, nor on interruptions.
* Each finished chunk is written to ``workdir/chunk_<k>.npz`` (atomically:
  a temporary file, then a rename) and holds the chunk's ``(size, 6, 3)``
  Jacobians (d pose / d motor: rows are position, then the rotation part of
  :func:`ijpf_drake.core.pose.pose_delta`) and its acceptance counts.
  ``workdir/manifest.json`` records the configuration; a run on a workdir
  with another configuration is refused. A run that is interrupted
  continues where it stopped: chunks already on disk are loaded, not
  recomputed. Because the chunks store Jacobians, one workdir serves both
  task spaces (:func:`build_prior` takes the pseudo-inverse per task space).
* Chunks run on a ``concurrent.futures`` executor: the ``executor`` argument
  (any object with ``submit`` returning ``concurrent.futures`` futures, e.g.
  a Dask cluster's, :func:`ijpf_drake.cluster.open_executor`), or a
  ``ProcessPoolExecutor`` over ``workers`` (default ``os.cpu_count()``)
  processes; ``workers=1`` runs in this process. The hand model is read from
  the MultibodyPlant once, here, and sent to the workers as plain arrays;
  the chunks come back here and are written here, so workers need no shared
  disk. A chunk that raises stops the run with a
  :class:`~ijpf_drake.cluster.ChunkFailed` naming the chunk (after the
  cluster's retries).
* A ``tqdm`` progress bar counts samples (``progress=False`` to silence it).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import math
import os
import pathlib
import tempfile

import numpy as np

from ijpf_drake.cluster import chunk_failure
from ijpf_drake.core.pose import task_space_dimension
from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.prior_sampling.hand_model import HAND_NAME, HandModel
from ijpf_drake.prior_sampling.quasi_static import QuasiStaticConfig, sample_systems
from ijpf_drake.prior_sampling.quasi_static_jacobians import (
    check_perturbation,
    finite_difference_jacobians,
    implicit_jacobians,
)

HANDS = (HAND_NAME,)
"""The hand designs that can be sampled."""

DERIVATIVES = ("finite_difference", "implicit")
"""``finite_difference``: the paper's +/- perturbation per motor; ``implicit``:
the implicit-function theorem (exact)."""

PAPER_PERTURBATION = 0.00025
"""The paper's finite-difference step per actuator (rad)."""

UNITS = {
    "position": "rad/m",
    "pose": "rad/m (position columns), rad/rad (rotation columns)",
}

_MANIFEST = "manifest.json"
_FORMAT = 1


@dataclasses.dataclass(frozen=True)
class PriorSamplingConfig:
    """One prior-sampling run.

    Args:
        hand: the hand design, one of :data:`HANDS`.
        n_samples: how many hand-object systems (>= 2; the paper: 500,000).
        seed: the root seed (an integer >= 0).
        perturbation: finite-difference step per motor (rad, > 0).
        derivative: one of :data:`DERIVATIVES`.
        chunk_size: samples per chunk file (>= 1).
        quasi_static: how systems are sampled
            (:class:`~ijpf_drake.prior_sampling.quasi_static.QuasiStaticConfig`).

    Raises:
        ValueError: an unknown hand or derivative, ``n_samples < 2``, a
            perturbation that is not finite and > 0, a negative seed or a
            chunk size < 1.
    """

    hand: str = HAND_NAME
    n_samples: int = 500_000
    seed: int = 0
    perturbation: float = PAPER_PERTURBATION
    derivative: str = "finite_difference"
    chunk_size: int = 10_000
    quasi_static: QuasiStaticConfig = QuasiStaticConfig()

    def __post_init__(self) -> None:
        if self.hand not in HANDS:
            raise ValueError(f"unknown hand {self.hand!r}; expected one of {list(HANDS)!r}")
        if (isinstance(self.n_samples, bool) or not isinstance(self.n_samples, (int, np.integer))
                or self.n_samples < 2):
            raise ValueError(
                f"n_samples must be an integer >= 2 (a std needs two samples), "
                f"got {self.n_samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or (
                self.seed < 0):
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        check_perturbation(self.perturbation)
        if self.derivative not in DERIVATIVES:
            raise ValueError(
                f"unknown derivative {self.derivative!r}; expected one of {list(DERIVATIVES)!r}")
        if (isinstance(self.chunk_size, bool)
                or not isinstance(self.chunk_size, (int, np.integer)) or self.chunk_size < 1):
            raise ValueError(f"chunk_size must be an integer >= 1, got {self.chunk_size!r}")
        if not isinstance(self.quasi_static, QuasiStaticConfig):
            raise ValueError(
                f"quasi_static must be a QuasiStaticConfig, got {self.quasi_static!r}")

    def to_dict(self) -> dict:
        """A JSON-friendly dict of every field (what the manifest stores; ``inf`` as "inf")."""
        fields = dataclasses.asdict(self)
        fields["format"] = _FORMAT
        return json.loads(json.dumps(_json_friendly(fields)))

    def fingerprint(self) -> str:
        """A short hash of :meth:`to_dict` (names the default workdir)."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def chunk_sizes(self) -> list[int]:
        """The size of each chunk, in order."""
        count = math.ceil(self.n_samples / self.chunk_size)
        return [min(self.chunk_size, self.n_samples - k * self.chunk_size) for k in range(count)]


def _json_friendly(value):
    """Infinite floats as the string ``"inf"``, tuples as lists (JSON has neither)."""
    if isinstance(value, dict):
        return {key: _json_friendly(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_friendly(item) for item in value]
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def default_workdir(config: PriorSamplingConfig) -> pathlib.Path:
    """``<tmp>/ijpf_prior_chunks/<fingerprint>``: reruns of a config resume there."""
    return pathlib.Path(tempfile.gettempdir()) / "ijpf_prior_chunks" / config.fingerprint()


def default_output(task_space: str, source: str = "contact_simulation") -> pathlib.Path:
    """Where a prior is written by default (``ijpf prior sample --out``): for the contact simulation, the shipped
    prior ``models/priors/model_o_<task_space>.npz`` in this repository (its
    command regenerates it); for the quasi-static model
    ``out/priors/model_o_<task_space>_quasi_static.npz`` under the working
    directory, so that it never overwrites a shipped prior."""
    if source == "quasi_static":
        return pathlib.Path("out") / "priors" / f"model_o_{task_space}_quasi_static.npz"
    from ijpf_drake.sim.objects import MODELS_DIR

    return MODELS_DIR / "priors" / f"model_o_{task_space}.npz"


def chunk_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of chunk ``index``: ``SeedSequence(seed).spawn(index + 1)[index]``."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(index,)))


def compute_chunk(model: HandModel, config: PriorSamplingConfig, index: int,
                  size: int) -> dict:
    """Samples chunk ``index`` (``size`` systems) and returns its arrays.

    Systems whose finite-difference Newton solves did not converge, or whose
    Jacobian is not finite or is rank-deficient, are replaced by new draws from
    the same generator (counted in ``rejected_derivative``).

    Returns:
        ``{"jacobians": (size, 6, 3), "candidates": int, "rejected_derivative": int}``.
    """
    rng = chunk_rng(config.seed, index)
    parts = []
    have = 0
    candidates = 0
    rejected = 0
    qs = config.quasi_static
    while have < size:
        systems, drawn = sample_systems(model, config=qs, n=size - have, rng=rng)
        candidates += drawn
        if config.derivative == "implicit":
            jacobians = implicit_jacobians(model, systems, config=qs)
            good = np.ones(len(systems), dtype=bool)
        else:
            jacobians, good = finite_difference_jacobians(
                model, systems, config=qs, perturbation=config.perturbation)
        good &= np.isfinite(jacobians).all(axis=(1, 2))
        singular = np.linalg.svd(np.where(good[:, None, None], jacobians[:, :3], 1.0),
                                 compute_uv=False)
        good &= singular[:, -1] > 1e-12 * singular[:, 0]
        rejected += int((~good).sum())
        parts.append(jacobians[good])
        have += int(good.sum())
    return {
        "jacobians": np.concatenate(parts)[:size],
        "candidates": candidates,
        "rejected_derivative": rejected,
    }


def _chunk_path(workdir: pathlib.Path, index: int) -> pathlib.Path:
    return workdir / f"chunk_{index:05d}.npz"


def _load_chunk(path: pathlib.Path, size: int) -> np.ndarray | None:
    try:
        with np.load(path) as data:
            jacobians = np.array(data["jacobians"])
    except (OSError, ValueError, KeyError):
        return None
    if jacobians.shape != (size, 6, 3) or not np.isfinite(jacobians).all():
        return None
    return jacobians


def _write_chunk(path: pathlib.Path, result: dict) -> None:
    temporary = path.with_suffix(".partial")
    with open(temporary, "wb") as handle:
        np.savez(handle, jacobians=result["jacobians"],
                 candidates=np.array(result["candidates"]),
                 rejected_derivative=np.array(result["rejected_derivative"]))
    os.replace(temporary, path)


def _prepare_workdir(workdir: pathlib.Path, config: PriorSamplingConfig) -> None:
    workdir.mkdir(parents=True, exist_ok=True)
    manifest = workdir / _MANIFEST
    wanted = config.to_dict()
    if manifest.exists():
        stored = json.loads(manifest.read_text())
        if stored != wanted:
            raise ValueError(
                f"workdir {str(workdir)!r} holds chunks of another configuration "
                f"{stored!r}; expected {wanted!r} (use another --workdir or delete it)")
    else:
        manifest.write_text(dumps_strict(wanted, sort_keys=True, indent=1))


def sample_jacobians(config: PriorSamplingConfig, *, workdir=None, executor=None,
                     workers: int | None = None, progress: bool = True,
                     on_chunk=None, model: HandModel | None = None) -> np.ndarray:
    """Samples (or resumes) a run and returns its ``(n_samples, 6, 3)`` Jacobians.

    Args:
        config: the run.
        workdir: the chunk folder (default :func:`default_workdir`).
        executor: a ``concurrent.futures.Executor`` (not shut down here);
            None: a ``ProcessPoolExecutor`` over ``workers`` processes.
        workers: processes of the default executor (default ``os.cpu_count()``;
            1 runs in this process).
        progress: show a ``tqdm`` progress bar.
        on_chunk: called as ``on_chunk(index)`` after each chunk is written.
        model: the hand (default: read from the plant).

    Raises:
        ValueError: a workdir of another configuration, ``workers < 1``.
    """
    from ijpf_drake.prior_sampling.hand_model import LoadModelOHandModel

    if not isinstance(config, PriorSamplingConfig):
        raise ValueError(f"config must be a PriorSamplingConfig, got {config!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 or None, got {workers!r}")
    workdir = pathlib.Path(default_workdir(config) if workdir is None else workdir)
    _prepare_workdir(workdir, config)
    sizes = config.chunk_sizes()
    results: dict[int, np.ndarray] = {}
    for index, size in enumerate(sizes):
        loaded = _load_chunk(_chunk_path(workdir, index), size)
        if loaded is not None:
            results[index] = loaded
    pending = [index for index in range(len(sizes)) if index not in results]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.n_samples, unit="sample", desc="prior",
                   initial=sum(sizes[index] for index in results), smoothing=0.1)
    owned = None
    try:
        if pending:
            if model is None:
                model = LoadModelOHandModel()

            def finish(index: int, result: dict) -> None:
                _write_chunk(_chunk_path(workdir, index), result)
                results[index] = result["jacobians"]
                if bar is not None:
                    bar.update(sizes[index])
                if on_chunk is not None:
                    on_chunk(index)

            count = (os.cpu_count() or 1) if workers is None else workers
            if executor is None and (count == 1 or len(pending) == 1):
                # In this process, in order: each chunk is on disk before the next starts.
                for index in pending:
                    finish(index, compute_chunk(model, config, index, sizes[index]))
            else:
                if executor is None:
                    owned = concurrent.futures.ProcessPoolExecutor(
                        max_workers=min(count, len(pending)))
                    executor = owned
                futures = {executor.submit(compute_chunk, model, config, index, sizes[index]):
                           index for index in pending}
                try:
                    for future in concurrent.futures.as_completed(futures):
                        index = futures[future]
                        try:
                            result = future.result()
                        except Exception as error:
                            start = sum(sizes[:index])
                            raise chunk_failure(
                                f"prior chunk {index} (samples {start}-"
                                f"{start + sizes[index] - 1}, seed {config.seed})",
                                error, executor) from error
                        finish(index, result)
                except BaseException:
                    for future in futures:
                        future.cancel()
                    raise
    finally:
        if bar is not None:
            bar.close()
        if owned is not None:
            owned.shutdown(wait=True, cancel_futures=True)
    return np.concatenate([results[index] for index in range(len(sizes))])


def acceptance_counts(config: PriorSamplingConfig, *, workdir=None) -> dict:
    """Sums of the chunks' ``candidates`` and ``rejected_derivative`` counts."""
    workdir = pathlib.Path(default_workdir(config) if workdir is None else workdir)
    candidates = 0
    rejected = 0
    for index in range(len(config.chunk_sizes())):
        with np.load(_chunk_path(workdir, index)) as data:
            candidates += int(data["candidates"])
            rejected += int(data["rejected_derivative"])
    return {"candidates": candidates, "rejected_derivative": rejected}


def inverse_jacobians(jacobians: np.ndarray, *, task_space: str) -> np.ndarray:
    """Pseudo-inverses ``(n, 3, d)`` of the ``(n, 6, 3)`` Jacobians in ``task_space``."""
    dimension = task_space_dimension(task_space)
    jacobians = np.asarray(jacobians, dtype=float)
    if jacobians.ndim != 3 or jacobians.shape[1:] != (6, 3):
        raise ValueError(f"jacobians must have shape (n, 6, 3), got {jacobians.shape!r}")
    return np.linalg.pinv(jacobians[:, :dimension])


def build_prior(jacobians: np.ndarray, *, config: PriorSamplingConfig, task_space: str,
                command: str = "", extra: dict | None = None,
                statistic: str = "central90") -> InverseJacobianPrior:
    """The :class:`InverseJacobianPrior` of a run's Jacobians in ``task_space``.

    Args:
        jacobians: ``(n, 6, 3)`` from :func:`sample_jacobians`.
        config: the run (recorded in the metadata).
        task_space: ``"position"`` or ``"pose"``.
        command: the command line that made it (recorded in ``method``).
        extra: more metadata (merged into ``metadata.extra``).
        statistic: how the pseudo-inverses are summarised, see
            :meth:`InverseJacobianPrior.from_samples` (default
            ``"central90"``: median and the central 90 % interval's
            half-width over 1.645).
    """
    samples = inverse_jacobians(jacobians, task_space=task_space)
    if config.derivative == "finite_difference":
        how = (f"central finite differences of +/-{config.perturbation!r} rad per motor "
               "on the quasi-static equilibrium")
    else:
        how = "implicit-function-theorem derivative of the quasi-static equilibrium"
    method = (f"ijpf_drake.prior_sampling: {how}; Model O kinematics, springs and tendons "
              f"read from the MultibodyPlant; J+ = pinv(J); per-entry {statistic} statistic")
    if command:
        method += f"; command: {command}"
    metadata = PriorMetadata(
        hand=config.hand, task_space=task_space, units=UNITS[task_space],
        n_samples=int(samples.shape[0]), perturbation_rad=config.perturbation,
        method=method, extra={"config": config.to_dict(), **(extra or {})})
    return InverseJacobianPrior.from_samples(samples, metadata=metadata, statistic=statistic)
