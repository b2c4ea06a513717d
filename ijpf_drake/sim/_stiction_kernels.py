"""Numba kernels of the pad stiction springs (:mod:`ijpf_drake.sim.stiction`).

The springs run every plant step on two or three pads, where NumPy's
per-call cost on 3-vectors (microseconds an operation) made them a
large share of the simulation's time. These kernels do the same arithmetic in
compiled loops; :class:`ijpf_drake.sim.stiction.PadStiction` gathers their
inputs from Drake and builds the forces from their outputs.

Conventions: a body's motion is ``R_WB`` (3 x 3), ``p_WB``, ``w_WB`` and
``v_WB`` (3 each) in W; the pads' are stacked by row ((m, 3, 3) and (m, 3)).
A pad's state block (16 values) is: in-contact flag, p_OC (the contact
centroid in the object's frame), n_P (the contact normal in the pad's
frame), p_PN (the centroid in the pad's frame where that normal was
computed), s_P (the tangential spring's stretch in the pad's frame), the
torsional spring's twist, the tangential force cap and the torsional torque
cap.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "error_model": "numpy"}

PAD_STATE = 16
"""Values per pad in the springs' state (see the module docstring)."""


@njit(**_JIT)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(**_JIT)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@njit(**_JIT)
def _rotate(R, x):
    """R x."""
    return np.array([_dot(R[0], x), _dot(R[1], x), _dot(R[2], x)])


@njit(**_JIT)
def _unrotate(R, x):
    """R^T x."""
    return R[0] * x[0] + R[1] * x[1] + R[2] * x[2]


@njit(**_JIT)
def _tangential(x, n):
    """The part of ``x`` across the unit normal ``n``."""
    return x - _dot(x, n) * n


@njit(**_JIT)
def slip_at(p_WO, w_O, v_O, p_WP, w_P, v_P, p_WC, n_W):
    """The object's slip on the pad at ``p_WC`` (normal ``n_W``): the
    velocity of the object's material point there less the pad's, in the
    tangent plane, and their angular velocities' difference about ``n_W``."""
    r_O = p_WC - p_WO
    r_P = p_WC - p_WP
    v = (v_O + _cross(w_O, r_O)) - (v_P + _cross(w_P, r_P))
    return _tangential(v, n_W), _dot(w_O - w_P, n_W)


@njit(**_JIT)
def _clip_norm(x, limit):
    size = np.sqrt(_dot(x, x))
    return x * (limit / size) if size > limit else x


@njit(**_JIT)
def _cap(limit, stiffness):
    return limit / stiffness if stiffness > 0.0 else np.inf


@njit(**_JIT)
def _stretched(R_WP, s_P, twist, n_W, slip, spin, dt):
    stretch = _rotate(R_WP, s_P) + slip * dt
    return _tangential(stretch, n_W), twist + spin * dt


@njit(**_JIT)
def update_blocks(R_WO, p_WO, w_O, v_O, R_WP, p_WP, w_P, v_P, blocks, p_OC, n_P, p_PN,
                  force_on_object, moment_on_object, area, mu, k_tangent, k_torsion, dt):
    """The new state blocks (m, 16) of the touching pads.

    ``blocks`` are their current blocks; ``p_OC`` the contact centroids now
    (object frame); ``n_P`` and ``p_PN`` the normals to use (pad frame) and
    where they were computed; ``force_on_object`` and ``moment_on_object``
    the contact's spatial force on the object at the centroid (W);
    ``area`` the patches' areas.

    A pad that was touching integrates its slip into its springs; its caps
    are ``mu fn`` and ``mu fn rho`` less the friction that SAP carries at
    the pad. A pad that has just stuck takes over the tangential force and
    the torsion that SAP's friction holds on the object now, with the whole
    limits as its caps. Either way a spring past its cap slips back to it.
    """
    m = blocks.shape[0]
    out = np.empty((m, PAD_STATE))
    for j in range(m):
        R = R_WP[j]
        n_W = _rotate(R, n_P[j])
        f = force_on_object[j]
        normal = abs(_dot(f, n_W))
        friction = _tangential(f, n_W)
        torsion = _dot(moment_on_object[j], n_W)
        rho = (2.0 / 3.0) * np.sqrt(area[j] / np.pi)
        force_cap = mu * normal
        torque_cap = mu * normal * rho
        if blocks[j, 0] > 0.5:
            p_WC = _rotate(R_WO, p_OC[j]) + p_WO
            slip, spin = slip_at(p_WO, w_O, v_O, p_WP[j], w_P[j], v_P[j], p_WC, n_W)
            stretch, twist = _stretched(R, blocks[j, 10:13], blocks[j, 13], n_W, slip, spin, dt)
            force_cap = max(0.0, force_cap - np.sqrt(_dot(friction, friction)))
            torque_cap = max(0.0, torque_cap - abs(torsion))
        else:
            stretch = -friction / k_tangent if k_tangent > 0.0 else np.zeros(3)
            twist = -torsion / k_torsion if k_torsion > 0.0 else 0.0
        stretch = _clip_norm(stretch, _cap(force_cap, k_tangent))
        twist_cap = _cap(torque_cap, k_torsion)
        twist = min(max(twist, -twist_cap), twist_cap)
        out[j, 0] = 1.0
        out[j, 1:4] = p_OC[j]
        out[j, 4:7] = n_P[j]
        out[j, 7:10] = p_PN[j]
        out[j, 10:13] = _unrotate(R, stretch)
        out[j, 13] = twist
        out[j, 14] = force_cap
        out[j, 15] = torque_cap
    return out


@njit(**_JIT)
def spring_forces(R_WO, p_WO, w_O, v_O, R_WP, p_WP, w_P, v_P, blocks, k_tangent, c_tangent,
                  k_torsion, c_torsion, dt):
    """The springs' spatial forces on the object, one row (12) per pad of
    ``blocks`` (its state blocks, all touching): the application point in
    the pad's frame (3), the torque (3) and the force (3) on the object (W),
    and the application point in the object's frame (3). The pad gets the
    opposite force at the same point."""
    m = blocks.shape[0]
    out = np.empty((m, 12))
    for j in range(m):
        R = R_WP[j]
        p_OC = blocks[j, 1:4]
        n_W = _rotate(R, blocks[j, 4:7])
        p_WC = _rotate(R_WO, p_OC) + p_WO
        slip, spin = slip_at(p_WO, w_O, v_O, p_WP[j], w_P[j], v_P[j], p_WC, n_W)
        stretch, twist = _stretched(R, blocks[j, 10:13], blocks[j, 13], n_W, slip, spin, dt)
        torque_cap = blocks[j, 15]
        torque = min(max(-k_torsion * twist - c_torsion * spin, -torque_cap), torque_cap)
        force = _clip_norm(-k_tangent * stretch - c_tangent * slip, blocks[j, 14])
        out[j, 0:3] = _unrotate(R, p_WC - p_WP[j])
        out[j, 3:6] = torque * n_W
        out[j, 6:9] = force
        out[j, 9:12] = p_OC
    return out


def WarmUp() -> None:
    """Compiles (or loads from numba's cache) every kernel, so that the
    first plant step with springs does not pay for it."""
    eye, zero = np.eye(3), np.zeros(3)
    rows = (eye[None], zero[None], zero[None], zero[None])
    block = np.zeros((1, PAD_STATE))
    block[0, 4:7] = (0.0, 0.0, 1.0)
    vectors = np.zeros((1, 3))
    update_blocks(eye, zero, zero, zero, *rows, block, vectors, block[:, 4:7], vectors, vectors,
                  vectors, np.ones(1), 1.0, 1.0, 1.0, 1.0)
    spring_forces(eye, zero, zero, zero, *rows, block, 1.0, 1.0, 1.0, 1.0, 1.0)
