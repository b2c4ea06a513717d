"""The inverse-Jacobian controller's step (pure NumPy): Eq. 10 inside the motor limits.

Recommended import::

    from ijpf_drake.core.control import damped_inverse_jacobian, limited_command

    command, saturated, limited = limited_command(
        damped_inverse_jacobian(inverse_jacobian, damping), delta, goals, lower, upper,
        max_step)

:func:`limited_command` turns a task-space error into one step's motor move,
no motor moving more than ``max_step`` and no goal leaving its limits (the
other motors take over from a limited one, or the goal is only clipped:
:data:`AT_LIMIT`); :func:`damped_inverse_jacobian` is the damped
least-squares form of an estimate. The Drake controller
(:class:`ijpf_drake.systems.controller.InverseJacobianController`) sequences
them.
"""

from __future__ import annotations

import numpy as np

AT_LIMIT = ("redistribute", "clip")
"""What a control step does with a motor whose goal would leave its limits."""


def damped_inverse_jacobian(inverse_jacobian, damping: float) -> np.ndarray:
    """The damped least-squares (Levenberg-Marquardt) form of an inverse Jacobian.

    With ``J = pinv(J+)`` the forward Jacobian and ``lambda = damping`` (task
    units per rad, m/rad for position), ``J^T (J J^T + lambda^2 I)^-1``: each
    singular value ``1 / sigma`` of ``J+`` becomes ``sigma / (sigma^2 +
    lambda^2)``, so directions the hand moves the POM along well (``sigma >>
    lambda``) keep their gain, and a weak one (``sigma`` below ``lambda``)
    gets at most ``1 / (2 lambda)`` instead of ``1 / sigma``: the motors no
    longer swing hard after an error the hand can barely correct. 0 returns
    ``J+`` unchanged.
    """
    inverse_jacobian = np.asarray(inverse_jacobian, dtype=float)
    if damping == 0.0:
        return inverse_jacobian
    left, values, right = np.linalg.svd(inverse_jacobian, full_matrices=False)
    return (left * (values / (1.0 + (damping * values) ** 2))) @ right


def limited_command(inverse_jacobian, delta, goals, lower, upper, max_step: float, *,
                    at_limit: str = "redistribute") -> tuple[np.ndarray, bool, bool]:
    """One control step's motor command, inside the step size and the motor limits.

    ``u = J+ @ delta`` (Eq. 10), scaled down along its direction so that no
    motor moves more than ``max_step``. A motor whose goal would then leave
    ``[lower, upper]`` moves only to its limit. With ``at_limit="clip"``
    (Algorithm 2 as printed, plus the clip) that is all, and the task-space
    move is then whatever the clipped command gives. With
    ``"redistribute"`` the other motors take over what the limited one
    cannot do: with ``J = pinv(J+)`` the forward Jacobian, they solve
    ``J_free u_free = delta - J_limited u_limited`` in the least-squares
    sense (again at most ``max_step``), repeated while another motor reaches
    a limit (resolved-rate control with limits, as for a manipulator's
    joints).

    Returns:
        ``(command, saturated, limited)``: the (m,) motor delta (``goals +
        command`` lies within the limits), whether the step size scaled it,
        whether a motor limit changed it.
    """
    if at_limit not in AT_LIMIT:
        raise ValueError(f"at_limit must be one of {AT_LIMIT!r}, got {at_limit!r}")
    inverse_jacobian = np.asarray(inverse_jacobian, dtype=float)
    delta = np.asarray(delta, dtype=float)
    goals = np.asarray(goals, dtype=float)
    command = inverse_jacobian @ delta
    largest = float(np.max(np.abs(command)))
    saturated = largest > max_step
    if saturated:
        delta = delta * (max_step / largest)
        command = command * (max_step / largest)
    free = np.ones(command.shape[0], dtype=bool)
    forward = None
    limited = False
    for _ in range(command.shape[0]):
        target = goals + command
        blocked = free & ((target < lower) | (target > upper))
        if not blocked.any():
            break
        limited = True
        command[blocked] = np.clip(target[blocked], lower[blocked], upper[blocked]) - goals[blocked]
        free &= ~blocked
        if at_limit == "clip" or not free.any():
            break
        if forward is None:
            forward = np.linalg.pinv(inverse_jacobian)
        residual = delta - forward[:, ~free] @ command[~free]
        command[free] = np.linalg.pinv(forward[:, free]) @ residual
        largest = float(np.max(np.abs(command[free])))
        if largest > max_step:
            command[free] *= max_step / largest
    return command, saturated, limited
