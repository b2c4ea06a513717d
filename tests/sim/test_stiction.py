"""The stiction springs between the pads and the object (the default contact model)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator

from ijpf_drake import cli
from ijpf_drake.sim.grasp import BuildGraspedScene
from ijpf_drake.sim.model_o_parameters import MODEL_O
from ijpf_drake.sim.scene import HandSimulationConfig
from ijpf_drake.sim.stiction import CalcSlipAtContact, PadStiction

_PAD_STATE = 16


@pytest.fixture(scope="module")
def grasped_cube():
    grasped = BuildGraspedScene(HandSimulationConfig(object_name="green_cube",
                                                     camera_enabled=False, pad_stiction=True))
    context = grasped.simulator.get_mutable_context()
    grasped.simulator.AdvanceTo(context.get_time() + 0.01)
    return grasped


def _relaxation_times(scene) -> set:
    inspector = scene.scene_graph.model_inspector()
    plant = scene.plant
    return {inspector.GetProximityProperties(geometry).GetProperty("material", "relaxation_time")
            for instance in (scene.hand_instance, scene.object_instance)
            for body in plant.GetBodyIndices(instance)
            for geometry in plant.GetCollisionGeometriesForBody(plant.get_body(body))}


def test_the_springs_are_off_when_configured_off(grasped_cube):
    grasped = BuildGraspedScene(HandSimulationConfig(object_name="green_cube",
                                                     camera_enabled=False, pad_stiction=False))
    assert grasped.scene.stiction is None
    # The stiction contact model also lowers SAP's relaxation time on every
    # contact geometry of the hand and the object.
    assert _relaxation_times(grasped.scene) == {MODEL_O.contact.relaxation_time}
    assert _relaxation_times(grasped_cube.scene) == {MODEL_O.contact.stiction_relaxation_time}


def test_the_settled_grasp_gives_all_three_pads_springs(grasped_cube):
    scene = grasped_cube.scene
    context = scene.stiction.GetMyContextFromRoot(grasped_cube.simulator.get_context())
    assert scene.stiction.IsEnabled(context)
    assert scene.stiction.GetActivePads(context) == [
        "right_distal", "left_distal", "thumb_distal"]
    with pytest.raises(ValueError, match="unknown pad 'palm'.*'thumb_distal'"):
        scene.stiction.GetPadSpring(context, "palm")


def test_rolling_does_not_slip_but_sliding_and_spinning_do():
    # A pad of 10 mm radius centred at the origin touches a still object at
    # p_WC, 10 mm below, with the normal along z.
    X_WO, X_WP = RigidTransform([0.0, 0.0, -0.03]), RigidTransform()
    still = SpatialVelocity(np.zeros(3), np.zeros(3))
    p_WC, n_W = np.array([0.0, 0.0, -0.01]), np.array([0.0, 0.0, 1.0])
    rolling = SpatialVelocity([1.0, 0.0, 0.0], [0.0, -0.01, 0.0])
    slip, spin = CalcSlipAtContact(X_WO, still, X_WP, rolling, p_WC, n_W)
    np.testing.assert_allclose(slip, 0.0, atol=1e-15)
    assert spin == 0.0
    sliding = SpatialVelocity([0.0, 0.0, 0.0], [0.002, 0.0, 0.003])
    slip, spin = CalcSlipAtContact(X_WO, still, X_WP, sliding, p_WC, n_W)
    np.testing.assert_allclose(slip, [-0.002, 0.0, 0.0], atol=1e-15)
    spinning = SpatialVelocity([0.0, 0.0, 0.5], [0.0, 0.0, 0.0])
    slip, spin = CalcSlipAtContact(X_WO, still, X_WP, spinning, p_WC, n_W)
    np.testing.assert_allclose(slip, 0.0, atol=1e-15)
    assert spin == -0.5


def _thumb_contact(scene, plant_context):
    results = scene.plant.get_contact_results_output_port().Eval(plant_context)
    thumb = scene.plant.GetBodyByName("thumb_distal")
    inspector = scene.scene_graph.model_inspector()
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        bodies = {scene.plant.GetBodyFromFrameId(inspector.GetFrameId(g)).index()
                  for g in (surface.id_M(), surface.id_N())}
        if bodies == {thumb.index(), scene.object_body.index()}:
            return info
    raise AssertionError("the thumb does not touch the cube")


def _friction_on_cube(scene, plant_context, info, n_W):
    """SAP's tangential force and torsion on the cube at the thumb's contact."""
    inspector = scene.scene_graph.model_inspector()
    on_a = scene.plant.GetBodyFromFrameId(inspector.GetFrameId(
        info.contact_surface().id_M())).index() == scene.object_body.index()
    sign = 1.0 if on_a else -1.0
    force, moment = sign * info.F_Ac_W().translational(), sign * info.F_Ac_W().rotational()
    return force - (force @ n_W) * n_W, float(moment @ n_W), abs(float(force @ n_W))


@pytest.fixture(scope="module")
def sap_loaded_cube(grasped_cube):
    """The grasped cube after 0.05 s with the springs off: SAP's friction
    holds the tangential loads. Returns (root context, simulator)."""
    root = grasped_cube.simulator.get_context().Clone()
    grasped_cube.scene.stiction.SetEnabled(
        grasped_cube.scene.stiction.GetMyMutableContextFromRoot(root), False)
    simulator = Simulator(grasped_cube.diagram, root)
    simulator.AdvanceTo(root.get_time() + 0.05)
    return root, simulator


def test_a_pad_that_sticks_takes_over_what_sap_friction_holds(grasped_cube, sap_loaded_cube):
    scene, contact = grasped_cube.scene, MODEL_O.contact
    stiction = scene.stiction
    root = sap_loaded_cube[0].Clone()
    context = stiction.GetMyMutableContextFromRoot(root)
    plant_context = scene.plant.GetMyContextFromRoot(root)
    info = _thumb_contact(scene, plant_context)
    stiction.SetEnabled(context, True)
    block = slice(1 + 2 * _PAD_STATE, 1 + 3 * _PAD_STATE)
    updated = stiction.EvalUniquePeriodicDiscreteUpdate(context).value()
    context.SetDiscreteState(updated)
    spring = stiction.GetPadSpring(context, "thumb_distal")
    friction, torsion, normal = _friction_on_cube(scene, plant_context, info, spring.normal_W)
    assert np.linalg.norm(friction) > 0.05
    # The springs pull the cube with SAP's friction (within their caps: the
    # whole Coulomb limits, SAP's share passing to them).
    np.testing.assert_allclose(-contact.stiction_tangential_stiffness * spring.stretch_W,
                               friction, rtol=1e-9, atol=1e-12)
    assert -contact.stiction_torsional_stiffness * spring.twist == pytest.approx(
        torsion, rel=1e-9, abs=1e-12)
    mu = 2.0 * 1.0 * 0.6 / 1.6
    assert updated[block][14] == pytest.approx(mu * normal, rel=1e-9)
    # Then SAP's friction is left (almost) nothing to hold.
    simulator = Simulator(grasped_cube.diagram, root)
    simulator.AdvanceTo(root.get_time() + 0.05)
    info = _thumb_contact(scene, plant_context)
    after, _, _ = _friction_on_cube(scene, plant_context, info, spring.normal_W)
    assert np.linalg.norm(after) < 0.1 * np.linalg.norm(friction)


def test_the_springs_obey_coulomb_less_what_sap_friction_carries(grasped_cube, sap_loaded_cube):
    scene = grasped_cube.scene
    stiction, contact = scene.stiction, MODEL_O.contact
    root = sap_loaded_cube[0].Clone()
    context = stiction.GetMyMutableContextFromRoot(root)
    plant_context = scene.plant.GetMyContextFromRoot(root)
    # Springs on every pad (one update), while SAP's friction still holds
    # the loads (the contact results are those of the springless steps).
    stiction.SetEnabled(context, True)
    context.SetDiscreteState(stiction.EvalUniquePeriodicDiscreteUpdate(context).value())
    n_W = stiction.GetPadSpring(context, "thumb_distal").normal_W
    # Twist the thumb's spring half a radian and stretch it 0.1 m across the
    # normal: far past what friction can hold.
    state = context.get_discrete_state_vector().value().copy()
    block = slice(1 + 2 * _PAD_STATE, 1 + 3 * _PAD_STATE)
    R_WP = scene.plant.GetBodyByName("thumb_distal").body_frame().CalcPoseInWorld(
        plant_context).rotation()
    across = np.cross(n_W, [1.0, 0.0, 0.0])
    state[block][10:13] = R_WP.inverse().multiply(0.1 * across / np.linalg.norm(across))
    state[block][13] = 0.5
    context.SetDiscreteState(state)
    spring = stiction.GetPadSpring(context, "thumb_distal")
    assert spring.force_cap > 0.1 and 1e-4 < spring.torque_cap < 0.1
    forces = stiction.get_output_port().Eval(context)
    thumb = scene.plant.GetBodyByName("thumb_distal").index()
    (on_thumb,) = [f for f in forces if f.body_index == thumb]
    assert np.linalg.norm(on_thumb.F_Bq_W.rotational()) == pytest.approx(spring.torque_cap,
                                                                          rel=1e-9)
    assert np.linalg.norm(on_thumb.F_Bq_W.translational()) == pytest.approx(spring.force_cap,
                                                                            rel=1e-9)
    # One update clips the springs to the caps, which are Coulomb's less the
    # friction that SAP carries at the thumb (from the same contact results).
    info = _thumb_contact(scene, plant_context)
    friction, torsion, normal = _friction_on_cube(scene, plant_context, info, n_W)
    rho = (2.0 / 3.0) * np.sqrt(info.contact_surface().total_area() / np.pi)
    mu = 2.0 * 1.0 * 0.6 / 1.6
    updated = stiction.EvalUniquePeriodicDiscreteUpdate(context).value()[block]
    force_cap, torque_cap = updated[14], updated[15]
    assert normal > 1.0 and np.linalg.norm(friction) > 0.05
    assert force_cap == pytest.approx(mu * normal - np.linalg.norm(friction), rel=1e-9)
    assert torque_cap == pytest.approx(mu * normal * rho - abs(torsion), rel=1e-9)
    assert updated[13] == pytest.approx(torque_cap / contact.stiction_torsional_stiffness,
                                        rel=1e-9)
    assert np.linalg.norm(updated[10:13]) == pytest.approx(
        force_cap / contact.stiction_tangential_stiffness, rel=1e-9)


def test_disabling_releases_every_pad(grasped_cube):
    stiction = grasped_cube.scene.stiction
    root = grasped_cube.simulator.get_context().Clone()
    context = stiction.GetMyMutableContextFromRoot(root)
    stiction.SetEnabled(context, False)
    assert not stiction.IsEnabled(context)
    assert stiction.GetActivePads(context) == []
    assert stiction.get_output_port().Eval(context) == []
    assert stiction.GetPadSpring(context, "thumb_distal").force_cap == 0.0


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
