"""The shipped model files, the object registry and the model's structure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from ijpf_drake.sim import OBJECT_NAMES, ConfigureParser, get_object
from ijpf_drake.sim.model_files import GenerateModelFiles
from ijpf_drake.sim.model_o_parameters import FINGER_NAMES, MODEL_O
from ijpf_drake.sim.objects import MODELS_DIR


def test_shipped_models_equal_a_fresh_generation():
    files = GenerateModelFiles()
    assert "model_o/model_o.sdf" in files and "package.xml" in files
    for relative, contents in files.items():
        path = MODELS_DIR / relative
        assert path.is_file(), f"{relative} is missing: run scripts/generate_models.py"
        assert path.read_bytes() == contents, f"{relative} differs from its generation"


def test_object_registry():
    assert OBJECT_NAMES == ("white_cuboid", "yellow_cylinder", "blue_oval", "red_hexagon",
                            "yellow_pear", "green_cube", "blue_prism", "brush")
    ids = [get_object(name).tag_id for name in OBJECT_NAMES]
    assert len(set(ids)) == len(ids)
    for name in OBJECT_NAMES:
        spec = get_object(name)
        assert spec.sdf_path.is_file()
        assert spec.sdf_url == f"package://ijpf_drake/objects/{name}.sdf"
        assert 0.005 < spec.tag_size_m < 0.03


def test_unknown_object_lists_the_known_ones():
    with pytest.raises(ValueError, match="'teapot'.*white_cuboid.*brush"):
        get_object("teapot")


def test_hand_parses_with_three_motors_three_tendons_and_springs():
    plant = MultibodyPlant(0.002)
    parser = Parser(plant)
    ConfigureParser(parser)
    (hand,) = parser.AddModels(url="package://ijpf_drake/model_o/model_o.sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("palm", hand))
    plant.Finalize()
    # Only the motor spools are actuated: the finger joints have zero effort.
    assert plant.num_actuators() == len(FINGER_NAMES)
    assert [plant.get_joint_actuator(i).joint().name()
            for i in plant.GetJointActuatorIndices(hand)] == [
                f"{name}_motor_joint" for name in FINGER_NAMES]
    for index in plant.GetJointActuatorIndices(hand):
        actuator = plant.get_joint_actuator(index)
        assert actuator.effort_limit() == pytest.approx(MODEL_O.motor.stall_torque)
        assert actuator.has_controller()
    # The tendons, the held swivels of the right and left fingers and the
    # sideways compliance of every finger.
    assert plant.num_constraints() == 2 * len(FINGER_NAMES) + 2
    assert plant.num_force_elements() == 1 + 2 * len(FINGER_NAMES)  # gravity + springs
    for name in ("right", "left"):
        swivel = plant.GetJointByName(f"{name}_swivel", hand)
        assert swivel.num_velocities() == 1
    assert plant.GetJointByName("thumb_swivel", hand).num_velocities() == 0
    for name in FINGER_NAMES:
        lateral = plant.GetJointByName(f"{name}_lateral_joint", hand)
        assert lateral.num_velocities() == 1
        assert lateral.child_body().name() == f"{name}_lateral"
    joint = plant.GetJointByName("thumb_proximal_joint", hand)
    assert joint.position_lower_limits()[0] == pytest.approx(MODEL_O.joints.proximal_lower)
    assert joint.position_upper_limits()[0] == pytest.approx(MODEL_O.joints.proximal_upper)


def test_finger_geometry_matches_the_public_facts():
    bases = MODEL_O.finger_bases()
    assert bases["right"][0] - bases["left"][0] == pytest.approx(0.052)
    assert bases["right"][1] - bases["thumb"][1] == pytest.approx(0.070)
    directions = MODEL_O.finger_closing_directions()
    # 45 degrees abduction: each swivelling finger curls 45 degrees off the
    # thumb direction, towards the other finger.
    for name, sign in (("right", -1.0), ("left", 1.0)):
        dx, dy = directions[name]
        assert math.degrees(math.atan2(sign * dx, -dy)) == pytest.approx(45.0)
    assert np.allclose(directions["thumb"], (0.0, 1.0))
    assert MODEL_O.finger.proximal_length == pytest.approx(0.0625)
    assert MODEL_O.finger.distal_length == pytest.approx(0.048)
    ratio = MODEL_O.tendon.proximal_pulley_radius / MODEL_O.tendon.distal_pulley_radius
    assert ratio == pytest.approx(2.0)
    assert MODEL_O.joints.distal_stiffness / MODEL_O.joints.proximal_stiffness == pytest.approx(1.6)


def test_every_contact_geometry_states_the_dissipation_sap_uses():
    # SAP ignores hunt_crossley_dissipation; a geometry without a
    # relaxation_time would silently run on SceneGraph's default instead.
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.002)
    parser = Parser(plant)
    ConfigureParser(parser)
    parser.AddModels(url="package://ijpf_drake/model_o/model_o.sdf")
    for name in OBJECT_NAMES:
        parser.AddModels(url=get_object(name).sdf_url)
    inspector = scene_graph.model_inspector()
    collisions = inspector.GetAllGeometryIds(Role.kProximity)
    assert len(collisions) >= 10 + len(OBJECT_NAMES)
    for geometry in collisions:
        properties = inspector.GetProximityProperties(geometry)
        assert properties.HasProperty("material", "relaxation_time"), inspector.GetName(geometry)
        assert properties.GetProperty("material", "relaxation_time") == \
            MODEL_O.contact.relaxation_time, inspector.GetName(geometry)
