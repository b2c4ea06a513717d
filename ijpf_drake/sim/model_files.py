"""Writes the model files under ``models/``: the hand from
:mod:`ijpf_drake.sim.model_o_parameters`, the objects from their object files
(:mod:`ijpf_drake.sim.objects`, the catalogue ``models/objects/*.yaml``).

:func:`GenerateModelFiles` returns every generated file as ``{relative path:
bytes}`` (relative to ``models/``), deterministically, so that a test can
check that the shipped files are what the parameters say;
``scripts/generate_models.py`` writes them to disk.

Files:

- ``model_o/model_o.sdf``: the hand (palm, three two-link fingers with springs,
  damping and soft pads, three motor spools with position-servo actuators,
  three ``drake:tendon_constraint`` tendons).
- ``objects/<name>.sdf``: one object with its AprilTag visual and its POM
  frame ``pom`` at the tag centre (:func:`GenerateObjectFiles`, which also
  writes a user's primitive object, see :mod:`ijpf_drake.sim.objects`).
- ``objects/meshes/<name>.obj``: the convex prisms (oval, hexagon, prism).
- ``objects/tags/tag36h11_<id>.{obj,mtl,png}``: a two-triangle textured quad
  with the tag and a one-cell white border.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from ijpf_drake.sim.model_o_parameters import FINGER_NAMES, MODEL_O, HandParameters
from ijpf_drake.sim.objects import (
    CATALOGUE,
    MODELS_DIR,
    PRISMS,
    Box,
    Brush,
    Capsule,
    ConvexMesh,
    Cylinder,
    EllipsePrism,
    HexagonPrism,
    ObjectDescription,
    ObjectSpec,
    Pear,
    Sphere,
    TrianglePrism,
)

#: Cells across the tag36h11 black square (6 data + 2 border) and across the
#: whole texture (plus one white cell on each side, which the detector needs).
TAG_BLACK_CELLS = 8
TAG_TOTAL_CELLS = 10
_TAG_PIXELS_PER_CELL = 20
#: How far the tag quad floats in front of its face (m), against z-fighting.
_TAG_STANDOFF = 0.0002
_PRISM_SEGMENTS = 48


def _f(value: float) -> str:
    text = f"{value:.9g}"
    return "0" if text == "-0" else text


def _vec(values) -> str:
    return " ".join(_f(v) for v in values)


def _pose(xyz, rpy=(0.0, 0.0, 0.0), relative_to: str | None = None) -> str:
    attribute = f' relative_to="{relative_to}"' if relative_to else ""
    return f"<pose{attribute}>{_vec(xyz)} {_vec(rpy)}</pose>"


def _box_inertia(mass: float, size) -> tuple[float, float, float]:
    x, y, z = size
    return (mass * (y * y + z * z) / 12.0, mass * (x * x + z * z) / 12.0,
            mass * (x * x + y * y) / 12.0)


def _inertial(mass: float, moments, com=(0.0, 0.0, 0.0)) -> str:
    ixx, iyy, izz = moments
    return (
        f"<inertial>{_pose(com)}<mass>{_f(mass)}</mass><inertia>"
        f"<ixx>{_f(ixx)}</ixx><iyy>{_f(iyy)}</iyy><izz>{_f(izz)}</izz>"
        "<ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"
    )


def _material(rgba) -> str:
    return f"<material><diffuse>{_vec(rgba)}</diffuse></material>"


def _dissipation(relaxation_time: float) -> str:
    """SAP's contact dissipation (:attr:`ContactParameters.relaxation_time`),
    written on every contact geometry of the hand and the objects."""
    return f"<drake:relaxation_time>{_f(relaxation_time)}</drake:relaxation_time>"


def _point_contact(mu: float, relaxation_time: float) -> str:
    return (
        "<drake:proximity_properties>"
        f"<drake:mu_dynamic>{_f(mu)}</drake:mu_dynamic>"
        f"<drake:mu_static>{_f(mu)}</drake:mu_static>"
        f"{_dissipation(relaxation_time)}"
        "</drake:proximity_properties>"
    )


def _rigid_hydroelastic(mu: float) -> str:
    return (
        "<drake:proximity_properties><drake:rigid_hydroelastic/>"
        f"<drake:mesh_resolution_hint>{_f(MODEL_O.contact.object_mesh_resolution)}"
        "</drake:mesh_resolution_hint>"
        f"<drake:mu_dynamic>{_f(mu)}</drake:mu_dynamic>"
        f"<drake:mu_static>{_f(mu)}</drake:mu_static>"
        f"{_dissipation(MODEL_O.contact.relaxation_time)}"
        "</drake:proximity_properties>"
    )


def _compliant_pad(hand: HandParameters) -> str:
    contact = hand.contact
    return (
        "<drake:proximity_properties><drake:compliant_hydroelastic/>"
        f"<drake:hydroelastic_modulus>{_f(contact.pad_hydroelastic_modulus)}"
        "</drake:hydroelastic_modulus>"
        f"<drake:hunt_crossley_dissipation>{_f(contact.pad_hunt_crossley_dissipation)}"
        "</drake:hunt_crossley_dissipation>"
        f"<drake:mesh_resolution_hint>{_f(contact.pad_mesh_resolution)}"
        "</drake:mesh_resolution_hint>"
        f"<drake:mu_dynamic>{_f(contact.pad_friction)}</drake:mu_dynamic>"
        f"<drake:mu_static>{_f(contact.pad_friction)}</drake:mu_static>"
        f"{_dissipation(contact.relaxation_time)}"
        "</drake:proximity_properties>"
    )


def _box(size) -> str:
    return f"<geometry><box><size>{_vec(size)}</size></box></geometry>"


def _cylinder(radius: float, length: float) -> str:
    return (f"<geometry><cylinder><radius>{_f(radius)}</radius>"
            f"<length>{_f(length)}</length></cylinder></geometry>")


def _finger_yaw(direction) -> float:
    # The finger frame F has -y_F along the closing direction d, z_F = z_H.
    return math.atan2(direction[0], -direction[1])


def _held_revolute(name: str, parent: str, child: str, axis: str, *, stiffness: float,
                   damping: float, play: float) -> str:
    """A revolute joint held at its zero by a bilateral ``drake:tendon_constraint``
    on its angle (an implicit spring of ``stiffness`` N m/rad, stable at any
    step), free within ``+/- play`` rad."""
    return (
        f'<joint name="{name}" type="revolute"><parent>{parent}</parent>'
        f"<child>{child}</child><axis><xyz>{axis}</xyz>"
        f"<limit><lower>{_f(-play)}</lower><upper>{_f(play)}</upper><effort>0</effort>"
        f"</limit><dynamics><damping>{_f(damping)}</damping></dynamics>"
        "</axis></joint>\n"
        "<drake:tendon_constraint>"
        f'<drake:tendon_constraint_joint name="{name}" a="1"/>'
        "<drake:tendon_constraint_offset>0</drake:tendon_constraint_offset>"
        "<drake:tendon_constraint_lower_limit>0</drake:tendon_constraint_lower_limit>"
        "<drake:tendon_constraint_upper_limit>0</drake:tendon_constraint_upper_limit>"
        f"<drake:tendon_constraint_stiffness>{_f(stiffness)}"
        "</drake:tendon_constraint_stiffness>"
        f"<drake:tendon_constraint_damping>{_f(damping)}"
        "</drake:tendon_constraint_damping>"
        "</drake:tendon_constraint>"
    )


def _swivel_joint(hand: HandParameters, name: str) -> str:
    """The finger base's swivel: fixed for the thumb; for the two swivelling
    fingers a revolute joint about the palm normal held at the abduction angle
    (its zero) by the abduction servo (:func:`_held_revolute`)."""
    if name == "thumb":
        return (f'<joint name="{name}_swivel" type="fixed"><parent>palm</parent>'
                f"<child>{name}_base</child></joint>")
    return _held_revolute(f"{name}_swivel", "palm", f"{name}_base", "0 0 1",
                          stiffness=hand.abduction_stiffness,
                          damping=hand.abduction_damping, play=hand.abduction_play)


def _lateral_joint(hand: HandParameters, name: str) -> str:
    """The finger's sideways compliance: a revolute joint at the proximal
    pivot about the finger's closing direction (``y`` of the finger frame), so
    that the straight finger's tip yields across its flexion plane
    (:func:`_held_revolute`, :attr:`HandParameters.lateral_stiffness`)."""
    return _held_revolute(f"{name}_lateral_joint", f"{name}_base", f"{name}_lateral", "0 1 0",
                          stiffness=hand.lateral_stiffness, damping=hand.lateral_damping,
                          play=hand.lateral_play)


def GenerateHandSdf(hand: HandParameters = MODEL_O) -> str:
    """Returns the Model O SDF text (see the module docstring)."""
    finger = hand.finger
    joints = hand.joints
    tendon = hand.tendon
    motor = hand.motor
    # The palm's and the links' contact (the pads have their own).
    link_contact = _point_contact(hand.contact.link_friction, hand.contact.relaxation_time)
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by scripts/generate_models.py from"
        " ijpf_drake/sim/model_o_parameters.py; do not edit. -->",
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
        '<model name="model_o">',
    ]
    palm_x, palm_y, palm_t = hand.palm_size
    lines += [
        '<link name="palm">',
        _inertial(hand.palm_mass, _box_inertia(hand.palm_mass, hand.palm_size),
                  (0.0, 0.0, -palm_t / 2)),
        f'<visual name="visual">{_pose((0, 0, -palm_t / 2))}{_box(hand.palm_size)}'
        f"{_material((0.15, 0.15, 0.15, 1.0))}</visual>",
        f'<collision name="collision">{_pose((0, 0, -palm_t / 2))}{_box(hand.palm_size)}'
        f"{link_contact}</collision>",
        "</link>",
    ]
    directions = hand.finger_closing_directions()
    bases = hand.finger_bases()
    proximal_centre = (0.0, 0.0, finger.proximal_length / 2)
    proximal_size = (finger.link_width, finger.link_thickness, finger.proximal_length)
    # The distal link's rigid part stops short of the tip; the pad makes the tip.
    distal_rigid_length = finger.distal_length - finger.pad_tip_overhang
    distal_size = (finger.link_width, finger.link_thickness, distal_rigid_length)
    # Its collision box is inset from the visual on the inner face and the
    # sides, so that a finger approaching a face at an angle meets it with
    # the pad, not with the rigid corner.
    inset = finger.distal_collision_inset
    distal_collision_size = (finger.link_width - 2 * inset, finger.link_thickness - inset,
                             distal_rigid_length)
    distal_collision_centre = (0.0, inset / 2, distal_rigid_length / 2)
    # The pad: half an ellipsoid standing out of the distal link's inner face.
    pad_semi_axes = (finger.link_width / 2, finger.pad_thickness, finger.pad_length / 2)
    pad_centre = (0.0, -finger.link_thickness / 2, finger.distal_length - finger.pad_length / 2)
    pad_geometry = (f"<geometry><ellipsoid><radii>{_vec(pad_semi_axes)}</radii></ellipsoid>"
                    "</geometry>")
    spool_inertia = (motor.rotor_inertia / 2, motor.rotor_inertia / 2, motor.rotor_inertia)
    for name in FINGER_NAMES:
        bx, by = bases[name]
        yaw = _finger_yaw(directions[name])
        lines += [
            f'<link name="{name}_base">{_pose((bx, by, finger.pivot_height), (0, 0, yaw))}',
            _inertial(0.01, (1e-6, 1e-6, 1e-6)),
            f'<visual name="visual">{_pose((0, 0, -finger.pivot_height / 2))}'
            f"{_cylinder(0.011, finger.pivot_height)}{_material((0.3, 0.3, 0.3, 1.0))}</visual>",
            "</link>",
            _swivel_joint(hand, name),
            f'<link name="{name}_lateral">{_pose((0, 0, 0), relative_to=f"{name}_base")}',
            _inertial(0.005, (1e-7, 1e-7, 1e-7)),
            "</link>",
            _lateral_joint(hand, name),
            f'<link name="{name}_proximal">{_pose((0, 0, 0), relative_to=f"{name}_base")}',
            _inertial(finger.proximal_mass,
                      _box_inertia(finger.proximal_mass, proximal_size), proximal_centre),
            f'<visual name="visual">{_pose(proximal_centre)}{_box(proximal_size)}'
            f"{_material((0.85, 0.85, 0.85, 1.0))}</visual>",
            f'<collision name="collision">{_pose(proximal_centre)}{_box(proximal_size)}'
            f"{link_contact}</collision>",
            "</link>",
            f'<link name="{name}_distal">'
            f'{_pose((0, 0, finger.proximal_length), relative_to=f"{name}_proximal")}',
            _inertial(finger.distal_mass, _box_inertia(finger.distal_mass, distal_size),
                      (0.0, 0.0, finger.distal_length / 2)),
            f'<visual name="visual">{_pose((0, 0, distal_rigid_length / 2))}'
            f"{_box(distal_size)}{_material((0.85, 0.85, 0.85, 1.0))}</visual>",
            f'<collision name="collision">{_pose(distal_collision_centre)}'
            f"{_box(distal_collision_size)}{link_contact}"
            "</collision>",
            f'<visual name="pad_visual">{_pose(pad_centre)}{pad_geometry}'
            f"{_material((0.1, 0.1, 0.1, 1.0))}</visual>",
            f'<collision name="pad">{_pose(pad_centre)}{pad_geometry}'
            f"{_compliant_pad(hand)}</collision>",
            "</link>",
        ]
        for joint, parent, child, lower, upper, k, ref, damping in (
            ("proximal", f"{name}_lateral", f"{name}_proximal", joints.proximal_lower,
             joints.proximal_upper, joints.proximal_stiffness,
             joints.proximal_spring_reference, joints.proximal_damping),
            ("distal", f"{name}_proximal", f"{name}_distal", joints.distal_lower,
             joints.distal_upper, joints.distal_stiffness,
             joints.distal_spring_reference, joints.distal_damping),
        ):
            lines.append(
                f'<joint name="{name}_{joint}_joint" type="revolute"><parent>{parent}</parent>'
                f"<child>{child}</child><axis><xyz>1 0 0</xyz>"
                f"<limit><lower>{_f(lower)}</lower><upper>{_f(upper)}</upper>"
                "<effort>0</effort></limit>"
                f"<dynamics><damping>{_f(damping)}</damping>"
                f"<spring_reference>{_f(ref)}</spring_reference>"
                f"<spring_stiffness>{_f(k)}</spring_stiffness></dynamics></axis></joint>"
            )
        lines += [
            f'<link name="{name}_spool">{_pose((bx, by, hand.spool_offset))}',
            _inertial(0.01, spool_inertia),
            f'<visual name="visual">{_cylinder(tendon.motor_spool_radius, 0.004)}'
            f"{_material((0.8, 0.5, 0.1, 1.0))}</visual>",
            "</link>",
            f'<joint name="{name}_motor_joint" type="revolute"><parent>palm</parent>'
            f"<child>{name}_spool</child><axis><xyz>0 0 1</xyz>"
            f"<limit><effort>{_f(motor.stall_torque)}</effort></limit></axis>"
            f'<drake:controller_gains p="{_f(motor.position_gain)}"'
            f' d="{_f(motor.velocity_gain)}"/></joint>',
            # Tendon length slack l = r_m theta_m - r_1 q_1 - r_2 q_2 <= 0: the
            # constraint force acts only while the motor has wound more tendon
            # than the finger has taken up (the tendon can only pull).
            "<drake:tendon_constraint>",
            f'<drake:tendon_constraint_joint name="{name}_motor_joint"'
            f' a="{_f(tendon.motor_spool_radius)}"/>',
            f'<drake:tendon_constraint_joint name="{name}_proximal_joint"'
            f' a="{_f(-tendon.proximal_pulley_radius)}"/>',
            f'<drake:tendon_constraint_joint name="{name}_distal_joint"'
            f' a="{_f(-tendon.distal_pulley_radius)}"/>',
            "<drake:tendon_constraint_offset>0</drake:tendon_constraint_offset>",
            "<drake:tendon_constraint_lower_limit>-inf</drake:tendon_constraint_lower_limit>",
            "<drake:tendon_constraint_upper_limit>0</drake:tendon_constraint_upper_limit>",
            f"<drake:tendon_constraint_stiffness>{_f(tendon.stiffness)}"
            "</drake:tendon_constraint_stiffness>",
            f"<drake:tendon_constraint_damping>{_f(tendon.damping)}"
            "</drake:tendon_constraint_damping>",
            "</drake:tendon_constraint>",
        ]
    members = "".join(f"<drake:member>{name}_proximal</drake:member>" for name in FINGER_NAMES)
    lines += [
        # The palm never collides with the proximal links (they sit on it).
        '<drake:collision_filter_group name="palm_and_proximals">'
        f"<drake:member>palm</drake:member>{members}"
        "<drake:ignored_collision_filter_group>palm_and_proximals"
        "</drake:ignored_collision_filter_group></drake:collision_filter_group>",
        f'<frame name="camera_optical">{_pose(hand.camera.position_in_palm)}</frame>',
        "</model>",
        "</sdf>",
        "",
    ]
    return "\n".join(lines)


def _prism_profile(shape) -> list[tuple[float, float]]:
    """The counter-clockwise cross-section of a prism shape (x, y in m)."""
    if isinstance(shape, EllipsePrism):
        a, b = shape.semi_axes
        return [(a * math.cos(2 * math.pi * i / _PRISM_SEGMENTS),
                 b * math.sin(2 * math.pi * i / _PRISM_SEGMENTS))
                for i in range(_PRISM_SEGMENTS)]
    if isinstance(shape, HexagonPrism):
        radius = shape.circumradius
        return [(radius * math.cos(math.pi * i / 3), radius * math.sin(math.pi * i / 3))
                for i in range(6)]
    if isinstance(shape, TrianglePrism):
        radius = shape.side / math.sqrt(3.0)
        # A vertex towards +y (the fingers), the flat face towards the thumb.
        return [(radius * math.cos(math.pi / 2 + 2 * math.pi * i / 3),
                 radius * math.sin(math.pi / 2 + 2 * math.pi * i / 3)) for i in range(3)]
    raise ValueError(f"shape {shape!r} is not a prism")


def _prism_obj(profile, height: float) -> str:
    n = len(profile)
    lines = ["# Generated by scripts/generate_models.py; do not edit."]
    for z in (-height / 2, height / 2):
        lines += [f"v {_f(x)} {_f(y)} {_f(z)}" for x, y in profile]
    # Faces (1-based, counter-clockwise seen from outside).
    for i in range(1, n - 1):
        lines.append(f"f 1 {i + 2} {i + 1}")  # bottom (-z)
        lines.append(f"f {n + 1} {n + i + 1} {n + i + 2}")  # top (+z)
    for i in range(n):
        j = (i + 1) % n
        lines.append(f"f {i + 1} {j + 1} {n + j + 1}")
        lines.append(f"f {i + 1} {n + j + 1} {n + i + 1}")
    return "\n".join(lines) + "\n"


def _prism_area_inertia(profile, height: float, mass: float) -> tuple[float, float, float]:
    # Polygon second moments about the centroid (origin) by triangle fans.
    ixx_area = iyy_area = area = 0.0
    n = len(profile)
    for i in range(n):
        x0, y0 = profile[i]
        x1, y1 = profile[(i + 1) % n]
        cross = x0 * y1 - x1 * y0
        area += cross / 2
        ixx_area += cross * (y0 * y0 + y0 * y1 + y1 * y1) / 12
        iyy_area += cross * (x0 * x0 + x0 * x1 + x1 * x1) / 12
    density_area = mass / area
    h2 = height * height / 12
    return (density_area * ixx_area + mass * h2, density_area * iyy_area + mass * h2,
            density_area * (ixx_area + iyy_area))


def _full_inertial(mass: float, com, inertia) -> str:
    """An ``<inertial>`` with the rotational inertia ``inertia`` (3 x 3, about the
    centre of mass ``com``, in the body frame's axes)."""
    (ixx, ixy, ixz), (_, iyy, iyz), (_, _, izz) = np.asarray(inertia).tolist()
    return (
        f"<inertial>{_pose(com)}<mass>{_f(mass)}</mass><inertia>"
        f"<ixx>{_f(ixx)}</ixx><iyy>{_f(iyy)}</iyy><izz>{_f(izz)}</izz>"
        f"<ixy>{_f(ixy)}</ixy><ixz>{_f(ixz)}</ixz><iyz>{_f(iyz)}</iyz></inertia></inertial>"
    )


def _drake_inertial(mass: float, shape) -> str:
    """The inertia of a Drake ``shape`` of uniform density and ``mass``."""
    from pydrake.multibody.tree import CalcSpatialInertia

    unit = CalcSpatialInertia(shape, 1.0)  # mass = volume
    density = mass / unit.get_mass()
    com = unit.get_com()
    about_com = unit.Shift(com).CalcRotationalInertia().CopyToFullMatrix3() * density
    return _full_inertial(mass, com, about_com)


def _object_body(name: str, description: ObjectDescription, base_dir: pathlib.Path,
                 absolute_mesh_uris: bool) -> tuple[list[str], str]:
    """The collision and visual elements of a primitive object and its ``<inertial>``."""
    shape = description.shape
    mass = description.mass
    color = _material(description.color)
    rigid = _rigid_hydroelastic(description.friction)

    def single(geometry: str) -> list[str]:
        return [f'<collision name="collision">{geometry}{rigid}</collision>',
                f'<visual name="visual">{geometry}{color}</visual>']

    if isinstance(shape, Box):
        return single(_box(shape.size)), _inertial(mass, _box_inertia(mass, shape.size))
    if isinstance(shape, Cylinder):
        radius, length = shape.radius, shape.length
        side = mass * (3 * radius * radius + length * length) / 12
        return (single(_cylinder(radius, length)),
                _inertial(mass, (side, side, mass * radius * radius / 2)))
    if isinstance(shape, Sphere):
        moment = 0.4 * mass * shape.radius * shape.radius
        geometry = f"<geometry><sphere><radius>{_f(shape.radius)}</radius></sphere></geometry>"
        return single(geometry), _inertial(mass, (moment, moment, moment))
    if isinstance(shape, Capsule):
        from pydrake.geometry import Capsule as DrakeCapsule

        geometry = (f"<geometry><capsule><radius>{_f(shape.radius)}</radius>"
                    f"<length>{_f(shape.length)}</length></capsule></geometry>")
        return single(geometry), _drake_inertial(mass, DrakeCapsule(shape.radius, shape.length))
    if isinstance(shape, ConvexMesh):
        from pydrake.geometry import Convex

        mesh = (base_dir / shape.file).resolve()
        uri = mesh.as_uri() if absolute_mesh_uris else shape.file
        geometry = (f"<geometry><mesh><uri>{uri}</uri>"
                    f"<scale>{_vec((shape.scale,) * 3)}</scale><drake:declare_convex/>"
                    "</mesh></geometry>")
        return single(geometry), _drake_inertial(mass, Convex(str(mesh), shape.scale))
    if isinstance(shape, PRISMS):
        geometry = (f"<geometry><mesh><uri>meshes/{name}.obj</uri><drake:declare_convex/>"
                    "</mesh></geometry>")
        return single(geometry), _inertial(
            mass, _prism_area_inertia(_prism_profile(shape), shape.height, mass))
    if isinstance(shape, Pear):
        length, radius = shape.length, shape.radius
        small = 0.68 * radius
        big_x = -length / 2 + radius
        small_x = length / 2 - small
        tag_x, tag_y, boss_top = description.tag.position
        boss_length = 0.012
        elements = []
        for index, (x, r) in enumerate(((big_x, radius), (small_x, small))):
            geometry = f"<geometry><sphere><radius>{_f(r)}</radius></sphere></geometry>"
            elements += [
                f'<collision name="collision_{index}">{_pose((x, 0, 0))}{geometry}{rigid}'
                "</collision>",
                f'<visual name="visual_{index}">{_pose((x, 0, 0))}{geometry}{color}</visual>',
            ]
        boss = _cylinder(0.011, boss_length)
        boss_pose = _pose((tag_x, tag_y, boss_top + boss_length / 2))
        elements.append(f'<visual name="tag_boss">{boss_pose}{boss}{color}</visual>')
        side = mass * (3 * radius * radius + length * length) / 12
        return elements, _inertial(mass, (mass * 0.4 * radius * radius, side, side))
    if isinstance(shape, Brush):
        hx, hy, hz = shape.handle
        bx, by, bz = shape.head
        head_z = hz / 2 + bz / 2
        bristle = (bx - 0.004, by - 0.004, 0.014)
        bristle_z = hz / 2 + bz + bristle[2] / 2
        elements = [
            f'<collision name="handle">{_box((hx, hy, hz))}{rigid}</collision>',
            f'<visual name="handle_visual">{_box((hx, hy, hz))}{color}</visual>',
            f'<collision name="head">{_pose((0, 0, head_z))}{_box((bx, by, bz))}{rigid}'
            "</collision>",
            f'<visual name="head_visual">{_pose((0, 0, head_z))}{_box((bx, by, bz))}'
            f"{_material((0.9, 0.9, 0.85, 1.0))}</visual>",
            f'<visual name="bristles">{_pose((0, 0, bristle_z))}{_box(bristle)}'
            f"{_material((0.95, 0.95, 0.95, 1.0))}</visual>",
        ]
        moments = _box_inertia(mass, (max(hx, bx), max(hy, by), hz + bz))
        return elements, _inertial(mass, moments)
    raise ValueError(f"object {name!r} has no primitive shape (got {shape!r})")


def GenerateObjectSdf(name: str, description: ObjectDescription, *, source: str,
                      base_dir: pathlib.Path | None = None,
                      absolute_mesh_uris: bool = False) -> str:
    """Returns the SDF text of one primitive object (body, tag visual, POM frame
    ``pom``), generated from ``description`` (read from the object file ``source``).

    The POM frame is at the tag centre, oriented as the tag frame that
    pupil-apriltags reports for this texture: z into the tag (the object's
    +z), x and y along the object's -x and -y. A ``ConvexMesh`` file is
    relative to ``base_dir`` (the object file's folder); its URI is written
    as given (the SDF beside the object file) or, with ``absolute_mesh_uris``,
    as a ``file://`` URL.
    """
    base_dir = pathlib.Path(source).parent if base_dir is None else base_dir
    elements, inertial = _object_body(name, description, base_dir, absolute_mesh_uris)
    tag = description.tag
    # The tag centre: on the quad, a hair in front of the face.
    tag_x, tag_y, tag_face_z = tag.position
    tag_pose = (tag_x, tag_y, tag_face_z - _TAG_STANDOFF)
    tag_uri = f"tags/tag36h11_{tag.id:05d}.obj"
    scale = tag.size * TAG_TOTAL_CELLS / TAG_BLACK_CELLS
    lines = [
        '<?xml version="1.0"?>',
        f"<!-- Generated by ijpf_drake/sim/model_files.py from {source}; do not edit. -->",
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
        f'<model name="{name}">',
        f'<link name="{name}">',
        inertial,
        *elements,
        # The tag quad is a unit square in the object's axes (image x along
        # the object's x, image y along its y), scaled to the tag's full
        # (white-bordered) edge.
        f'<visual name="tag">{_pose(tag_pose)}'
        f"<geometry><mesh><uri>{tag_uri}</uri><scale>{_vec((scale, scale, 1.0))}</scale>"
        "</mesh></geometry></visual>",
        "</link>",
        # pupil-apriltags labels OpenCV's tag36h11 image with x to the image's
        # left and y up (z into the tag): the POM frame is that tag frame.
        f'<frame name="pom" attached_to="{name}">{_pose(tag_pose, (0, 0, math.pi))}</frame>',
        "</model>",
        "</sdf>",
        "",
    ]
    return "\n".join(lines)


def GenerateObjectFiles(name: str, description: ObjectDescription, *, source: str,
                        base_dir: pathlib.Path | None = None,
                        absolute_mesh_uris: bool = False) -> dict[str, bytes]:
    """The files of one primitive object, ``{path relative to the SDF's folder:
    contents}``: ``<name>.sdf`` (:func:`GenerateObjectSdf`), a prism's
    ``meshes/<name>.obj`` and its tag's ``tags/tag36h11_<id>.{obj,mtl,png}``."""
    files = {f"{name}.sdf": GenerateObjectSdf(
        name, description, source=source, base_dir=base_dir,
        absolute_mesh_uris=absolute_mesh_uris).encode()}
    shape = description.shape
    if isinstance(shape, PRISMS):
        files[f"meshes/{name}.obj"] = _prism_obj(_prism_profile(shape), shape.height).encode()
    stem = f"tags/tag36h11_{description.tag.id:05d}"
    files[stem + ".obj"] = _tag_obj(description.tag.id).encode()
    files[stem + ".mtl"] = _tag_mtl(description.tag.id).encode()
    files[stem + ".png"] = _png(TagImage(description.tag.id))
    return files


def _tag_obj(tag_id: int) -> str:
    # A unit square in the object's axes, facing -z (the camera); the image's
    # columns run along +x and its rows along +y. Texture v runs up the image,
    # so the image's top row (y = -1/2) has v = 1: not mirrored.
    return "\n".join([
        "# Generated by scripts/generate_models.py; do not edit.",
        f"mtllib tag36h11_{tag_id:05d}.mtl",
        "v -0.5 -0.5 0",
        "v 0.5 -0.5 0",
        "v 0.5 0.5 0",
        "v -0.5 0.5 0",
        "vt 0 1",
        "vt 1 1",
        "vt 1 0",
        "vt 0 0",
        "vn 0 0 -1",
        "usemtl tag",
        "f 1/1/1 3/3/1 2/2/1",
        "f 1/1/1 4/4/1 3/3/1",
        "",
    ])


def _tag_mtl(tag_id: int) -> str:
    return "\n".join([
        "# Generated by scripts/generate_models.py; do not edit.",
        "newmtl tag",
        "Ka 1 1 1",
        "Kd 1 1 1",
        "Ks 0 0 0",
        f"map_Kd tag36h11_{tag_id:05d}.png",
        "",
    ])


def TagImage(tag_id: int) -> np.ndarray:
    """The tag36h11 texture of ``tag_id`` (uint8 grey), black square plus white border."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    black = cv2.aruco.generateImageMarker(
        dictionary, tag_id, TAG_BLACK_CELLS * _TAG_PIXELS_PER_CELL)
    border = (TAG_TOTAL_CELLS - TAG_BLACK_CELLS) // 2 * _TAG_PIXELS_PER_CELL
    return np.pad(black, border, constant_values=255)


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("PNG encoding of a tag texture failed")
    return encoded.tobytes()


def _package_xml() -> str:
    return "\n".join([
        '<?xml version="1.0"?>',
        '<package format="2">',
        "  <name>ijpf_drake</name>",
        "  <version>0.1.0</version>",
        "  <description>Yale Model O hand and the paper's objects for ijpf_drake.</description>",
        '  <maintainer email="ijpf@example.com">ijpf_drake</maintainer>',
        "  <license>BSD-3-Clause</license>",
        "</package>",
        "",
    ])


def GenerateModelFiles(
    hand: HandParameters = MODEL_O, objects: tuple[ObjectSpec, ...] = CATALOGUE
) -> dict[str, bytes]:
    """Every generated file under ``models/``: ``{relative path: contents}``; the
    objects (by default the catalogue) from their object files."""
    files: dict[str, bytes] = {
        "package.xml": _package_xml().encode(),
        "model_o/model_o.sdf": GenerateHandSdf(hand).encode(),
    }
    for spec in objects:
        source = spec.source
        if source.is_relative_to(MODELS_DIR.parent):
            source = source.relative_to(MODELS_DIR.parent)
        for relative, contents in GenerateObjectFiles(
                spec.name, spec.description, source=source.as_posix(),
                base_dir=spec.source.parent).items():
            files[f"objects/{relative}"] = contents
    return files
