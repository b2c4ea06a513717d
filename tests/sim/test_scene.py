"""The scene's ports, the motor servo, the configuration checks, the fit of every object."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ijpf_drake.sim import (
    MOTOR_GOAL_UPPER,
    MOTOR_MAX_SPEED,
    OBJECT_NAMES,
    AddModelOScene,
    ExportModelOScenePorts,
    FindMotorGoalPort,
    HandSimulationConfig,
    MotorServo,
)


def _build(config):
    builder = DiagramBuilder()
    scene = AddModelOScene(builder, config=config)
    ExportModelOScenePorts(builder, scene)
    return scene, builder.Build()


def test_ports_and_sizes_come_from_the_plant():
    scene, diagram = _build(HandSimulationConfig(camera_enabled=True))
    num_motors = scene.plant.num_actuated_dofs(scene.hand_instance)
    assert num_motors == 3
    assert scene.motor_goal_input.size() == num_motors
    assert scene.motor_measured_output.size() == num_motors
    assert diagram.GetInputPort("hand.position").size() == num_motors
    assert diagram.GetOutputPort("hand.position_measured").size() == num_motors
    assert diagram.HasOutputPort("camera.rgb_image")
    context = diagram.CreateDefaultContext()
    image = diagram.GetOutputPort("camera.rgb_image").Eval(context)
    assert (image.width(), image.height()) == (640, 480)
    simulator = Simulator(diagram)
    assert FindMotorGoalPort(simulator, scene) is diagram.GetInputPort("hand.position")


def test_camera_can_be_disabled():
    scene, diagram = _build(HandSimulationConfig(camera_enabled=False))
    assert scene.camera is None and scene.rgb_image_output is None
    assert not diagram.HasOutputPort("camera.rgb_image")


@pytest.mark.parametrize("field, value", [
    ("contact_model", "magic"), ("discrete_contact_approximation", "tamsi"),
    ("time_step", 0.0), ("object_name", "teapot")])
def test_bad_configuration_is_rejected(field, value):
    config = HandSimulationConfig(**{field: value})
    with pytest.raises(ValueError, match=repr(value)):
        AddModelOScene(DiagramBuilder(), config=config)


def test_servo_is_speed_limited_and_rejects_goals_outside_the_limits():
    time_step = 0.002
    servo = MotorServo(num_motors=3, time_step=time_step, max_speed=MOTOR_MAX_SPEED,
                       goal_lower=np.zeros(3), goal_upper=MOTOR_GOAL_UPPER)
    simulator = Simulator(servo)
    context = simulator.get_mutable_context()
    servo.get_input_port().FixValue(context, [1.0, 0.001, 0.0])
    simulator.AdvanceTo(0.1)
    setpoint = servo.get_output_port().Eval(context)
    # 46 rpm is about 4.8 rad/s: after 0.1 s the first motor is still on its way.
    assert setpoint[0] == pytest.approx(MOTOR_MAX_SPEED * 0.1, rel=0.05)
    assert setpoint[1] == pytest.approx(0.001)
    assert setpoint[3] == pytest.approx(MOTOR_MAX_SPEED)
    servo.get_input_port().FixValue(context, [MOTOR_GOAL_UPPER[0] + 0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match="outside the limits"):
        simulator.AdvanceTo(0.2)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_every_object_fits_between_the_open_fingers(name):
    scene, diagram = _build(HandSimulationConfig(object_name=name, camera_enabled=False))
    context = diagram.CreateDefaultContext()
    plant_context = scene.plant.GetMyContextFromRoot(context)
    contacts = scene.plant.get_contact_results_output_port().Eval(plant_context)
    assert contacts.num_point_pair_contacts() == 0
    assert contacts.num_hydroelastic_contacts() == 0


def test_configuration_loads_from_yaml():
    from pydrake.common.yaml import yaml_load_typed

    config = yaml_load_typed(
        schema=HandSimulationConfig,
        data="object_name: brush\ntime_step: 0.001\ngrasp_tensions: [30.0, 30.0, 40.0]\n"
             "pad_stiction: false\n")
    assert config.object_name == "brush"
    assert config.pad_stiction is False and HandSimulationConfig().pad_stiction is True
    assert config.time_step == 0.001
    assert config.grasp_tensions == [30.0, 30.0, 40.0]
    assert config.contact_model == HandSimulationConfig().contact_model
