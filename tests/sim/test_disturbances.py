"""Grasp-change disturbances: the push system, the spring change, their checks and the
scenario's ``disturbances``."""

from __future__ import annotations

import types

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from ijpf_drake.scenario import (
    HardwareStation,
    LoadScenario,
    ResolvedControllerConfig,
    Scenario,
    ValidateScenario,
)
from ijpf_drake.sim import AddModelOScene, HandSimulationConfig
from ijpf_drake.sim.disturbances import (
    CheckDisturbance,
    DisturbanceSchedule,
    Push,
    SpringChange,
)


@pytest.fixture(scope="module")
def scene_and_context():
    builder = DiagramBuilder()
    scene = AddModelOScene(builder, config=HandSimulationConfig(camera_enabled=False))
    diagram = builder.Build()
    return scene, diagram, diagram.CreateDefaultContext()


def _pushes(scene, context):
    forces = scene.push.get_output_port().Eval(scene.push.GetMyContextFromRoot(context))
    return [force for force in forces if force.body_index == scene.object_body.index()
            and np.linalg.norm(force.F_Bq_W.translational()) > 5.0]


def test_the_push_acts_on_the_object_for_its_duration_only(scene_and_context):
    scene, diagram, context = scene_and_context
    context = context.Clone()
    assert _pushes(scene, context) == []  # none by default
    schedule = DisturbanceSchedule(
        [Push(after_waypoints=2, force=[6.0, 0.0, 0.0], duration=0.2)],
        types.SimpleNamespace(scene=scene))
    context.SetTime(3.0)
    schedule.Apply(context, waypoints_reached=1, controlling=True)
    assert schedule.applied == [] and _pushes(scene, context) == []
    schedule.Apply(context, waypoints_reached=2, controlling=True)
    assert [entry["kind"] for entry in schedule.applied] == ["Push"]
    assert schedule.applied[0]["time"] == 3.0 and schedule.applied[0]["waypoints_reached"] == 2
    (push,) = _pushes(scene, context)
    plant_context = scene.plant.GetMyContextFromRoot(context)
    R_WC = scene.camera_frame.CalcPoseInWorld(plant_context).rotation()
    np.testing.assert_allclose(R_WC.inverse().multiply(push.F_Bq_W.translational()),
                               [6.0, 0.0, 0.0], atol=1e-12)
    context.SetTime(3.19)
    assert len(_pushes(scene, context)) == 1
    context.SetTime(3.2)
    assert _pushes(scene, context) == []
    schedule.Apply(context, waypoints_reached=5, controlling=True)
    assert len(schedule.applied) == 1  # once


def test_the_spring_change_scales_one_fingers_springs_once_control_has_started(
        scene_and_context):
    scene, diagram, context = scene_and_context
    context = context.Clone()
    plant = scene.plant
    plant_context = plant.GetMyContextFromRoot(context)

    def stiffness():
        from ijpf_drake.sim.disturbances import _finger_springs

        return {finger: [spring.GetStiffness(plant_context)
                         for spring in _finger_springs(plant, scene.hand_instance, finger)]
                for finger in ("right", "left", "thumb")}

    before = stiffness()
    schedule = DisturbanceSchedule([SpringChange(after_waypoints=0, finger="left", factor=1.5)],
                                   types.SimpleNamespace(scene=scene))
    schedule.Apply(context, waypoints_reached=0, controlling=False)  # still identifying
    assert stiffness() == before
    schedule.Apply(context, waypoints_reached=0, controlling=True)
    schedule.Apply(context, waypoints_reached=1, controlling=True)
    after = stiffness()
    np.testing.assert_allclose(after["left"], 1.5 * np.array(before["left"]))
    assert after["right"] == before["right"] and after["thumb"] == before["thumb"]
    assert schedule.applied[0]["finger"] == "left"


@pytest.mark.parametrize("disturbance, match", [
    (SpringChange(finger="index"), r"finger must be one of \['right', 'left', 'thumb'\]"),
    (SpringChange(factor=0.0), "factor must be a positive number"),
    (SpringChange(after_waypoints=-1), "after_waypoints must be an integer >= 0"),
    (Push(force=[1.0, 2.0]), "force must be 3 finite newtons"),
    (Push(force=[1.0, np.nan, 0.0]), "force must be 3 finite newtons"),
    (Push(duration=0.0), "duration must be a positive number of seconds"),
    ("push", "must be !SpringChange"),
])
def test_bad_disturbances_are_refused_in_one_line(disturbance, match):
    with pytest.raises(ValueError, match=match):
        CheckDisturbance(disturbance)


def test_a_scenario_lists_its_disturbances_in_yaml_and_they_are_checked():
    scenario = LoadScenario(scenario_text=(
        "{disturbances: [!SpringChange {after_waypoints: 3, finger: thumb, factor: 0.5}, "
        "!Push {after_waypoints: 4, force: [0.0, 2.0, 0.0], duration: 0.1}]}"))
    assert scenario.disturbances == [SpringChange(3, "thumb", 0.5),
                                     Push(4, [0.0, 2.0, 0.0], 0.1)]
    with pytest.raises(ValueError, match=r"scenario disturbances\[0\].factor must be"):
        LoadScenario(scenario_text="{disturbances: [!SpringChange {factor: -1.0}]}")
    with pytest.raises(ValueError, match="a !HardwareStation scenario takes none"):
        ValidateScenario(Scenario(station=HardwareStation(), disturbances=[Push()]))


def test_reidentification_needs_the_particle_filter_refinement_in_a_scenario():
    with pytest.raises(ValueError, match="controller.reidentify.after is 3: re-identification "
                                         "re-explores with the identifying filter"):
        LoadScenario(scenario_text="{filter: {variant: classic}, "
                                   "controller: {reidentify: {after: 3}}}")
    tempered = "filter: {variant: tempered}, controller: {refine: particle_filter, "
    with pytest.raises(ValueError, match="reidentify.moves is 5; expected an even number"):
        LoadScenario(scenario_text="{" + tempered + "reidentify: {after: 3, moves: 5}}}")
    scenario = LoadScenario(scenario_text="{" + tempered + "reidentify: {after: 3}}}")
    assert scenario.controller.reidentify.after == 3
    # Left out, it is on after 2 failed steps with the tempered filter's refinement (the
    # defaults) and off with any other.
    resolved = ResolvedControllerConfig(LoadScenario())
    assert (resolved.refine, resolved.reidentify.after) == ("particle_filter", 2)
    resolved = ResolvedControllerConfig(LoadScenario(scenario_text="{estimator: {name: kalman}}"))
    assert (resolved.refine, resolved.reidentify.after) == ("rls", 0)
