"""Jacobians of the quasi-static hand-object systems: d POM pose / d motor goal.

Recommended use::

    from ijpf_drake.prior_sampling.quasi_static import QuasiStaticConfig, sample_systems
    from ijpf_drake.prior_sampling.quasi_static_jacobians import (
        finite_difference_jacobians, implicit_jacobians)

    config = QuasiStaticConfig()
    systems = sample_systems(model, config=config, n=1000, rng=np.random.default_rng(0))
    J = implicit_jacobians(model, systems, config=config)      # (n, 6, 3)
    J_fd, converged = finite_difference_jacobians(model, systems, config=config,
                                                  perturbation=0.00025)

The systems and their equilibria are :mod:`ijpf_drake.prior_sampling.quasi_static`'s
(the model, the sampling and the Newton solvers); this module differentiates
them, as ``(n, 6, 3)`` Jacobians whose rows are the position change (m/rad)
and the rotation part of :func:`ijpf_drake.core.pose.pose_delta` (minus the
camera-frame rotation vector, rad/rad):

* :func:`finite_difference_jacobians` -- the paper's procedure: move each
  motor by ``+/- perturbation``, solve the new equilibrium by Newton's method
  (held stops kept), take the object's pose (point model: the least-squares
  rigid motion of the contact triangle, Kabsch), and divide the
  :func:`~ijpf_drake.core.pose.poses_delta` by ``2 h``.
* :func:`implicit_jacobians` -- exact: the implicit-function theorem on the
  equilibrium (point model: the KKT matrix ``[[H, C^T], [C, -I/k_c]]`` and
  the least-squares rigid velocity of the triangle; compliant model: the
  12 x 12 Hessian of the energy, 18 x 18 with the passive joints). Agrees
  with the finite differences to O(h^2) (tests).
"""

from __future__ import annotations

import math

import numpy as np

from ijpf_drake.core.pose import poses_delta
from ijpf_drake.prior_sampling.hand_model import HandModel
from ijpf_drake.prior_sampling.quasi_static import (
    HandObjectSystems,
    QuasiStaticConfig,
    _compliant_pose,
    _compliant_reference,
    _compliant_system,
    _kkt,
    _tendon_matrix,
    _triangle_frame,
    fingertip_points,
    pom_poses,
    solve_compliant_equilibrium,
    solve_equilibrium,
)


def _central_difference_jacobians(systems, *, perturbation, max_residual, solve_pose):
    """(n, 6, 3) pose Jacobians by central differences of +/- ``perturbation`` per motor.

    ``solve_pose(goals) -> (poses (n, 7), residual (n,))`` solves the equilibrium
    for the perturbed goals; a system converged if every solve's residual was
    below ``max_residual``.
    """
    n = len(systems)
    jacobians = np.empty((n, 6, 3))
    converged = np.ones(n, dtype=bool)
    for motor in range(3):
        poses = []
        for sign in (-1.0, 1.0):
            goals = systems.motor_goals.copy()
            goals[:, motor] += sign * perturbation
            pose, residual = solve_pose(goals)
            converged &= residual < max_residual
            poses.append(pose)
        jacobians[:, :, motor] = poses_delta(poses[0], poses[1], task_space="pose") / (
            2.0 * perturbation)
    return jacobians, converged


def _point_finite_difference(model, systems, *, perturbation, closure_stiffness,
                             max_residual):
    reference = fingertip_points(model, systems)

    def solve_pose(goals):
        q, _, residual = solve_equilibrium(model, systems, goals,
                                           closure_stiffness=closure_stiffness)
        return pom_poses(systems, reference, fingertip_points(model, systems, q)), residual

    return _central_difference_jacobians(systems, perturbation=perturbation,
                                         max_residual=max_residual, solve_pose=solve_pose)


def _point_implicit(model, systems, *, closure_stiffness):
    n = len(systems)
    _, matrix, p, J = _kkt(model, systems, systems.joint_angles, systems.internal_forces,
                           systems.motor_goals, closure_stiffness)
    forcing = _motor_forcing(model, _tendon_matrix(model), systems.locked.reshape(n, 6), 9)
    derivative = np.linalg.solve(matrix, -forcing)[:, :6, :]
    velocity = np.einsum("nfak,nfkm->nfam", J,
                         derivative.reshape(n, 3, 2, 3))               # dp_f / dtheta
    centroid, arms, inertia = _triangle_frame(p)
    mean_velocity = velocity.mean(axis=1)                               # (n, 3, 3)
    moment = np.cross(arms[:, :, :, None], velocity, axis=2).sum(axis=1)
    omega = np.linalg.solve(inertia, moment)                            # (n, 3, 3)
    offset = systems.pom_position - centroid
    position = mean_velocity + np.cross(omega, offset[:, :, None], axis=1)
    return np.concatenate([position, -omega], axis=1)


def _motor_forcing(model: HandModel, tendon: np.ndarray, held: np.ndarray,
                   size: int) -> np.ndarray:
    """d gradient / d motor goal ``(n, size, 3)``: ``-R^T k_eff r_m`` on free joints.

    ``tendon`` is the ``(3, j)`` tendon matrix ``R`` of the ``j`` joint
    coordinates first in the gradient, ``held`` ``(n, j)`` those held still.
    """
    n, joints = held.shape
    forcing = np.zeros((n, size, 3))
    forcing[:, :joints, :] = -(tendon.T * (model.effective_tendon_stiffness
                                           * model.tendon_motor_radius))
    forcing[:, :joints, :] *= ~held[:, :, None]
    return forcing


def _compliant_finite_difference(model, systems, *, config, perturbation, max_residual):
    reference = _compliant_reference(model, systems, config=config)

    def solve_pose(goals):
        _, x, R_object, residual = solve_compliant_equilibrium(
            model, systems, goals, config=config, reference=reference)
        return _compliant_pose(systems, reference, x, R_object), residual

    return _central_difference_jacobians(systems, perturbation=perturbation,
                                         max_residual=max_residual, solve_pose=solve_pose)


def _compliant_implicit(model, systems, *, config):
    n = len(systems)
    reference = _compliant_reference(model, systems, config=config)
    coordinates = reference.coordinates
    size = coordinates.size
    _, hessian = _compliant_system(
        model, systems, reference, coordinates.angles, np.zeros((n, 3)),
        np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), systems.motor_goals,
        config.contact_stiffness, config.contact_rotational_stiffness)
    forcing = _motor_forcing(model, coordinates.tendon, coordinates.held, size + 6)
    derivative = np.linalg.solve(hessian, -forcing)
    translation, omega = derivative[:, size:size + 3], derivative[:, size + 3:]
    offset = systems.pom_position - reference.centroid
    position = translation + np.cross(omega, offset[:, :, None], axis=1)
    return np.concatenate([position, -omega], axis=1)


def finite_difference_jacobians(model: HandModel, systems: HandObjectSystems, *,
                                config: QuasiStaticConfig, perturbation: float,
                                max_residual: float = 1e-9):
    """The paper's central differences: ``(n, 6, 3)`` d pose_delta / d motor goal.

    Each motor goal is moved by ``+/- perturbation`` (rad), the equilibrium
    of ``config.contact_model`` solved by Newton's method (stops held), and
    ``poses_delta(pose(-h), pose(+h)) / (2 h)`` taken as that motor's column.

    Returns:
        ``(jacobians, converged)``: ``converged`` ``(n,)`` is False where a
        Newton solve did not reach ``max_residual``.

    Raises:
        ValueError: ``perturbation`` not a finite number > 0.
    """
    perturbation = check_perturbation(perturbation)
    if config.contact_model == "point":
        return _point_finite_difference(model, systems, perturbation=perturbation,
                                        closure_stiffness=config.closure_stiffness,
                                        max_residual=max_residual)
    return _compliant_finite_difference(model, systems, config=config,
                                        perturbation=perturbation, max_residual=max_residual)


def implicit_jacobians(model: HandModel, systems: HandObjectSystems, *,
                       config: QuasiStaticConfig) -> np.ndarray:
    """Exact ``(n, 6, 3)`` d pose_delta / d motor goal by the implicit-function theorem."""
    if config.contact_model == "point":
        return _point_implicit(model, systems, closure_stiffness=config.closure_stiffness)
    return _compliant_implicit(model, systems, config=config)


def check_perturbation(perturbation) -> float:
    """The finite-difference step as a float, or ValueError unless finite and > 0 (rad)."""
    if (isinstance(perturbation, bool)
            or not isinstance(perturbation, (int, float, np.floating, np.integer))
            or not math.isfinite(perturbation) or perturbation <= 0):
        raise ValueError(
            f"perturbation must be a finite number > 0 (rad), got {perturbation!r}")
    return float(perturbation)
