"""The optional stiction springs between the pads and the object."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from ijpf_drake import cli
from ijpf_drake.sim.grasp import BuildGraspedScene
from ijpf_drake.sim.scene import HandSimulationConfig
from ijpf_drake.sim.stiction import PadStiction

_PAD_STATE = 21


@pytest.fixture(scope="module")
def grasped_cube():
    grasped = BuildGraspedScene(HandSimulationConfig(object_name="green_cube",
                                                     camera_enabled=False, pad_stiction=True))
    context = grasped.simulator.get_mutable_context()
    grasped.simulator.AdvanceTo(context.get_time() + 0.01)
    return grasped


def test_the_springs_are_off_unless_configured():
    grasped = BuildGraspedScene(HandSimulationConfig(object_name="green_cube",
                                                     camera_enabled=False))
    assert grasped.scene.stiction is None


def test_the_settled_grasp_anchors_all_three_pads(grasped_cube):
    scene = grasped_cube.scene
    context = scene.stiction.GetMyContextFromRoot(grasped_cube.simulator.get_context())
    assert scene.stiction.IsEnabled(context)
    assert scene.stiction.GetAnchoredPads(context) == [
        "right_distal", "left_distal", "thumb_distal"]


def test_the_springs_obey_coulomb_and_the_anchor_slides(grasped_cube):
    scene, simulator = grasped_cube.scene, grasped_cube.simulator
    stiction = scene.stiction
    context = stiction.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    state = context.get_discrete_state_vector().value().copy()
    # Twist the thumb pad's anchor half a radian about its contact normal:
    # far past what friction can hold.
    block = slice(1 + 2 * _PAD_STATE, 1 + 3 * _PAD_STATE)
    pad = state[block]
    n_P, fn, rho = pad[16:19], pad[19], pad[20]
    R_PO0 = RotationMatrix(pad[1:10].reshape(3, 3))
    pad[1:10] = RotationMatrix(AngleAxis(0.5, n_P)).multiply(R_PO0).matrix().reshape(9)
    state[block] = pad
    context.SetDiscreteState(state)
    forces = stiction.get_output_port().Eval(context)
    thumb = scene.plant.GetBodyByName("thumb_distal").index()
    (on_thumb,) = [f for f in forces if f.body_index == thumb]
    mu = 2.0 * 1.0 * 0.6 / 1.6
    torque = np.linalg.norm(on_thumb.F_Bq_W.rotational())
    assert fn > 1.0 and 0.001 < rho < 0.01
    assert torque == pytest.approx(mu * fn * rho, rel=1e-6)
    assert np.linalg.norm(on_thumb.F_Bq_W.translational()) <= mu * fn * (1 + 1e-9)
    # One update slides the anchor back to the cap: the spring then holds
    # exactly the friction limit (the contact force may change a little).
    updated = stiction.EvalUniquePeriodicDiscreteUpdate(context).value()
    context.SetDiscreteState(updated)
    forces = stiction.get_output_port().Eval(context)
    (on_thumb,) = [f for f in forces if f.body_index == thumb]
    fn = updated[block][19]
    rho = updated[block][20]
    assert np.linalg.norm(on_thumb.F_Bq_W.rotational()) == pytest.approx(mu * fn * rho, rel=0.05)
    twist = RotationMatrix(updated[block][1:10].reshape(3, 3)).multiply(R_PO0.inverse())
    assert twist.ToAngleAxis().angle() < 0.01


def test_disabling_releases_every_anchor(grasped_cube):
    stiction = grasped_cube.scene.stiction
    root = grasped_cube.simulator.get_context().Clone()
    context = stiction.GetMyMutableContextFromRoot(root)
    stiction.SetEnabled(context, False)
    assert not stiction.IsEnabled(context)
    assert stiction.GetAnchoredPads(context) == []
    assert stiction.get_output_port().Eval(context) == []


def test_the_hexagon_stops_turning_on_its_pads(capsys):
    # Without the springs the hexagon keeps turning for a second after a
    # thumb step (test_step_trace); with them it stops within 0.3 s.
    assert cli.main(["sim", "step", "--object", "red_hexagon", "--motor", "thumb",
                     "--duration", "0.8", "--settle", "0.2", "--pad_stiction", "--json"]) == 0
    trace = json.loads(capsys.readouterr().out)
    rotation = np.linalg.norm(trace["object_rotation_mrad"], axis=1)
    window, end = trace["times_s"].index(0.4), trace["times_s"].index(0.8)
    assert rotation[window] < 0.6
    assert rotation[end] < rotation[window] + 0.05
    assert trace["step_at_end_mm"] - trace["step_at_window_mm"] < 0.02


@pytest.mark.parametrize("field, value, message", [
    ("friction", -1.0, "friction must be a finite non-negative number"),
    ("torsional_stiffness", float("nan"), "torsional_stiffness must be"),
    ("time_step", 0.0, "time_step must be positive"),
    ("pad_bodies", [], "pad_bodies is empty"),
])
def test_bad_parameters_are_refused(grasped_cube, field, value, message):
    plant = grasped_cube.scene.plant
    arguments = dict(plant=plant, object_body=grasped_cube.scene.object_body,
                     pad_bodies=[plant.GetBodyByName("thumb_distal")], friction=0.75,
                     torsional_stiffness=1.0, torsional_damping=0.0,
                     tangential_stiffness=1.0, tangential_damping=0.0, time_step=0.002)
    arguments[field] = value
    with pytest.raises(ValueError, match=message):
        PadStiction(**arguments)
