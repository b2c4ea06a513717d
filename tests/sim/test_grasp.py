"""Grasp acquisition, the palm camera and the tag, the grasp-quality report."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.math import RotationMatrix

from ijpf_drake import cli
from ijpf_drake.sim import (
    CAMERA_INTRINSICS,
    OBJECT_NAMES,
    BuildGraspedScene,
    CalcPomPoseInCamera,
    CalcTendonTensions,
    DetectTagPose,
    HandSimulationConfig,
)
from ijpf_drake.sim.grasp_report import MeasureGraspQuality
from ijpf_drake.sim.model_o_parameters import MODEL_O
from ijpf_drake.sim.pom import ProjectTagCorners, VectorToPose
from tests.command_line import BadInput


def _grasped(name):
    grasped = BuildGraspedScene(HandSimulationConfig(object_name=name))
    return grasped.scene, grasped.diagram, grasped.simulator, grasped.report


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_every_object_is_grasped_holds_and_its_tag_decodes(name):
    scene, diagram, simulator, report = _grasped(name)
    context = simulator.get_mutable_context()
    assert report.closed
    assert np.all(report.tendon_tensions > 0.0)
    # The goal input still holds the goals that hold the grasp.
    assert np.allclose(diagram.GetInputPort("hand.position").Eval(context), report.motor_goals)
    # Each servo sits behind its goal by its load over its position gain (a
    # P servo holding the tendon's torque), the same for every object.
    measured = diagram.GetOutputPort("hand.position_measured").Eval(context)
    torques = report.tendon_tensions * MODEL_O.tendon.motor_spool_radius
    assert np.allclose(measured, report.motor_goals - torques / MODEL_O.motor.position_gain,
                       atol=0.005)

    truth = CalcPomPoseInCamera(scene, context)
    spec = scene.object_spec
    # The tag's black square, 10 px inside the image (the yellow cylinder's
    # white border reaches the image's lower edge; the tag still decodes).
    corners = ProjectTagCorners(truth, full_edge_m=spec.tag_size_m,
                                intrinsics=CAMERA_INTRINSICS)
    assert np.all(corners > 10.0)
    assert np.all(corners[:, 0] < CAMERA_INTRINSICS.width - 10.0)
    assert np.all(corners[:, 1] < CAMERA_INTRINSICS.height - 10.0)
    image = diagram.GetOutputPort("camera.rgb_image").Eval(context)
    seen = DetectTagPose(image, tag_id=spec.tag_id, tag_size_m=spec.tag_size_m,
                         intrinsics=CAMERA_INTRINSICS)
    assert seen is not None
    assert np.linalg.norm(seen[:3] - truth[:3]) < 0.5e-3
    # Same frame convention: the detected and true orientations agree.
    R = VectorToPose(seen).rotation().inverse() @ VectorToPose(truth).rotation()
    assert np.degrees(R.ToAngleAxis().angle()) < 3.0
    # Another id is not reported.
    assert DetectTagPose(image, tag_id=spec.tag_id + 100, tag_size_m=spec.tag_size_m,
                         intrinsics=CAMERA_INTRINSICS) is None

    # Holds for a second under gravity at constant goals.
    simulator.AdvanceTo(context.get_time() + 1.0)
    later = CalcPomPoseInCamera(scene, context)
    assert np.linalg.norm(later[:3] - truth[:3]) < 0.1e-3
    plant_context = scene.plant.GetMyContextFromRoot(context)
    assert np.all(CalcTendonTensions(scene, plant_context) > 0.0)


def test_pose_vector_round_trip():
    pose = np.array([0.01, -0.02, 0.05, *RotationMatrix.MakeXRotation(0.3).ToQuaternion().wxyz()])
    X = VectorToPose(pose)
    assert np.allclose(X.translation(), pose[:3])
    with pytest.raises(ValueError, match="7-vector"):
        VectorToPose(np.zeros(6))


def test_grasp_quality_of_the_green_cube():
    quality = MeasureGraspQuality("green_cube", hold_time=2.0)
    assert quality.holds
    assert quality.drift_mm_per_s < 0.02
    jacobian = np.array(quality.jacobian_mm_per_rad)
    assert jacobian.shape == (3, 3)
    assert np.linalg.matrix_rank(jacobian, tol=1e-3 * np.abs(jacobian).max()) == 3
    # The targets.
    assert quality.condition_number < 20.0
    assert quality.return_error_mm < 0.02
    assert quality.settling_time_s < 0.3
    assert quality.tag_detected and quality.tag_in_view
    assert quality.tag_error_mm < 0.5
    assert all(0.02 < step < 2.0 for step in quality.step_response_mm)


def test_cli_rejects_an_unknown_object(capsys):
    BadInput(capsys, ["sim", "grasp", "--object", "teapot"], "unknown object 'teapot'")


@pytest.mark.parametrize("option, value", [("--step_time", "0"), ("--step_time", "nan"),
                                           ("--hold_time", "-1"), ("--step", "0")])
def test_cli_rejects_a_measurement_time_or_step_that_is_not_positive(option, value, capsys):
    BadInput(capsys, ["sim", "grasp", "--object", "green_cube", option, value],
             option.lstrip("-") + " must be greater than")


@pytest.mark.parametrize("tensions", [["80", "-1", "160"], ["80", "nan", "160"]])
def test_cli_rejects_a_grasp_tension_that_is_not_positive(tensions, capsys):
    BadInput(capsys, ["sim", "grasp", "--object", "green_cube", "--grasp_tensions", *tensions],
             r"grasp_tensions \[80.0, .*must be three finite")


def test_grasp_tensions_reach_the_grasp():
    config = HandSimulationConfig(object_name="green_cube", grasp_tensions=[60.0, 60.0, 160.0])
    report = BuildGraspedScene(config).report
    assert np.allclose(report.tendon_tensions[:2], 60.0, rtol=0.15)
    assert report.tendon_tensions[0] < 0.85 * 80.0


@pytest.mark.slow
def test_cli_full_report_of_all_objects(capsys):
    assert cli.main(["sim", "grasp", "--object", "all", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert [r["object"] for r in results] == list(OBJECT_NAMES)
    for r in results:
        # The targets, on every object.
        assert r["holds"], r["object"]
        assert r["drift_mm_per_s"] < 0.02, r["object"]
        assert r["tag_error_mm"] is not None and r["tag_error_mm"] < 0.5, r["object"]
        assert r["tag_in_view"], r["object"]
        assert all(0.02 < step < 2.0 for step in r["step_response_mm"]), r["object"]
        assert r["condition_number"] < 20.0, r["object"]
        assert r["return_error_mm"] < 0.02, r["object"]
        assert r["settling_time_s"] < 0.3, r["object"]
