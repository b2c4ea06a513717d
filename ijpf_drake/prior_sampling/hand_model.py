"""The Model O kinematics and statics, read once from the MultibodyPlant.

Recommended use::

    from ijpf_drake.prior_sampling.hand_model import (
        LoadModelOHandModel, fingertip_positions_and_jacobians)

    model = LoadModelOHandModel()            # parses models/model_o/model_o.sdf
    q = np.zeros((n, 3, 2))                  # [finger, (proximal, distal)] angles, rad
    points = np.zeros((n, 3))                # contact points in the distal bodies
    p, J, H = fingertip_positions_and_jacobians(model, q, points)

What is extracted (:class:`HandModel`, a picklable record of arrays, so that
worker processes need no Drake):

* per finger (in :data:`ijpf_drake.sim.model_o_parameters.FINGER_NAMES`
  order): the proximal joint's parent frame ``F1`` in the palm camera's
  optical frame, its revolute axis, the pose of the proximal body in the
  joint's child frame, the distal joint's parent frame in the proximal body,
  its axis and the distal body's pose in its child frame -- everything
  ``RevoluteJoint`` and ``Frame`` report for the hand in its default context;
* joint limits (``position_lower_limits`` / ``position_upper_limits``);
* the ``RevoluteSpring`` force elements: stiffness and nominal angle per joint;
* the servos' position gains (``JointActuator.get_controller_gains().p``)
  and effort limits;
* the fingertip pads: the ``pad`` collision geometry of each distal body
  (an ``Ellipsoid``; its pose in the body, its three radii and its friction);
* the tendons: the ``drake:tendon_constraint`` coefficients of the loaded SDF
  (pydrake 1.51 does not bind the plant's tendon-constraint specs, so they are
  read from the same file the parser loaded), and its stiffness;
* the passive joints of each finger, between the palm and the proximal joint:
  the swivel (about the base's ``z``; the thumb's is a ``WeldJoint``) and the
  sideways ``lateral_joint`` (about ``y``), their poses, axes and limits, and
  their springs: each is held by a one-joint bilateral
  ``drake:tendon_constraint`` (``a q + offset`` held at ``lower = upper``), a
  spring of stiffness ``k a^2`` about ``(lower - offset) / a``.

:func:`fingertip_positions_and_jacobians` evaluates the serial two-link chain
of every finger for a batch of configurations in NumPy: the positions of given
material points of the distal bodies in the camera frame, their Jacobians with
respect to the finger's two joint angles, and the second derivatives; the
passive joints are held at their default angles (0). Its sibling
:func:`finger_chain_positions_and_jacobians` evaluates the whole four-joint
chain ``(swivel, lateral, proximal, distal)`` (the thumb's welded swivel a
joint with a zero axis). The tests check both against the plant's
``CalcPointsPositions`` and ``CalcJacobianTranslationalVelocity`` on random
configurations (to 1e-12).
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ElementTree

import numpy as np

HAND_NAME = "yale_model_o"
"""The hand design name stored in a prior's metadata."""

_HAND_URL = "package://ijpf_drake/model_o/model_o.sdf"
_DRAKE_NAMESPACE = "{http://drake.mit.edu}"


@dataclasses.dataclass(frozen=True)
class HandModel:
    """What the quasi-static sampler needs of the hand, as plain arrays (SI units).

    Shapes use ``F`` = 3 fingers (order :attr:`finger_names`) and joints
    ``(proximal, distal)``.

    Args:
        finger_names: the fingers, in the motor order.
        joint_names: ``(F, 2)`` joint names.
        parent_rotation, parent_translation: ``(F, 2, 3, 3)``, ``(F, 2, 3)``: the
            pose of each joint's parent frame; for the proximal joint in the
            camera optical frame, for the distal joint in the proximal body.
        child_rotation, child_translation: ``(F, 2, 3, 3)``, ``(F, 2, 3)``: the
            pose of each joint's child body in the joint's child frame
            (the inverse of ``frame_on_child`` in its body).
        axes: ``(F, 2, 3)`` unit revolute axes (in the joint frames).
        lower, upper: ``(F, 2)`` joint limits (rad).
        spring_stiffness, spring_nominal: ``(F, 2)`` joint springs (N m/rad, rad).
        tendon_motor_radius: ``(F,)`` the spool radius r_m (m).
        tendon_joint_radii: ``(F, 2)`` the pulley radii (r_1, r_2) (m) with
            the tendon length ``r_m theta_m - r_1 q_1 - r_2 q_2``.
        tendon_stiffness: ``(F,)`` (N/m).
        servo_position_gain: ``(F,)`` the motors' PD position gains (N m/rad).
        max_tension: ``(F,)`` the largest tendon tension the servo holds: its
            effort limit (stall torque) over the spool radius (N).
        pad_rotation, pad_center, pad_radii: ``(F, 3, 3)``, ``(F, 3)``, ``(F, 3)``:
            each fingertip pad ellipsoid in its distal body.
        pad_normal_axis, pad_long_axis: ``(F,)`` ints: which ellipsoid axis is
            the pad's thickness (the contact normal) and which its length.
        pad_normal_sign: ``(F,)`` +1 or -1: the side of the normal axis that
            faces the grasp (the direction the fingertip moves on flexion).
        pad_friction: ``(F,)`` the pads' static Coulomb friction coefficients.
        motor_lower, motor_upper: accepted motor goal angles (rad).
        camera_from_palm_rotation, camera_from_palm_translation: the palm
            frame in the camera frame (for reference and tests).
        passive_joint_names: ``(F, 2)`` the passive joints ``(swivel,
            lateral)`` of each finger.
        passive_present: ``(F, 2)`` bool: False for a welded joint (the
            thumb's swivel), whose axis is stored as zero.
        passive_parent_rotation, passive_parent_translation: ``(F, 2, 3, 3)``,
            ``(F, 2, 3)``: each passive joint's parent frame, for the swivel in
            the camera frame, for the lateral joint in the swivel's child
            body (a weld's fixed ``X_FM`` included).
        passive_child_rotation, passive_child_translation: as ``child_*``.
        passive_axes: ``(F, 2, 3)`` unit revolute axes (zero where welded).
        passive_lower, passive_upper: ``(F, 2)`` limits (rad; 0 where welded).
        passive_stiffness, passive_nominal: ``(F, 2)`` their springs
            (N m/rad, rad; 0 where welded).
        proximal_parent_rotation, proximal_parent_translation: ``(F, 3, 3)``,
            ``(F, 3)``: the proximal joint's parent frame in the lateral body.
    """

    finger_names: tuple
    joint_names: tuple
    parent_rotation: np.ndarray
    parent_translation: np.ndarray
    child_rotation: np.ndarray
    child_translation: np.ndarray
    axes: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    spring_stiffness: np.ndarray
    spring_nominal: np.ndarray
    tendon_motor_radius: np.ndarray
    tendon_joint_radii: np.ndarray
    tendon_stiffness: np.ndarray
    servo_position_gain: np.ndarray
    max_tension: np.ndarray
    pad_rotation: np.ndarray
    pad_center: np.ndarray
    pad_radii: np.ndarray
    pad_normal_axis: np.ndarray
    pad_long_axis: np.ndarray
    pad_normal_sign: np.ndarray
    pad_friction: np.ndarray
    motor_lower: float
    motor_upper: float
    camera_from_palm_rotation: np.ndarray
    camera_from_palm_translation: np.ndarray
    passive_joint_names: tuple
    passive_present: np.ndarray
    passive_parent_rotation: np.ndarray
    passive_parent_translation: np.ndarray
    passive_child_rotation: np.ndarray
    passive_child_translation: np.ndarray
    passive_axes: np.ndarray
    passive_lower: np.ndarray
    passive_upper: np.ndarray
    passive_stiffness: np.ndarray
    passive_nominal: np.ndarray
    proximal_parent_rotation: np.ndarray
    proximal_parent_translation: np.ndarray

    @property
    def effective_tendon_stiffness(self) -> np.ndarray:
        """``(F,)`` tendon stiffness in series with the servo (N/m).

        The motor goal, not the spool angle, is the command: the servo's
        position gain ``k_p`` lets the spool lag by ``r_m t / k_p`` under a
        tension ``t``, so ``t = k_eff (r_m theta_goal - r_1 q_1 - r_2 q_2)`` with
        ``1 / k_eff = 1 / k_tendon + r_m^2 / k_p``.
        """
        compliance = 1.0 / self.tendon_stiffness + self.tendon_motor_radius**2 / (
            self.servo_position_gain
        )
        return 1.0 / compliance


def _read_tendons(sdf_path) -> dict[str, tuple[dict[str, float], float]]:
    """``{joint name of the motor: ({joint: coefficient}, stiffness)}`` from the SDF."""
    tree = ElementTree.parse(sdf_path)
    tendons = {}
    for element in tree.iter(f"{_DRAKE_NAMESPACE}tendon_constraint"):
        coefficients = {
            joint.get("name"): float(joint.get("a"))
            for joint in element.findall(f"{_DRAKE_NAMESPACE}tendon_constraint_joint")
        }
        stiffness_element = element.find(f"{_DRAKE_NAMESPACE}tendon_constraint_stiffness")
        if stiffness_element is None:
            raise ValueError(f"a drake:tendon_constraint in {sdf_path!r} has no stiffness")
        for name in coefficients:
            tendons[name] = (coefficients, float(stiffness_element.text))
    return tendons


def _read_joint_springs(sdf_path) -> dict[str, tuple[float, float]]:
    """``{joint: (stiffness, nominal angle)}`` of the one-joint bilateral tendons.

    Such a ``drake:tendon_constraint`` holds ``a q + offset`` at ``lower =
    upper``: a spring of stiffness ``k a^2`` (N m/rad) about ``(lower - offset)
    / a`` (rad).
    """
    tree = ElementTree.parse(sdf_path)
    springs = {}
    for element in tree.iter(f"{_DRAKE_NAMESPACE}tendon_constraint"):
        joints = element.findall(f"{_DRAKE_NAMESPACE}tendon_constraint_joint")
        if len(joints) != 1:
            continue
        values = {}
        for field in ("offset", "lower_limit", "upper_limit", "stiffness"):
            child = element.find(f"{_DRAKE_NAMESPACE}tendon_constraint_{field}")
            values[field] = 0.0 if child is None else float(child.text)
        if values["lower_limit"] != values["upper_limit"]:
            continue
        a = float(joints[0].get("a"))
        springs[joints[0].get("name")] = (
            values["stiffness"] * a**2, (values["lower_limit"] - values["offset"]) / a)
    return springs


def _pose_arrays(transform) -> tuple[np.ndarray, np.ndarray]:
    return np.array(transform.rotation().matrix()), np.array(transform.translation())


def BuildHandPlant():
    """A bare Model O plant (no object) with its scene graph, finalized.

    Returns:
        ``(plant, scene_graph, hand_instance, sdf_path)``.
    """
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.framework import DiagramBuilder

    from ijpf_drake.sim.scene import ConfigureParser

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    parser = Parser(plant)
    ConfigureParser(parser)
    (hand_instance,) = parser.AddModels(url=_HAND_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("palm", hand_instance))
    plant.Finalize()
    sdf_path = parser.package_map().ResolveUrl(_HAND_URL)
    return plant, scene_graph, hand_instance, sdf_path


def ExtractHandModel(plant, scene_graph, hand_instance, *, sdf_path) -> HandModel:
    """Reads a :class:`HandModel` from a finalized Model O plant (see module doc).

    Args:
        plant: a finalized plant holding the Model O (and possibly an object).
        scene_graph: the plant's scene graph (for the fingertip pads).
        hand_instance: the hand's model instance.
        sdf_path: the hand's SDF on disk (for the tendon constraints).

    Raises:
        ValueError: a finger lacks its joints, spring, actuator or pad, or the
            tendon of a finger is not ``r_m theta_m - r_1 q_1 - r_2 q_2``.
    """
    from pydrake.geometry import Ellipsoid
    from pydrake.multibody.tree import ForceElementIndex, RevoluteSpring

    from ijpf_drake.sim.model_o_parameters import FINGER_NAMES
    from ijpf_drake.sim.scene import MOTOR_GOAL_LOWER, MOTOR_GOAL_UPPER

    context = plant.CreateDefaultContext()
    camera = plant.GetFrameByName("camera_optical", hand_instance)
    palm = plant.GetFrameByName("palm", hand_instance)
    springs = {}
    for index in range(plant.num_force_elements()):
        element = plant.get_force_element(ForceElementIndex(index))
        if isinstance(element, RevoluteSpring):
            springs[element.joint().name()] = element
    tendons = _read_tendons(sdf_path)
    gains = {}
    efforts = {}
    for index in plant.GetJointActuatorIndices(hand_instance):
        actuator = plant.get_joint_actuator(index)
        if actuator.has_controller():
            gains[actuator.joint().name()] = actuator.get_controller_gains().p
            efforts[actuator.joint().name()] = actuator.effort_limit()
    inspector = scene_graph.model_inspector()

    n = len(FINGER_NAMES)
    fields = {
        "parent_rotation": np.zeros((n, 2, 3, 3)),
        "parent_translation": np.zeros((n, 2, 3)),
        "child_rotation": np.zeros((n, 2, 3, 3)),
        "child_translation": np.zeros((n, 2, 3)),
        "axes": np.zeros((n, 2, 3)),
        "lower": np.zeros((n, 2)),
        "upper": np.zeros((n, 2)),
        "spring_stiffness": np.zeros((n, 2)),
        "spring_nominal": np.zeros((n, 2)),
        "tendon_motor_radius": np.zeros(n),
        "tendon_joint_radii": np.zeros((n, 2)),
        "tendon_stiffness": np.zeros(n),
        "servo_position_gain": np.zeros(n),
        "max_tension": np.zeros(n),
        "pad_rotation": np.zeros((n, 3, 3)),
        "pad_center": np.zeros((n, 3)),
        "pad_radii": np.zeros((n, 3)),
        "pad_normal_axis": np.zeros(n, dtype=int),
        "pad_long_axis": np.zeros(n, dtype=int),
        "pad_normal_sign": np.zeros(n),
        "pad_friction": np.zeros(n),
    }
    joint_names = []
    for f, name in enumerate(FINGER_NAMES):
        names = (f"{name}_proximal_joint", f"{name}_distal_joint")
        joint_names.append(names)
        joints = [plant.GetJointByName(joint_name, hand_instance) for joint_name in names]
        if joints[1].parent_body().index() != joints[0].child_body().index():
            raise ValueError(f"finger {name!r}: {names[1]!r} is not attached to the proximal body")
        for j, joint in enumerate(joints):
            if j == 0:
                X_parent = plant.CalcRelativeTransform(context, camera, joint.frame_on_parent())
            else:
                X_parent = joint.frame_on_parent().GetFixedPoseInBodyFrame()
            X_child = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse()
            (fields["parent_rotation"][f, j], fields["parent_translation"][f, j]) = _pose_arrays(
                X_parent)
            (fields["child_rotation"][f, j], fields["child_translation"][f, j]) = _pose_arrays(
                X_child)
            axis = np.array(joint.revolute_axis())
            fields["axes"][f, j] = axis / np.linalg.norm(axis)
            fields["lower"][f, j] = joint.position_lower_limits()[0]
            fields["upper"][f, j] = joint.position_upper_limits()[0]
            if joint.name() not in springs:
                raise ValueError(f"joint {joint.name()!r} has no RevoluteSpring in the plant")
            fields["spring_stiffness"][f, j] = springs[joint.name()].default_stiffness()
            fields["spring_nominal"][f, j] = springs[joint.name()].default_nominal_angle()
        motor_name = f"{name}_motor_joint"
        if motor_name not in tendons or motor_name not in gains:
            raise ValueError(
                f"finger {name!r}: motor joint {motor_name!r} needs a tendon constraint in "
                f"{sdf_path!r} and a PD-controlled actuator"
            )
        coefficients, stiffness = tendons[motor_name]
        r_m = coefficients[motor_name]
        radii = [-coefficients.get(joint_name, 0.0) for joint_name in names]
        if r_m <= 0 or min(radii) <= 0 or len(coefficients) != 3:
            raise ValueError(
                f"finger {name!r}: tendon coefficients {coefficients!r}; expected "
                "r_m > 0 on the motor and -r_1, -r_2 < 0 on the two finger joints"
            )
        fields["tendon_motor_radius"][f] = r_m
        fields["tendon_joint_radii"][f] = radii
        fields["tendon_stiffness"][f] = stiffness
        fields["servo_position_gain"][f] = gains[motor_name]
        fields["max_tension"][f] = efforts[motor_name] / r_m

        distal_body = joints[1].child_body()
        pads = [
            geometry_id
            for geometry_id in plant.GetCollisionGeometriesForBody(distal_body)
            if inspector.GetName(geometry_id).endswith("pad")
            and isinstance(inspector.GetShape(geometry_id), Ellipsoid)
        ]
        if len(pads) != 1:
            raise ValueError(
                f"finger {name!r}: expected one ellipsoid 'pad' collision geometry on "
                f"{distal_body.name()!r}, found {len(pads)!r}"
            )
        shape = inspector.GetShape(pads[0])
        X_BG = inspector.GetPoseInFrame(pads[0])
        rotation, center = _pose_arrays(X_BG)
        radii_pad = np.array([shape.a(), shape.b(), shape.c()])
        fields["pad_rotation"][f] = rotation
        fields["pad_center"][f] = center
        fields["pad_radii"][f] = radii_pad
        friction = inspector.GetProximityProperties(pads[0]).GetProperty(
            "material", "coulomb_friction")
        fields["pad_friction"][f] = friction.static_friction()
        normal_axis = int(np.argmin(radii_pad))
        long_axis = int(np.argmax(radii_pad))
        fields["pad_normal_axis"][f] = normal_axis
        fields["pad_long_axis"][f] = long_axis
        # The grasp side: the direction the pad centre moves when the distal
        # joint flexes (axis x lever arm, in the distal body frame).
        axis_in_body = fields["child_rotation"][f, 1] @ fields["axes"][f, 1]
        joint_origin_in_body = fields["child_translation"][f, 1]
        motion = np.cross(axis_in_body, center - joint_origin_in_body)
        fields["pad_normal_sign"][f] = np.sign(rotation[:, normal_axis] @ motion)

    X_CH = plant.CalcRelativeTransform(context, camera, palm)
    rotation, translation = _pose_arrays(X_CH)
    passive = _extract_passive_joints(plant, context, camera, hand_instance,
                                      sdf_path=sdf_path, finger_names=FINGER_NAMES)
    return HandModel(
        finger_names=tuple(FINGER_NAMES),
        joint_names=tuple(joint_names),
        motor_lower=float(np.max(MOTOR_GOAL_LOWER)),
        motor_upper=float(np.min(MOTOR_GOAL_UPPER)),
        camera_from_palm_rotation=rotation,
        camera_from_palm_translation=translation,
        **fields,
        **passive,
    )


def _extract_passive_joints(plant, context, camera, hand_instance, *, sdf_path,
                            finger_names) -> dict:
    """The ``passive_*`` and ``proximal_parent_*`` fields of :class:`HandModel`.

    Each finger's chain is palm -> ``<finger>_swivel`` (revolute, or a weld)
    -> ``<finger>_lateral_joint`` -> ``<finger>_proximal_joint``.
    """
    from pydrake.multibody.tree import RevoluteJoint, WeldJoint

    springs = _read_joint_springs(sdf_path)
    n = len(finger_names)
    fields = {
        "passive_present": np.zeros((n, 2), dtype=bool),
        "passive_parent_rotation": np.zeros((n, 2, 3, 3)),
        "passive_parent_translation": np.zeros((n, 2, 3)),
        "passive_child_rotation": np.zeros((n, 2, 3, 3)),
        "passive_child_translation": np.zeros((n, 2, 3)),
        "passive_axes": np.zeros((n, 2, 3)),
        "passive_lower": np.zeros((n, 2)),
        "passive_upper": np.zeros((n, 2)),
        "passive_stiffness": np.zeros((n, 2)),
        "passive_nominal": np.zeros((n, 2)),
        "proximal_parent_rotation": np.zeros((n, 3, 3)),
        "proximal_parent_translation": np.zeros((n, 3)),
    }
    names = []
    for f, name in enumerate(finger_names):
        chain = (f"{name}_swivel", f"{name}_lateral_joint")
        names.append(chain)
        joints = [plant.GetJointByName(joint_name, hand_instance) for joint_name in chain]
        proximal = plant.GetJointByName(f"{name}_proximal_joint", hand_instance)
        if (joints[1].parent_body().index() != joints[0].child_body().index()
                or proximal.parent_body().index() != joints[1].child_body().index()):
            raise ValueError(
                f"finger {name!r}: expected the chain palm -> {chain[0]!r} -> {chain[1]!r} "
                f"-> {proximal.name()!r}")
        for j, joint in enumerate(joints):
            if j == 0:
                X_parent = plant.CalcRelativeTransform(context, camera, joint.frame_on_parent())
            else:
                X_parent = joint.frame_on_parent().GetFixedPoseInBodyFrame()
            if isinstance(joint, WeldJoint):
                X_parent = X_parent @ joint.X_FM()
            elif isinstance(joint, RevoluteJoint):
                if joint.name() not in springs:
                    raise ValueError(
                        f"passive joint {joint.name()!r} has no one-joint bilateral "
                        f"drake:tendon_constraint (its spring) in {sdf_path!r}")
                axis = np.array(joint.revolute_axis())
                fields["passive_present"][f, j] = True
                fields["passive_axes"][f, j] = axis / np.linalg.norm(axis)
                fields["passive_lower"][f, j] = joint.position_lower_limits()[0]
                fields["passive_upper"][f, j] = joint.position_upper_limits()[0]
                (fields["passive_stiffness"][f, j],
                 fields["passive_nominal"][f, j]) = springs[joint.name()]
            else:
                raise ValueError(
                    f"passive joint {joint.name()!r} is a {type(joint).__name__}; expected a "
                    "RevoluteJoint or a WeldJoint")
            (fields["passive_parent_rotation"][f, j],
             fields["passive_parent_translation"][f, j]) = _pose_arrays(X_parent)
            (fields["passive_child_rotation"][f, j],
             fields["passive_child_translation"][f, j]) = _pose_arrays(
                joint.frame_on_child().GetFixedPoseInBodyFrame().inverse())
        (fields["proximal_parent_rotation"][f],
         fields["proximal_parent_translation"][f]) = _pose_arrays(
            proximal.frame_on_parent().GetFixedPoseInBodyFrame())
    return {"passive_joint_names": tuple(names), **fields}


def LoadModelOHandModel() -> HandModel:
    """Builds a bare Model O plant and extracts its :class:`HandModel`."""
    plant, scene_graph, hand_instance, sdf_path = BuildHandPlant()
    return ExtractHandModel(plant, scene_graph, hand_instance, sdf_path=sdf_path)


def pad_points(model: HandModel, pad_coordinate: np.ndarray) -> np.ndarray:
    """Contact points on the pads' grasp side, in the distal bodies.

    Args:
        model: the hand.
        pad_coordinate: ``(n, F)`` in ``[-1, 1]``: where along the pad's length
            the contact is, along the ellipsoid's long axis (0 its middle).

    Returns:
        ``(n, F, 3)`` points on the ellipsoid surfaces (mid-width), in metres.
    """
    s = np.asarray(pad_coordinate, dtype=float)
    n_fingers = len(model.finger_names)
    local = np.zeros((*s.shape, 3))
    for f in range(n_fingers):
        long_axis = model.pad_long_axis[f]
        normal_axis = model.pad_normal_axis[f]
        local[:, f, long_axis] = s[:, f] * model.pad_radii[f, long_axis]
        local[:, f, normal_axis] = (
            model.pad_normal_sign[f]
            * model.pad_radii[f, normal_axis]
            * np.sqrt(np.clip(1.0 - s[:, f] ** 2, 0.0, 1.0))
        )
    return np.einsum("fij,nfj->nfi", model.pad_rotation, local) + model.pad_center


def pad_normals(model: HandModel, points: np.ndarray) -> np.ndarray:
    """Outward unit normals ``(n, F, 3)`` of the pad ellipsoids at surface ``points``.

    Both in the distal bodies' frames; the normal points out of the pad, into
    the grasped object.
    """
    local = np.einsum("fji,nfj->nfi", model.pad_rotation, points - model.pad_center)
    gradient = local / model.pad_radii[None] ** 2
    normal = np.einsum("fij,nfj->nfi", model.pad_rotation, gradient)
    return normal / np.linalg.norm(normal, axis=2, keepdims=True)


def _axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)`` rotations by ``angle`` (n,) about the unit ``axis`` (3,)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def distal_rotations(model: HandModel, joint_angles: np.ndarray) -> np.ndarray:
    """Orientations ``(n, F, 3, 3)`` of the distal bodies in the camera frame."""
    q = np.asarray(joint_angles, dtype=float)
    rotations = np.empty((q.shape[0], len(model.finger_names), 3, 3))
    for f in range(len(model.finger_names)):
        R_C1 = (model.parent_rotation[f, 0] @ _axis_rotation(model.axes[f, 0], q[:, f, 0])
                @ model.child_rotation[f, 0])
        rotations[:, f] = (R_C1 @ model.parent_rotation[f, 1]
                           @ _axis_rotation(model.axes[f, 1], q[:, f, 1])
                           @ model.child_rotation[f, 1])
    return rotations


def fingertip_positions_and_jacobians(
    model: HandModel, joint_angles: np.ndarray, points: np.ndarray, *, second: bool = True,
    frames: bool = False,
):
    """Positions of distal-body points, and derivatives w.r.t. each finger's joints.

    Args:
        model: the hand.
        joint_angles: ``(n, F, 2)`` (proximal, distal) angles (rad).
        points: ``(n, F, 3)`` points fixed in each finger's distal body (m).
        second: also return the second derivatives.
        frames: also return the distal bodies' orientations ``(n, F, 3, 3)``
            and the joint axes in the camera frame ``(n, F, 2, 3)`` (the
            angular velocity of the distal body is ``sum_k axes[..., k, :] qdot_k``).

    Returns:
        ``(p, J, H)``: ``p`` ``(n, F, 3)`` in the camera frame; ``J``
        ``(n, F, 3, 2)`` with ``J[..., k] = dp / dq_k`` (finger ``f``'s point
        depends only on its own two joints); ``H`` ``(n, F, 3, 2, 2)``
        second derivatives (None unless ``second``); with ``frames``, then
        the orientations and the axes.
    """
    q = np.asarray(joint_angles, dtype=float)
    n = q.shape[0]
    n_fingers = len(model.finger_names)
    p = np.empty((n, n_fingers, 3))
    J = np.empty((n, n_fingers, 3, 2))
    H = np.empty((n, n_fingers, 3, 2, 2)) if second else None
    rotations = np.empty((n, n_fingers, 3, 3)) if frames else None
    axes = np.empty((n, n_fingers, 2, 3)) if frames else None
    for f in range(n_fingers):
        # Proximal joint frame F1 in the camera frame (fixed).
        R_F1 = model.parent_rotation[f, 0]
        o1 = model.parent_translation[f, 0]
        a1 = R_F1 @ model.axes[f, 0]
        R_C1 = R_F1 @ _axis_rotation(model.axes[f, 0], q[:, f, 0]) @ model.child_rotation[f, 0]
        t_C1 = o1 + np.einsum(
            "nij,j->ni",
            R_F1 @ _axis_rotation(model.axes[f, 0], q[:, f, 0]),
            model.child_translation[f, 0],
        )
        R_F2 = R_C1 @ model.parent_rotation[f, 1]
        o2 = t_C1 + np.einsum("nij,j->ni", R_C1, model.parent_translation[f, 1])
        a2 = np.einsum("nij,j->ni", R_F2, model.axes[f, 1])
        R_M2 = R_F2 @ _axis_rotation(model.axes[f, 1], q[:, f, 1])
        R_C2 = R_M2 @ model.child_rotation[f, 1]
        t_C2 = o2 + np.einsum("nij,j->ni", R_M2, model.child_translation[f, 1])
        point = t_C2 + np.einsum("nij,nj->ni", R_C2, points[:, f])
        p[:, f] = point
        a1b = np.broadcast_to(a1, point.shape)
        if frames:
            rotations[:, f] = R_C2
            axes[:, f, 0] = a1b
            axes[:, f, 1] = a2
        r1 = point - o1
        r2 = point - o2
        J[:, f, :, 0] = np.cross(a1b, r1)
        J[:, f, :, 1] = np.cross(a2, r2)
        if second:
            # d2p/dqi dqj = (a_i x a_j) x (p - o_j) + a_j x (a_i x (p - o_j)), i <= j.
            H[:, f, :, 0, 0] = np.cross(a1b, np.cross(a1b, r1))
            cross12 = np.cross(a1b, a2)
            mixed = np.cross(cross12, r2) + np.cross(a2, np.cross(a1b, r2))
            H[:, f, :, 0, 1] = mixed
            H[:, f, :, 1, 0] = mixed
            H[:, f, :, 1, 1] = np.cross(a2, np.cross(a2, r2))
    if frames:
        return p, J, H, rotations, axes
    return p, J, H


CHAIN_JOINTS = ("swivel", "lateral", "proximal", "distal")
"""The joints of a finger's whole chain, palm to distal body
(:func:`finger_chain_positions_and_jacobians`)."""


def chain_angles(passive_angles: np.ndarray, joint_angles: np.ndarray) -> np.ndarray:
    """``(n, F, 4)`` chain angles from ``(n, F, 2)`` passive and ``(n, F, 2)`` finger angles."""
    return np.concatenate([np.asarray(passive_angles, dtype=float),
                           np.asarray(joint_angles, dtype=float)], axis=2)


def _chain_frames(model: HandModel, f: int):
    """Finger ``f``'s parent poses, axes and child poses, in :data:`CHAIN_JOINTS` order."""
    parent_rotation = (model.passive_parent_rotation[f, 0], model.passive_parent_rotation[f, 1],
                       model.proximal_parent_rotation[f], model.parent_rotation[f, 1])
    parent_translation = (model.passive_parent_translation[f, 0],
                          model.passive_parent_translation[f, 1],
                          model.proximal_parent_translation[f], model.parent_translation[f, 1])
    axes = (model.passive_axes[f, 0], model.passive_axes[f, 1], model.axes[f, 0],
            model.axes[f, 1])
    child_rotation = (model.passive_child_rotation[f, 0], model.passive_child_rotation[f, 1],
                      model.child_rotation[f, 0], model.child_rotation[f, 1])
    child_translation = (model.passive_child_translation[f, 0],
                         model.passive_child_translation[f, 1],
                         model.child_translation[f, 0], model.child_translation[f, 1])
    return parent_rotation, parent_translation, axes, child_rotation, child_translation


def finger_chain_positions_and_jacobians(
    model: HandModel, angles: np.ndarray, points: np.ndarray, *, second: bool = True,
    frames: bool = False,
):
    """:func:`fingertip_positions_and_jacobians` over each finger's whole chain.

    Args:
        model: the hand.
        angles: ``(n, F, 4)`` angles of :data:`CHAIN_JOINTS` (rad; see
            :func:`chain_angles`); the thumb's welded swivel has a zero axis,
            so its angle moves nothing.
        points: ``(n, F, 3)`` points fixed in each finger's distal body (m).
        second: also return the second derivatives.
        frames: also return the distal bodies' orientations ``(n, F, 3, 3)``
            and the joint axes in the camera frame ``(n, F, 4, 3)``.

    Returns:
        ``(p, J, H)`` (and with ``frames`` the orientations and axes): ``p``
        ``(n, F, 3)``, ``J`` ``(n, F, 3, 4)``, ``H`` ``(n, F, 3, 4, 4)``. With
        the passive angles 0 the last two columns of ``J`` are those of
        :func:`fingertip_positions_and_jacobians` (to rounding).
    """
    q = np.asarray(angles, dtype=float)
    n = q.shape[0]
    n_fingers = len(model.finger_names)
    m = len(CHAIN_JOINTS)
    p = np.empty((n, n_fingers, 3))
    J = np.empty((n, n_fingers, 3, m))
    H = np.empty((n, n_fingers, 3, m, m)) if second else None
    rotations = np.empty((n, n_fingers, 3, 3)) if frames else None
    axes = np.empty((n, n_fingers, m, 3))
    origins = np.empty((n, n_fingers, m, 3))
    for f in range(n_fingers):
        parent_rotation, parent_translation, joint_axes, child_rotation, child_translation = (
            _chain_frames(model, f))
        body_rotation = np.broadcast_to(np.eye(3), (n, 3, 3))
        body_translation = np.zeros((n, 3))
        for k in range(m):
            R_F = body_rotation @ parent_rotation[k]
            origins[:, f, k] = body_translation + body_rotation @ parent_translation[k]
            axes[:, f, k] = R_F @ joint_axes[k]
            R_M = R_F @ _axis_rotation(joint_axes[k], q[:, f, k])
            body_rotation = R_M @ child_rotation[k]
            body_translation = origins[:, f, k] + R_M @ child_translation[k]
        p[:, f] = body_translation + np.einsum("nij,nj->ni", body_rotation, points[:, f])
        if frames:
            rotations[:, f] = body_rotation
    arms = p[:, :, None, :] - origins                                    # (n, F, m, 3)
    J[:] = np.swapaxes(np.cross(axes, arms), 2, 3)
    if second:
        # d2p/dqi dqj = (a_i x a_j) x (p - o_j) + a_j x (a_i x (p - o_j)), i <= j.
        for i in range(m):
            for j in range(i, m):
                a_i, a_j, r_j = axes[:, :, i], axes[:, :, j], arms[:, :, j]
                value = np.cross(np.cross(a_i, a_j), r_j) + np.cross(a_j, np.cross(a_i, r_j))
                H[:, :, :, i, j] = value
                H[:, :, :, j, i] = value
    if frames:
        return p, J, H, rotations, axes
    return p, J, H
