"""Poses, quaternions and the paper's pose delta (pure NumPy).

Recommended import::

    from ijpf_drake.core import pose

A *pose* is a 7-vector ``[x, y, z, qw, qx, qy, qz]``: the position of the
point of manipulation (POM) in metres and its orientation as a unit
quaternion, scalar first (Hamilton convention, ``q = qw + qx i + qy j + qz k``,
``i j = k``), both in the camera frame. ``R(q)`` below is the rotation matrix
of ``q``, which maps object-frame vectors to camera-frame vectors.

Task spaces
    The inverse Jacobian maps a task-space delta to motor deltas. Two task
    spaces exist, named in :data:`TASK_SPACE_DIMENSIONS`:

    * ``"position"`` (d = 3): the position change, metres;
    * ``"pose"`` (d = 6): the position change followed by a rotation vector,
      radians.

The pose delta (:func:`pose_delta`, paper Section III-B)
    Position part: ``current[:3] - previous[:3]``.

    Rotation part (task space ``"pose"`` only): the rotation vector (unit axis
    times angle, angle in ``[0, pi]``) of the quaternion
    ``q_previous * conj(q_current)``, as the paper prescribes. Its rotation
    matrix is ``R(q_previous) R(q_current)^T``. If the object turned by the
    camera-frame rotation ``dR`` between the samples, so that
    ``R(q_current) = dR R(q_previous)``, then
    ``R(q_previous) R(q_current)^T = dR^T``: the rotation part is the rotation
    vector of ``dR^T``, that is **minus** the camera-frame rotation vector of
    the change. A turn of +0.01 rad about the camera z axis gives
    ``[0, 0, -0.01]``. The sign is the paper's; an inverse Jacobian learnt and
    used with this same function is consistent whatever the sign.

    ``q`` and ``-q`` are the same orientation; the shortest arc is taken, so
    the result does not depend on the signs of the two quaternions.

Functions
    * :func:`task_space_dimension` -- d for a task-space name.
    * :func:`validate_pose`, :func:`validate_poses` -- checked float64 copies.
    * :func:`quaternion_multiply`, :func:`quaternion_conjugate`,
      :func:`quaternion_to_rotation_vector`,
      :func:`rotation_vector_to_quaternion` -- broadcast over leading axes
      (``(..., 4)`` and ``(..., 3)`` arrays).
    * :func:`pose_delta` for one pair of poses, :func:`poses_delta` for a batch.
    * :func:`average_poses` -- the mean of a few poses of an object at rest.
"""

from __future__ import annotations

import numpy as np

TASK_SPACE_DIMENSIONS: dict[str, int] = {"position": 3, "pose": 6}
"""Task-space name -> dimension d of the task-space delta."""

_SMALL_ANGLE = 1e-4
"""Below this (half-angle tangent, or angle in radians) the Taylor series is used.

The series are accurate to O(x^4) ~ 1e-16 there, and avoid 0/0."""


def task_space_dimension(name: str) -> int:
    """Return the dimension d of the task space called ``name``.

    Args:
        name: ``"position"`` (3) or ``"pose"`` (6).

    Raises:
        ValueError: ``name`` is not a known task space.
    """
    if not isinstance(name, str) or name not in TASK_SPACE_DIMENSIONS:
        raise ValueError(
            f"unknown task space {name!r}; expected one of {sorted(TASK_SPACE_DIMENSIONS)!r}"
        )
    return TASK_SPACE_DIMENSIONS[name]


def _as_float_array(value, *, name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers, got {value!r}") from error
    return array


def validate_poses(poses, *, name: str = "poses", tolerance: float = 1e-6) -> np.ndarray:
    """Check a batch of poses and return it as a float64 ``(n, 7)`` copy.

    Args:
        poses: array-like of shape ``(n, 7)``, rows ``[x, y, z, qw, qx, qy, qz]``.
        name: what to call the argument in error messages.
        tolerance: largest accepted ``| |q| - 1 |`` for each quaternion.

    Returns:
        A new float64 array, not renormalised.

    Raises:
        ValueError: wrong shape, a non-finite entry, or a quaternion whose norm
            is more than ``tolerance`` away from 1 (the message names the row).
    """
    array = _as_float_array(poses, name=name)
    if array.ndim != 2 or array.shape[1] != 7:
        raise ValueError(
            f"{name} must have shape (n, 7) as rows [x, y, z, qw, qx, qy, qz], "
            f"got shape {array.shape!r}"
        )
    _check_finite_and_unit(array, name=name, tolerance=tolerance)
    return array


def validate_pose(pose, *, name: str = "pose", tolerance: float = 1e-6) -> np.ndarray:
    """Check one pose and return it as a float64 ``(7,)`` copy.

    Args:
        pose: array-like ``[x, y, z, qw, qx, qy, qz]`` (metres, unit quaternion).
        name: what to call the argument in error messages.
        tolerance: largest accepted ``| |q| - 1 |``.

    Returns:
        A new float64 array, not renormalised.

    Raises:
        ValueError: shape other than ``(7,)``, a NaN or infinite entry, or a
            quaternion norm more than ``tolerance`` away from 1.
    """
    array = _as_float_array(pose, name=name)
    if array.shape != (7,):
        raise ValueError(
            f"{name} must have shape (7,) as [x, y, z, qw, qx, qy, qz], got shape {array.shape!r}"
        )
    _check_finite_and_unit(array[np.newaxis], name=name, tolerance=tolerance)
    return array


def _check_finite_and_unit(array: np.ndarray, *, name: str, tolerance: float) -> None:
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be finite and >= 0, got {tolerance!r}")
    finite = np.isfinite(array).all(axis=1)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        where = f" (row {row})" if array.shape[0] > 1 else ""
        raise ValueError(f"{name}{where} has non-finite entries: {array[row].tolist()!r}")
    norms = np.linalg.norm(array[:, 3:], axis=1)
    off = np.abs(norms - 1.0) > tolerance
    if off.any():
        row = int(np.flatnonzero(off)[0])
        where = f" (row {row})" if array.shape[0] > 1 else ""
        raise ValueError(
            f"{name}{where} quaternion {array[row, 3:].tolist()!r} has norm {float(norms[row])!r}; "
            f"expected a unit quaternion (norm within {tolerance!r} of 1)"
        )


def _as_vectors(value, *, name: str, size: int) -> np.ndarray:
    array = _as_float_array(value, name=name)
    if array.ndim == 0 or array.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got shape {array.shape!r}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} has non-finite entries: {array.tolist()!r}")
    return array


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of scalar-first quaternions.

    ``R(a * b) = R(a) R(b)``. Inputs of shape ``(..., 4)`` broadcast against
    each other; they need not be unit quaternions.

    Raises:
        ValueError: a last axis other than 4, or non-finite entries.
    """
    a = _as_vectors(a, name="a", size=4)
    b = _as_vectors(b, name="b", size=4)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_conjugate(q) -> np.ndarray:
    """Conjugate ``[qw, -qx, -qy, -qz]``; for a unit quaternion, its inverse.

    Raises:
        ValueError: a last axis other than 4, or non-finite entries.
    """
    q = _as_vectors(q, name="q", size=4)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quaternion_to_rotation_vector(q) -> np.ndarray:
    """Rotation vector (unit axis times angle, angle in ``[0, pi]``) of ``q``.

    The shortest arc: ``q`` and ``-q`` give the same result (at exactly half a
    turn, ``qw == 0``, the sign making the first non-zero of ``qx, qy, qz``
    positive is used). The result does
    not depend on the norm of ``q`` (any non-zero quaternion is accepted and
    treated as ``q / |q|``). Accurate near the identity: for a small angle the
    result is ``2 v / w`` corrected to fourth order, with no 0/0.

    Args:
        q: shape ``(..., 4)``, scalar first.

    Returns:
        Shape ``(..., 3)``, radians.

    Raises:
        ValueError: wrong last axis, non-finite entries, or a zero quaternion.
    """
    q = _as_vectors(q, name="q", size=4)
    norms = np.linalg.norm(q, axis=-1)
    if (norms == 0).any():
        raise ValueError(f"q must be non-zero to define a rotation, got {q.tolist()!r}")
    # Shortest arc: make the scalar part non-negative. At exactly half a turn
    # (w == 0) q and -q are both angle pi; make the first non-zero vector
    # component positive so that the result still does not depend on the sign.
    vector_part = q[..., 1:]
    first_nonzero = np.take_along_axis(
        vector_part, np.argmax(vector_part != 0, axis=-1)[..., np.newaxis], axis=-1
    )[..., 0]
    sign = np.where(q[..., 0] != 0, np.sign(q[..., 0]), np.sign(first_nonzero))
    q = q * sign[..., np.newaxis]
    w = q[..., 0]
    vector = q[..., 1:]
    vector_norm = np.linalg.norm(vector, axis=-1)
    small = vector_norm < _SMALL_ANGLE * w
    # Evaluate each branch only where it is used (no 0/0, no overflow).
    safe_w = np.where(small, w, 1.0)
    safe_norm = np.where(small, 1.0, vector_norm)
    exact = 2.0 * np.arctan2(vector_norm, w) / safe_norm
    series = (2.0 / safe_w) * (1.0 - (vector_norm / safe_w) ** 2 / 3.0)
    scale = np.where(small, series, exact)
    return vector * scale[..., np.newaxis]


def rotation_vector_to_quaternion(rotation_vector) -> np.ndarray:
    """Unit quaternion (scalar first) of a rotation vector (axis times angle).

    Inverse of :func:`quaternion_to_rotation_vector` for angles below pi; the
    returned quaternion has ``qw >= 0`` for angles up to pi. Small angles use
    a Taylor series (no 0/0).

    Args:
        rotation_vector: shape ``(..., 3)``, radians.

    Returns:
        Shape ``(..., 4)``.

    Raises:
        ValueError: wrong last axis or non-finite entries.
    """
    vector = _as_vectors(rotation_vector, name="rotation_vector", size=3)
    angle = np.linalg.norm(vector, axis=-1)
    small = angle < _SMALL_ANGLE
    exact = np.sin(0.5 * angle) / np.where(small, 1.0, angle)
    series = 0.5 - angle**2 / 48.0
    scale = np.where(small, series, exact)
    return np.concatenate(
        [np.cos(0.5 * angle)[..., np.newaxis], vector * scale[..., np.newaxis]], axis=-1
    )


def poses_delta(
    previous_batch, current_batch, *, task_space: str = "position", tolerance: float = 1e-6
) -> np.ndarray:
    """Pose deltas of a batch: row ``i`` is ``pose_delta(previous[i], current[i])``.

    Args:
        previous_batch: ``(n, 7)`` poses sampled before each move.
        current_batch: ``(n, 7)`` poses sampled after each move.
        task_space: ``"position"`` or ``"pose"``.
        tolerance: quaternion-norm tolerance passed to :func:`validate_poses`.

    Returns:
        ``(n, d)`` float64: position change (metres), then for ``"pose"`` the
        rotation vector of ``q_previous * conj(q_current)`` (radians; see the
        module docstring for its meaning and sign).

    Raises:
        ValueError: unknown task space, bad poses, or batches of different
            lengths.
    """
    dimension = task_space_dimension(task_space)
    previous = validate_poses(previous_batch, name="previous_batch", tolerance=tolerance)
    current = validate_poses(current_batch, name="current_batch", tolerance=tolerance)
    if previous.shape != current.shape:
        raise ValueError(
            f"previous_batch has shape {previous.shape!r} but current_batch has shape "
            f"{current.shape!r}; expected the same number of poses"
        )
    position_change = current[:, :3] - previous[:, :3]
    if dimension == 3:
        return position_change
    rotation = quaternion_multiply(previous[:, 3:], quaternion_conjugate(current[:, 3:]))
    return np.concatenate([position_change, quaternion_to_rotation_vector(rotation)], axis=1)


def pose_delta(
    previous, current, *, task_space: str = "position", tolerance: float = 1e-6
) -> np.ndarray:
    """The paper's pose delta chi_delta between two poses (Section III-B).

    Args:
        previous: pose ``[x, y, z, qw, qx, qy, qz]`` sampled before the move.
        current: pose sampled after the move.
        task_space: ``"position"`` (d = 3) or ``"pose"`` (d = 6).
        tolerance: quaternion-norm tolerance passed to :func:`validate_pose`.

    Returns:
        ``(d,)`` float64. ``[:3]`` is ``current[:3] - previous[:3]`` (metres).
        For ``"pose"``, ``[3:]`` is the rotation vector of
        ``q_previous * conj(q_current)``, whose rotation matrix is
        ``R(q_previous) R(q_current)^T = dR^T`` where ``dR`` is the
        camera-frame rotation from the previous to the current orientation:
        minus the camera-frame rotation vector of the change (radians).

    Raises:
        ValueError: unknown task space, or either pose invalid (see
            :func:`validate_pose`).
    """
    task_space_dimension(task_space)
    previous = validate_pose(previous, name="previous", tolerance=tolerance)
    current = validate_pose(current, name="current", tolerance=tolerance)
    return poses_delta(
        previous[np.newaxis], current[np.newaxis], task_space=task_space, tolerance=tolerance
    )[0]


def average_poses(poses) -> np.ndarray:
    """The mean of (k, 7) poses ``[x, y, z, qw, qx, qy, qz]``.

    Positions are averaged; the quaternions are put on the first one's side
    (``q`` and ``-q`` are the same rotation), averaged and normalised, which
    is the rotation average to second order for the small spreads of a POM
    at rest.
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 7 or poses.shape[0] < 1:
        raise ValueError(f"poses must have shape (k, 7) with k >= 1, got {poses.shape!r}")
    quaternions = poses[:, 3:].copy()
    quaternions[quaternions @ quaternions[0] < 0.0] *= -1.0
    mean = quaternions.mean(axis=0)
    return np.concatenate([poses[:, :3].mean(axis=0), mean / np.linalg.norm(mean)])
