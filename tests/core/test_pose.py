"""Tests of ijpf_drake.core.pose against scipy's Rotation as a slow reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ijpf_drake.core import pose

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)
quaternion_components = st.tuples(finite, finite, finite, finite).filter(
    lambda q: np.linalg.norm(q) > 1e-3
)
# Rotation vectors with angle below pi (where the rotation vector is unique).
rotation_vectors = st.tuples(finite, finite, finite).map(
    lambda v: np.array(v) * (3.1 / np.sqrt(3.0))
)


def unit(q):
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q)


def to_scipy(q_scalar_first):
    w, x, y, z = q_scalar_first
    return Rotation.from_quat([x, y, z, w])


def random_pose(rng):
    return np.concatenate([rng.normal(scale=0.1, size=3), unit(rng.normal(size=4))])


def test_task_space_dimensions():
    assert pose.TASK_SPACE_DIMENSIONS == {"position": 3, "pose": 6}
    assert pose.task_space_dimension("position") == 3
    assert pose.task_space_dimension("pose") == 6


@pytest.mark.parametrize("name", ["orientation", "", "Position", None, 3])
def test_unknown_task_space_raises(name):
    with pytest.raises(ValueError, match="unknown task space"):
        pose.task_space_dimension(name)


def test_validate_pose_returns_float64_copy():
    original = np.array([1, 2, 3, 1, 0, 0, 0], dtype=np.int64)
    checked = pose.validate_pose(original)
    assert checked.dtype == np.float64
    checked[0] = 99.0
    assert original[0] == 1
    values = [0.1, 0.2, 0.3, 0.5, 0.5, 0.5, 0.5]
    np.testing.assert_array_equal(pose.validate_pose(values), values)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ([0.0] * 6, r"shape \(7,\)"),
        (np.zeros((1, 7)), r"shape \(7,\)"),
        ([0, 0, np.nan, 1, 0, 0, 0], "non-finite"),
        ([0, 0, 0, np.inf, 0, 0, 0], "non-finite"),
        ([0, 0, 0, 1.01, 0, 0, 0], "unit quaternion"),
        ([0, 0, 0, 0, 0, 0, 0], "unit quaternion"),
        (["a", 0, 0, 1, 0, 0, 0], "array of numbers"),
    ],
)
def test_validate_pose_rejects(bad, message):
    with pytest.raises(ValueError, match=message):
        pose.validate_pose(bad, name="pom")
    with pytest.raises(ValueError, match="pom"):
        pose.validate_pose(bad, name="pom")


def test_validate_pose_tolerance():
    slightly_off = [0, 0, 0, 1 + 1e-7, 0, 0, 0]
    pose.validate_pose(slightly_off)
    with pytest.raises(ValueError, match="norm"):
        pose.validate_pose(slightly_off, tolerance=1e-9)
    with pytest.raises(ValueError, match="tolerance"):
        pose.validate_pose(slightly_off, tolerance=-1.0)


def test_validate_poses_names_the_row():
    poses = np.tile([0, 0, 0, 1.0, 0, 0, 0], (4, 1))
    poses[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"row 2"):
        pose.validate_poses(poses)
    with pytest.raises(ValueError, match=r"shape \(n, 7\)"):
        pose.validate_poses(np.zeros((3, 6)))


@settings(max_examples=60, deadline=None)
@given(quaternion_components, quaternion_components)
def test_quaternion_multiply_matches_rotation_composition(a, b):
    a, b = unit(a), unit(b)
    product = pose.quaternion_multiply(a, b)
    expected = (to_scipy(a) * to_scipy(b)).as_matrix()
    np.testing.assert_allclose(to_scipy(product).as_matrix(), expected, atol=1e-12)


def test_quaternion_multiply_broadcasts_and_conjugate_inverts():
    rng = np.random.default_rng(1)
    q = np.array([unit(rng.normal(size=4)) for _ in range(5)])
    products = pose.quaternion_multiply(q, pose.quaternion_conjugate(q))
    np.testing.assert_allclose(products, np.tile([1.0, 0, 0, 0], (5, 1)), atol=1e-15)
    single = pose.quaternion_multiply(q[0], q)
    assert single.shape == (5, 4)
    np.testing.assert_allclose(single[3], pose.quaternion_multiply(q[0], q[3]))


@settings(max_examples=80, deadline=None)
@given(quaternion_components)
def test_rotation_vector_matches_scipy_and_ignores_sign(components):
    q = unit(components)
    vector = pose.quaternion_to_rotation_vector(q)
    if np.linalg.norm(vector) < np.pi - 1e-6:
        np.testing.assert_allclose(vector, to_scipy(q).as_rotvec(), atol=1e-9)
    else:  # Half a turn: +/- axis are the same rotation.
        np.testing.assert_allclose(
            Rotation.from_rotvec(vector).as_matrix(), to_scipy(q).as_matrix(), atol=1e-9
        )
    np.testing.assert_allclose(pose.quaternion_to_rotation_vector(-q), vector, atol=1e-12)
    assert np.linalg.norm(vector) <= np.pi + 1e-12
    # Scale invariance: a non-unit quaternion is treated as q / |q|.
    np.testing.assert_allclose(pose.quaternion_to_rotation_vector(3.0 * q), vector, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(rotation_vectors)
def test_rotation_vector_round_trip(vector):
    q = pose.rotation_vector_to_quaternion(vector)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    assert q[0] >= 0.0
    np.testing.assert_allclose(pose.quaternion_to_rotation_vector(q), vector, atol=1e-9)
    np.testing.assert_allclose(
        to_scipy(q).as_matrix(), Rotation.from_rotvec(vector).as_matrix(), atol=1e-12
    )


@pytest.mark.parametrize("angle", [0.0, 1e-15, 1e-10, 1e-7, 1e-5, 9.9e-5, 1e-4, 2e-4, 1e-3])
def test_small_angles_are_accurate(angle):
    axis = unit([0.3, -0.5, 0.8])
    vector = angle * axis
    q = pose.rotation_vector_to_quaternion(vector)
    # Reference quaternion from the half-angle formulas, exact in float64 here.
    expected_q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
    np.testing.assert_allclose(q, expected_q, rtol=1e-15, atol=1e-300)
    back = pose.quaternion_to_rotation_vector(q)
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(back, vector, rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(pose.quaternion_to_rotation_vector(-q), vector, rtol=1e-14)


@pytest.mark.parametrize(
    ("q", "expected"),
    [
        ([0.0, 0.0, 0.0, 1.0], [0, 0, np.pi]),
        ([0.0, 0.0, -0.6, 0.8], [0, 0.6 * np.pi, -0.8 * np.pi]),
    ],
)
def test_half_turn_is_finite_and_sign_independent(q, expected):
    q = np.array(q)
    np.testing.assert_allclose(pose.quaternion_to_rotation_vector(q), expected, atol=1e-15)
    np.testing.assert_allclose(pose.quaternion_to_rotation_vector(-q), expected, atol=1e-15)


@pytest.mark.parametrize(
    ("function", "bad", "message"),
    [
        (pose.quaternion_to_rotation_vector, [0, 0, 0, 0], "non-zero"),
        (pose.quaternion_to_rotation_vector, [1, 0, 0], r"shape \(\.\.\., 4\)"),
        (pose.quaternion_to_rotation_vector, [np.nan, 0, 0, 1], "non-finite"),
        (pose.quaternion_conjugate, [1, 0], r"shape \(\.\.\., 4\)"),
        (pose.rotation_vector_to_quaternion, [1, 0, 0, 0], r"shape \(\.\.\., 3\)"),
        (pose.rotation_vector_to_quaternion, [np.inf, 0, 0], "non-finite"),
        (pose.rotation_vector_to_quaternion, 1.0, r"shape \(\.\.\., 3\)"),
    ],
)
def test_quaternion_helpers_reject(function, bad, message):
    with pytest.raises(ValueError, match=message):
        function(bad)


def test_quaternion_multiply_rejects_bad_shape():
    with pytest.raises(ValueError, match=r"b must have shape"):
        pose.quaternion_multiply([1, 0, 0, 0], [1, 0, 0])


def test_pose_delta_position():
    previous = [0.01, 0.02, 0.30, 1, 0, 0, 0]
    current = [0.011, 0.018, 0.305, 0, 1, 0, 0]
    delta = pose.pose_delta(previous, current)
    assert delta.shape == (3,)
    np.testing.assert_allclose(delta, [0.001, -0.002, 0.005], atol=1e-15)


def test_pose_delta_rotation_sign_convention():
    # The object turns by +0.01 rad about the camera z axis: R_now = dR R_prev.
    rng = np.random.default_rng(3)
    previous_q = unit(rng.normal(size=4))
    turn = pose.rotation_vector_to_quaternion([0.0, 0.0, 0.01])
    current_q = pose.quaternion_multiply(turn, previous_q)
    previous = np.concatenate([[0, 0, 0.3], previous_q])
    current = np.concatenate([[0, 0, 0.3], current_q])
    delta = pose.pose_delta(previous, current, task_space="pose")
    assert delta.shape == (6,)
    np.testing.assert_allclose(delta, [0, 0, 0, 0, 0, -0.01], atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(quaternion_components, quaternion_components, st.booleans(), st.booleans())
def test_pose_delta_matches_scipy_and_signs(previous_q, current_q, flip_previous, flip_current):
    previous_q, current_q = unit(previous_q), unit(current_q)
    previous = np.concatenate([[0.1, -0.2, 0.3], previous_q])
    current = np.concatenate([[0.12, -0.19, 0.29], current_q])
    expected_rotation = (to_scipy(previous_q) * to_scipy(current_q).inv()).as_rotvec()
    # Equivalently: minus the camera-frame rotation vector of the change, unless
    # the angle is pi, where both signs are the same rotation.
    change = (to_scipy(current_q) * to_scipy(previous_q).inv()).as_rotvec()
    if np.linalg.norm(change) < np.pi - 1e-6:
        np.testing.assert_allclose(expected_rotation, -change, atol=1e-9)
    if flip_previous:
        previous[3:] *= -1
    if flip_current:
        current[3:] *= -1
    delta = pose.pose_delta(previous, current, task_space="pose")
    np.testing.assert_allclose(delta[:3], [0.02, 0.01, -0.01], atol=1e-15)
    angle = np.linalg.norm(expected_rotation)
    if angle < np.pi - 1e-6:
        np.testing.assert_allclose(delta[3:], expected_rotation, atol=1e-9)
    else:
        np.testing.assert_allclose(np.linalg.norm(delta[3:]), angle, atol=1e-9)


def test_poses_delta_matches_pose_delta():
    rng = np.random.default_rng(5)
    previous = np.array([random_pose(rng) for _ in range(6)])
    current = np.array([random_pose(rng) for _ in range(6)])
    for task_space, dimension in (("position", 3), ("pose", 6)):
        batch = pose.poses_delta(previous, current, task_space=task_space)
        assert batch.shape == (6, dimension)
        for row in range(6):
            np.testing.assert_array_equal(
                batch[row], pose.pose_delta(previous[row], current[row], task_space=task_space)
            )


def test_pose_delta_rejects_bad_input():
    good = [0, 0, 0, 1, 0, 0, 0]
    with pytest.raises(ValueError, match="unknown task space"):
        pose.pose_delta(good, good, task_space="rotation")
    with pytest.raises(ValueError, match="current .*non-finite"):
        pose.pose_delta(good, [0, np.nan, 0, 1, 0, 0, 0])
    with pytest.raises(ValueError, match="previous .*unit quaternion"):
        pose.pose_delta([0, 0, 0, 2, 0, 0, 0], good, task_space="pose")
    with pytest.raises(ValueError, match="same number of poses"):
        pose.poses_delta(np.tile(good, (2, 1)), np.tile(good, (3, 1)))
