"""The offline inverse-Jacobian prior: per-entry mean and std (pure NumPy).

Recommended import::

    from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata

The paper (Section III-C) samples many simulated hand-object systems, takes
the pseudo-inverse of each finite-difference Jacobian, and keeps the mean and
standard deviation of every entry of the resulting ``(m, d)`` inverse
Jacobians (m motors, d task-space dimensions). The particle filter draws its
initial particles from independent normals with those per-entry moments.

:class:`InverseJacobianPrior` holds the two ``(m, d)`` arrays and a
:class:`PriorMetadata` record:

* ``InverseJacobianPrior(mean=..., std=..., metadata=...)`` validates
  everything; the arrays are stored as read-only float64 copies.
* :meth:`InverseJacobianPrior.from_samples` builds one from ``(n, m, d)``
  samples (per-entry mean and ``ddof=1`` std).
* :meth:`InverseJacobianPrior.sample` draws ``(n, m, d)`` particles.
* :meth:`InverseJacobianPrior.check_shape` rejects a prior that does not
  fit the hand.
* :meth:`InverseJacobianPrior.save` / :meth:`InverseJacobianPrior.load`
  store it as ``.npz`` (keys ``mean``, ``std``, ``metadata`` -- a JSON string --
  and ``format_version``, currently :data:`FORMAT_VERSION`); ``load``
  validates the file and names it in every error.

Example::

    prior = InverseJacobianPrior.load("models/priors/model_o_position.npz",
                                      n_motors=3, n_task=3)
    particles = prior.sample(10_000, np.random.default_rng(7), dtype=np.float32)
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
from typing import Any

import numpy as np

from ijpf_drake.core.pose import TASK_SPACE_DIMENSIONS, task_space_dimension
from ijpf_drake.core.records import dumps_strict

FORMAT_VERSION = 1
"""Version of the ``.npz`` layout written by :meth:`InverseJacobianPrior.save`."""

PRIOR_STATISTICS = ("moments", "robust", "central90")
"""How :meth:`InverseJacobianPrior.from_samples` summarises samples."""

#: The median absolute deviation of a normal distribution is 0.6745 sigma.
_MAD_TO_STD = 1.4826
#: The 95th percentile of the standard normal distribution.
_Z95 = 1.6448536269514722

_REQUIRED_KEYS = ("mean", "std", "metadata", "format_version")


@dataclasses.dataclass(frozen=True)
class PriorMetadata:
    """Where a prior came from.

    Attributes:
        hand: the hand design, e.g. ``"yale_model_o"``.
        task_space: ``"position"`` (d = 3) or ``"pose"`` (d = 6).
        units: the units of the entries, e.g.
            ``"rad/m (position columns), rad/rad (rotation columns)"``.
        n_samples: how many inverse Jacobians the moments were computed from
            (the paper: 500,000); 0 for a prior that was not estimated from
            samples (a synthetic or hand-made one).
        perturbation_rad: the finite-difference step per actuator in radians
            (the paper: 0.00025); 0.0 where no finite differences were used.
        method: how it was made, free text (a command line, a description).
        extra: anything else, JSON-serialisable; stored as a deep copy made
            through JSON, so later changes to the caller's dict do not leak in.

    Raises:
        ValueError: a non-string text field, an unknown task space, a negative
            or non-integer ``n_samples``, a negative or non-finite
            ``perturbation_rad``, or an ``extra`` that JSON cannot encode.
    """

    hand: str
    task_space: str
    units: str
    n_samples: int
    perturbation_rad: float
    method: str
    extra: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        for field_name in ("hand", "units", "method"):
            value = getattr(self, field_name)
            if not isinstance(value, str):
                raise ValueError(f"PriorMetadata.{field_name} must be a str, got {value!r}")
        task_space_dimension(self.task_space)
        if (
            isinstance(self.n_samples, bool)
            or not isinstance(self.n_samples, (int, np.integer))
            or self.n_samples < 0
        ):
            raise ValueError(
                f"PriorMetadata.n_samples must be an integer >= 0, got {self.n_samples!r}"
            )
        object.__setattr__(self, "n_samples", int(self.n_samples))
        if (
            isinstance(self.perturbation_rad, bool)
            or not isinstance(self.perturbation_rad, (int, float, np.floating, np.integer))
            or not math.isfinite(self.perturbation_rad)
            or self.perturbation_rad < 0
        ):
            raise ValueError(
                "PriorMetadata.perturbation_rad must be a finite number >= 0 (radians), "
                f"got {self.perturbation_rad!r}"
            )
        object.__setattr__(self, "perturbation_rad", float(self.perturbation_rad))
        if not isinstance(self.extra, dict):
            raise ValueError(f"PriorMetadata.extra must be a dict, got {self.extra!r}")
        try:
            copied = json.loads(json.dumps(self.extra, allow_nan=False))
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"PriorMetadata.extra must be JSON-serialisable, got {self.extra!r}: {error}"
            ) from error
        object.__setattr__(self, "extra", copied)

    def to_json(self) -> str:
        """The metadata as a JSON object string (what :meth:`InverseJacobianPrior.save` stores)."""
        return dumps_strict(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> PriorMetadata:
        """Parse :meth:`to_json` output.

        Raises:
            ValueError: not JSON, not an object, missing or unknown fields, or
                invalid values.
        """
        try:
            fields = json.loads(text)
        except (TypeError, ValueError) as error:
            raise ValueError(f"prior metadata is not valid JSON: {text!r}") from error
        if not isinstance(fields, dict):
            raise ValueError(f"prior metadata must be a JSON object, got {text!r}")
        known = {field.name for field in dataclasses.fields(cls)}
        required = known - {"extra"}
        missing = sorted(required - fields.keys())
        unknown = sorted(fields.keys() - known)
        if missing or unknown:
            raise ValueError(
                f"prior metadata has missing fields {missing!r} and unknown fields {unknown!r}; "
                f"expected the fields {sorted(known)!r}"
            )
        return cls(**fields)


def _as_matrix(value, *, name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from error
    if array.ndim != 2 or 0 in array.shape:
        raise ValueError(
            f"{name} must be a non-empty 2-D (n_motors, n_task) array, got shape {array.shape!r}"
        )
    if not np.isfinite(array).all():
        raise ValueError(f"{name} has non-finite entries: {array.tolist()!r}")
    return array


def _check_positive_integer(value, *, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


class InverseJacobianPrior:
    """Independent per-entry normal distribution over ``(m, d)`` inverse Jacobians.

    Args:
        mean: ``(m, d)`` per-entry means (rad per task-space unit).
        std: ``(m, d)`` per-entry standard deviations, all > 0.
        metadata: a :class:`PriorMetadata`; ``d`` must equal the dimension
            of ``metadata.task_space``.

    Attributes:
        mean, std: read-only float64 ``(m, d)`` arrays.
        metadata: the :class:`PriorMetadata`.
        shape: ``(m, d)``; ``n_motors`` is m, ``n_task`` is d.
        task_space: ``metadata.task_space``.

    Raises:
        ValueError: shapes differ or are not 2-D, non-finite entries,
            ``std <= 0`` anywhere, or ``d`` does not match the task space.
    """

    def __init__(self, *, mean, std, metadata: PriorMetadata) -> None:
        if not isinstance(metadata, PriorMetadata):
            raise ValueError(f"metadata must be a PriorMetadata, got {metadata!r}")
        mean = _as_matrix(mean, name="mean")
        std = _as_matrix(std, name="std")
        if mean.shape != std.shape:
            raise ValueError(
                f"mean has shape {mean.shape!r} but std has shape {std.shape!r}; "
                "expected the same (n_motors, n_task) shape"
            )
        if not (std > 0).all():
            index = tuple(int(i) for i in np.argwhere(~(std > 0))[0])
            raise ValueError(
                "std must be > 0 everywhere, got "
                f"std[{index[0]}, {index[1]}] = {float(std[index])!r}"
            )
        expected = TASK_SPACE_DIMENSIONS[metadata.task_space]
        if mean.shape[1] != expected:
            raise ValueError(
                f"mean and std have shape {mean.shape!r} but task space "
                f"{metadata.task_space!r} needs {expected!r} columns"
            )
        mean.flags.writeable = False
        std.flags.writeable = False
        self._mean = mean
        self._std = std
        self._metadata = metadata

    @property
    def mean(self) -> np.ndarray:
        """Per-entry means, read-only float64 ``(m, d)``."""
        return self._mean

    @property
    def std(self) -> np.ndarray:
        """Per-entry standard deviations, read-only float64 ``(m, d)``."""
        return self._std

    @property
    def metadata(self) -> PriorMetadata:
        """The :class:`PriorMetadata`."""
        return self._metadata

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_motors, n_task)``."""
        return self._mean.shape

    @property
    def n_motors(self) -> int:
        """m, the number of motors (rows)."""
        return self._mean.shape[0]

    @property
    def n_task(self) -> int:
        """d, the task-space dimension (columns)."""
        return self._mean.shape[1]

    @property
    def task_space(self) -> str:
        """``"position"`` or ``"pose"``."""
        return self._metadata.task_space

    def __repr__(self) -> str:
        return (
            f"InverseJacobianPrior(shape={self.shape!r}, task_space={self.task_space!r}, "
            f"hand={self._metadata.hand!r}, n_samples={self._metadata.n_samples!r})"
        )

    def sample(self, n: int, rng: np.random.Generator, *, dtype=np.float64) -> np.ndarray:
        """Draw ``n`` inverse Jacobians, each entry independent ``Normal(mean, std)``.

        Args:
            n: number of draws, an integer >= 1.
            rng: the generator to draw from (never the global one).
            dtype: ``np.float64`` or ``np.float32``; the draws are made in this
                precision.

        Returns:
            A new ``(n, m, d)`` array of ``dtype``.

        Raises:
            ValueError: ``n`` not an integer >= 1, ``rng`` not a
                ``np.random.Generator``, or an unsupported dtype.
        """
        n = _check_positive_integer(n, name="n")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {rng!r}")
        dtype = np.dtype(dtype)
        if dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"dtype must be float64 or float32, got {dtype!r}")
        draws = rng.standard_normal((n, *self.shape), dtype=dtype)
        draws *= self._std.astype(dtype)
        draws += self._mean.astype(dtype)
        return draws

    @classmethod
    def from_samples(cls, samples, *, metadata: PriorMetadata,
                     statistic: str = "moments") -> InverseJacobianPrior:
        """Per-entry centre and spread of ``(n, m, d)`` samples.

        ``statistic`` is one of :data:`PRIOR_STATISTICS`: ``"moments"`` (mean
        and ``ddof=1`` standard deviation, the paper's); ``"robust"`` (median
        and ``1.4826`` times the median absolute deviation, which equal the
        mean and std of a normal distribution but ignore the heavy tails that
        the pseudo-inverses of nearly singular Jacobians put into the
        moments); or ``"central90"`` (median, and the half-width of the
        central 90 % interval over 1.6449, the std of the normal distribution
        with that interval: it ignores the outer 10 % of the samples but, unlike
        the MAD, widens the spread towards a minority group of samples, e.g.
        one object of eight whose entry differs from the others', to within
        about 3 std). ``metadata.n_samples`` is replaced by ``n`` (the count
        actually used) and ``metadata.extra["statistic"]`` records the choice.

        Raises:
            ValueError: not 3-D, fewer than 2 samples, non-finite entries, an
                entry with zero spread, an unknown ``statistic``, or ``d`` not
                matching the task space.
        """
        if statistic not in PRIOR_STATISTICS:
            raise ValueError(
                f"unknown statistic {statistic!r}; expected one of {list(PRIOR_STATISTICS)!r}")
        try:
            array = np.asarray(samples, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"samples must be an array of numbers, got {samples!r}") from error
        if array.ndim != 3:
            raise ValueError(
                f"samples must have shape (n, n_motors, n_task), got shape {array.shape!r}"
            )
        if array.shape[0] < 2:
            raise ValueError(
                f"samples must hold at least 2 inverse Jacobians for a std, got {array.shape[0]!r}"
            )
        if not np.isfinite(array).all():
            count = int((~np.isfinite(array)).sum())
            raise ValueError(f"samples has {count!r} non-finite entries; expected all finite")
        if not isinstance(metadata, PriorMetadata):
            raise ValueError(f"metadata must be a PriorMetadata, got {metadata!r}")
        metadata = dataclasses.replace(metadata, n_samples=int(array.shape[0]),
                                       extra={**metadata.extra, "statistic": statistic})
        if statistic == "robust":
            centre = np.median(array, axis=0)
            spread = _MAD_TO_STD * np.median(np.abs(array - centre), axis=0)
        elif statistic == "central90":
            centre = np.median(array, axis=0)
            low, high = np.percentile(array, [5.0, 95.0], axis=0)
            spread = (high - low) / (2.0 * _Z95)
        else:
            centre = array.mean(axis=0)
            spread = array.std(axis=0, ddof=1)
        return cls(mean=centre, std=spread, metadata=metadata)

    def check_shape(self, *, n_motors: int, n_task: int) -> None:
        """Raise ``ValueError`` unless this prior is ``(n_motors, n_task)``.

        The message names both shapes, e.g. ``prior has shape (3, 6) (task
        space 'pose') but the hand needs (3, 3)``.
        """
        if self.shape != (n_motors, n_task):
            raise ValueError(
                f"prior has shape {self.shape!r} (task space {self.task_space!r}) "
                f"but the hand needs {(n_motors, n_task)!r}"
            )

    def with_std_scaled(self, factor: float) -> InverseJacobianPrior:
        """A copy with every std multiplied by ``factor`` (finite, > 0).

        ``metadata.extra["std_scale"]`` records the accumulated factor.
        """
        if (
            isinstance(factor, bool)
            or not isinstance(factor, (int, float, np.floating, np.integer))
            or not math.isfinite(factor)
            or factor <= 0
        ):
            raise ValueError(f"factor must be a finite number > 0, got {factor!r}")
        extra = dict(self._metadata.extra)
        extra["std_scale"] = float(extra.get("std_scale", 1.0)) * float(factor)
        metadata = dataclasses.replace(self._metadata, extra=extra)
        return InverseJacobianPrior(mean=self._mean, std=self._std * factor, metadata=metadata)

    def save(self, path) -> None:
        """Write the prior to ``path`` as ``.npz`` (the name is used as given).

        Keys: ``mean``, ``std`` (float64 ``(m, d)``), ``metadata`` (the JSON of
        :meth:`PriorMetadata.to_json`) and ``format_version``.
        """
        with open(os.fspath(path), "wb") as handle:
            np.savez(
                handle,
                mean=self._mean,
                std=self._std,
                metadata=np.array(self._metadata.to_json()),
                format_version=np.array(FORMAT_VERSION),
            )

    @classmethod
    def load(cls, path, *, n_motors: int | None = None, n_task: int | None = None):
        """Read a prior written by :meth:`save` and validate it.

        Args:
            path: the ``.npz`` file.
            n_motors, n_task: when given, the prior must have this many rows /
                columns (the hand's motors and task-space dimension).

        Raises:
            FileNotFoundError: no file at ``path`` (the message names it).
            ValueError: not an ``.npz`` archive, missing keys, an unknown
                ``format_version``, bad metadata, bad shapes, non-finite
                entries, ``std <= 0``, or a shape other than the requested one;
                every message starts with the file name.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"prior file {path!r} does not exist")
        prefix = f"prior file {path!r}"
        try:
            loaded = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"{prefix} is not a readable .npz archive: {error}") from error
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ValueError(f"{prefix} holds a single array, not an .npz archive of named arrays")
        try:
            with loaded as archive:
                contents: dict[str, Any] = {key: archive[key] for key in archive.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"{prefix} has an unreadable array: {error}") from error
        missing = [key for key in _REQUIRED_KEYS if key not in contents]
        if missing:
            raise ValueError(
                f"{prefix} is missing the keys {missing!r}; expected {list(_REQUIRED_KEYS)!r}, "
                f"found {sorted(contents)!r}"
            )
        version = contents["format_version"]
        if version.shape != () or not np.issubdtype(version.dtype, np.integer):
            raise ValueError(f"{prefix} has a non-integer format_version {version!r}")
        if int(version) != FORMAT_VERSION:
            raise ValueError(
                f"{prefix} has format_version {int(version)!r}; this code reads "
                f"version {FORMAT_VERSION!r}"
            )
        metadata_text = contents["metadata"]
        if metadata_text.shape != () or metadata_text.dtype.kind != "U":
            raise ValueError(f"{prefix} metadata must be a JSON string, got {metadata_text!r}")
        try:
            metadata = PriorMetadata.from_json(str(metadata_text))
            prior = cls(mean=contents["mean"], std=contents["std"], metadata=metadata)
            if n_motors is not None or n_task is not None:
                prior.check_shape(
                    n_motors=prior.n_motors if n_motors is None else n_motors,
                    n_task=prior.n_task if n_task is None else n_task,
                )
        except ValueError as error:
            raise ValueError(f"{prefix}: {error}") from error
        return prior
