"""Stiction springs between the fingertip pads and the grasped object.

Why. SAP regularises friction: a sticking contact has no displacement
memory, only a stiff viscous-like resistance to slip, so a load that the
pads hold well inside their friction cone still makes the object creep.
On six of the eight objects a 0.02 rad motor step is followed by a second
or more of the object turning on its pads (docs/results/grasps.md:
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
object (docs/results/grasps.md, "The stiction contact model").

A pad that sticks (touches the object with no springs yet) gets springs
already stretched to carry what SAP's friction holds on the object there at
that moment, its tangential force and its torsion (within ``mu fn`` and
``mu fn rho``). Without that, the loads of the settled grasp stayed on
SAP's friction and crept until the springs had stretched to take them over:
the white cuboid's POM crept 0.016 mm/s over a 10 s hold at a 2 ms step and
0.025 mm/s at 4 ms; with it, less than 0.00005 mm/s at either (``ijpf sim
grasp --object white_cuboid --time_step 0.002`` or ``0.004``). Since SAP's friction
has no memory of where the pad stuck, handing its load to the springs
leaves it nothing to creep under.

The springs are discrete state, updated every ``time_step`` from the
plant's contact results; a pad that has lost contact loses them. The
arithmetic is in numba kernels (:mod:`ijpf_drake.sim._stiction_kernels`):
NumPy's per-call cost on 3-vectors, every plant step, made the springs a
large share of the simulation's time. They act only while
enabled (:meth:`PadStiction.SetEnabled`);
:func:`ijpf_drake.sim.grasp.AcquireGrasp` enables them once the grasp has
settled when ``HandSimulationConfig.pad_stiction`` is set (the default), so that the
fingers close and the object settles without them. (That option also
lowers SAP's relaxation time, for the whole run, in
:func:`ijpf_drake.sim.scene.AddModelOScene`.)
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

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
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem, ValueProducer

from ijpf_drake.sim import _stiction_kernels as _kernels

#: Values per pad in the state after the enabled flag (their layout:
#: :mod:`ijpf_drake.sim._stiction_kernels`).
_PAD_STATE = _kernels.PAD_STATE

#: The contact normal (an area-weighted mean over the patch's faces, the
#: update's largest cost) is recomputed once the centroid has moved this far
#: on the pad (m) since it was last computed.
_NORMAL_REFRESH_DISTANCE = 5.0e-4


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


def CalcSlipAtContact(X_WO: RigidTransform, V_WO: SpatialVelocity, X_WP: RigidTransform,
                      V_WP: SpatialVelocity, p_WC: np.ndarray,
                      n_W: np.ndarray) -> tuple[np.ndarray, float]:
    """The slip of the object O on the pad P at the contact point ``p_WC``
    with unit normal ``n_W``: O's material point's velocity there less P's,
    in the tangent plane (W, m/s), and O's angular velocity less P's about
    ``n_W`` (rad/s)."""
    body, pad = _Motions.Of([X_WO], [V_WO]), _Motions.Of([X_WP], [V_WP])
    slip, spin = _kernels.slip_at(body.p_WB[0], body.w_WB[0], body.v_WB[0],
                                  pad.p_WB[0], pad.w_WB[0], pad.v_WB[0],
                                  np.asarray(p_WC, dtype=float), np.asarray(n_W, dtype=float))
    return slip, float(spin)


class _Motions(NamedTuple):
    """Bodies' poses and spatial velocities in W as stacked NumPy arrays:
    ``R_WB`` (m, 3, 3), ``p_WB``, ``w_WB`` and ``v_WB`` (m, 3)."""

    R_WB: np.ndarray
    p_WB: np.ndarray
    w_WB: np.ndarray
    v_WB: np.ndarray

    @staticmethod
    def Of(poses, velocities) -> _Motions:
        """From lists of ``RigidTransform`` and ``SpatialVelocity``."""
        X = np.array([pose.GetAsMatrix34() for pose in poses])
        V = np.array([velocity.get_coeffs() for velocity in velocities])
        return _Motions(np.ascontiguousarray(X[:, :, :3]), np.ascontiguousarray(X[:, :, 3]),
                        np.ascontiguousarray(V[:, :3]), np.ascontiguousarray(V[:, 3:]))

    def Row(self, row: int) -> tuple:
        """One body's (R_WB, p_WB, w_WB, v_WB)."""
        return self.R_WB[row], self.p_WB[row], self.w_WB[row], self.v_WB[row]

    def Rows(self, rows: np.ndarray) -> tuple:
        """Those bodies' stacked (R_WB, p_WB, w_WB, v_WB)."""
        return self.R_WB[rows], self.p_WB[rows], self.w_WB[rows], self.v_WB[rows]


@dataclasses.dataclass(frozen=True)
class PadSpring:
    """One pad's stiction springs (:meth:`PadStiction.GetPadSpring`).

    Args:
        normal_W: the contact normal (W).
        stretch_W: the tangential spring's stretch (W, m): the slip it holds.
        twist: the torsional spring's twist (rad).
        force_cap, torque_cap: the springs' Coulomb caps (N, N m): ``mu fn``
            and ``mu fn rho`` less what SAP's friction carries at the pad
            (the whole limits in the update where the pad stuck).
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
        _kernels.WarmUp()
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
        # The update and the output read the same poses and velocities each
        # step: convert them once.
        self._motions = self.DeclareCacheEntry(
            "object and pad motions",
            ValueProducer(allocate=lambda: AbstractValue.Make(object()),
                          calc=lambda context, value: value.set_value(
                              self._CalcMotions(context))),
            {self._poses.ticket(), self._velocities.ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc, {self.discrete_state_ticket(self._state),
                         self._poses.ticket(), self._velocities.ticket()})

    # -- state access -----------------------------------------------------

    def _blocks(self, state: np.ndarray) -> np.ndarray:
        """The pads' blocks of ``state`` as an (n, 16) view: in-contact flag,
        p_OC, n_P, p_PN, s_P, twist, force cap, torque cap."""
        return state[1:].reshape(len(self._pads), _PAD_STATE)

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
        blocks = self._blocks(context.get_discrete_state_vector().value())
        return [name for k, name in enumerate(self._pad_names) if blocks[k, 0] > 0.5]

    def GetPadSpring(self, context: Context, pad_name: str) -> PadSpring:
        """One pad's springs as of the last update (all zero when it is not
        touching the object or the springs are off)."""
        if pad_name not in self._pad_names:
            raise ValueError(f"PadStiction: unknown pad {pad_name!r}; expected one of "
                             f"{self._pad_names!r}")
        k = self._pad_names.index(pad_name)
        block = self._blocks(context.get_discrete_state_vector().value())[k]
        R_WP = self._poses.Eval(context)[int(self._pads[k])].rotation()
        return PadSpring(normal_W=R_WP.multiply(block[4:7]), stretch_W=R_WP.multiply(block[10:13]),
                         twist=float(block[13]), force_cap=float(block[14]),
                         torque_cap=float(block[15]))

    # -- the update and the output ----------------------------------------

    def _CalcMotions(self, context: Context) -> _Motions:
        """The :class:`_Motions` of the object (row 0) and the pads (rows 1...)."""
        poses = self._poses.Eval(context)
        velocities = self._velocities.Eval(context)
        bodies = [int(self._object)] + [int(pad) for pad in self._pads]
        return _Motions.Of([poses[b] for b in bodies], [velocities[b] for b in bodies])

    def _pad_contacts(self, context: Context) -> dict:
        """Pad number -> (its contact's hydroelastic info, +1 or -1: the sign
        that turns the info's force on body A into the force on the object),
        for each pad touching the object."""
        results = self._contacts.Eval(context)
        found = {}
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            body_a = self._geometry_bodies.get(surface.id_M())
            body_b = self._geometry_bodies.get(surface.id_N())
            if body_a == self._object and body_b in self._pads:
                found[self._pads.index(body_b)] = (info, 1.0)
            elif body_b == self._object and body_a in self._pads:
                found[self._pads.index(body_a)] = (info, -1.0)
        return found

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = context.get_discrete_state_vector().value().copy()
        if state[0] < 0.5:
            return
        blocks = self._blocks(state)
        contacts = self._pad_contacts(context)
        blocks[[k for k in range(len(self._pads)) if k not in contacts]] = 0.0
        if contacts:
            rows = np.array(sorted(contacts))
            blocks[rows] = self._updated_blocks(self._motions.Eval(context), blocks[rows],
                                                [contacts[k] for k in rows], rows)
        discrete_state.set_value(state)

    def _updated_blocks(self, motions: _Motions, blocks: np.ndarray, contacts: list,
                        rows: np.ndarray) -> np.ndarray:
        """The new state blocks of the touching pads ``rows``, from their
        current ``blocks`` and ``contacts`` ((info, sign) each)."""
        R_WO, p_WO = motions.R_WB[0], motions.p_WB[0]
        count = len(rows)
        p_OC, n_P, p_PN = np.empty((count, 3)), np.empty((count, 3)), np.empty((count, 3))
        force, moment, area = np.empty((count, 3)), np.empty((count, 3)), np.empty(count)
        for j, (k, (info, sign)) in enumerate(zip(rows, contacts)):
            surface = info.contact_surface()
            centroid_W = np.asarray(surface.centroid())
            R_WP, p_WP = motions.R_WB[k + 1], motions.p_WB[k + 1]
            p_OC[j] = (centroid_W - p_WO) @ R_WO
            p_PC = (centroid_W - p_WP) @ R_WP
            offset = p_PC - blocks[j, 7:10]
            if blocks[j, 0] < 0.5 or offset @ offset > _NORMAL_REFRESH_DISTANCE ** 2:
                n_P[j], p_PN[j] = CalcMeanContactNormal(surface) @ R_WP, p_PC
            else:
                n_P[j], p_PN[j] = blocks[j, 4:7], blocks[j, 7:10]
            spatial_force = info.F_Ac_W()
            force[j] = sign * spatial_force.translational()
            moment[j] = sign * spatial_force.rotational()
            area[j] = surface.total_area()
        return _kernels.update_blocks(
            *motions.Row(0), *motions.Rows(rows + 1), blocks, p_OC, n_P, p_PN, force, moment,
            area, self._mu, self._k_tangent, self._k_torsion, self._time_step)

    def _calc(self, context: Context, output) -> None:
        state = context.get_discrete_state_vector().value()
        blocks = self._blocks(state)
        rows = np.flatnonzero(blocks[:, 0] > 0.5)
        forces = []
        if state[0] > 0.5 and rows.size:
            motions = self._motions.Eval(context)
            springs = _kernels.spring_forces(
                *motions.Row(0), *motions.Rows(rows + 1), blocks[rows], self._k_tangent,
                self._c_tangent, self._k_torsion, self._c_torsion, self._time_step)
            for k, spring in zip(rows, springs):
                on_object = ExternallyAppliedSpatialForce()
                on_object.body_index = self._object
                on_object.p_BoBq_B = spring[9:12]
                on_object.F_Bq_W = SpatialForce(spring[3:6], spring[6:9])
                on_pad = ExternallyAppliedSpatialForce()
                on_pad.body_index = self._pads[k]
                on_pad.p_BoBq_B = spring[0:3]
                on_pad.F_Bq_W = SpatialForce(-spring[3:6], -spring[6:9])
                forces += [on_object, on_pad]
        output.set_value(forces)
