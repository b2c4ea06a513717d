"""The forward Jacobian of an inverse Jacobian, ``J = pinv(rho)`` (pure NumPy).

Recommended import::

    from ijpf_drake.core.forward import control_estimate, pinv_derivative

The forward model of the tempered filter
(:mod:`ijpf_drake.core.tempered_filter`) and of the exact posterior it is
judged against (:func:`ijpf_drake.core.synthetic.forward_posterior`) moves the
POM by ``chi = J u`` with ``J = pinv(rho)`` (``(d, m)``, ``rho`` of full row
rank, ``m <= d``; ``rho^-1`` for ``d = m``). Two things both need:

* :func:`control_estimate`: from the moments ``E[J]`` and ``E[J J^T]`` of a
  posterior over ``J``, the ``rho`` of least expected motion error ``E ||rho J
  - I||^2`` (the estimate for control; for ``d > m`` the minimiser of least
  norm in equilibrated units, which do not depend on those of ``chi``);
* :func:`pinv_derivative`: ``d vec(rho) / d vec(J)`` of ``rho = pinv(J)``, for
  Gauss-Newton in ``J``.
"""

from __future__ import annotations

import numpy as np

CONTROL_RCOND = 1e-10
"""Eigenvalues of the equilibrated ``E[J J^T]`` below this times the largest are taken as
exactly 0 by :func:`control_estimate` (round-off in the weighted sums is about 1e-14)."""


def control_estimate(jacobian_mean, jacobian_second) -> np.ndarray:
    """The ``rho`` (m, d) of least expected motion error ``E ||rho J - I||_F^2`` from the
    moments ``E[J]`` (d, m) and ``E[J J^T]`` (d, d) of the forward Jacobian.

    The objective is ``tr(rho G rho^T) - 2 tr(rho E[J]) + m`` with ``G = E[J J^T]``, so its
    minimisers solve ``rho G = E[J]^T``. The columns of ``E[J]`` lie in the range of ``G``
    (``G >= E[J] E[J]^T``), so ``rho = E[J]^T G^+`` solves it, whatever the rank of ``G``;
    every other minimiser adds rows ``n`` with ``n G = 0``, which change nothing the
    objective sees. For ``d = m`` and a spread-out cloud ``G`` is invertible and this is
    ``E[J]^T G^-1``. For ``d > m`` (task space ``"pose"``) each ``J J^T`` has rank ``m``
    and ``G`` is full rank only through the spread of the cloud across the ranges of its
    ``J``: singular for a cloud of one point, and its eigenvalues span the posterior's
    spread squared to the grasp's gains squared, in units that mix metres and radians.
    So it is solved in equilibrated units (``G_s = D^-1 G D^-1``, ``D = sqrt(diag G)``;
    the objective does not depend on the units of ``chi``) by an eigendecomposition,
    with the eigenvalues below :data:`CONTROL_RCOND` times the largest taken as 0:
    ``rho = (D^-1 E[J])^T G_s^+ D^-1``, the minimiser of least norm in those units
    (for a cloud of one point, the left inverse ``pinv(D^-1 J) D^-1`` of ``J``; it
    changes with the units of ``chi`` as ``rho`` does, ``pinv(J)`` would not). A
    direction dropped is one the posterior does not tell from 0 at float64's
    precision; one kept, however weak, is the posterior's, as the objective wants
    (``test_the_estimate_for_control_minimises_the_expected_motion_error`` compares
    it with least squares on the stacked problem).

    Raises:
        ValueError: shapes that do not match or non-finite moments.
    """
    mean = np.asarray(jacobian_mean, dtype=np.float64)
    second = np.asarray(jacobian_second, dtype=np.float64)
    if mean.ndim != 2 or second.shape != (mean.shape[0], mean.shape[0]):
        raise ValueError(f"jacobian_mean must be (d, m) and jacobian_second (d, d), got shapes "
                         f"{mean.shape!r} and {second.shape!r}")
    if not (np.isfinite(mean).all() and np.isfinite(second).all()):
        raise ValueError("the moments of the forward Jacobian must be finite")
    scale = np.sqrt(np.maximum(np.diag(second), 0.0))
    scale[scale == 0.0] = 1.0
    values, vectors = np.linalg.eigh(0.5 * (second + second.T) / np.outer(scale, scale))
    kept = values > CONTROL_RCOND * max(float(values.max()), 0.0)
    if not kept.any():
        return np.zeros(mean.shape[::-1])
    inverse = (vectors[:, kept] / values[kept]) @ vectors[:, kept].T
    return ((mean / scale[:, np.newaxis]).T @ inverse) / scale


def pinv_derivative(jacobian: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """``d vec_r(rho) / d vec_r(J)`` (m d, d m) at ``rho = pinv(J)`` for a ``J`` (d, m) of
    full column rank (row-major ``vec_r``): ``d rho = -rho dJ rho + (J^T J)^-1 dJ^T (I -
    J rho)``."""
    d, m = jacobian.shape
    inverse_gram = rho @ rho.T  # (J^T J)^-1
    outside = np.eye(d) - jacobian @ rho
    transpose = np.zeros((m * d, d * m))  # vec_r(dJ^T) = transpose @ vec_r(dJ)
    for c in range(d):
        for j in range(m):
            transpose[j * d + c, c * m + j] = 1.0
    return -np.kron(rho, rho.T) + np.kron(inverse_gram, outside) @ transpose
