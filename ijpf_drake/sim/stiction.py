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

What. :class:`PadStiction` gives each pad touching the object two
springs, a tangential one and a torsional one about the contact normal,
whose stretch and twist integrate the slip of the object on the pad: the
object's velocity relative to the pad's at the contact centroid, in the
tangent plane, and their relative angular velocity about the normal
(:func:`CalcSlipAtContact`). A pad that rolls on the object, so that the
touching points have the same velocity, does not load them; a pad that
slips or spins does. The springs obey Coulomb, in parallel with SAP's own
friction: the tangential force is capped at ``mu fn`` and the torsional
torque at ``mu fn rho`` (``rho`` = 2/3 of the patch's equivalent radius, a
uniform-pressure disc), less what SAP's friction carries at that pad, so
that the two together never pass the friction limit; a spring at its cap
slips with the pad (its stretch is clipped) and holds again where the pad
stops. No force acts along the normal, which the hydroelastic contact
keeps. The springs are explicit forces through the plant's
applied-spatial-force input (evaluated every plant step).

With the springs, SAP's friction acts as a damper in parallel with them:
a step of the load moves the object towards the springs' equilibrium with
a time constant of (SAP's creep resistance) / (spring stiffness), so
stiffer springs settle faster but leave less of a motor step to the
object (README, "The simulated grasps").

The springs are discrete state, updated every ``time_step`` from the
plant's contact results: a pad that touches the object gets unstretched
springs; one that has lost contact loses them. They act only while
enabled (:meth:`PadStiction.SetEnabled`);
:func:`ijpf_drake.sim.grasp.AcquireGrasp` enables them once the grasp has
settled when ``HandSimulationConfig.pad_stiction`` is set (the default), so that the
fingers close and the object settles without them. (That option also
lowers SAP's relaxation time, for the whole run, in
:func:`ijpf_drake.sim.scene.AddModelOScene`.)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import (
    ContactResults,
    ExternallyAppliedSpatialForce,
    MultibodyPlant,
)
from pydrake.multibody.tree import RigidBody
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

#: Per pad: in-contact flag, p_OC (3, the contact centroid in the object's
#: frame), n_P (3, the contact normal in the pad's frame), p_PN (3, the
#: centroid in the pad's frame where that normal was computed), s_P (3, the
#: tangential spring's stretch in the pad's frame, m), the torsional spring's
#: twist (rad), the tangential force cap (N) and the torsional torque cap (N m).
_PAD_STATE = 1 + 3 + 3 + 3 + 3 + 1 + 1 + 1

#: The contact normal (an area-weighted mean over the patch's faces, the
#: update's largest cost) is recomputed once the centroid has moved this far
#: on the pad (m) since it was last computed.
_NORMAL_REFRESH_DISTANCE = 5.0e-4


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ten times as much on 3-vectors, every plant step.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def CalcMeanContactNormal(surface) -> np.ndarray:
    """The area-weighted unit normal of a hydroelastic ``ContactSurface`` (W)."""
    normal = np.sum([surface.face_normal(f) * surface.area(f)
                     for f in range(surface.num_faces())], axis=0)
    return normal / np.linalg.norm(normal)


def SplitAlongNormal(vector: np.ndarray, normal: np.ndarray) -> tuple[float, float]:
    """The size of ``vector``'s part along the unit ``normal`` and of its
    part across it."""
    along = float(np.dot(vector, normal))
    return abs(along), float(np.linalg.norm(vector - along * normal))


def _block(k: int) -> slice:
    """Pad ``k``'s slice of the state vector (after the enabled flag)."""
    return slice(1 + _PAD_STATE * k, 1 + _PAD_STATE * (k + 1))


def CalcSlipAtContact(X_WO: RigidTransform, V_WO: SpatialVelocity, X_WP: RigidTransform,
                      V_WP: SpatialVelocity, p_WC: np.ndarray,
                      n_W: np.ndarray) -> tuple[np.ndarray, float]:
    """The slip of the object O on the pad P at the contact point ``p_WC``
    with unit normal ``n_W``: O's material point's velocity there less P's,
    in the tangent plane (W, m/s), and O's angular velocity less P's about
    ``n_W`` (rad/s)."""
    p_WO, p_WP = X_WO.translation(), X_WP.translation()
    w_O, w_P = V_WO.rotational(), V_WP.rotational()
    v = (V_WO.translational() + _cross(w_O, p_WC - p_WO)
         - V_WP.translational() - _cross(w_P, p_WC - p_WP))
    return v - (v @ n_W) * n_W, float((w_O - w_P) @ n_W)


def _clip(vector: np.ndarray, limit: float) -> np.ndarray:
    size = float(np.linalg.norm(vector))
    return vector * (limit / size) if size > limit else vector


@dataclasses.dataclass(frozen=True)
class PadSpring:
    """One pad's stiction springs (:meth:`PadStiction.GetPadSpring`).

    Args:
        normal_W: the contact normal (W).
        stretch_W: the tangential spring's stretch (W, m): the slip it holds.
        twist: the torsional spring's twist (rad).
        force_cap, torque_cap: the springs' Coulomb caps (N, N m): ``mu fn``
            and ``mu fn rho`` less what SAP's friction carries at the pad.
    """

    normal_W: np.ndarray
    stretch_W: np.ndarray
    twist: float
    force_cap: float
    torque_cap: float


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
        time_step: the springs' update period (s), the plant's step.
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
        self._time_step = time_step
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
        """(in contact, p_OC, n_P, p_PN, s_P, twist, force cap, torque cap) of
        one pad's block."""
        return (block[0] > 0.5, block[1:4], block[4:7], block[7:10], block[10:13],
                block[13], block[14], block[15])

    @staticmethod
    def _pack(p_OC, n_P, p_PN, s_P, twist: float, force_cap: float,
              torque_cap: float) -> np.ndarray:
        return np.concatenate([[1.0], p_OC, n_P, p_PN, s_P, [twist, force_cap, torque_cap]])

    def SetEnabled(self, context: Context, enabled: bool) -> None:
        """Turns the springs on (from the next update, unstretched) or off
        (releasing every pad)."""
        context.SetDiscreteState(np.concatenate(
            [[1.0 if enabled else 0.0], np.zeros(_PAD_STATE * len(self._pads))]))

    def IsEnabled(self, context: Context) -> bool:
        """Whether the springs are on."""
        return bool(context.get_discrete_state_vector().value()[0] > 0.5)

    def GetActivePads(self, context: Context) -> list[str]:
        """The names of the pad bodies whose springs act on the object now."""
        state = context.get_discrete_state_vector().value()
        return [name for k, name in enumerate(self._pad_names)
                if state[_block(k)][0] > 0.5]

    def GetPadSpring(self, context: Context, pad_name: str) -> PadSpring:
        """One pad's springs as of the last update (all zero when it is not
        touching the object or the springs are off)."""
        if pad_name not in self._pad_names:
            raise ValueError(f"PadStiction: unknown pad {pad_name!r}; expected one of "
                             f"{self._pad_names!r}")
        k = self._pad_names.index(pad_name)
        _, _, n_P, _, s_P, twist, force_cap, torque_cap = self._unpack(
            context.get_discrete_state_vector().value()[_block(k)])
        R_WP = self._poses.Eval(context)[int(self._pads[k])].rotation()
        return PadSpring(normal_W=R_WP.multiply(n_P), stretch_W=R_WP.multiply(s_P),
                         twist=float(twist), force_cap=float(force_cap),
                         torque_cap=float(torque_cap))

    # -- kinematics shared by the update and the output ------------------

    def _slip(self, poses, velocities, pad, p_OC, n_W):
        """:func:`CalcSlipAtContact` at the centroid ``p_OC`` (in O), and that
        point in W."""
        X_WO = poses[int(self._object)]
        p_WC = X_WO.multiply(p_OC)
        slip, spin = CalcSlipAtContact(X_WO, velocities[int(self._object)], poses[int(pad)],
                                       velocities[int(pad)], p_WC, n_W)
        return slip, spin, p_WC

    def _stretched(self, R_WP: np.ndarray, s_P, twist: float, n_W, slip, spin):
        """The stretch and twist after one more step of slip, the stretch
        kept in the tangent plane (W)."""
        stretch = R_WP @ s_P + slip * self._time_step
        return stretch - (stretch @ n_W) * n_W, twist + spin * self._time_step

    def _pad_contacts(self, context: Context) -> dict:
        """Pad body index -> its contact's hydroelastic info, for each pad
        touching the object."""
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
                found[other] = info
        return found

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = context.get_discrete_state_vector().value().copy()
        if state[0] < 0.5:
            return
        poses = self._poses.Eval(context)
        velocities = self._velocities.Eval(context)
        contacts = self._pad_contacts(context)
        X_OW = poses[int(self._object)].inverse()
        for k, pad in enumerate(self._pads):
            block = _block(k)
            if pad not in contacts:
                state[block] = 0.0
                continue
            X_WP = poses[int(pad)]
            X_PW, R_WP = X_WP.inverse(), X_WP.rotation()
            info = contacts[pad]
            surface = info.contact_surface()
            centroid_W = np.asarray(surface.centroid())
            p_OC, p_PC = X_OW.multiply(centroid_W), X_PW.multiply(centroid_W)
            touching, _, n_P, p_PN, s_P, twist, _, _ = self._unpack(state[block])
            if not touching or np.linalg.norm(p_PC - p_PN) > _NORMAL_REFRESH_DISTANCE:
                n_P, p_PN = X_PW.rotation().multiply(CalcMeanContactNormal(surface)), p_PC
            n_W = R_WP.multiply(n_P)
            if touching:
                slip, spin, _ = self._slip(poses, velocities, pad, p_OC, n_W)
                stretch, twist = self._stretched(R_WP.matrix(), s_P, twist, n_W, slip, spin)
            else:
                stretch, twist = np.zeros(3), 0.0
            rho = (2.0 / 3.0) * np.sqrt(surface.total_area() / np.pi)
            force_cap, torque_cap = self._caps(info, n_W, rho)
            # A spring past its Coulomb cap slips back to it.
            stretch = _clip(stretch, self._cap(force_cap, self._k_tangent))
            twist_cap = self._cap(torque_cap, self._k_torsion)
            twist = float(np.clip(twist, -twist_cap, twist_cap))
            state[block] = self._pack(p_OC, n_P, p_PN, X_PW.rotation().multiply(stretch), twist,
                                      force_cap, torque_cap)
        discrete_state.set_value(state)

    def _caps(self, info, n_W: np.ndarray, rho: float) -> tuple[float, float]:
        """The springs' share of the Coulomb limits (N, N m): ``mu fn`` and
        ``mu fn rho`` less the tangential force and the torsion about the
        normal that SAP's own friction carries at this pad."""
        force, moment = info.F_Ac_W().translational(), info.F_Ac_W().rotational()
        normal, friction = SplitAlongNormal(force, n_W)
        torsion = abs(float(moment @ n_W))
        limit = self._mu * normal
        return max(0.0, limit - friction), max(0.0, limit * rho - torsion)

    @staticmethod
    def _cap(limit: float, stiffness: float) -> float:
        return limit / stiffness if stiffness > 0.0 else np.inf

    def _calc(self, context: Context, output) -> None:
        state = context.get_discrete_state_vector().value()
        forces = []
        if state[0] > 0.5:
            poses = self._poses.Eval(context)
            velocities = self._velocities.Eval(context)
            for k, pad in enumerate(self._pads):
                touching, p_OC, n_P, _, s_P, twist, force_cap, torque_cap = self._unpack(
                    state[_block(k)])
                if not touching:
                    continue
                X_WP = poses[int(pad)]
                R_WP = X_WP.rotation().matrix()
                n_W = R_WP @ n_P
                slip, spin, p_WC = self._slip(poses, velocities, pad, p_OC, n_W)
                stretch, twist = self._stretched(R_WP, s_P, twist, n_W, slip, spin)
                torque = -self._k_torsion * twist - self._c_torsion * spin
                torque = min(max(torque, -torque_cap), torque_cap)
                force = _clip(-self._k_tangent * stretch - self._c_tangent * slip, force_cap)
                on_object = ExternallyAppliedSpatialForce()
                on_object.body_index = self._object
                on_object.p_BoBq_B = p_OC
                on_object.F_Bq_W = SpatialForce(torque * n_W, force)
                on_pad = ExternallyAppliedSpatialForce()
                on_pad.body_index = pad
                on_pad.p_BoBq_B = R_WP.T @ (p_WC - X_WP.translation())
                on_pad.F_Bq_W = SpatialForce(-torque * n_W, -force)
                forces += [on_object, on_pad]
        output.set_value(forces)
