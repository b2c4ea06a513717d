"""Quasi-static hand-object systems of the Model O and their Jacobians (batched NumPy).

Recommended use::

    from ijpf_drake.prior_sampling.hand_model import LoadModelOHandModel
    from ijpf_drake.prior_sampling.quasi_static import (
        QuasiStaticConfig, sample_systems, implicit_jacobians, finite_difference_jacobians)

    model = LoadModelOHandModel()
    systems = sample_systems(model, config=QuasiStaticConfig(), n=1000,
                             rng=np.random.default_rng(0))
    J = implicit_jacobians(model, systems)          # (n, 6, 3): d pose / d motor
    J_fd = finite_difference_jacobians(model, systems, perturbation=0.00025)

The model (paper Sec. III-C, with the statics of the published energy-based
Model O simulator, all numbers read from the plant by
:mod:`ijpf_drake.prior_sampling.hand_model`):

* Each finger ``f`` has joint angles ``q_f = (q_1, q_2)``, torsion springs
  ``1/2 k_j (q_j - q_j0)^2`` and a tendon of tension
  ``t_f = k_eff (r_m theta_f - r_1 q_1 - r_2 q_2)`` (taut), where ``theta_f``
  is the motor goal and ``k_eff`` is the tendon in series with the servo's
  position gain (:attr:`HandModel.effective_tendon_stiffness`).
* The object is held rigidly between three fingertip contact points, material
  points on the pads' grasp side (sticking contact): the three
  fingertip-to-fingertip distances ``d_k`` stay at their sampled values,
  closure constraints ``c_k(q) = d_k(q) - d_k0 = 0`` with Lagrange
  multipliers ``lambda_k`` (the internal forces along the three sides of the
  contact triangle, N; negative = compression). A finite
  ``contact_stiffness`` makes them compliant: ``c_k = lambda_k / k_c``.
* A joint may rest on its lower stop: it is then held (an equality
  ``dq_j = 0``) and the stop's reaction ``tau_j >= 0`` enters the balance.
* Equilibrium (stationarity of the Lagrangian):
  ``K (q - q0) - R^T t(q, theta) + C(q)^T lambda - tau_stop = 0``, ``c(q) = 0``.

Sampling (:func:`sample_systems`): every joint angle uniform in its range
(with probability ``stop_probability`` exactly on its lower stop, with a
stop reaction uniform in ``[0, max_stop_torque]``), a contact point uniform
along each pad, then the tensions and internal forces that make this
configuration an equilibrium are solved for (a 6 x 6 linear system), and the
motor goals follow from the tendon law. A sample is kept when it is a
plausible grasp: tensions within ``tension_range``, every internal force
compressive, motor goals within the servo's limits, the fingertips in front of
the camera and at least ``min_fingertip_distance`` apart. The POM is a point
uniform within the palm camera's view (a pixel uniform over the image, the
depth uniform in ``pom_depth_range``), rigidly attached to the contact
triangle.

Derivatives of the POM pose with respect to the motor goals, as ``(n, 6, 3)``
Jacobians whose rows are the position change (m/rad) and the rotation part of
:func:`ijpf_drake.core.pose.pose_delta` (minus the camera-frame rotation
vector, rad/rad):

* :func:`finite_difference_jacobians` -- the paper's procedure: move each
  motor by ``+/- perturbation``, solve the new equilibrium by Newton's method
  (active stops kept), fit the rigid motion of the contact triangle (Kabsch),
  and divide the :func:`~ijpf_drake.core.pose.poses_delta` by ``2 h``.
* :func:`implicit_jacobians` -- exact: the implicit-function theorem on the
  equilibrium (the KKT matrix ``[[H, C^T], [C, -I/k_c]]``), then the
  least-squares rigid velocity of the triangle. Agrees with the finite
  differences to O(h^2).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ijpf_drake.core.pose import poses_delta
from ijpf_drake.prior_sampling.hand_model import (
    HandModel,
    fingertip_positions_and_jacobians,
    pad_points,
)

PAIRS = ((0, 1), (0, 2), (1, 2))
"""The fingertip pairs of the three closure constraints."""


def _default_depth_range() -> tuple[float, float]:
    """The POM depth range: the objects' tag faces (parameters module) +/- 15 mm."""
    from ijpf_drake.sim.model_o_parameters import MODEL_O, OBJECTS

    camera_height = MODEL_O.camera.position_in_palm[2]
    depths = [spec.grasp_height + spec.tag_face_z - camera_height for spec in OBJECTS]
    return (max(0.01, min(depths) - 0.015), max(depths) + 0.015)


@dataclasses.dataclass(frozen=True)
class QuasiStaticConfig:
    """How hand-object systems are sampled (see the module docstring).

    Args:
        stop_probability: chance that a joint rests exactly on its lower stop.
        max_stop_torque: largest sampled stop reaction (N m).
        pad_coordinate_range: contact position along each pad, as a fraction of
            its half-length from the middle (within ``[-1, 1]``).
        tension_range: accepted tendon tensions (N).
        min_fingertip_distance: smallest accepted fingertip-to-fingertip
            distance (m): an object fits between them.
        min_fingertip_depth: fingertips at least this far in front of the camera (m).
        pom_depth_range: the POM's depth in the camera frame (m); None: the
            objects' tag faces +/- 15 mm (from the parameters module).
        contact_stiffness: closure stiffness k_c (N/m); ``math.inf`` is the
            paper's rigid object (fingertip distances exactly constant).
    """

    stop_probability: float = 0.25
    max_stop_torque: float = 0.1
    pad_coordinate_range: tuple[float, float] = (-0.8, 0.8)
    tension_range: tuple[float, float] = (2.0, 80.0)
    min_fingertip_distance: float = 0.015
    min_fingertip_depth: float = 0.01
    pom_depth_range: tuple[float, float] | None = None
    contact_stiffness: float = math.inf

    def __post_init__(self) -> None:
        if not 0.0 <= self.stop_probability < 1.0:
            raise ValueError(
                f"stop_probability must be in [0, 1), got {self.stop_probability!r}")
        if not self.max_stop_torque >= 0.0:
            raise ValueError(f"max_stop_torque must be >= 0 (N m), got {self.max_stop_torque!r}")
        low, high = self.pad_coordinate_range
        if not -1.0 <= low <= high <= 1.0:
            raise ValueError(
                "pad_coordinate_range must be (low, high) with -1 <= low <= high <= 1, "
                f"got {self.pad_coordinate_range!r}")
        low, high = self.tension_range
        if not 0.0 <= low < high:
            raise ValueError(
                f"tension_range must be (low, high) with 0 <= low < high (N), "
                f"got {self.tension_range!r}")
        if not self.min_fingertip_distance > 0.0:
            raise ValueError(
                f"min_fingertip_distance must be > 0 (m), got {self.min_fingertip_distance!r}")
        if self.pom_depth_range is not None:
            low, high = self.pom_depth_range
            if not 0.0 < low < high:
                raise ValueError(
                    f"pom_depth_range must be (low, high) with 0 < low < high (m), "
                    f"got {self.pom_depth_range!r}")
        if not self.contact_stiffness > 0.0:
            raise ValueError(
                f"contact_stiffness must be > 0 (N/m) or math.inf, got {self.contact_stiffness!r}")

    def depth_range(self) -> tuple[float, float]:
        """The POM depth range in use (m)."""
        if self.pom_depth_range is not None:
            return tuple(self.pom_depth_range)
        return _default_depth_range()


@dataclasses.dataclass
class HandObjectSystems:
    """A batch of ``n`` sampled equilibria (see :func:`sample_systems`).

    Args:
        joint_angles: ``(n, 3, 2)`` (rad).
        locked: ``(n, 3, 2)`` bool: joints held on their lower stop.
        contact_points: ``(n, 3, 3)`` material points in the distal bodies (m).
        distances: ``(n, 3)`` the fixed fingertip distances of :data:`PAIRS` (m).
        motor_goals: ``(n, 3)`` (rad).
        tensions: ``(n, 3)`` (N).
        internal_forces: ``(n, 3)`` the multipliers lambda (N, < 0 compression).
        pom_position: ``(n, 3)`` the POM in the camera frame (m).
    """

    joint_angles: np.ndarray
    locked: np.ndarray
    contact_points: np.ndarray
    distances: np.ndarray
    motor_goals: np.ndarray
    tensions: np.ndarray
    internal_forces: np.ndarray
    pom_position: np.ndarray

    def __len__(self) -> int:
        return int(self.joint_angles.shape[0])

    def select(self, mask) -> HandObjectSystems:
        """The systems where ``mask`` is true (or at the given indices)."""
        return HandObjectSystems(
            **{field.name: getattr(self, field.name)[mask] for field in dataclasses.fields(self)})

    @staticmethod
    def concatenate(parts) -> HandObjectSystems:
        """One batch from several."""
        return HandObjectSystems(**{
            field.name: np.concatenate([getattr(part, field.name) for part in parts])
            for field in dataclasses.fields(HandObjectSystems)})


def _closure(p: np.ndarray, J: np.ndarray, H: np.ndarray | None):
    """Distances of :data:`PAIRS`, their gradient ``(n, 3, 6)`` and Hessians ``(n, 3, 6, 6)``."""
    n = p.shape[0]
    distances = np.empty((n, 3))
    gradient = np.zeros((n, 3, 6))
    hessian = np.zeros((n, 3, 6, 6)) if H is not None else None
    for k, (i, j) in enumerate(PAIRS):
        difference = p[:, i] - p[:, j]
        d = np.linalg.norm(difference, axis=1)
        u = difference / d[:, None]
        distances[:, k] = d
        # d(d) = u . (J_i dq_i - J_j dq_j)
        gi = np.einsum("na,nak->nk", u, J[:, i])
        gj = -np.einsum("na,nak->nk", u, J[:, j])
        gradient[:, k, 2 * i:2 * i + 2] = gi
        gradient[:, k, 2 * j:2 * j + 2] = gj
        if H is not None:
            # Hessian of |x| is (I - u u^T) / d; x = p_i - p_j.
            D = np.zeros((n, 3, 6))
            D[:, :, 2 * i:2 * i + 2] = J[:, i]
            D[:, :, 2 * j:2 * j + 2] = -J[:, j]
            projector = (np.eye(3) - u[:, :, None] * u[:, None, :]) / d[:, None, None]
            block = np.einsum("nak,nab,nbl->nkl", D, projector, D)
            block[:, 2 * i:2 * i + 2, 2 * i:2 * i + 2] += np.einsum("na,nakl->nkl", u, H[:, i])
            block[:, 2 * j:2 * j + 2, 2 * j:2 * j + 2] -= np.einsum("na,nakl->nkl", u, H[:, j])
            hessian[:, k] = block
    return distances, gradient, hessian


def _tendon_matrix(model: HandModel) -> np.ndarray:
    """``R`` (3, 6): tendon excursion per joint angle, block-diagonal ``[r_1, r_2]``."""
    R = np.zeros((3, 6))
    for f in range(3):
        R[f, 2 * f:2 * f + 2] = model.tendon_joint_radii[f]
    return R


def _triangle_frame(p: np.ndarray):
    """Centroid ``(n, 3)``, arms ``(n, 3, 3)`` and the arm inertia ``(n, 3, 3)`` of a triangle."""
    centroid = p.mean(axis=1)
    arms = p - centroid[:, None, :]
    squared = np.einsum("nia,nia->n", arms, arms)
    inertia = squared[:, None, None] * np.eye(3) - np.einsum("nia,nib->nab", arms, arms)
    return centroid, arms, inertia


def sample_systems(
    model: HandModel, *, config: QuasiStaticConfig, n: int, rng: np.random.Generator,
    max_rounds: int = 1000,
) -> tuple[HandObjectSystems, int]:
    """Draws ``n`` plausible hand-object equilibria (see the module docstring).

    Args:
        model: the hand.
        config: the sampling configuration.
        n: how many to keep (>= 1).
        rng: the generator (every draw comes from it).
        max_rounds: give up after this many candidate batches.

    Returns:
        ``(systems, n_candidates)``: the kept systems and how many candidates
        were drawn to find them.

    Raises:
        ValueError: ``n < 1``, or fewer than ``n`` plausible systems in
            ``max_rounds`` batches (a configuration that accepts nothing).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    kept = []
    count = 0
    candidates = 0
    batch = max(64, int(1.5 * n))
    for _ in range(max_rounds):
        systems = _candidate_systems(model, config=config, n=batch, rng=rng)
        candidates += batch
        kept.append(systems)
        count += len(systems)
        if count >= n:
            return HandObjectSystems.concatenate(kept).select(slice(0, n)), candidates
        rate = max(count / candidates, 0.01)
        batch = int(min(max(64, 1.2 * (n - count) / rate), 200_000))
    raise ValueError(
        f"only {count!r} of {n!r} sampled hand-object systems were plausible after "
        f"{candidates!r} candidates; expected a configuration that accepts some: {config!r}")


def _candidate_systems(model: HandModel, *, config: QuasiStaticConfig, n: int,
                       rng: np.random.Generator) -> HandObjectSystems:
    lower, upper = model.lower, model.upper
    q = lower + (upper - lower) * rng.random((n, 3, 2))
    locked = rng.random((n, 3, 2)) < config.stop_probability
    q = np.where(locked, lower, q)
    stop_torque = np.where(locked, config.max_stop_torque * rng.random((n, 3, 2)), 0.0)
    low, high = config.pad_coordinate_range
    points = pad_points(model, low + (high - low) * rng.random((n, 3)))
    # The POM: a pixel uniform over the image, a depth uniform in the range.
    from ijpf_drake.sim.model_o_parameters import MODEL_O

    camera = MODEL_O.camera
    pixel = rng.random((n, 2)) * np.array([camera.width, camera.height])
    depth_low, depth_high = config.depth_range()
    depth = depth_low + (depth_high - depth_low) * rng.random(n)
    pom = np.stack([(pixel[:, 0] - camera.cx) / camera.fx * depth,
                    (pixel[:, 1] - camera.cy) / camera.fy * depth, depth], axis=1)

    p, J, _ = fingertip_positions_and_jacobians(model, q, points, second=False)
    distances, gradient, _ = _closure(p, J, None)
    R = _tendon_matrix(model)
    K = model.spring_stiffness.reshape(6)
    spring = K * (q.reshape(n, 6) - model.spring_nominal.reshape(6))
    # K (q - q0) - R^T t + C^T lambda - tau_stop = 0: solve for (t, lambda).
    A = np.concatenate([np.broadcast_to(-R.T, (n, 6, 3)), np.swapaxes(gradient, 1, 2)], axis=2)
    rhs = stop_torque.reshape(n, 6) - spring
    determinant = np.linalg.det(A)
    scale = np.prod(np.linalg.norm(A, axis=1), axis=1)
    solvable = np.abs(determinant) > 1e-9 * scale
    A[~solvable] = np.eye(6)
    solution = np.linalg.solve(A, rhs[:, :, None])[:, :, 0]
    tensions = solution[:, :3]
    internal = solution[:, 3:]
    k_eff = model.effective_tendon_stiffness
    excursion = np.einsum("fk,nk->nf", R, q.reshape(n, 6))
    goals = (excursion + tensions / k_eff) / model.tendon_motor_radius
    centroid, _, inertia = _triangle_frame(p)
    eigen = np.linalg.eigvalsh(inertia)[:, 0]
    t_low, t_high = config.tension_range
    keep = (
        solvable
        & np.all((tensions >= t_low) & (tensions <= t_high), axis=1)
        & np.all(internal < 0.0, axis=1)
        & np.all((goals >= model.motor_lower) & (goals <= model.motor_upper), axis=1)
        & np.all(p[:, :, 2] >= config.min_fingertip_depth, axis=1)
        & np.all(distances >= config.min_fingertip_distance, axis=1)
        & (eigen > (0.2 * config.min_fingertip_distance) ** 2)
    )
    if math.isfinite(config.contact_stiffness):
        # The sampled distances are the loaded ones; the closure rests at
        # d0 = d - lambda / k_c so that c(q) = lambda / k_c holds.
        distances = distances - internal / config.contact_stiffness
    return HandObjectSystems(
        joint_angles=q[keep], locked=locked[keep], contact_points=points[keep],
        distances=distances[keep], motor_goals=goals[keep], tensions=tensions[keep],
        internal_forces=internal[keep], pom_position=pom[keep])


def _kkt(model: HandModel, systems: HandObjectSystems, q: np.ndarray, internal: np.ndarray,
         goals: np.ndarray, contact_stiffness: float):
    """Residual ``(n, 9)`` and KKT matrix ``(n, 9, 9)`` of the equilibrium, stops held."""
    n = q.shape[0]
    p, J, H = fingertip_positions_and_jacobians(model, q, systems.contact_points)
    distances, gradient, hessian = _closure(p, J, H)
    R = _tendon_matrix(model)
    k_eff = model.effective_tendon_stiffness
    flat = q.reshape(n, 6)
    tension = k_eff * (model.tendon_motor_radius * goals - flat @ R.T)
    compliance = 0.0 if math.isinf(contact_stiffness) else 1.0 / contact_stiffness
    K = model.spring_stiffness.reshape(6)
    residual = np.empty((n, 9))
    residual[:, :6] = (K * (flat - model.spring_nominal.reshape(6)) - tension @ R
                       + np.einsum("nk,nkj->nj", internal, gradient))
    residual[:, 6:] = distances - systems.distances - compliance * internal
    matrix = np.zeros((n, 9, 9))
    matrix[:, :6, :6] = (np.diag(K) + (R.T * k_eff) @ R
                         + np.einsum("nk,nkij->nij", internal, hessian))
    matrix[:, :6, 6:] = np.swapaxes(gradient, 1, 2)
    matrix[:, 6:, :6] = gradient
    matrix[:, 6:, 6:] = -compliance * np.eye(3)
    # Held joints: their row and column become the identity (dq_j = 0).
    held = systems.locked.reshape(n, 6)
    rows, joints = np.nonzero(held)
    matrix[rows, joints, :] = 0.0
    matrix[rows, :, joints] = 0.0
    matrix[rows, joints, joints] = 1.0
    residual[rows, joints] = 0.0
    return residual, matrix, p, J


def solve_equilibrium(model: HandModel, systems: HandObjectSystems, goals: np.ndarray, *,
                      contact_stiffness: float = math.inf, iterations: int = 8,
                      tolerance: float = 1e-12):
    """Newton's method for the equilibrium at motor goals ``goals`` ``(n, 3)``.

    Starts from the systems' own configuration; joints on their stop stay there.

    Returns:
        ``(joint_angles (n, 3, 2), internal_forces (n, 3), residual_norm (n,))``.
    """
    n = len(systems)
    q = systems.joint_angles.copy()
    internal = systems.internal_forces.copy()
    for _ in range(iterations):
        residual, matrix, _, _ = _kkt(model, systems, q, internal, goals, contact_stiffness)
        norm = np.linalg.norm(residual, axis=1)
        if np.all(norm < tolerance):
            break
        step = np.linalg.solve(matrix, -residual[:, :, None])[:, :, 0]
        q = q + step[:, :6].reshape(n, 3, 2)
        internal = internal + step[:, 6:]
    residual, _, _, _ = _kkt(model, systems, q, internal, goals, contact_stiffness)
    return q, internal, np.linalg.norm(residual, axis=1)


def _rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """``(n, 4)`` unit quaternions ``[w, x, y, z]`` of ``(n, 3, 3)`` rotations (w >= 0)."""
    n = R.shape[0]
    trace = np.trace(R, axis1=1, axis2=2)
    quaternion = np.empty((n, 4))
    # Shepperd's method: pick the largest of w, x, y, z for stability.
    candidates = np.stack([trace, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    choice = np.argmax(candidates, axis=1)
    for index in range(4):
        rows = choice == index
        M = R[rows]
        if index == 0:
            s = 2.0 * np.sqrt(1.0 + trace[rows])
            quaternion[rows] = np.stack([
                0.25 * s, (M[:, 2, 1] - M[:, 1, 2]) / s, (M[:, 0, 2] - M[:, 2, 0]) / s,
                (M[:, 1, 0] - M[:, 0, 1]) / s], axis=1)
        else:
            i = index - 1
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(1.0 + M[:, i, i] - M[:, j, j] - M[:, k, k])
            values = np.empty((M.shape[0], 4))
            values[:, 0] = (M[:, k, j] - M[:, j, k]) / s
            values[:, 1 + i] = 0.25 * s
            values[:, 1 + j] = (M[:, j, i] + M[:, i, j]) / s
            values[:, 1 + k] = (M[:, k, i] + M[:, i, k]) / s
            quaternion[rows] = values
    quaternion *= np.where(quaternion[:, :1] < 0.0, -1.0, 1.0)
    return quaternion / np.linalg.norm(quaternion, axis=1, keepdims=True)


def pom_poses(systems: HandObjectSystems, reference_points: np.ndarray,
              points: np.ndarray) -> np.ndarray:
    """POM poses ``(n, 7)`` after the contact points moved to ``points`` (camera frame).

    The object's motion is the least-squares rigid motion (Kabsch) of the
    contact triangle from ``reference_points`` (the sampled configuration,
    ``(n, 3, 3)``) to ``points``; the POM orientation is that rotation
    (identity at the sampled pose).
    """
    from_centroid, from_arms, _ = _triangle_frame(reference_points)
    to_centroid, to_arms, _ = _triangle_frame(points)
    covariance = np.einsum("nia,nib->nab", from_arms, to_arms)
    U, _, Vt = np.linalg.svd(covariance)
    V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
    D = np.zeros_like(covariance)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = np.sign(np.linalg.det(V @ Ut))
    rotation = V @ D @ Ut
    position = to_centroid + np.einsum("nab,nb->na", rotation,
                                       systems.pom_position - from_centroid)
    return np.concatenate([position, _rotation_to_quaternion(rotation)], axis=1)


def fingertip_points(model: HandModel, systems: HandObjectSystems,
                     joint_angles: np.ndarray | None = None) -> np.ndarray:
    """The contact points ``(n, 3, 3)`` in the camera frame (at the sampled angles by default)."""
    q = systems.joint_angles if joint_angles is None else joint_angles
    p, _, _ = fingertip_positions_and_jacobians(model, q, systems.contact_points, second=False)
    return p


def finite_difference_jacobians(model: HandModel, systems: HandObjectSystems, *,
                                perturbation: float, contact_stiffness: float = math.inf,
                                max_residual: float = 1e-9):
    """The paper's central differences: ``(n, 6, 3)`` d pose_delta / d motor goal.

    Each motor goal is moved by ``+/- perturbation`` (rad), the equilibrium
    solved by Newton's method, and the POM ``poses_delta(minus, plus) / (2 h)``
    taken as that motor's column.

    Returns:
        ``(jacobians, converged)``: ``converged`` ``(n,)`` is False where a
        Newton solve did not reach ``max_residual``.

    Raises:
        ValueError: ``perturbation`` not a finite number > 0.
    """
    check_perturbation(perturbation)
    n = len(systems)
    reference = fingertip_points(model, systems)
    jacobians = np.empty((n, 6, 3))
    converged = np.ones(n, dtype=bool)
    for motor in range(3):
        poses = []
        for sign in (-1.0, 1.0):
            goals = systems.motor_goals.copy()
            goals[:, motor] += sign * perturbation
            q, _, residual = solve_equilibrium(model, systems, goals,
                                               contact_stiffness=contact_stiffness)
            converged &= residual < max_residual
            poses.append(pom_poses(systems, reference, fingertip_points(model, systems, q)))
        jacobians[:, :, motor] = poses_delta(poses[0], poses[1], task_space="pose") / (
            2.0 * perturbation)
    return jacobians, converged


def implicit_jacobians(model: HandModel, systems: HandObjectSystems, *,
                       contact_stiffness: float = math.inf) -> np.ndarray:
    """Exact ``(n, 6, 3)`` d pose_delta / d motor goal by the implicit-function theorem."""
    n = len(systems)
    _, matrix, p, J = _kkt(model, systems, systems.joint_angles, systems.internal_forces,
                           systems.motor_goals, contact_stiffness)
    R = _tendon_matrix(model)
    # d residual / d theta = -R^T k_eff r_m (columns per motor).
    forcing = np.zeros((n, 9, 3))
    forcing[:, :6, :] = -(R.T * (model.effective_tendon_stiffness * model.tendon_motor_radius))
    held = systems.locked.reshape(n, 6)
    forcing[:, :6, :] *= ~held[:, :, None]
    derivative = np.linalg.solve(matrix, -forcing)[:, :6, :]          # dq / dtheta
    velocity = np.einsum("nfak,nfkm->nfam", J,
                         derivative.reshape(n, 3, 2, 3))               # dp_f / dtheta
    centroid, arms, inertia = _triangle_frame(p)
    mean_velocity = velocity.mean(axis=1)                               # (n, 3, 3)
    moment = np.cross(arms[:, :, :, None], velocity, axis=2).sum(axis=1)
    omega = np.linalg.solve(inertia, moment)                            # (n, 3, 3)
    offset = systems.pom_position - centroid
    position = mean_velocity + np.cross(omega, offset[:, :, None], axis=1)
    return np.concatenate([position, -omega], axis=1)


def check_perturbation(perturbation) -> float:
    """The finite-difference step as a float, or ValueError unless finite and > 0 (rad)."""
    if (isinstance(perturbation, bool)
            or not isinstance(perturbation, (int, float, np.floating, np.integer))
            or not math.isfinite(perturbation) or perturbation <= 0):
        raise ValueError(
            f"perturbation must be a finite number > 0 (rad), got {perturbation!r}")
    return float(perturbation)
