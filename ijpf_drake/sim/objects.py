"""The paper's eight objects as loadable models.

Recommended use::

    from ijpf_drake.sim import OBJECT_NAMES, get_object

    spec = get_object("white_cuboid")
    parser.AddModels(url=spec.sdf_url)      # with ConfigureParser(parser)

Each object's SDF (``models/objects/<name>.sdf``) has one body named like the
object, an AprilTag (tag36h11, :attr:`ObjectSpec.tag_id`, black square
:attr:`ObjectSpec.tag_size_m`) on the face that looks at the palm camera, and
a frame ``pom`` at the tag centre, oriented as the tag frame that
pupil-apriltags reports (``z`` into the tag).
"""

from __future__ import annotations

import dataclasses
import pathlib

from ijpf_drake.sim.model_o_parameters import OBJECTS, ObjectParameters

#: The repository's ``models/`` directory (the ``ijpf_drake`` package).
MODELS_DIR = pathlib.Path(__file__).resolve().parent.parent.parent / "models"

OBJECT_NAMES: tuple[str, ...] = tuple(spec.name for spec in OBJECTS)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """What a caller needs to load and track one object.

    Args:
        name: the object's name (also its model instance and body name).
        sdf_url: ``package://ijpf_drake/objects/<name>.sdf``.
        sdf_path: the same file on disk.
        body_name: the object's single rigid body.
        pom_frame_name: the POM frame (tag centre) in the object's model.
        tag_id: its tag36h11 id.
        tag_size_m: edge of the tag's black square (m), the pupil-apriltags
            ``tag_size``.
        mass_kg: its mass.
        parameters: every generator parameter of the object.
    """

    name: str
    sdf_url: str
    sdf_path: pathlib.Path
    body_name: str
    pom_frame_name: str
    tag_id: int
    tag_size_m: float
    mass_kg: float
    parameters: ObjectParameters


def get_object(name: str) -> ObjectSpec:
    """Returns the :class:`ObjectSpec` of ``name`` (one of :data:`OBJECT_NAMES`)."""
    for spec in OBJECTS:
        if spec.name == name:
            return ObjectSpec(
                name=spec.name,
                sdf_url=f"package://ijpf_drake/objects/{spec.name}.sdf",
                sdf_path=MODELS_DIR / "objects" / f"{spec.name}.sdf",
                body_name=spec.name,
                pom_frame_name="pom",
                tag_id=spec.tag_id,
                tag_size_m=spec.tag_size,
                mass_kg=spec.mass,
                parameters=spec,
            )
    raise ValueError(f"unknown object {name!r}; expected one of {list(OBJECT_NAMES)}")
