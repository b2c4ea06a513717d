import numpy as np
import pytest

from ijpf_drake.core import metrics


def test_step_and_waypoint_errors():
    targets = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0]])
    positions = np.array([[3e-4, -4e-4, 0.0], [1e-3, 0.0, 2e-4]])
    np.testing.assert_allclose(metrics.step_errors(targets, positions),
                               [[3e-4, 4e-4, 0.0], [0.0, 0.0, 2e-4]])
    np.testing.assert_allclose(metrics.waypoint_errors(targets - positions), [5e-4, 2e-4])
    mean, std = metrics.mean_std([1.0, 3.0])
    assert (mean, std) == (2.0, 1.0)
    mean, std = metrics.mean_std(np.zeros((0, 3)))
    assert mean.shape == (3,) and np.all(np.isnan(mean))


def test_relative_error():
    truth = np.eye(3)
    assert metrics.relative_error(truth * 1.1, truth) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="shape"):
        metrics.relative_error(np.eye(2), truth)
    with pytest.raises(ValueError, match="zero"):
        metrics.relative_error(truth, np.zeros((3, 3)))


def test_bad_points_are_rejected():
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        metrics.step_errors(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        metrics.waypoint_errors([[np.nan, 0, 0]])
    with pytest.raises(ValueError, match="differ"):
        metrics.step_errors(np.zeros((2, 3)), np.zeros((3, 3)))
