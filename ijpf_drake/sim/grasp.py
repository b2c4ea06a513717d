"""Grasp acquisition: close on the supported object, release it, let it settle.

:func:`AcquireGrasp` runs, in place on the simulator's context:

1. the object is held by its support (a weld constraint to the palm) and is
   weightless (:class:`ijpf_drake.sim.scene.ObjectSupportForce` at fraction
   1); the servo's setpoints are set to the measured motor angles;
2. touch: every 10 ms each finger whose tendon tension is below
   ``config.contact_tension`` has its goal raised by ``config.close_speed``
   times 10 ms (a position-mode close up to a load threshold, as the real
   hand's grasp routine does with a current limit);
3. the weld is deactivated, the pads' friction is lowered to
   ``config.settling_friction`` (in the context: the geometry's proximity
   properties) and the fingers close on the free, still weightless object
   (at most ``config.centring_time``): the right and left fingers up to
   their ``config.grasp_tensions`` while the thumb's goal keeps the object's
   centre within ``config.centring_tolerance`` of its start ``y`` in the
   palm (the thumb opposes both fingers; whether it or they win depends on
   the object's faces, see ``_centre``); then all hold for
   ``config.support_hold_time``: the object slides into the pose where the
   finger forces balance by normal forces alone, instead of the pads
   sliding over a held object and locking in tangential forces (which SAP's
   regularised friction would then let creep for many seconds);
4. the pads' friction is restored, the weight is handed to the fingers by
   ramping the support force to zero over ``config.support_ramp_time``, and
   the grasp settles under gravity for ``config.settle_time``; the only
   tangential loads left are the weight's.

How the goal input is driven: during (and after) the sequence the goal is a
fixed value on the port that feeds ``scene.motor_goal_input``: the root
diagram's input port that exports it (``hand.position`` from
:func:`ijpf_drake.sim.scene.ExportModelOScenePorts`), or the servo's own input
when nothing is connected to it. ``ValueError`` if it is connected to another
system (then run the grasp on a diagram that exports it and copy the state).
On return the port still holds :attr:`GraspReport.motor_goals`, the goals that
hold the settled grasp: later commands are absolute goals, i.e. offsets added
to these.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import ProximityProperties, RoleAssign
from pydrake.multibody.plant import CoulombFriction
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, InputPort, InputPortIndex

from ijpf_drake.sim.model_o_parameters import FINGER_NAMES
from ijpf_drake.sim.pom import CalcPomPoseInCamera
from ijpf_drake.sim.scene import (
    MOTOR_GOAL_LOWER,
    MOTOR_GOAL_UPPER,
    AddModelOScene,
    CalcTendonTensions,
    ExportModelOScenePorts,
    HandSimulationConfig,
    ModelOScene,
    ObjectGraspPoseInPalm,
)

_CLOSE_CHECK_PERIOD = 0.01


@dataclasses.dataclass
class GraspReport:
    """The outcome of :func:`AcquireGrasp`.

    Args:
        motor_goals: goals (rad, [right, left, thumb]) that hold the grasp.
        tendon_tensions: tendon tensions (N) at the end.
        pom_pose: the settled POM pose in the camera frame (7-vector).
        release_displacement_mm: how far the POM moved from the release to
            the end of the settling.
        close_time: how long the close took (s).
        end_time: the simulator's time at the end (s).
        closed: all three tendons reached the grasp tension.
    """

    motor_goals: np.ndarray
    tendon_tensions: np.ndarray
    pom_pose: np.ndarray
    release_displacement_mm: float
    close_time: float
    end_time: float
    closed: bool


def FindMotorGoalPort(simulator: Simulator, scene: ModelOScene) -> InputPort:
    """The input port whose fixed value drives ``scene.motor_goal_input`` (see module doc)."""
    diagram = simulator.get_system()
    servo_input = scene.motor_goal_input
    locator = (servo_input.get_system(), servo_input.get_index())
    for index in range(diagram.num_input_ports()):
        for system, port_index in diagram.GetInputPortLocators(InputPortIndex(index)):
            if (system, port_index) == locator:
                return diagram.get_input_port(index)
    for (system, port_index) in diagram.connection_map():
        if (system, port_index) == locator:
            raise ValueError(
                "the motor goal input is connected inside the diagram; AcquireGrasp needs "
                "it exported (ExportModelOScenePorts) or unconnected")
    return servo_input


def FixMotorGoal(port: InputPort, root_context: Context, scene: ModelOScene,
                 goals) -> None:
    """Fixes ``goals`` (rad) on ``port`` (from :func:`FindMotorGoalPort`)."""
    if port.get_system() is scene.servo:
        port.FixValue(scene.servo.GetMyMutableContextFromRoot(root_context), goals)
    else:
        port.FixValue(root_context, goals)


def _pad_geometries(scene: ModelOScene) -> list:
    inspector = scene.scene_graph.model_inspector()
    plant = scene.plant
    return [geometry for name in FINGER_NAMES
            for geometry in plant.GetCollisionGeometriesForBody(
                plant.GetBodyByName(f"{name}_distal", scene.hand_instance))
            if inspector.GetName(geometry).endswith("pad")]


def _set_pad_friction(scene: ModelOScene, root_context: Context, friction) -> list:
    """Sets the pads' friction in the context: one coefficient, or one (static,
    dynamic) pair per pad; returns the old pairs."""
    scene_graph = scene.scene_graph
    scene_graph_context = scene_graph.GetMyMutableContextFromRoot(root_context)
    inspector = scene_graph.get_query_output_port().Eval(scene_graph_context).inspector()
    pads = _pad_geometries(scene)
    values = friction if isinstance(friction, list) else [friction] * len(pads)
    old = []
    for geometry, value in zip(pads, values):
        properties = ProximityProperties(inspector.GetProximityProperties(geometry))
        current = properties.GetProperty("material", "coulomb_friction")
        old.append((current.static_friction(), current.dynamic_friction()))
        static, dynamic = value if isinstance(value, tuple) else (value, value)
        properties.UpdateProperty("material", "coulomb_friction",
                                  CoulombFriction(float(static), float(dynamic)))
        scene_graph.AssignRole(scene_graph_context, scene.plant.get_source_id(), geometry,
                               properties, RoleAssign.kReplace)
    return old


def _close(simulator, scene, port, root_context, goals, targets, timeout) -> tuple:
    """Raises each goal whose tendon is below its target; returns (goals, all reached)."""
    plant_context = scene.plant.GetMyContextFromRoot(root_context)
    step = scene.config.close_speed * _CLOSE_CHECK_PERIOD
    start = root_context.get_time()
    while root_context.get_time() - start < timeout:
        below = CalcTendonTensions(scene, plant_context) < targets
        if not np.any(below):
            return goals, True
        goals = np.where(below, np.minimum(goals + step, MOTOR_GOAL_UPPER), goals)
        FixMotorGoal(port, root_context, scene, goals)
        simulator.AdvanceTo(root_context.get_time() + _CLOSE_CHECK_PERIOD)
    return goals, False


def _centre(simulator, scene, port, root_context, goals, targets, duration) -> tuple:
    """Closes the right and left fingers up to their target tensions while the
    thumb's goal keeps the object's centre at its start ``y`` in the palm (the
    thumb pushes towards +y, the two fingers towards -y, and which side wins
    depends on the object's faces): the thumb advances while the object is
    off towards it, the fingers advance while it is not off towards the
    thumb, and the thumb backs off while it is off towards the fingers.
    Stops early once centred with the fingers at their targets for 0.2 s.
    Returns (goals, centred and at the targets)."""
    plant = scene.plant
    plant_context = plant.GetMyContextFromRoot(root_context)
    thumb = FINGER_NAMES.index("thumb")
    step = scene.config.close_speed * _CLOSE_CHECK_PERIOD
    y_target = ObjectGraspPoseInPalm(scene.object_spec).translation()[1]
    tolerance = scene.config.centring_tolerance
    start = root_context.get_time()
    good = 0
    while root_context.get_time() - start < duration and good < 20:
        tensions = CalcTendonTensions(scene, plant_context)
        fingers_below = tensions < targets
        fingers_below[thumb] = False
        error = plant.CalcRelativeTransform(
            plant_context, scene.palm_body.body_frame(),
            scene.object_body.body_frame()).translation()[1] - y_target
        delta = np.zeros_like(goals)
        if error < -tolerance or tensions[thumb] < scene.config.contact_tension:
            delta[thumb] = step
        else:
            delta[fingers_below] = step
            if error > tolerance:
                delta[thumb] = -0.5 * step
        good = good + 1 if (abs(error) <= tolerance and not np.any(fingers_below)) else 0
        goals = np.clip(goals + delta, MOTOR_GOAL_LOWER, MOTOR_GOAL_UPPER)
        FixMotorGoal(port, root_context, scene, goals)
        simulator.AdvanceTo(root_context.get_time() + _CLOSE_CHECK_PERIOD)
    return goals, good >= 20


def AcquireGrasp(simulator: Simulator, scene: ModelOScene, *,
                 config: HandSimulationConfig) -> GraspReport:
    """Closes the hand on the supported object, releases it and lets it settle."""
    root_context = simulator.get_mutable_context()
    plant = scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(root_context)
    servo_context = scene.servo.GetMyMutableContextFromRoot(root_context)
    support_context = scene.support_force.GetMyMutableContextFromRoot(root_context)
    port = FindMotorGoalPort(simulator, scene)
    plant.SetConstraintActiveStatus(plant_context, scene.support_constraint, True)
    scene.support_force.SetSupport(support_context, fraction=1.0)
    if scene.stiction is not None:
        scene.stiction.SetEnabled(scene.stiction.GetMyMutableContextFromRoot(root_context), False)
    goals = np.array([joint.get_angle(plant_context) for joint in scene.motor_joints])
    scene.servo.SetSetpoint(servo_context, goals)
    FixMotorGoal(port, root_context, scene, goals)
    simulator.Initialize()

    start = root_context.get_time()
    targets = np.asarray(config.grasp_tensions, dtype=float)
    goals, touched = _close(simulator, scene, port, root_context, goals,
                            np.full(targets.shape, config.contact_tension), config.close_timeout)
    # Weightless, free and on slippery pads, the object slides into the pose
    # where the finger forces balance.
    plant.SetConstraintActiveStatus(plant_context, scene.support_constraint, False)
    friction = _set_pad_friction(scene, root_context, config.settling_friction)
    goals, closed = _centre(simulator, scene, port, root_context, goals, targets,
                            config.centring_time)
    close_time = root_context.get_time() - start
    simulator.AdvanceTo(root_context.get_time() + config.support_hold_time)
    _set_pad_friction(scene, root_context, friction)
    released = CalcPomPoseInCamera(scene, root_context)
    scene.support_force.SetSupport(support_context, fraction=1.0,
                                   rate=1.0 / config.support_ramp_time)
    simulator.AdvanceTo(root_context.get_time() + config.support_ramp_time + config.settle_time)
    settled = CalcPomPoseInCamera(scene, root_context)
    if scene.stiction is not None:
        # The pads stick where the settled grasp holds the object.
        scene.stiction.SetEnabled(scene.stiction.GetMyMutableContextFromRoot(root_context), True)
    return GraspReport(
        motor_goals=goals.copy(),
        tendon_tensions=CalcTendonTensions(scene, plant_context),
        pom_pose=settled,
        release_displacement_mm=1e3 * float(np.linalg.norm(settled[:3] - released[:3])),
        close_time=close_time,
        end_time=root_context.get_time(),
        closed=bool(touched and closed),
    )


@dataclasses.dataclass
class GraspedScene:
    """What :func:`BuildGraspedScene` returns."""

    scene: ModelOScene
    diagram: Diagram
    simulator: Simulator
    report: GraspReport


def BuildGraspedScene(config: HandSimulationConfig) -> GraspedScene:
    """Builds the scene of ``config`` with its ports exported
    (:func:`ijpf_drake.sim.scene.ExportModelOScenePorts`), and runs
    :func:`AcquireGrasp` on it: the settled grasp, ready for motor goals on
    ``hand.position``."""
    builder = DiagramBuilder()
    scene = AddModelOScene(builder, config=config)
    ExportModelOScenePorts(builder, scene)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    report = AcquireGrasp(simulator, scene, config=config)
    return GraspedScene(scene=scene, diagram=diagram, simulator=simulator, report=report)
