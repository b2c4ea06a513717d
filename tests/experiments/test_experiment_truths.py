"""The two truths of the convergence experiment on the simulated Model O.

The yellow cylinder's settled grasp (acquired once per process and cached),
six short branches for each truth: about 20 s.
"""

import numpy as np
import pytest

from ijpf_drake.experiments import common
from ijpf_drake.experiments.convergence import (
    PAPER_TRUTH_STEP,
    make_truth,
    secant_inverse_jacobian,
    true_inverse_jacobian,
)


@pytest.fixture(scope="module")
def scenario():
    return common.build_scenario(object_name="yellow_cylinder", path_name="letter_I", seed=0)


def test_secant_and_central_truths_of_the_settled_grasp(scenario):
    central = true_inverse_jacobian(scenario)
    # The paper's exploratory amplitude (the scenario's default is 0.06 rad, at which
    # the cylinder's secant Jacobian is far from its central one: stiction).
    secant = secant_inverse_jacobian(scenario, amplitude=0.02, average_samples=3)
    assert central.kind == "central" and central.step == PAPER_TRUTH_STEP
    assert (secant.kind, secant.step, secant.settle_time, secant.average_samples) == (
        "secant", 0.02, scenario.exploration.dwell, 3)
    assert secant_inverse_jacobian(scenario, average_samples=1).step == (
        scenario.exploration.amplitude)
    np.testing.assert_array_equal(central.motor_goals, secant.motor_goals)
    for truth in (central, secant):
        assert truth.jacobian.shape == (3, 3) and np.all(np.isfinite(truth.jacobian))
        np.testing.assert_allclose(truth.inverse_jacobian @ truth.jacobian, np.eye(3),
                                   atol=1e-9)
    # Moves 80 times larger, read after a dwell: the same grasp, within 20 %.
    assert np.linalg.norm(secant.jacobian - central.jacobian) < 0.2 * np.linalg.norm(
        central.jacobian)
    # The moves back: a similar Jacobian, and the POM back within 0.05 mm of where it was.
    assert secant.return_jacobian.shape == (3, 3) and secant.return_offsets.shape == (3, 2, 3)
    assert np.linalg.norm(secant.return_jacobian - secant.jacobian) < 0.3 * np.linalg.norm(
        secant.jacobian)
    assert 0.0 < np.abs(secant.return_offsets).max() < 5e-5
    record = secant.as_record()
    assert record["kind"] == "secant" and "return_offsets" in record


def test_truths_reject_bad_values(scenario):
    with pytest.raises(ValueError, match="amplitude"):
        secant_inverse_jacobian(scenario, amplitude=0.0)
    with pytest.raises(ValueError, match="dwell"):
        secant_inverse_jacobian(scenario, dwell=-1.0)
    with pytest.raises(ValueError, match="average_samples"):
        secant_inverse_jacobian(scenario, average_samples=0)
    with pytest.raises(ValueError, match="unknown truth 'exact'"):
        make_truth("exact", scenario)
    with pytest.raises(ValueError, match="step"):
        true_inverse_jacobian(scenario, step=-0.01)
