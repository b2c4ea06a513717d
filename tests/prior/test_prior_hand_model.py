"""The batched hand kinematics against the MultibodyPlant's own."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from ijpf_drake.prior_sampling.hand_model import (
    BuildHandPlant,
    ExtractHandModel,
    chain_angles,
    finger_chain_positions_and_jacobians,
    fingertip_positions_and_jacobians,
    pad_normals,
    pad_points,
)
from ijpf_drake.sim.model_o_parameters import MODEL_O


@pytest.fixture(scope="module")
def plant_and_model():
    plant, scene_graph, hand, sdf_path = BuildHandPlant()
    model = ExtractHandModel(plant, scene_graph, hand, sdf_path=sdf_path)
    return plant, hand, model


def test_kinematics_match_the_plant(plant_and_model):
    plant, hand, model = plant_and_model
    rng = np.random.default_rng(3)
    n = 12
    q = rng.uniform(model.lower, model.upper, (n, 3, 2))
    points = pad_points(model, rng.uniform(-1.0, 1.0, (n, 3)))
    p, J, _, rotations, _ = fingertip_positions_and_jacobians(model, q, points, frames=True)
    context = plant.CreateDefaultContext()
    camera = plant.GetFrameByName("camera_optical", hand)
    for i in range(n):
        for f, names in enumerate(model.joint_names):
            for j, name in enumerate(names):
                plant.GetJointByName(name, hand).set_angle(context, q[i, f, j])
        for f, names in enumerate(model.joint_names):
            joints = [plant.GetJointByName(name, hand) for name in names]
            frame = joints[1].child_body().body_frame()
            expected = plant.CalcPointsPositions(context, frame, points[i, f][:, None], camera)
            np.testing.assert_allclose(p[i, f], expected[:, 0], rtol=0, atol=1e-12)
            jacobian = plant.CalcJacobianTranslationalVelocity(
                context, JacobianWrtVariable.kQDot, frame, points[i, f][:, None], camera, camera)
            columns = [joint.position_start() for joint in joints]
            np.testing.assert_allclose(J[i, f], jacobian[:, columns], rtol=0, atol=1e-12)
            rotation = plant.CalcRelativeTransform(context, camera, frame).rotation().matrix()
            np.testing.assert_allclose(rotations[i, f], rotation, rtol=0, atol=1e-12)


def test_chain_kinematics_with_passive_joints_match_the_plant(plant_and_model):
    plant, hand, model = plant_and_model
    rng = np.random.default_rng(13)
    n = 12
    q = rng.uniform(model.lower, model.upper, (n, 3, 2))
    passive = rng.uniform(model.passive_lower, model.passive_upper, (n, 3, 2))
    points = pad_points(model, rng.uniform(-1.0, 1.0, (n, 3)))
    p, J, _, rotations, axes = finger_chain_positions_and_jacobians(
        model, chain_angles(passive, q), points, frames=True)
    context = plant.CreateDefaultContext()
    camera = plant.GetFrameByName("camera_optical", hand)
    chains = [passive_names + names
              for passive_names, names in zip(model.passive_joint_names, model.joint_names)]
    for i in range(n):
        for f, names in enumerate(chains):
            for k, name in enumerate(names):
                if k >= 2 or model.passive_present[f, k]:
                    angle = q[i, f, k - 2] if k >= 2 else passive[i, f, k]
                    plant.GetJointByName(name, hand).set_angle(context, angle)
        for f, names in enumerate(chains):
            frame = plant.GetJointByName(names[3], hand).child_body().body_frame()
            expected = plant.CalcPointsPositions(context, frame, points[i, f][:, None], camera)
            np.testing.assert_allclose(p[i, f], expected[:, 0], rtol=0, atol=1e-12)
            jacobian = plant.CalcJacobianTranslationalVelocity(
                context, JacobianWrtVariable.kQDot, frame, points[i, f][:, None], camera, camera)
            for k, name in enumerate(names):
                joint = plant.GetJointByName(name, hand)
                column = (jacobian[:, joint.position_start()] if joint.num_positions() == 1
                          else np.zeros(3))
                np.testing.assert_allclose(J[i, f, :, k], column, rtol=0, atol=1e-12)
            rotation = plant.CalcRelativeTransform(context, camera, frame).rotation().matrix()
            np.testing.assert_allclose(rotations[i, f], rotation, rtol=0, atol=1e-12)
    # The thumb's welded swivel moves nothing; at passive angles 0 the chain
    # is the two-joint finger.
    assert np.all(axes[:, 2, 0] == 0.0)
    p0, J0, H0 = fingertip_positions_and_jacobians(model, q, points)
    p4, J4, H4 = finger_chain_positions_and_jacobians(
        model, chain_angles(np.zeros_like(q), q), points)
    np.testing.assert_allclose(p4, p0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(J4[..., 2:], J0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(H4[..., 2:, 2:], H0, rtol=0, atol=1e-15)


def test_chain_second_derivatives_match_differences_of_the_jacobian(plant_and_model):
    _, _, model = plant_and_model
    rng = np.random.default_rng(14)
    angles = chain_angles(rng.uniform(model.passive_lower, model.passive_upper, (20, 3, 2)),
                          rng.uniform(model.lower, model.upper, (20, 3, 2)))
    points = pad_points(model, rng.uniform(-1.0, 1.0, (20, 3)))
    _, _, H = finger_chain_positions_and_jacobians(model, angles, points)
    h = 1e-6
    for k in range(4):
        step = np.zeros_like(angles)
        step[:, :, k] = h
        _, plus, _ = finger_chain_positions_and_jacobians(model, angles + step, points,
                                                          second=False)
        _, minus, _ = finger_chain_positions_and_jacobians(model, angles - step, points,
                                                           second=False)
        np.testing.assert_allclose((plus - minus) / (2 * h), H[..., k], rtol=0, atol=1e-9)


def test_second_derivatives_match_differences_of_the_jacobian(plant_and_model):
    _, _, model = plant_and_model
    rng = np.random.default_rng(4)
    q = rng.uniform(model.lower, model.upper, (20, 3, 2))
    points = pad_points(model, rng.uniform(-1.0, 1.0, (20, 3)))
    _, _, H = fingertip_positions_and_jacobians(model, q, points)
    h = 1e-6
    for k in range(2):
        step = np.zeros_like(q)
        step[:, :, k] = h
        _, plus, _ = fingertip_positions_and_jacobians(model, q + step, points, second=False)
        _, minus, _ = fingertip_positions_and_jacobians(model, q - step, points, second=False)
        np.testing.assert_allclose((plus - minus) / (2 * h), H[..., k], rtol=0, atol=1e-9)


def test_model_reads_the_parameters_the_plant_was_built_from(plant_and_model):
    _, _, model = plant_and_model
    np.testing.assert_allclose(model.tendon_motor_radius, MODEL_O.tendon.motor_spool_radius)
    np.testing.assert_allclose(model.tendon_joint_radii[:, 0], MODEL_O.tendon.proximal_pulley_radius)
    np.testing.assert_allclose(model.tendon_joint_radii[:, 1], MODEL_O.tendon.distal_pulley_radius)
    np.testing.assert_allclose(model.tendon_stiffness, MODEL_O.tendon.stiffness)
    np.testing.assert_allclose(model.spring_stiffness[:, 0], MODEL_O.joints.proximal_stiffness)
    np.testing.assert_allclose(model.upper[:, 1], MODEL_O.joints.distal_upper)
    np.testing.assert_allclose(model.servo_position_gain, MODEL_O.motor.position_gain)
    np.testing.assert_allclose(model.pad_friction, MODEL_O.contact.pad_friction)
    # The passive joints: the two swivels (the thumb's is welded), the laterals.
    np.testing.assert_array_equal(model.passive_present, [[True, True], [True, True],
                                                          [False, True]])
    present = model.passive_present
    np.testing.assert_allclose(model.passive_stiffness[:, 1], MODEL_O.lateral_stiffness)
    np.testing.assert_allclose(model.passive_stiffness[:2, 0], MODEL_O.abduction_stiffness)
    np.testing.assert_allclose(model.passive_upper[:, 1], MODEL_O.lateral_play)
    np.testing.assert_allclose(model.passive_upper[:2, 0], MODEL_O.abduction_play)
    np.testing.assert_allclose(model.passive_nominal[present], 0.0)


def test_pad_points_lie_on_the_grasp_side_of_the_pads(plant_and_model):
    _, _, model = plant_and_model
    s = np.linspace(-0.9, 0.9, 7)[:, None].repeat(3, axis=1)
    points = pad_points(model, s)
    local = np.einsum("fji,nfj->nfi", model.pad_rotation, points - model.pad_center)
    np.testing.assert_allclose(((local / model.pad_radii) ** 2).sum(axis=2), 1.0, atol=1e-12)
    normals = pad_normals(model, points)
    # The grasp side: flexing the distal joint moves the pad along its normal.
    flexion = np.cross(model.axes[:, 1], model.pad_center)
    assert np.all(np.einsum("nfa,fa->nf", normals, flexion) > 0)
