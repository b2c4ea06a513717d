"""Grasp acquisition: close on the supported object, release it, let it settle.

:func:`AcquireGrasp` runs, in place on the simulator's context:

1. the support (a weld constraint from the object to the palm) is active and
   the servo's setpoints are set to the measured motor angles;
2. close: every ``close_check_period`` each finger whose tendon tension is
   below ``config.grasp_tension`` has its goal raised by
   ``config.close_speed`` times that period, until all three have reached it
   (a position-mode close up to a load threshold, as the real hand's grasp
   routine does with a current limit);
3. hold the goals for ``config.support_hold_time``, then deactivate the
   support and let the grasp settle under gravity for ``config.settle_time``.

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
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, InputPort, InputPortIndex

from ijpf_drake.sim.pom import CalcPomPoseInCamera
from ijpf_drake.sim.scene import (
    MOTOR_GOAL_UPPER,
    CalcTendonTensions,
    HandSimulationConfig,
    ModelOScene,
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


def _fix_goal(port: InputPort, root_context: Context, scene: ModelOScene,
              goals: np.ndarray) -> None:
    if port.get_system() is scene.servo:
        port.FixValue(scene.servo.GetMyMutableContextFromRoot(root_context), goals)
    else:
        port.FixValue(root_context, goals)


def AcquireGrasp(simulator: Simulator, scene: ModelOScene, *,
                 config: HandSimulationConfig) -> GraspReport:
    """Closes the hand on the supported object, releases it and lets it settle."""
    root_context = simulator.get_mutable_context()
    plant = scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(root_context)
    servo_context = scene.servo.GetMyMutableContextFromRoot(root_context)
    port = FindMotorGoalPort(simulator, scene)
    plant.SetConstraintActiveStatus(plant_context, scene.support_constraint, True)
    goals = np.array([joint.get_angle(plant_context) for joint in scene.motor_joints])
    scene.servo.SetSetpoint(servo_context, goals)
    _fix_goal(port, root_context, scene, goals)
    simulator.Initialize()

    start = root_context.get_time()
    step = config.close_speed * _CLOSE_CHECK_PERIOD
    closed = False
    while root_context.get_time() - start < config.close_timeout:
        tensions = CalcTendonTensions(scene, plant_context)
        below = tensions < config.grasp_tension
        if not np.any(below):
            closed = True
            break
        goals = np.where(below, np.minimum(goals + step, MOTOR_GOAL_UPPER), goals)
        _fix_goal(port, root_context, scene, goals)
        simulator.AdvanceTo(root_context.get_time() + _CLOSE_CHECK_PERIOD)
    close_time = root_context.get_time() - start

    simulator.AdvanceTo(root_context.get_time() + config.support_hold_time)
    plant.SetConstraintActiveStatus(plant_context, scene.support_constraint, False)
    released = CalcPomPoseInCamera(scene, root_context)
    simulator.AdvanceTo(root_context.get_time() + config.settle_time)
    settled = CalcPomPoseInCamera(scene, root_context)
    return GraspReport(
        motor_goals=goals.copy(),
        tendon_tensions=CalcTendonTensions(scene, plant_context),
        pom_pose=settled,
        release_displacement_mm=1e3 * float(np.linalg.norm(settled[:3] - released[:3])),
        close_time=close_time,
        end_time=root_context.get_time(),
        closed=closed,
    )
