"""Quasi-static hand-object systems of the Model O and their Jacobians (batched NumPy).

Recommended use::

    from ijpf_drake.prior_sampling.hand_model import LoadModelOHandModel
    from ijpf_drake.prior_sampling.quasi_static import QuasiStaticConfig, sample_systems
    from ijpf_drake.prior_sampling.quasi_static_jacobians import implicit_jacobians

    model = LoadModelOHandModel()
    config = QuasiStaticConfig()
    systems = sample_systems(model, config=config, n=1000, rng=np.random.default_rng(0))
    J = implicit_jacobians(model, systems, config=config)   # (n, 6, 3): d pose / d motor

The model (paper Sec. III-C, with the statics of the published energy-based
Model O simulator; every hand number is read from the plant by
:mod:`ijpf_drake.prior_sampling.hand_model`):

* Each finger ``f`` has joint angles ``q_f = (q_1, q_2)``, joint springs
  ``1/2 k_j (q_j - q_j0)^2`` and a tendon of tension
  ``t_f = k_eff (r_m theta_f - r_1 q_1 - r_2 q_2)`` (taut), where ``theta_f``
  is the motor goal and ``k_eff`` is the tendon in series with the servo's
  position gain (:attr:`HandModel.effective_tendon_stiffness`).
* The object touches each fingertip pad at a material point of the pad.
  When the system is sampled, the object is held rigidly between these three
  points: the fingertip-to-fingertip distances are those of the sample, and
  the contact forces are internal forces along the three sides of the
  contact triangle (multipliers ``lambda_k`` of the closures
  ``d_k(q) - d_k0 = 0``, N).
* A joint may rest on its lower stop (``stop_probability``): it is then held
  (``dq_j = 0``) and the stop's reaction ``tau_j >= 0`` enters the balance.
* How the equilibrium responds to a motor move depends on the contact model:

  - ``"point"`` (the paper's: distances held constant): the object is the
    contact triangle, free to turn about the three points; equilibrium is
    ``K (q - q0) - R^T t(q, theta) + C(q)^T lambda - tau_stop = 0``,
    ``c(q) = lambda / k_closure`` (``closure_stiffness``, infinite by default).
  - ``"compliant"`` (default): the object is a rigid body (6 coordinates)
    joined to each distal link at the contact by a translational spring
    ``contact_stiffness`` (preloaded with the sampled contact force) and a
    rotational spring ``contact_rotational_stiffness``
    (``k_r / 2 (3 - tr(R_rel))``): the hydroelastic patch of a loaded pad both
    yields and resists the object turning on it. Energy minimisation over
    ``(q, object pose)``. With ``k_r = 0`` and ``k_c -> inf`` it is the point
    model (a test checks this).

  Why compliant by default: in the full contact simulation the fingertip
  patches resist turning, so the object moves 10 to 20 times less per
  motor radian than the point model predicts; the defaults
  (``k_c = 3e5 N/m``, ``k_r = 30 N m/rad``, i.e. ``k_r ~ k_c a^2`` for a
  patch of radius ``a ~ 1 cm``) were chosen from a grid over ``k_c`` and
  ``k_r`` as the stiffness where the priors covered the measured inverse
  Jacobians of 24 calibration grasps (``random_grasps(24, seed=1000)``,
  disjoint from the validation seed 0) within 2 std for at least 90 % of the
  entries in both task spaces (the grid was run on an earlier, stiffer
  simulated hand). By default the finger swivels and the fingers' sideways
  compliance (compliant joints in the SDF) are held at their nominal angle
  here, so this model is stiffer than the simulated hand of today: the
  shipped priors come from the contact simulation instead (``ijpf prior
  sample --source contact_simulation``, ``models/priors/README.md``).

* ``passive_joints=True`` (compliant model only; ``--passive_joints on``)
  adds each finger's passive joints to the energy: the chain is palm ->
  swivel (about the base's ``z``; the thumb's is welded) -> lateral (``y``)
  -> proximal -> distal, and each passive joint has the spring of its SDF
  (:attr:`HandModel.passive_stiffness`: 2 N m/rad on the swivels, 3 on the
  laterals), so the coordinates become ``[q (12), x (3), omega (3)]``
  (:func:`~ijpf_drake.prior_sampling.hand_model.finger_chain_positions_and_jacobians`).
  The preload at the sampled state puts a torque ``tau = J_s^T f`` on each
  passive joint (``f`` the object's forces on the fingertips). Treatment:
  the passive joints are sampled at angle 0 (where the default model holds
  them, so the sampled systems are the same draws as without the option)
  and each free passive spring rests at ``-tau / k_s``, which makes the
  sampled state an exact equilibrium; the Hessian, and so the Jacobian, does
  not depend on the rest angle. A joint the preload would push past its
  limit (``s0 + tau / k_s`` outside its range, ``s0`` the SDF spring's
  rest) rests on that limit: it is held, like the welded thumb swivel and
  the joints on a stop. (Solving instead for the deflected passive angles
  ``s = s0 + J_s(s)^T f(s) / k_s`` moves the chains by up to the 0.2 rad
  range, the plain fixed-point iteration of it did not converge in 40 steps
  for about a third of the plausible systems, and it keeps other draws than
  the default model; it is not done.)

Sampling (:func:`sample_systems`): every joint angle uniform in its range
(the joint limits, the paper's, or ``joint_ranges``; with probability
``stop_probability`` exactly on its lower stop, with a stop reaction uniform
in ``[0, max_stop_torque]``), a contact point uniform
along each pad, then the tensions and internal forces that make this
configuration an equilibrium are solved for (a 6 x 6 linear system), and the
motor goals follow from the tendon law. A sample is kept when it is a
plausible grasp: tensions within ``tension_range``, every fingertip pressed
by the object (its contact force, at least ``min_contact_force``, inside the
friction cone about the pad's normal), motor goals within the servo's limits, the fingertips in front of
the camera and at least ``min_fingertip_distance`` apart. The POM is a point
uniform within the palm camera's view (a pixel uniform over the image, the
depth uniform in ``pom_depth_range``; or uniform in ``pom_box``), rigidly
attached to the contact triangle. The simulated hand holds its objects with
nearly straight fingers, a corner of the joint limits: a prior for it comes
from the ranges its grasps visit
(:func:`ijpf_drake.prior_sampling.validation.calibrate_quasi_static`,
``ijpf prior sample --calibration_grasps``; ``models/priors/README.md``).

The Jacobians of these systems (d POM pose / d motor goal, by the paper's
finite differences or exactly by the implicit-function theorem) are in
:mod:`ijpf_drake.prior_sampling.quasi_static_jacobians`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ijpf_drake.prior_sampling.hand_model import (
    HandModel,
    chain_angles,
    distal_rotations,
    finger_chain_positions_and_jacobians,
    fingertip_positions_and_jacobians,
    pad_normals,
    pad_points,
)

CONTACT_MODELS = ("compliant", "point")
"""The fingertip contact models (see :class:`QuasiStaticConfig`)."""

PAIRS = ((0, 1), (0, 2), (1, 2))
"""The fingertip pairs of the three closure constraints."""


def _default_depth_range() -> tuple[float, float]:
    """The POM depth range: the catalogue objects' tag faces +/- 15 mm."""
    from ijpf_drake.sim.model_o_parameters import MODEL_O
    from ijpf_drake.sim.objects import CATALOGUE

    camera_height = MODEL_O.camera.position_in_palm[2]
    depths = [spec.grasp_offset_m[2] + spec.tag_position_m[2] - camera_height
              for spec in CATALOGUE]
    return (max(0.01, min(depths) - 0.015), max(depths) + 0.015)


@dataclasses.dataclass(frozen=True)
class QuasiStaticConfig:
    """How hand-object systems are sampled (see the module docstring).

    Args:
        stop_probability: chance that a joint rests exactly on its lower stop.
        max_stop_torque: largest sampled stop reaction (N m).
        pad_coordinate_range: contact position along each pad, as a fraction of
            its half-length from the middle (within ``[-1, 1]``).
        tension_range: accepted tendon tensions (N); above, also at most
            what the servo holds (``HandModel.max_tension``, from the plant's
            effort limit).
        min_fingertip_distance: smallest accepted fingertip-to-fingertip
            distance (m): an object fits between them.
        min_fingertip_depth: fingertips at least this far in front of the camera (m).
        min_contact_force: smallest accepted fingertip contact force (N).
        friction: Coulomb friction bound on the fingertip contact forces;
            ``math.inf`` (default) only asks that the object presses each pad
            (a positive normal force). The pads' own friction (1.0, in
            ``HandModel.pad_friction``) keeps about 0.03 % of the candidates
            and the paper kept every sample, so the default is the weaker test.
        max_kkt_condition: reject systems whose equilibrium (KKT) matrix has a
            larger condition number (a locally undetermined equilibrium).
        pom_depth_range: the POM's depth in the camera frame (m); None: the
            objects' tag faces +/- 15 mm (from the parameters module).
        contact_model: ``"compliant"`` (default): compliant fingertip contacts
            (see the module doc), or ``"point"``: the paper's object held at
            three points with constant fingertip distances.
        contact_stiffness: translational stiffness of each compliant
            fingertip contact (N/m).
        contact_rotational_stiffness: rotational stiffness of each compliant
            fingertip contact (N m/rad).
        closure_stiffness: for the ``"point"`` model, the stiffness k_c of the
            closure (N/m); ``math.inf`` keeps the distances exactly constant.
        passive_joints: ``"compliant"`` model only: also model each finger's
            passive swivel and lateral joints, with their springs (see the
            module doc); False (default) holds them at their nominal angle.
        joint_ranges: ``(low, high)``, each ``(F, 2)`` nested tuples (rad):
            each joint angle is drawn uniformly within its own range, which
            must lie within the joint's limits; None (default, the paper's):
            the whole range between the limits.
        pom_box: ``(low, high)``, each ``(x, y, z)`` in the camera frame (m):
            the POM uniform in that box; None (default, the paper's): a
            pixel uniform over the image and a depth uniform in
            ``pom_depth_range``.

    :func:`ijpf_drake.prior_sampling.validation.calibrate_quasi_static` sets
    ``joint_ranges``, ``pom_box`` and ``tension_range`` from grasps measured
    in the contact simulation.
    """

    stop_probability: float = 0.0
    max_stop_torque: float = 0.1
    pad_coordinate_range: tuple[float, float] = (-0.8, 0.8)
    tension_range: tuple[float, float] = (2.0, math.inf)
    min_fingertip_distance: float = 0.015
    min_fingertip_depth: float = 0.01
    min_contact_force: float = 0.5
    friction: float = math.inf
    max_kkt_condition: float = 1e9
    pom_depth_range: tuple[float, float] | None = None
    contact_model: str = "compliant"
    contact_stiffness: float = 3.0e5
    contact_rotational_stiffness: float = 30.0
    closure_stiffness: float = math.inf
    passive_joints: bool = False
    joint_ranges: tuple | None = None
    pom_box: tuple | None = None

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
        if not self.min_contact_force >= 0.0:
            raise ValueError(
                f"min_contact_force must be >= 0 (N), got {self.min_contact_force!r}")
        if not self.friction > 0.0:
            raise ValueError(f"friction must be > 0 or math.inf, got {self.friction!r}")
        if not self.max_kkt_condition > 1.0:
            raise ValueError(
                f"max_kkt_condition must be > 1, got {self.max_kkt_condition!r}")
        if self.pom_depth_range is not None:
            low, high = self.pom_depth_range
            if not 0.0 < low < high:
                raise ValueError(
                    f"pom_depth_range must be (low, high) with 0 < low < high (m), "
                    f"got {self.pom_depth_range!r}")
        if self.contact_model not in CONTACT_MODELS:
            raise ValueError(
                f"unknown contact_model {self.contact_model!r}; expected one of "
                f"{list(CONTACT_MODELS)!r}")
        if not (0.0 < self.contact_stiffness < math.inf):
            raise ValueError(
                f"contact_stiffness must be finite and > 0 (N/m), got {self.contact_stiffness!r}")
        if not (0.0 <= self.contact_rotational_stiffness < math.inf):
            raise ValueError(
                "contact_rotational_stiffness must be finite and >= 0 (N m/rad), "
                f"got {self.contact_rotational_stiffness!r}")
        if not self.closure_stiffness > 0.0:
            raise ValueError(
                f"closure_stiffness must be > 0 (N/m) or math.inf, got {self.closure_stiffness!r}")
        if not isinstance(self.passive_joints, (bool, np.bool_)):
            raise ValueError(
                f"passive_joints must be True or False, got {self.passive_joints!r}")
        if self.passive_joints and self.contact_model != "compliant":
            raise ValueError(
                "passive_joints needs contact_model 'compliant', "
                f"got contact_model {self.contact_model!r}")
        if self.joint_ranges is not None:
            low, high = _range_pair("joint_ranges", self.joint_ranges, (3, 2), "rad")
            if not np.all(low < high):
                raise ValueError(
                    f"joint_ranges must have every low < high (rad), got {self.joint_ranges!r}")
        if self.pom_box is not None:
            low, high = _range_pair("pom_box", self.pom_box, (3,), "m")
            if not (np.all(low < high) and low[2] > 0.0):
                raise ValueError(
                    "pom_box must have every low < high and the depth (z) > 0 (m), "
                    f"got {self.pom_box!r}")

    def joint_bounds(self, model: HandModel) -> tuple[np.ndarray, np.ndarray]:
        """The ``(F, 2)`` lower and upper bounds the joint angles are drawn in (rad).

        Raises:
            ValueError: ``joint_ranges`` reach outside the model's joint limits.
        """
        if self.joint_ranges is None:
            return model.lower, model.upper
        low, high = (np.asarray(bound, dtype=float) for bound in self.joint_ranges)
        if np.any(low < model.lower) or np.any(high > model.upper):
            raise ValueError(
                f"joint_ranges {self.joint_ranges!r} reach outside the joint limits "
                f"{model.lower.tolist()!r} .. {model.upper.tolist()!r} (rad)")
        return low, high

    def depth_range(self) -> tuple[float, float]:
        """The POM depth range in use (m)."""
        if self.pom_depth_range is not None:
            return tuple(self.pom_depth_range)
        return _default_depth_range()


def _range_pair(name: str, value, shape: tuple, unit: str) -> tuple[np.ndarray, np.ndarray]:
    """``value`` as two finite float arrays of ``shape``, or ValueError naming ``name``."""
    try:
        low, high = (np.asarray(bound, dtype=float) for bound in value)
    except (TypeError, ValueError):
        low = high = None
    if low is None or low.shape != shape or high.shape != shape or not (
            np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(
            f"{name} must be (low, high), each of shape {shape!r} and finite ({unit}), "
            f"got {value!r}")
    return low, high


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
        passive_angles: ``(n, 3, 2)`` the passive (swivel, lateral) angles
            (rad): 0 unless ``QuasiStaticConfig.passive_joints``.
        passive_held: ``(n, 3, 2)`` bool: passive joints that do not move
            (all of them unless ``passive_joints``; else the welded and
            those resting on a limit).
        passive_reference: ``(n, 3, 2)`` the rest angles of their springs (rad).
    """

    joint_angles: np.ndarray
    locked: np.ndarray
    contact_points: np.ndarray
    distances: np.ndarray
    motor_goals: np.ndarray
    tensions: np.ndarray
    internal_forces: np.ndarray
    pom_position: np.ndarray
    passive_angles: np.ndarray
    passive_held: np.ndarray
    passive_reference: np.ndarray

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


def _tendon_matrix(model: HandModel, per_finger: int = 2) -> np.ndarray:
    """``R`` (3, 3 per_finger): tendon excursion per joint angle, block-diagonal.

    Each finger's block is ``[0, ..., r_1, r_2]``: its coordinates end with the
    proximal and distal joints, the only ones the tendon crosses.
    """
    R = np.zeros((3, 3 * per_finger))
    for f in range(3):
        R[f, per_finger * (f + 1) - 2:per_finger * (f + 1)] = model.tendon_joint_radii[f]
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
        it took to find them: every candidate of the earlier batches and those
        of the last one up to the ``n``-th kept system, so that
        ``n / n_candidates`` is the acceptance rate (the rest of the last
        batch is drawn but not counted).

    Raises:
        ValueError: ``n < 1``, or fewer than ``n`` plausible systems in
            ``max_rounds`` batches (a configuration that accepts nothing).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    kept = []
    count = 0
    candidates = 0
    # A first guess of 1 % acceptance; later batches use the measured rate.
    batch = int(min(max(4096, 150 * n), 200_000))
    for _ in range(max_rounds):
        systems, drawn_index = _candidate_systems(model, config=config, n=batch, rng=rng)
        kept.append(systems)
        if count + len(systems) >= n:
            candidates += int(drawn_index[n - count - 1]) + 1
            return HandObjectSystems.concatenate(kept).select(slice(0, n)), candidates
        candidates += batch
        count += len(systems)
        rate = max(count / candidates, 1e-4)
        batch = int(min(max(4096, 1.2 * (n - count) / rate), 200_000))
    raise ValueError(
        f"only {count!r} of {n!r} sampled hand-object systems were plausible after "
        f"{candidates!r} candidates; expected a configuration that accepts some: {config!r}")


def _candidate_systems(model: HandModel, *, config: QuasiStaticConfig, n: int,
                       rng: np.random.Generator) -> tuple[HandObjectSystems, np.ndarray]:
    """Draws ``n`` candidates; returns the plausible ones, in draw order, and
    their indices among the ``n``."""
    lower, upper = config.joint_bounds(model)
    q = lower + (upper - lower) * rng.random((n, 3, 2))
    locked = rng.random((n, 3, 2)) < config.stop_probability
    q = np.where(locked, model.lower, q)
    stop_torque = np.where(locked, config.max_stop_torque * rng.random((n, 3, 2)), 0.0)
    low, high = config.pad_coordinate_range
    points = pad_points(model, low + (high - low) * rng.random((n, 3)))
    if config.pom_box is not None:
        box_low, box_high = (np.asarray(bound, dtype=float) for bound in config.pom_box)
        pom = box_low + (box_high - box_low) * rng.random((n, 3))
    else:
        # The POM: a pixel uniform over the image, a depth uniform in the range.
        from ijpf_drake.sim.model_o_parameters import MODEL_O

        camera = MODEL_O.camera
        pixel = rng.random((n, 2)) * np.array([camera.width, camera.height])
        depth_low, depth_high = config.depth_range()
        depth = depth_low + (depth_high - depth_low) * rng.random(n)
        pom = np.stack([(pixel[:, 0] - camera.cx) / camera.fx * depth,
                        (pixel[:, 1] - camera.cy) / camera.fy * depth, depth], axis=1)

    balance = _balance(model, config, q, stop_torque, points)
    keep = balance.keep
    passive = np.zeros((n, 3, 2))
    passive_held = np.ones((n, 3, 2), dtype=bool)
    passive_reference = np.broadcast_to(model.passive_nominal, (n, 3, 2)).copy()
    if config.passive_joints:
        passive_held[keep], passive_reference[keep] = _passive_springs(
            model, q[keep], points[keep], balance.forces[keep])
    distances = balance.distances
    if math.isfinite(config.closure_stiffness):
        # The sampled distances are the loaded ones; the closure rests at
        # d0 = d - lambda / k_c so that c(q) = lambda / k_c holds.
        distances = distances - balance.internal / config.closure_stiffness
    systems = HandObjectSystems(
        joint_angles=q[keep], locked=locked[keep], contact_points=points[keep],
        distances=distances[keep], motor_goals=balance.goals[keep],
        tensions=balance.tensions[keep], internal_forces=balance.internal[keep],
        pom_position=pom[keep], passive_angles=passive[keep],
        passive_held=passive_held[keep], passive_reference=passive_reference[keep])
    _, matrix, _, _ = _kkt(model, systems, systems.joint_angles, systems.internal_forces,
                           systems.motor_goals, config.closure_stiffness)
    conditioned = np.linalg.cond(matrix) < config.max_kkt_condition
    return systems.select(conditioned), np.flatnonzero(keep)[conditioned]


@dataclasses.dataclass
class _Balance:
    """The preload that makes sampled angles an equilibrium, and its plausibility."""

    distances: np.ndarray      # (n, 3)
    tensions: np.ndarray       # (n, 3)
    internal: np.ndarray       # (n, 3)
    goals: np.ndarray          # (n, 3)
    forces: np.ndarray         # (n, 3, 3) object on fingertips
    keep: np.ndarray           # (n,) plausible


def _balance(model: HandModel, config: QuasiStaticConfig, q: np.ndarray,
             stop_torque: np.ndarray, points: np.ndarray) -> _Balance:
    """Solves ``K (q - q0) - R^T t + C^T lambda - tau_stop = 0`` for ``(t, lambda)``."""
    n = q.shape[0]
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
    _, _, inertia = _triangle_frame(p)
    eigen = np.linalg.eigvalsh(inertia)[:, 0]
    # The contact force on each fingertip from the object, and the pad normal.
    forces = np.zeros((n, 3, 3))
    for k, (i, j) in enumerate(PAIRS):
        side = (p[:, i] - p[:, j]) / distances[:, k, None]
        forces[:, i] -= internal[:, k, None] * side
        forces[:, j] += internal[:, k, None] * side
    normals = np.einsum("nfab,nfb->nfa", distal_rotations(model, q),
                        pad_normals(model, points))
    magnitude = np.linalg.norm(forces, axis=2)
    cone = 1.0 / math.sqrt(1.0 + config.friction**2)
    pressing = -np.einsum("nfa,nfa->nf", forces, normals) >= cone * magnitude
    t_low, t_high = config.tension_range
    t_high = np.minimum(t_high, model.max_tension)
    keep = (
        solvable
        & np.all((tensions >= t_low) & (tensions <= t_high), axis=1)
        & np.all(pressing & (magnitude >= config.min_contact_force), axis=1)
        & np.all((goals >= model.motor_lower) & (goals <= model.motor_upper), axis=1)
        & np.all(p[:, :, 2] >= config.min_fingertip_depth, axis=1)
        & np.all(distances >= config.min_fingertip_distance, axis=1)
        & (eigen > (0.2 * config.min_fingertip_distance) ** 2)
    )
    return _Balance(distances=distances, tensions=tensions, internal=internal, goals=goals,
                    forces=forces, keep=keep)


def _passive_springs(model: HandModel, q: np.ndarray, points: np.ndarray,
                     forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(held, reference)`` ``(n, 3, 2)`` of the passive joints at angle 0 (module doc).

    The preload's torque on each passive joint is ``tau = J_s^T f`` (``f`` the
    object's forces on the fingertips); the spring rest angle ``-tau / k_s``
    makes angle 0 an equilibrium. Where the SDF spring (rest ``s0``) would
    be pushed past a limit (``s0 + tau / k_s`` outside the range) the joint
    rests on that limit: held, like a welded one.
    """
    n = q.shape[0]
    _, J, _ = finger_chain_positions_and_jacobians(
        model, chain_angles(np.zeros((n, 3, 2)), q), points, second=False)
    torque = np.einsum("nfak,nfa->nfk", J[..., :2], forces)
    stiffness = np.where(model.passive_present, model.passive_stiffness, 1.0)
    deflection = model.passive_nominal + torque / stiffness
    held = (~model.passive_present | (deflection <= model.passive_lower)
            | (deflection >= model.passive_upper))
    reference = np.where(held, model.passive_nominal, -torque / stiffness)
    return held, reference


def _kkt(model: HandModel, systems: HandObjectSystems, q: np.ndarray, internal: np.ndarray,
         goals: np.ndarray, closure_stiffness: float):
    """Residual ``(n, 9)`` and KKT matrix ``(n, 9, 9)`` of the equilibrium, stops held."""
    n = q.shape[0]
    p, J, H = fingertip_positions_and_jacobians(model, q, systems.contact_points)
    distances, gradient, hessian = _closure(p, J, H)
    R = _tendon_matrix(model)
    k_eff = model.effective_tendon_stiffness
    flat = q.reshape(n, 6)
    tension = k_eff * (model.tendon_motor_radius * goals - flat @ R.T)
    compliance = 0.0 if math.isinf(closure_stiffness) else 1.0 / closure_stiffness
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
                      closure_stiffness: float = math.inf, iterations: int = 8,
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
        residual, matrix, _, _ = _kkt(model, systems, q, internal, goals, closure_stiffness)
        norm = np.linalg.norm(residual, axis=1)
        if np.all(norm < tolerance):
            break
        step = np.linalg.solve(matrix, -residual[:, :, None])[:, :, 0]
        q = q + step[:, :6].reshape(n, 3, 2)
        internal = internal + step[:, 6:]
    residual, _, _, _ = _kkt(model, systems, q, internal, goals, closure_stiffness)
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


def contact_forces(p: np.ndarray, internal: np.ndarray) -> np.ndarray:
    """Forces ``(n, 3, 3)`` of the object on each fingertip from the multipliers (N)."""
    forces = np.zeros(p.shape)
    for k, (i, j) in enumerate(PAIRS):
        difference = p[:, i] - p[:, j]
        side = difference / np.linalg.norm(difference, axis=1, keepdims=True)
        forces[:, i] -= internal[:, k, None] * side
        forces[:, j] += internal[:, k, None] * side
    return forces


def _skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices of ``(..., 3)`` vectors."""
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def _exp_rotation(omega: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)`` rotation matrices ``exp([omega])``."""
    angle = np.linalg.norm(omega, axis=1)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(angle) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(angle)) / safe**2)
    K = _skew(omega)
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _axial(M: np.ndarray) -> np.ndarray:
    """``vee((M - M^T) / 2)`` of ``(n, 3, 3)`` matrices."""
    return 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0],
                           M[:, 1, 0] - M[:, 0, 1]], axis=1)


@dataclasses.dataclass
class _Coordinates:
    """The compliant model's joint coordinates: ``per_finger`` of each finger.

    Two (proximal, distal), or four (swivel, lateral, proximal, distal) with
    ``QuasiStaticConfig.passive_joints``; flattened finger by finger.
    """

    per_finger: int
    stiffness: np.ndarray      # (j,) joint springs, j = 3 per_finger (N m/rad)
    reference: np.ndarray      # (n, j) their rest angles (rad)
    held: np.ndarray           # (n, j) joints held still (stops, welds, limits)
    tendon: np.ndarray         # (3, j) the tendon matrix R
    angles: np.ndarray         # (n, 3, per_finger) at the sampled state

    @property
    def size(self) -> int:
        return 3 * self.per_finger

    @property
    def passive(self) -> bool:
        """Whether the chains include the passive joints."""
        return self.per_finger == 4


def _coordinates(model: HandModel, systems: HandObjectSystems, *,
                 passive: bool) -> _Coordinates:
    n = len(systems)
    if not passive:
        return _Coordinates(
            per_finger=2, stiffness=model.spring_stiffness.reshape(6),
            reference=np.broadcast_to(model.spring_nominal.reshape(6), (n, 6)),
            held=systems.locked.reshape(n, 6), tendon=_tendon_matrix(model),
            angles=systems.joint_angles)
    stiffness = np.concatenate([model.passive_stiffness, model.spring_stiffness], axis=1)
    nominal = np.broadcast_to(model.spring_nominal, (n, 3, 2))
    return _Coordinates(
        per_finger=4, stiffness=stiffness.reshape(12),
        reference=chain_angles(systems.passive_reference, nominal).reshape(n, 12),
        held=np.concatenate([systems.passive_held, systems.locked], axis=2).reshape(n, 12),
        tendon=_tendon_matrix(model, per_finger=4),
        angles=chain_angles(systems.passive_angles, systems.joint_angles))


def _compliant_kinematics(model, coordinates, q, points, *, second=True):
    """``(p, J, H, rotations, axes)`` of the coordinates' chains at angles ``q``."""
    if coordinates.passive:
        return finger_chain_positions_and_jacobians(model, q, points, second=second,
                                                    frames=True)
    return fingertip_positions_and_jacobians(model, q, points, second=second, frames=True)


@dataclasses.dataclass
class _CompliantReference:
    points: np.ndarray        # (n, 3, 3) fingertip points at the sampled state
    centroid: np.ndarray      # (n, 3)
    arms: np.ndarray          # (n, 3, 3) points - centroid
    rotations: np.ndarray     # (n, 3, 3, 3) distal orientations
    forces: np.ndarray        # (n, 3, 3) preload: object on fingertips
    coordinates: _Coordinates


def _compliant_reference(model: HandModel, systems: HandObjectSystems, *,
                         config: QuasiStaticConfig) -> _CompliantReference:
    coordinates = _coordinates(model, systems, passive=config.passive_joints)
    p, _, _, rotations, _ = _compliant_kinematics(model, coordinates, coordinates.angles,
                                                  systems.contact_points, second=False)
    centroid = p.mean(axis=1)
    return _CompliantReference(points=p, centroid=centroid, arms=p - centroid[:, None],
                               rotations=rotations,
                               forces=contact_forces(p, systems.internal_forces),
                               coordinates=coordinates)


def _compliant_system(model, systems, reference, q, x, R_object, goals, k_c, k_r):
    """Gradient ``(n, j + 6)`` and Hessian ``(n, j + 6, j + 6)`` of the compliant energy.

    Coordinates ``[q (j), x (3), omega (3)]``: the ``j`` joint angles of
    ``reference.coordinates`` (``q`` is ``(n, 3, j / 3)``), object
    translation, and a left perturbation ``exp([omega]) R_object`` of its
    orientation. The gradient is exact everywhere; the Hessian is exact at
    the sampled state (where the contact springs carry their preload forces
    and no moments) and first-order accurate near it.
    """
    n = q.shape[0]
    coordinates = reference.coordinates
    m, size = coordinates.per_finger, coordinates.size
    translation, rotation = slice(size, size + 3), slice(size + 3, size + 6)
    p, J, H, rotations, axes = _compliant_kinematics(model, coordinates, q,
                                                     systems.contact_points)
    flat = q.reshape(n, size)
    R = coordinates.tendon
    k_eff = model.effective_tendon_stiffness
    K = coordinates.stiffness
    tension = k_eff * (model.tendon_motor_radius * goals - flat @ R.T)
    gradient = np.zeros((n, size + 6))
    hessian = np.zeros((n, size + 6, size + 6))
    gradient[:, :size] = K * (flat - coordinates.reference) - tension @ R
    hessian[:, :size, :size] = np.diag(K) + (R.T * k_eff) @ R
    arms = np.einsum("nab,nib->nia", R_object, reference.arms)          # R rho_i
    attached = reference.centroid[:, None] + x[:, None] + arms
    error = p - attached - reference.forces / k_c                        # (n, 3, 3)
    arm_skew = _skew(arms)                                               # (n, 3, 3, 3)
    for f in range(3):
        rows = slice(m * f, m * f + m)
        Jf = J[:, f]                                                     # (n, 3, m)
        gradient[:, rows] += k_c * np.einsum("nak,na->nk", Jf, error[:, f])
        hessian[:, rows, rows] += k_c * (np.einsum("nak,nal->nkl", Jf, Jf)
                                         + np.einsum("na,nakl->nkl", error[:, f], H[:, f]))
        hessian[:, rows, translation] += -k_c * np.swapaxes(Jf, 1, 2)
        hessian[:, translation, rows] += -k_c * Jf
        coupling = k_c * np.einsum("nak,nab->nkb", Jf, arm_skew[:, f])    # J^T [R rho]x
        hessian[:, rows, rotation] += coupling
        hessian[:, rotation, rows] += np.swapaxes(coupling, 1, 2)
        # Rotational spring k_r / 2 (3 - tr M), M = R_object R_i0 R_i(q)^T.
        if k_r > 0.0:
            M = R_object @ reference.rotations[:, f] @ np.swapaxes(rotations[:, f], 1, 2)
            axial = _axial(M)
            a = axes[:, f]                                               # (n, m, 3)
            gradient[:, rotation] += k_r * axial
            gradient[:, rows] += -k_r * np.einsum("nka,na->nk", a, axial)
            hessian[:, rotation, rotation] += k_r * np.eye(3)
            hessian[:, rows, rows] += k_r * np.einsum("nka,nla->nkl", a, a)
            hessian[:, rows, rotation] += -k_r * a
            hessian[:, rotation, rows] += -k_r * np.swapaxes(a, 1, 2)
    gradient[:, translation] = -k_c * error.sum(axis=1)
    gradient[:, rotation] += -k_c * np.cross(arms, error).sum(axis=1)
    hessian[:, translation, translation] = 3.0 * k_c * np.eye(3)
    hessian[:, translation, rotation] = -k_c * arm_skew.sum(axis=1)
    hessian[:, rotation, translation] = k_c * arm_skew.sum(axis=1)
    hessian[:, rotation, rotation] += -k_c * np.einsum(
        "niab,nibc->nac", _skew(error) + arm_skew, arm_skew)
    # Held joints: their row and column become the identity (dq_j = 0).
    rows, joints = np.nonzero(coordinates.held)
    hessian[rows, joints, :] = 0.0
    hessian[rows, :, joints] = 0.0
    hessian[rows, joints, joints] = 1.0
    gradient[rows, joints] = 0.0
    return gradient, hessian


def _compliant_pose(systems, reference, x, R_object) -> np.ndarray:
    position = (reference.centroid + x
                + np.einsum("nab,nb->na", R_object, systems.pom_position - reference.centroid))
    return np.concatenate([position, _rotation_to_quaternion(R_object)], axis=1)


def solve_compliant_equilibrium(model, systems, goals, *, config, reference=None,
                                iterations: int = 12, tolerance: float = 1e-10):
    """Newton's method for the compliant-contact equilibrium at motor goals ``(n, 3)``.

    Returns:
        ``(joint_angles, object_translation (n, 3), object_rotation (n, 3, 3),
        gradient_norm (n,))``; ``joint_angles`` is ``(n, 3, 2)`` (proximal,
        distal), or with ``config.passive_joints`` ``(n, 3, 4)`` (swivel,
        lateral, proximal, distal); the object's pose is relative to the
        sampled one (translation of the contact centroid, rotation about it).
    """
    if reference is None:
        reference = _compliant_reference(model, systems, config=config)
    n = len(systems)
    size = reference.coordinates.size
    k_c, k_r = config.contact_stiffness, config.contact_rotational_stiffness
    q = reference.coordinates.angles.copy()
    x = np.zeros((n, 3))
    R_object = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    for _ in range(iterations):
        gradient, hessian = _compliant_system(model, systems, reference, q, x, R_object,
                                              goals, k_c, k_r)
        if np.all(np.linalg.norm(gradient, axis=1) < tolerance):
            break
        step = np.linalg.solve(hessian, -gradient[:, :, None])[:, :, 0]
        q = q + step[:, :size].reshape(q.shape)
        x = x + step[:, size:size + 3]
        R_object = _exp_rotation(step[:, size + 3:]) @ R_object
    gradient, _ = _compliant_system(model, systems, reference, q, x, R_object, goals, k_c, k_r)
    return q, x, R_object, np.linalg.norm(gradient, axis=1)


