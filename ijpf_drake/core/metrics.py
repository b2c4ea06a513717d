"""Error metrics of the paper's evaluation (Section IV), in plain NumPy.

Recommended import::

    from ijpf_drake.core import metrics

- :func:`step_errors`: the per-step absolute error per axis (Table II): at
  every control step, ``|goal - POM|`` for x, y and z.
- :func:`waypoint_errors`: the L2 norm of the residual at each waypoint when
  it was reached (Section IV-D, "ICRA": 0.453 +/- 0.242 mm).
- :func:`mean_std`: mean and (population) standard deviation, the paper's
  "mean +/- std".
- :func:`relative_error`: Frobenius relative error of an estimated inverse
  Jacobian against the truth.

Inputs are in metres; the functions return metres too. Reports convert to
millimetres and say so.
"""

from __future__ import annotations

import numpy as np


def _as_points(values, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {array.shape!r}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


def step_errors(targets, positions) -> np.ndarray:
    """``|targets - positions|`` per axis, shape (n, 3)."""
    targets = _as_points(targets, "targets")
    positions = _as_points(positions, "positions")
    if targets.shape != positions.shape:
        raise ValueError(
            f"targets {targets.shape!r} and positions {positions.shape!r} differ in shape")
    return np.abs(targets - positions)


def waypoint_errors(residuals) -> np.ndarray:
    """L2 norm of each (3,) residual, shape (n,)."""
    return np.linalg.norm(_as_points(residuals, "residuals"), axis=1)


def mean_std(values, axis=0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and population standard deviation along ``axis`` (NaN for no values)."""
    array = np.asarray(values, dtype=float)
    if array.size == 0:
        shape = array.shape[1:] if axis == 0 and array.ndim > 1 else ()
        return np.full(shape, np.nan), np.full(shape, np.nan)
    return array.mean(axis=axis), array.std(axis=axis)


def relative_error(estimate, truth) -> float:
    """``||estimate - truth||_F / ||truth||_F``."""
    estimate = np.asarray(estimate, dtype=float)
    truth = np.asarray(truth, dtype=float)
    if estimate.shape != truth.shape:
        raise ValueError(f"estimate {estimate.shape!r} and truth {truth.shape!r} differ in shape")
    norm = np.linalg.norm(truth)
    if not norm > 0:
        raise ValueError("the true inverse Jacobian is zero; relative error is undefined")
    return float(np.linalg.norm(estimate - truth) / norm)
