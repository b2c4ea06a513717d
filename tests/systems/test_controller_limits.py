"""The controller's step at the motor limits (``limited_command``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ijpf_drake.core.control import limited_command
from ijpf_drake.systems.controller import InverseJacobianController
from tests.systems.linear_hand import controller_config

LOWER = np.zeros(3)
UPPER = np.full(3, 2.0)
# A forward Jacobian (mm/rad scaled to m/rad) with coupled columns, and its inverse.
FORWARD = np.array([[2.0, -1.0, 0.3], [0.5, 3.0, -0.4], [0.2, 0.6, 1.5]]) * 1e-3
INVERSE = np.linalg.inv(FORWARD)


def test_inside_the_limits_it_is_the_scaled_inverse_jacobian_step():
    delta = np.array([1e-4, -2e-4, 5e-5])
    goals = np.full(3, 1.0)
    command, saturated, limited = limited_command(INVERSE, delta, goals, LOWER, UPPER, 0.5)
    np.testing.assert_allclose(command, INVERSE @ delta)
    assert not saturated and not limited
    command, saturated, limited = limited_command(INVERSE, 100 * delta, goals, LOWER, UPPER,
                                                  0.05)
    unscaled = INVERSE @ (100 * delta)
    np.testing.assert_allclose(command, unscaled * 0.05 / np.max(np.abs(unscaled)))
    assert saturated and not limited


def test_a_motor_at_its_limit_leaves_the_move_to_the_others():
    # Motor 0 sits at its lower limit and the step would open it further:
    # it stays there, and motors 1 and 2 make the least-squares best of the
    # wanted move with their own columns of the forward Jacobian.
    goals = np.array([0.0, 1.0, 1.0])
    delta = FORWARD @ np.array([-0.01, 0.004, 0.002])
    command, _, limited = limited_command(INVERSE, delta, goals, LOWER, UPPER, 0.05)
    assert limited
    assert command[0] == 0.0
    expected, *_ = np.linalg.lstsq(FORWARD[:, 1:], delta, rcond=None)
    np.testing.assert_allclose(command[1:], expected, rtol=1e-9)
    # The clip alone keeps the other motors' commands as they were.
    clipped, _, limited = limited_command(INVERSE, delta, goals, LOWER, UPPER, 0.05,
                                          at_limit="clip")
    assert limited
    np.testing.assert_allclose(clipped, [0.0, 0.004, 0.002], atol=1e-12)
    # Redistribution gets the POM nearer the wanted move than the clip.
    assert (np.linalg.norm(FORWARD @ command - delta)
            < np.linalg.norm(FORWARD @ clipped - delta))


def test_a_motor_short_of_its_limit_moves_up_to_it():
    goals = np.array([0.003, 1.0, 1.0])
    delta = FORWARD @ np.array([-0.01, 0.0, 0.0])
    command, _, limited = limited_command(INVERSE, delta, goals, LOWER, UPPER, 0.05)
    assert limited
    assert goals[0] + command[0] == pytest.approx(0.0, abs=1e-15)


@settings(max_examples=200, deadline=None)
@given(goals=st.lists(st.floats(0.0, 2.0), min_size=3, max_size=3),
       move=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       max_step=st.floats(0.001, 0.5),
       at_limit=st.sampled_from(["redistribute", "clip"]))
def test_every_step_stays_inside_the_limits_and_the_step_size(goals, move, max_step, at_limit):
    goals = np.array(goals)
    delta = FORWARD @ np.array(move)
    command, _, _ = limited_command(INVERSE, delta, goals, LOWER, UPPER, max_step,
                                    at_limit=at_limit)
    assert np.all(np.isfinite(command))
    assert np.all(goals + command >= LOWER - 1e-12)
    assert np.all(goals + command <= UPPER + 1e-12)
    assert np.max(np.abs(command)) <= max_step * (1 + 1e-9)


def test_pose_task_space_redistributes_with_the_pseudoinverse():
    rng = np.random.default_rng(3)
    forward = rng.normal(size=(6, 3)) * 1e-3
    inverse = np.linalg.pinv(forward)
    goals = np.array([1.0, 2.0, 1.0])
    delta = forward @ np.array([0.01, 0.02, -0.01])
    command, _, limited = limited_command(inverse, delta, goals, LOWER, UPPER, 0.05)
    assert limited and command[1] == 0.0
    expected, *_ = np.linalg.lstsq(forward[:, [0, 2]], delta, rcond=None)
    np.testing.assert_allclose(command[[0, 2]], expected, rtol=1e-9)


def test_unknown_at_limit_is_rejected():
    with pytest.raises(ValueError, match="at_limit must be one of"):
        limited_command(INVERSE, np.zeros(3), np.ones(3), LOWER, UPPER, 0.05, at_limit="wrap")
    with pytest.raises(ValueError, match="at_limit must be one of"):
        InverseJacobianController(waypoints=np.zeros((1, 3)), motor_lower=LOWER,
                                  motor_upper=UPPER, config=controller_config(at_limit="wrap"))


def test_damped_inverse_is_the_levenberg_marquardt_step():
    from ijpf_drake.core.control import damped_inverse_jacobian

    damping = 1e-3  # m/rad, between FORWARD's singular values
    expected = FORWARD.T @ np.linalg.inv(FORWARD @ FORWARD.T + damping**2 * np.eye(3))
    np.testing.assert_allclose(damped_inverse_jacobian(INVERSE, damping), expected, rtol=1e-9)
    np.testing.assert_array_equal(damped_inverse_jacobian(INVERSE, 0.0), INVERSE)
    # Each direction's gain is s / (s^2 + damping^2) for the forward Jacobian's
    # singular value s along it (1 / s undamped): at most 1 / (2 damping), and
    # the weakest direction (smallest s, largest gain of J+) drops most.
    gains = np.linalg.svd(damped_inverse_jacobian(INVERSE, damping), compute_uv=False)
    forward = np.linalg.svd(FORWARD, compute_uv=False)
    np.testing.assert_allclose(gains, np.sort(forward / (forward**2 + damping**2))[::-1],
                               rtol=1e-9)
    assert np.all(gains <= 1.0 / (2.0 * damping) + 1e-9)
    plain = np.linalg.svd(INVERSE, compute_uv=False)
    assert np.argmax(plain - gains) == 0
    # Pose task space: a (3, 6) inverse Jacobian keeps its shape.
    pose = np.hstack([INVERSE, 0.1 * INVERSE])
    assert damped_inverse_jacobian(pose, damping).shape == (3, 6)


def test_damping_must_be_a_nonnegative_number():
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="damping"):
            InverseJacobianController(waypoints=np.zeros((1, 3)), motor_lower=LOWER,
                                      motor_upper=UPPER, config=controller_config(damping=bad))


def test_stop_reason_names_why_a_run_stopped():
    from ijpf_drake.report import STOP_REASONS, stop_reason
    from ijpf_drake.systems.particle_filter import Phase

    def reason(identification, control, reached=3, total=3, fault=None):
        return stop_reason(identification, control, reached=reached, total=total, fault=fault)

    assert reason(Phase.CONVERGED, Phase.DONE) is None
    assert reason(Phase.CONVERGED, Phase.DONE, reached=2) == "waypoints_left"
    assert reason(Phase.CONVERGED, Phase.DONE, reached=1, fault="dropped") == "max_error"
    assert reason(Phase.CONVERGED, Phase.CONTROL, reached=1) == "duration"
    assert reason(Phase.GAVE_UP, Phase.WAIT, reached=0) == "not_converged"
    assert reason(Phase.EXPLORE, Phase.WAIT, reached=0) == "identifying_at_duration"
    for identification in Phase:
        for control in Phase:
            value = reason(identification, control, reached=0)
            assert value in STOP_REASONS, (identification, control, value)
