"""Stiction springs between the fingertip pads and the grasped object.

Why. SAP regularises friction: a sticking contact has no displacement
memory, only a stiff viscous-like resistance to slip, so a load that the
pads hold well inside their friction cone still makes the object creep.
On six of the eight objects a 0.02 rad motor step is followed by a second
or more of the object turning on its pads (README, "The simulated grasps":
the red hexagon turns about the line through the two swivelling fingers'
pads, where only their torsional friction holds it; with point contact,
which has none, it turns 16 times as far). Real static friction remembers
where the surfaces stuck.

What. :class:`PadStiction` anchors each pad to the object where they
touch (the object's pose in the pad's frame, the contact centroid and
normal) and applies, between the two bodies, a torsional spring-damper on
their relative rotation about the contact normal and a tangential
spring-damper on the tangential displacement of the object's material
point at the anchored centroid. The springs obey Coulomb: the torsional
torque is capped at ``mu fn rho`` (``rho`` = 2/3 of the patch's equivalent
radius, a uniform-pressure disc) and the tangential force at ``mu fn``;
when a spring reaches its cap the anchor slides with it, so a pad that
slips re-sticks where it stops. No force acts along the normal, which the
hydroelastic contact keeps. The springs are explicit forces through the
plant's applied-spatial-force input (updated every plant step), in
parallel with SAP's own friction, which still carries fast loads.

The anchors are discrete state, updated every ``time_step`` from the
plant's contact results: a pad in contact with the object and not yet
anchored is anchored; one that has lost contact is released. The springs
act only while enabled (:meth:`PadStiction.SetEnabled`);
:func:`ijpf_drake.sim.grasp.AcquireGrasp` enables them once the grasp has
settled when ``HandSimulationConfig.pad_stiction`` is set, so that the
grasp itself is acquired by the same contact model either way.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (
    ContactResults,
    ExternallyAppliedSpatialForce,
    MultibodyPlant,
)
from pydrake.multibody.tree import RigidBody
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

#: Per pad: anchored flag, R_PO0 (9, row-major), p_OC (3), p_PC0 (3), n_P (3),
#: normal force (N), torsional lever rho (m).
_PAD_STATE = 1 + 9 + 3 + 3 + 3 + 1 + 1


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ten times as much on 3-vectors, every plant step.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def CalcMeanContactNormal(surface) -> np.ndarray:
    """The area-weighted unit normal of a hydroelastic ``ContactSurface`` (W)."""
    normal = np.sum([surface.face_normal(f) * surface.area(f)
                     for f in range(surface.num_faces())], axis=0)
    return normal / np.linalg.norm(normal)


def _rotation_about(axis: np.ndarray, angle: float) -> RotationMatrix:
    return RotationMatrix(AngleAxis(angle, axis))


class PadStiction(LeafSystem):
    """Coulomb-capped stiction springs between each pad and the object.

    .. pydrake_system::

        name: PadStiction
        input_ports:
        - body_poses
        - body_spatial_velocities
        - contact_results
        output_ports:
        - spatial_forces

    Connect ``body_poses``, ``body_spatial_velocities`` and
    ``contact_results`` to the plant's outputs of those names and
    ``spatial_forces`` to (a force input that reaches) the plant's
    applied-spatial-force input. The output depends on the state and the
    pose and velocity inputs only (not on the contact results), so the loop
    through the plant has no direct feedthrough.

    Args:
        plant: the finalized plant.
        object_body: the grasped body.
        pad_bodies: the bodies that carry the pads (each finger's distal link).
        friction: the pad-object friction coefficient (the caps' ``mu``).
        torsional_stiffness, torsional_damping: about the contact normal
            (N m/rad, N m s/rad).
        tangential_stiffness, tangential_damping: in the tangent plane (N/m,
            N s/m).
        time_step: the anchors' update period (s), the plant's step.
    """

    def __init__(self, *, plant: MultibodyPlant, object_body: RigidBody,
                 pad_bodies: list[RigidBody], friction: float,
                 torsional_stiffness: float, torsional_damping: float,
                 tangential_stiffness: float, tangential_damping: float,
                 time_step: float):
        super().__init__()
        values = dict(friction=friction, torsional_stiffness=torsional_stiffness,
                      torsional_damping=torsional_damping,
                      tangential_stiffness=tangential_stiffness,
                      tangential_damping=tangential_damping, time_step=time_step)
        for name, value in values.items():
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"PadStiction: {name} must be a finite non-negative number, "
                                 f"got {value!r}")
        if time_step <= 0.0:
            raise ValueError(f"PadStiction: time_step must be positive, got {time_step!r}")
        if not pad_bodies:
            raise ValueError("PadStiction: pad_bodies is empty; expected the pad bodies")
        self._object = object_body.index()
        self._pads = [body.index() for body in pad_bodies]
        self._pad_names = [body.name() for body in pad_bodies]
        self._mu = friction
        self._k_torsion, self._c_torsion = torsional_stiffness, torsional_damping
        self._k_tangent, self._c_tangent = tangential_stiffness, tangential_damping
        self._geometry_bodies = {
            geometry: body.index()
            for body in [object_body, *pad_bodies]
            for geometry in plant.GetCollisionGeometriesForBody(body)}
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", plant.get_body_spatial_velocities_output_port().Allocate())
        self._contacts = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self._state = self.DeclareDiscreteState(np.zeros(1 + _PAD_STATE * len(self._pads)))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc, {self.discrete_state_ticket(self._state),
                         self._poses.ticket(), self._velocities.ticket()})

    # -- state access -----------------------------------------------------

    @staticmethod
    def _unpack(block: np.ndarray):
        """(anchored, R_PO0 as a 3 x 3 array, p_OC, p_PC0, n_P, fn, rho) of one pad's block."""
        return (block[0] > 0.5, block[1:10].reshape(3, 3), block[10:13],
                block[13:16], block[16:19], block[19], block[20])

    @staticmethod
    def _pack(R_PO0: np.ndarray, p_OC, p_PC0, n_P, fn: float, rho: float) -> np.ndarray:
        return np.concatenate([[1.0], R_PO0.reshape(9), p_OC, p_PC0, n_P, [fn, rho]])

    def SetEnabled(self, context: Context, enabled: bool) -> None:
        """Turns the springs on (anchoring at the next update) or off (releasing every anchor)."""
        context.SetDiscreteState(np.concatenate(
            [[1.0 if enabled else 0.0], np.zeros(_PAD_STATE * len(self._pads))]))

    def IsEnabled(self, context: Context) -> bool:
        """Whether the springs are on."""
        return bool(context.get_discrete_state_vector().value()[0] > 0.5)

    def GetAnchoredPads(self, context: Context) -> list[str]:
        """The names of the pad bodies anchored to the object now."""
        state = context.get_discrete_state_vector().value()
        return [name for k, name in enumerate(self._pad_names)
                if state[1 + _PAD_STATE * k] > 0.5]

    # -- kinematics shared by the update and the output ------------------

    @staticmethod
    def _spring(R_WP: np.ndarray, p_WP: np.ndarray, R_WO: np.ndarray, p_WO: np.ndarray,
                R_PO0: np.ndarray, p_OC, p_PC0, n_P):
        """The spin angle about n_P (rad) and the tangential displacement
        (in P, m) of the anchored material point (numpy rotation matrices)."""
        turn = R_WP.T @ R_WO @ R_PO0.T
        skew = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0],
                         turn[1, 0] - turn[0, 1]])
        sine = 0.5 * np.linalg.norm(skew)
        angle = float(np.arctan2(sine, 0.5 * (np.trace(turn) - 1.0)))
        scale = 0.5 if sine < 1e-12 else 0.5 * angle / sine
        spin = float(scale * skew @ n_P)
        delta = R_WP.T @ (R_WO @ p_OC + p_WO - p_WP) - p_PC0
        return spin, delta - (delta @ n_P) * n_P

    def _pad_contacts(self, context: Context) -> dict:
        """Pad body index -> (its contact's hydroelastic info, contact area in
        m^2) for each pad touching the object."""
        results = self._contacts.Eval(context)
        found = {}
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            bodies = (self._geometry_bodies.get(surface.id_M()),
                      self._geometry_bodies.get(surface.id_N()))
            if self._object not in bodies:
                continue
            other = bodies[0] if bodies[1] == self._object else bodies[1]
            if other in self._pads:
                found[other] = (info, float(surface.total_area()))
        return found

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = context.get_discrete_state_vector().value().copy()
        if state[0] < 0.5:
            return
        poses = self._poses.Eval(context)
        contacts = self._pad_contacts(context)
        X_WO = poses[int(self._object)]
        for k, pad in enumerate(self._pads):
            block = slice(1 + _PAD_STATE * k, 1 + _PAD_STATE * (k + 1))
            X_WP = poses[int(pad)]
            if pad not in contacts:
                state[block] = 0.0
                continue
            info, area = contacts[pad]
            rho = (2.0 / 3.0) * np.sqrt(area / np.pi)
            anchored, R_PO0, p_OC, p_PC0, n_P, _, _ = self._unpack(state[block])
            force = info.F_Ac_W().translational()
            if not anchored:
                surface = info.contact_surface()
                normal_W, centroid_W = CalcMeanContactNormal(surface), np.asarray(surface.centroid())
                state[block] = self._pack(
                    X_WP.rotation().inverse().multiply(X_WO.rotation()).matrix(),
                    X_WO.inverse().multiply(centroid_W), X_WP.inverse().multiply(centroid_W),
                    X_WP.rotation().inverse().multiply(normal_W),
                    abs(float(force @ normal_W)), rho)
                continue
            fn = abs(float(force @ X_WP.rotation().multiply(n_P)))
            # Keep the anchor, slid back to the Coulomb caps when a spring passed them.
            spin, delta = self._spring(X_WP.rotation().matrix(), X_WP.translation(),
                                       X_WO.rotation().matrix(), X_WO.translation(),
                                       R_PO0, p_OC, p_PC0, n_P)
            spin_cap = self._cap(self._mu * fn * rho, self._k_torsion)
            if abs(spin) > spin_cap:
                R_PO0 = RotationMatrix.ProjectToRotationMatrix(
                    _rotation_about(n_P, spin - np.sign(spin) * spin_cap).multiply(
                        RotationMatrix(R_PO0)).matrix()).matrix()
            slide_cap = self._cap(self._mu * fn, self._k_tangent)
            size = float(np.linalg.norm(delta))
            if size > slide_cap:
                p_PC0 = p_PC0 + delta * (1.0 - slide_cap / size)
            state[block] = self._pack(R_PO0, p_OC, p_PC0, n_P, fn, rho)
        discrete_state.set_value(state)

    @staticmethod
    def _cap(limit: float, stiffness: float) -> float:
        return limit / stiffness if stiffness > 0.0 else np.inf

    def _calc(self, context: Context, output) -> None:
        state = context.get_discrete_state_vector().value()
        forces = []
        if state[0] > 0.5:
            poses = self._poses.Eval(context)
            velocities = self._velocities.Eval(context)
            X_WO, V_WO = poses[int(self._object)], velocities[int(self._object)]
            R_WO, p_WO = X_WO.rotation().matrix(), X_WO.translation()
            w_O, v_O = V_WO.rotational(), V_WO.translational()
            for k, pad in enumerate(self._pads):
                anchored, R_PO0, p_OC, p_PC0, n_P, fn, rho = self._unpack(
                    state[1 + _PAD_STATE * k:1 + _PAD_STATE * (k + 1)])
                if not anchored:
                    continue
                X_WP, V_WP = poses[int(pad)], velocities[int(pad)]
                R_WP, p_WP = X_WP.rotation().matrix(), X_WP.translation()
                spin, delta = self._spring(R_WP, p_WP, R_WO, p_WO, R_PO0, p_OC, p_PC0, n_P)
                n_W = R_WP @ n_P
                p_WC = R_WO @ p_OC + p_WO
                w_P = V_WP.rotational()
                spin_rate = float((w_O - w_P) @ n_W)
                v = (v_O + _cross(w_O, p_WC - p_WO)
                     - V_WP.translational() - _cross(w_P, p_WC - p_WP))
                v_t = v - (v @ n_W) * n_W
                torque_cap, force_cap = self._mu * fn * rho, self._mu * fn
                torque = -self._k_torsion * spin - self._c_torsion * spin_rate
                torque = min(max(torque, -torque_cap), torque_cap)
                force = -self._k_tangent * (R_WP @ delta) - self._c_tangent * v_t
                size = float(np.linalg.norm(force))
                if size > force_cap:
                    force *= force_cap / size
                on_object = ExternallyAppliedSpatialForce()
                on_object.body_index = self._object
                on_object.p_BoBq_B = p_OC
                on_object.F_Bq_W = SpatialForce(torque * n_W, force)
                on_pad = ExternallyAppliedSpatialForce()
                on_pad.body_index = pad
                on_pad.p_BoBq_B = R_WP.T @ (p_WC - p_WP)
                on_pad.F_Bq_W = SpatialForce(-torque * n_W, -force)
                forces += [on_object, on_pad]
        output.set_value(forces)
