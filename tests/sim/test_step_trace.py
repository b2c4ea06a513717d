"""``ijpf sim step``: the time course of one motor step of the simulated grasp."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder

from ijpf_drake import cli
from ijpf_drake.sim.scene import AddModelOScene, HandSimulationConfig
from ijpf_drake.sim.step_trace import CalcObjectRotationMrad, FormatTrace, TraceMotorStep
from tests.command_line import BadInput


def test_the_cuboid_settles_from_a_thumb_step_and_returns(capsys):
    assert cli.main(["sim", "step", "--object", "white_cuboid", "--motor", "thumb",
                     "--duration", "0.8", "--settle", "0.2", "--json"]) == 0
    trace = json.loads(capsys.readouterr().out)
    assert trace["object"] == "white_cuboid" and trace["motor"] == "thumb"
    times = trace["times_s"]
    assert times == [0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.8] * 2
    assert trace["phase"] == ["step"] * 8 + ["return"] * 8
    pom = np.array(trace["pom_mm"])
    motors = np.array(trace["motor_mrad"])
    # The thumb's spool follows its 20 mrad step within 10 ms (the servo's
    # speed limit); the other two stay.
    assert 19.0 < motors[0, 2] < 20.5
    assert np.all(np.abs(motors[:8, :2]) < 0.5)
    # The thumb pushes the cuboid towards the fingers (+y in the camera
    # frame); the cuboid settles within the 0.4 s window of `ijpf sim grasp`.
    assert pom[6, 1] > 0.1
    assert trace["step_at_window_mm"] == pytest.approx(np.linalg.norm(pom[6]))
    assert trace["step_at_end_mm"] == pytest.approx(np.linalg.norm(pom[7]))
    assert abs(trace["step_at_end_mm"] - trace["step_at_window_mm"]) < 0.02
    assert trace["return_error_mm"] == pytest.approx(np.linalg.norm(pom[-1]))
    # Back within issue 3's 0.02 mm of a step cycle, plus what its drift
    # target (0.02 mm/s) allows over the 1.6 s the step and return take here
    # (`ijpf sim grasp` returns after 0.8 s, past a 10 s hold).
    assert trace["return_error_mm"] < 0.02 + 0.02 * 1.6
    # The tendon tension rises with the step and falls back with the return.
    tensions = np.array(trace["tendon_tension_n"])
    assert tensions[0, 2] > 0.5 and abs(tensions[-1, 2]) < 0.2
    # Every hand joint but the three spools is reported.
    assert {"thumb_proximal_joint", "thumb_distal_joint", "right_lateral_joint",
            "left_swivel"} <= set(trace["joints_mrad"])
    assert not any("motor" in name for name in trace["joints_mrad"])
    assert all(len(values) == 16 for values in trace["joints_mrad"].values())
    # The three pads hold the cuboid, inside the friction cone (mu = 1).
    assert len(trace["contacts"]) == 16
    for sample in trace["contacts"]:
        held = {c["bodies"][0] if c["bodies"][1] == "white_cuboid" else c["bodies"][1]: c
                for c in sample if "white_cuboid" in c["bodies"]}
        assert set(held) == {"right_distal", "left_distal", "thumb_distal"}
        for contact in held.values():
            assert contact["normal_force_n"] > 1.0
            assert 0.0 <= contact["tangential_ratio"] < 1.0
            assert 0.0 <= contact["slip_mm_per_s"] < 1.0
            assert 0.0 <= contact["spin_mrad_per_s"] < 1000.0
            assert 0.0 <= contact["roll_mrad_per_s"] < 1000.0
    # The cuboid turns a little with the push and then holds its attitude.
    rotation = np.linalg.norm(trace["object_rotation_mrad"], axis=1)
    assert rotation.shape == (16,)
    assert 0.5 < rotation[6] < 10.0
    assert abs(rotation[7] - rotation[6]) < 0.2


def test_the_hexagon_creeps_by_turning_on_its_pads_at_little_slip():
    # docs/results/grasps.md: without the stiction contact model,
    # after a thumb step the hexagon keeps turning (and its POM keeps moving)
    # long after the 0.4 s window, while its pads slip at a hundredth of the
    # POM's speed: it pivots on them.
    trace = TraceMotorStep("red_hexagon", motor="thumb", duration=0.8, settle=0.2,
                           config=HandSimulationConfig(pad_stiction=False))
    rotation = np.linalg.norm(trace.object_rotation_mrad, axis=1)
    window, end = trace.times_s.index(0.4), trace.times_s.index(0.8)
    assert rotation[end] > 1.15 * rotation[window] > 0.5
    pom_speed = (trace.step_at_end_mm - trace.step_at_window_mm) / 0.4
    assert pom_speed > 0.05
    held = [c for c in trace.contacts[end] if "red_hexagon" in c["bodies"]]
    assert len(held) == 3
    assert max(c["slip_mm_per_s"] for c in held) < 0.2 * pom_speed
    assert max(c["spin_mrad_per_s"] for c in held) > 0.5


def test_object_rotation_is_the_camera_frame_rotation_vector():
    builder = DiagramBuilder()
    scene = AddModelOScene(builder, config=HandSimulationConfig(object_name="green_cube",
                                                                camera_enabled=False))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant = scene.plant
    plant_context = plant.GetMyContextFromRoot(context)
    R_WC = scene.camera_frame.CalcRotationMatrixInWorld(plant_context)
    X_WO = scene.object_body.EvalPoseInWorld(plant_context)
    # Start from an attitude far from the camera's axes, so that a rotation
    # vector in the object's frame would differ from one in the camera's.
    X_WO.set_rotation(R_WC.multiply(RotationMatrix(RollPitchYaw(0.3, -0.5, 0.8))))
    plant.SetFreeBodyPose(plant_context, scene.object_body, X_WO)
    R_CO0 = plant.CalcRelativeRotationMatrix(plant_context, scene.camera_frame,
                                             scene.object_body.body_frame())
    assert np.allclose(CalcObjectRotationMrad(scene, plant_context, R_CO0), 0.0)
    # Turn the object by 2 mrad about the camera's x and 1 mrad about its z.
    turn_C = RotationMatrix(RollPitchYaw(0.002, 0.0, 0.0)).multiply(
        RotationMatrix(RollPitchYaw(0.0, 0.0, 0.001)))
    X_WO.set_rotation(R_WC.multiply(turn_C).multiply(R_WC.inverse()).multiply(X_WO.rotation()))
    plant.SetFreeBodyPose(plant_context, scene.object_body, X_WO)
    rotation = CalcObjectRotationMrad(scene, plant_context, R_CO0)
    assert rotation == pytest.approx([2.0, 0.0, 1.0], abs=2e-3)


def test_the_table_names_the_stepped_motor_and_summarises():
    trace = TraceMotorStep("white_cuboid", motor="right", duration=0.05, settle=0.0)
    assert trace.times_s == [0.01, 0.02, 0.05] * 2
    assert trace.step_at_window_mm is None
    table = FormatTrace(trace)
    assert "right motor mrad" in table and "right tendon N" in table
    assert "white_cuboid, right +0.02 rad: POM - mm at 0.4 s" in table
    assert "object rotation mrad" in table and "spin mrad/s (max)" in table
    assert "the object turned" in table
    assert len(table.splitlines()) == 2 + 6 + 2


@pytest.mark.parametrize("option, value, message", [
    ("--motor", "index", "motor 'index' is not one of"),
    ("--step", "0", "step must be a nonzero angle"),
    ("--step", "0.5", "step must be a nonzero angle"),
    ("--duration", "0.001", "duration must be at least 0.01 s"),
    ("--settle", "-1", "settle must not be negative"),
    ("--object", "teapot", "unknown object 'teapot'"),
    ("--time_step", "0", "time_step 0.0 must be positive"),
])
def test_cli_rejects_bad_options(option, value, message, capsys):
    BadInput(capsys, ["sim", "step", option, value], message)
