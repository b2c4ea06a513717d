"""Every geometric and physical parameter of the simulated Model O.

This module is the single source of the hand's numbers behind ``models/``:
the generator ``scripts/generate_models.py`` writes
``models/model_o/model_o.sdf`` from the frozen dataclasses below (and the
objects' files from their object files, ``models/objects/*.yaml``, see
:mod:`ijpf_drake.sim.objects`), and the scene
builder (:mod:`ijpf_drake.sim.scene`) reads the motor and camera values from
here too. Each value names its source: ``MODEL_O.md`` (public facts collected
from the open-source Yale OpenHand CAD, the ROBOTIS data sheet and a published
C920 calibration) or ``assumed: why``. Units are SI (m, kg, rad, s, N).

Hand frame ``H`` (the ``palm`` body frame): origin at the centre of the palm's
inner face, ``+z`` out of the palm towards the fingers (the palm camera's view
direction), ``+x`` from the left finger towards the right finger, ``+y`` from
the thumb towards the two swivelling fingers.

What "45 degrees abduction" means here: at abduction 0 the flexion planes of
the right and left fingers are parallel (both curl straight towards the thumb,
along ``-y``); abduction ``phi`` swivels each finger base about its own axis
parallel to ``z`` by ``phi`` in opposite directions so that both curl inwards
(toe-in), the right finger's closing direction becoming
``(-sin phi, -cos phi, 0)`` and the left's ``(+sin phi, -cos phi, 0)``. At
90 degrees the two fingers would face each other. The abduction motor is held,
so each swivel is a revolute joint held at :attr:`HandParameters.abduction_rad`
by a stiff implicit spring (the servo and its gear train,
:attr:`HandParameters.abduction_stiffness`); the thumb does not swivel.
Every finger (the thumb too) also bends sideways, across its flexion plane,
about a compliant joint at its proximal pivot
(:attr:`HandParameters.lateral_stiffness`).
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class FingerGeometry:
    """One pin-pin finger (the thumb and the two swivelling fingers are identical).

    Args:
        proximal_length: pivot to pivot (MODEL_O.md: about 62.5 mm).
        distal_length: pivot to tip (MODEL_O.md: about 48 mm).
        link_width: along the joint axis (MODEL_O.md: 16 mm).
        link_thickness: normal to the flexion plane's link axis (assumed: 12 mm,
            a printed link with a tendon channel).
        pivot_height: proximal pivot above the palm face (assumed: 12 mm, the
            finger base bracket).
        pad_thickness: how far the soft fingertip pad (half an ellipsoid)
            stands out of the distal link's inner face (assumed: 4 mm;
            MODEL_O.md: soft durometer-30 fingertips).
        pad_length: pad extent along the distal link, ending at its tip
            (assumed: 34 mm).
        pad_tip_overhang: how far the pad covers the tip beyond the rigid
            link (assumed: 6 mm; the rigid link ends there so that only the
            soft pad touches at the tip).
        distal_collision_inset: the rigid distal collision box is this much
            narrower on each side and set back from the inner face (assumed:
            5 mm; the printed link's chamfered edges behind the pad).
        proximal_mass, distal_mass: (assumed: printed link plus bearing, pins,
            pad; 25 g and 20 g).
    """

    proximal_length: float = 0.0625
    distal_length: float = 0.048
    link_width: float = 0.016
    link_thickness: float = 0.012
    pivot_height: float = 0.012
    pad_thickness: float = 0.004
    pad_length: float = 0.034
    pad_tip_overhang: float = 0.006
    distal_collision_inset: float = 0.005
    proximal_mass: float = 0.025
    distal_mass: float = 0.020


@dataclasses.dataclass(frozen=True)
class JointParameters:
    """Joint ranges, springs and damping of one finger (not public: all assumed).

    Angles are flexion (closing) angles; 0 is the straight, open finger.

    Args:
        proximal_lower, proximal_upper: proximal range (assumed: 0 to 100 deg).
        distal_lower, distal_upper: distal range (assumed: 0 to 100 deg).
        proximal_stiffness: torsion spring (assumed: 0.10 N m/rad).
        distal_stiffness: extension spring acting at the distal joint; 1.6 times
            the proximal one (assumed; the prototype's ratio that closes the
            finger proximal-first with the 2:1 pulleys below).
        proximal_spring_reference, distal_spring_reference: spring rest angles
            below the lower limit, i.e. a preload that holds the open finger on
            its stop (assumed: -0.3 rad).
        proximal_damping, distal_damping: joint viscous damping (assumed:
            0.004 and 0.003 N m s/rad, settles a 0.02 rad motor step in well
            under 0.3 s).
    """

    proximal_lower: float = 0.0
    proximal_upper: float = math.radians(100.0)
    distal_lower: float = 0.0
    distal_upper: float = math.radians(100.0)
    proximal_stiffness: float = 0.40
    distal_stiffness: float = 0.64
    proximal_spring_reference: float = -0.1
    distal_spring_reference: float = -0.1
    proximal_damping: float = 0.004
    distal_damping: float = 0.003


@dataclasses.dataclass(frozen=True)
class TendonParameters:
    """The tendon of one finger: tension = k max(0, r_m theta_m - (r_1 q_1 + r_2 q_2)).

    Args:
        motor_spool_radius: r_m (assumed: 6 mm, so that a full close of about
            4 rad uses most of the driver's 0.7-turn finger range, MODEL_O.md).
        proximal_pulley_radius: r_1 (assumed: 10 mm).
        distal_pulley_radius: r_2 (assumed: 5 mm; r_1 / r_2 = 2, the
            prototype's ratio for clean fingertip grasps).
        stiffness: tendon stiffness k (assumed: 3e4 N/m, a braided line plus
            spool and routing compliance). It sets how much of a motor move
            reaches the fingertips against the pads' compliance, and so the
            small singular values of the motor-to-POM Jacobian. With the
            stiction contact model (``ijpf sim grasp --object NAME``, this
            value edited and written out with ``scripts/generate_models.py``):
            at 2e4 (and a lateral stiffness of 3) the white cuboid's
            condition number is 31.5 and the green cube's 25.6; at 4e4 (lateral
            10) the yellow cylinder comes back 0.022 mm short of a step; 3e4
            meets the grasp targets on all eight objects
            (docs/results/grasps.md).
        damping: tendon damping (assumed: 20 N s/m).
    """

    motor_spool_radius: float = 0.006
    proximal_pulley_radius: float = 0.010
    distal_pulley_radius: float = 0.005
    stiffness: float = 3.0e4
    damping: float = 20.0


@dataclasses.dataclass(frozen=True)
class MotorParameters:
    """A Dynamixel XM430-W350 in position mode.

    Args:
        stall_torque: effort limit of the servo (MODEL_O.md: about 4.1 N m).
        no_load_speed: speed limit of the goal profile (MODEL_O.md: 46 rpm).
        rotor_inertia: reflected rotor and gear inertia at the horn (assumed:
            2e-5 kg m^2).
        position_gain, velocity_gain: the servo's PD gains at the horn
            (assumed: 20 N m/rad, 0.4 N m s/rad; a stiff servo that still
            settles the motor in about 20 ms).
        goal_lower, goal_upper: accepted goal angles (MODEL_O.md: the driver's
            finger range is 0.7 of a turn from its minimum).
    """

    stall_torque: float = 4.1
    no_load_speed: float = 46.0 * 2.0 * math.pi / 60.0
    rotor_inertia: float = 2.0e-5
    position_gain: float = 20.0
    velocity_gain: float = 0.4
    goal_lower: float = 0.0
    goal_upper: float = 0.7 * 2.0 * math.pi


@dataclasses.dataclass(frozen=True)
class ContactParameters:
    """Contact properties of the hand (and the dissipation of the objects).

    Args:
        pad_hydroelastic_modulus: soft fingertip (assumed: 1 MPa, a durometer
            30 Shore A elastomer is 1 to 2 MPa).
        pad_hunt_crossley_dissipation: (assumed: 5 s/m, a lossy elastomer).
            Used only by the "similar" and "lagged" contact approximations
            (``HandSimulationConfig.discrete_contact_approximation``); SAP,
            the default, ignores it and uses ``relaxation_time``.
        relaxation_time: SAP's linear Kelvin-Voigt dissipation, the ratio of
            contact damping to stiffness, on every contact geometry of the
            hand and the objects (s; Drake's default 0.1, which the model
            ran with before it was written out; with 0.01 or 0.002 the yellow
            cylinder's 0.02 rad steps move its POM 0.128-0.146 mm instead of
            0.112-0.128 and come back 0.095-0.099 mm short instead of 0.085,
            settling no faster (``ijpf sim grasp --object yellow_cylinder``),
            so 0.1 is kept).
        pad_mesh_resolution: hydroelastic mesh resolution hint of the pads
            (assumed: 8 mm, about the pad's width; a coarse pad mesh).
        object_mesh_resolution: rigid-hydroelastic mesh resolution hint of
            the objects (assumed: 4 mm; facets of a 25 mm cylinder or the
            pear's 19 mm sphere then stand off the curve by at most 0.1 mm).
            With 3 mm Drake refines the pear's sphere one level further
            (edges under 2 mm), which about doubles its contact patches'
            polygons and made the pear's simulation the slowest: 0.83
            against 1.31 times real time (``ijpf sim grasp --object
            yellow_pear`` with this hint edited to 3 mm and the models
            regenerated, against the shipped files).
        pad_friction: (assumed: 1.0, rubber on printed plastic).
        link_friction: bare printed finger links and palm (assumed: 0.4).
        stiction_torsional_stiffness, stiction_torsional_damping: the
            pad stiction springs about the contact normal
            (:mod:`ijpf_drake.sim.stiction`, ``HandSimulationConfig.pad_stiction``;
            assumed: 40 N m/rad and 0.01 N m s/rad; a stick state, not the
            pad's rubber compliance). SAP's friction acts as a damper in
            parallel with them, so their stiffness sets how fast a step
            settles: with 10 N m/rad and 2000 N/m the yellow cylinder's
            thumb step goes on moving for over a second (0.085 mm at 0.4
            s, 0.112 mm at 1.6 s); with 40 and 8000 it stops within 0.3 s
            (0.042, 0.043); with 100 and 20000 the step shrinks towards
            the issue's 0.02 mm floor (0.024 mm) (``ijpf sim step --object
            yellow_cylinder --motor thumb``).
        stiction_tangential_stiffness, stiction_tangential_damping: the same
            in the tangent plane (assumed: 8000 N/m, about a 4 mm rubber
            layer's shear stiffness over a 50 mm^2 patch, and 1 N s/m).
        stiction_relaxation_time: SAP's relaxation time on every contact
            geometry of the hand and the object with the stiction springs
            (assumed: 0.01 s). With the pads held by the springs, 0.1 s
            damps the fingers rolling on the object: the brush's thumb step
            took 0.8 s to reach 0.75 mm with 0.1 and 0.05 s with 0.01.
    """

    pad_hydroelastic_modulus: float = 1.0e6
    pad_hunt_crossley_dissipation: float = 5.0
    relaxation_time: float = 0.1
    pad_mesh_resolution: float = 0.008
    object_mesh_resolution: float = 0.004
    pad_friction: float = 1.0
    link_friction: float = 0.4
    stiction_torsional_stiffness: float = 40.0
    stiction_torsional_damping: float = 0.01
    stiction_tangential_stiffness: float = 8.0e3
    stiction_tangential_damping: float = 1.0
    stiction_relaxation_time: float = 0.01


@dataclasses.dataclass(frozen=True)
class CameraParameters:
    """The palm camera: a Logitech C920 at 640 x 480 (MODEL_O.md calibration).

    Args:
        width, height, fx, fy, cx, cy: the published 640 x 480 calibration.
        position_in_palm: the optical centre in the palm frame (assumed: at
            the palm centre, 1 mm in front of the palm face, looking along +z).
        near, far: clipping range (assumed: 5 mm to 0.5 m).
    """

    width: int = 640
    height: int = 480
    fx: float = 622.0
    fy: float = 622.0
    cx: float = 319.8
    cy: float = 241.3
    position_in_palm: tuple[float, float, float] = (0.0, 0.0, 0.001)
    near: float = 0.005
    far: float = 0.5


@dataclasses.dataclass(frozen=True)
class HandParameters:
    """The whole hand.

    Args:
        palm_size: palm plate x, y, thickness (MODEL_O.md: 99 x 129 mm plate;
            thickness assumed 10 mm). The long side is along y.
        palm_mass: (assumed: 0.35 kg, the plate; the hand is welded to the
            world so this only matters for completeness).
        right_base, left_base: proximal pivot centres of the swivelling
            fingers in the palm plane (MODEL_O.md: x = +/-26 mm; y assumed
            +35 mm so that the thumb is 70 mm away).
        thumb_base: (MODEL_O.md: opposite, about 70 mm from the fingers).
        abduction_rad: the held abduction angle (the paper: 45 degrees; see
            the module docstring for its meaning).
        abduction_stiffness: how stiffly the held abduction servo (through
            its gears) holds each swivelling finger base at the abduction
            angle (assumed: 2 N m/rad). This compliance matters: at 45
            degrees each finger closes along the other finger's out-of-plane
            direction, which a fixed swivel would make rigid, so that a
            single finger's move would be blocked by the other finger.
        abduction_damping: swivel damping (assumed: 0.01 N m s/rad).
        abduction_play: swivel range about the abduction angle (assumed:
            +/-0.2 rad, never reached in a grasp).
        lateral_stiffness: how stiffly each finger resists bending across
            its flexion plane, as a rotational spring at the proximal pivot
            about the closing direction (assumed: 10 N m/rad, about 800 N/m at
            the fingertip: the printed links' pin joints have play and the
            soft pads shear). This compliance matters: without it the thumb
            is rigid along its joint axes and the two swivelling fingers can
            only move their tips along their closing directions, so that a
            move of the object across the thumb (x) is locked by stiction.
            Too much of it makes a flat-faced object easy to shift between
            the thumb and the fingers (at 45 degrees abduction the two
            fingers bend sideways as they give way), the largest singular
            value of the Jacobian: with the stiction contact model and a
            2e4 N/m tendon the white cuboid's condition number is 31.5 at 3
            N m/rad, 20.0 at 10 and 17.4 at 30, where it creeps 0.026 mm/s
            (``ijpf sim grasp --object white_cuboid``, edited as above).
        lateral_damping: (assumed: 0.01 N m s/rad).
        lateral_play: range of that bending (assumed: +/-0.2 rad, never
            reached in a grasp).
        spool_offset: where the motor spools sit, behind the palm (assumed).
    """

    palm_size: tuple[float, float, float] = (0.099, 0.129, 0.010)
    palm_mass: float = 0.35
    right_base: tuple[float, float] = (0.026, 0.035)
    left_base: tuple[float, float] = (-0.026, 0.035)
    thumb_base: tuple[float, float] = (0.0, -0.035)
    abduction_rad: float = math.radians(45.0)
    abduction_stiffness: float = 2.0
    abduction_damping: float = 0.01
    abduction_play: float = 0.2
    lateral_stiffness: float = 10.0
    lateral_damping: float = 0.01
    lateral_play: float = 0.2
    spool_offset: float = -0.030
    finger: FingerGeometry = FingerGeometry()
    joints: JointParameters = JointParameters()
    tendon: TendonParameters = TendonParameters()
    motor: MotorParameters = MotorParameters()
    contact: ContactParameters = ContactParameters()
    camera: CameraParameters = CameraParameters()

    def finger_closing_directions(self) -> dict[str, tuple[float, float]]:
        """The in-palm closing direction of each finger, keyed right, left, thumb."""
        s, c = math.sin(self.abduction_rad), math.cos(self.abduction_rad)
        return {"right": (-s, -c), "left": (s, -c), "thumb": (0.0, 1.0)}

    def finger_bases(self) -> dict[str, tuple[float, float]]:
        """The proximal pivot centre of each finger in the palm plane, keyed right, left, thumb."""
        return {"right": self.right_base, "left": self.left_base, "thumb": self.thumb_base}


#: Finger order of the motor goal/measured ports: the real hand's motor order
#: [abduction, right, left, thumb] (MODEL_O.md) without the held abduction.
FINGER_NAMES: tuple[str, str, str] = ("right", "left", "thumb")

MODEL_O = HandParameters()
