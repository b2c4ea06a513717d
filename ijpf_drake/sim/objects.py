"""Objects as data: the object file format, the shipped catalogue, loading by name or file.

Recommended use::

    from ijpf_drake.sim import OBJECT_NAMES, get_object

    spec = get_object("white_cuboid")            # a catalogue object
    spec = get_object("path/to/my_object.yaml")  # or your own, from a file
    parser.AddModels(url=spec.sdf_url)           # with ConfigureParser(parser)

The same name or path goes wherever an object is named:
``HandSimulationConfig.object_name`` (so a scenario's
``simulation: {object_name: path/to/my_object.yaml}`` runs with ``ijpf run``)
and ``ijpf sim grasp --object path/to/my_object.yaml``. A relative path is
resolved against the working directory.

The object file format
----------------------

An object file is YAML; each top-level key is an object's name (letters,
digits and ``_``, not a catalogue name) and its value describes the object.
:func:`load_objects` returns every object of a file; :func:`get_object` (and
so ``--object`` and ``object_name``) takes a file that holds one. It is loaded typed
(``pydrake.common.yaml.yaml_load_typed``) into :class:`ObjectDescription`,
so the schema is the dataclasses below, and every error (an unknown key, a
missing field, a bad value) is a one-line ``ValueError`` naming the file, the
field, the value and what is expected. Units are SI (m, kg). A primitive
object::

    my_box:
      shape: !Box {size: [0.040, 0.030, 0.060]}   # see the shapes below
      mass: 0.050                                 # kg, > 0
      friction: 0.6                               # Coulomb, > 0
      color: [0.20, 0.60, 0.90, 1.0]              # RGBA in [0, 1] (optional)
      tag: {id: 12, size: 0.016, position: [0.0, 0.0, -0.030]}
      grasp: {offset: [0.0, 0.005, 0.094]}

or the user's own SDF::

    my_mug:
      sdf: my_mug.sdf           # relative to this file
      body: mug                 # optional when the model has one body
      friction: 0.6
      tag: {id: 13, size: 0.016, frame: tag}
      grasp: {offset: [0.0, 0.005, 0.090]}

The object frame ``O``: origin at the object's centre; ``-z`` is the face
that looks at the palm camera (the tag face); ``x`` and ``y`` are parallel to
the hand's ``x`` and ``y`` in the grasp (hand frame: ``+z`` out of the palm
along the fingers, ``+y`` from the thumb towards the two swivelling
fingers, see :mod:`ijpf_drake.sim.model_o_parameters`).

Fields:

- ``shape``: one of the tagged shapes (all lengths > 0; a prism or cylinder
  axis is the object's ``z``):

  - ``!Box {size: [x, y, z]}``;
  - ``!Cylinder {radius: r, length: l}``;
  - ``!Sphere {radius: r}``;
  - ``!Capsule {radius: r, length: l}`` (``l`` between the cap centres);
  - ``!ConvexMesh {file: part.obj, scale: 1.0}``: an OBJ file relative to
    the object file, used as its convex hull for contact; inertia from the
    hull at uniform density;
  - the shapes of the paper's objects: ``!EllipsePrism {semi_axes: [a, b],
    height: h}`` (48-gon), ``!HexagonPrism {circumradius: r, height: h}``
    (a vertex on ``+x``), ``!TrianglePrism {side: s, height: h}`` (a vertex
    towards ``+y``, the fingers), ``!Pear {length: l, radius: r}`` (two
    spheres of radii ``r`` and ``0.68 r`` along ``x`` and a boss under the
    tag) and ``!Brush {handle: [x, y, z], head: [x, y, z]}`` (a head box on
    top, ``+z``, of the handle box, with bristles).

- ``mass``: kg (primitive objects; an SDF object has the SDF's).
- ``friction``: the object's Coulomb friction (static = dynamic). For an SDF
  object give the value its collision geometry has: the stiction contact
  model combines it with the pads'.
- ``color``: RGBA (optional, default light grey; primitive objects).
- ``tag``: the AprilTag (tag36h11): ``id`` (0 to 586, not a catalogue
  object's, and one object per id within a file), ``size`` (the edge of its black square,
  m, pupil-apriltags' ``tag_size``), and for a primitive object ``position``,
  the tag centre on the object's ``-z`` face in ``O`` (``[x, y, z]``, ``z``
  the face's height, negative); the tag faces ``-z`` with its image's columns
  along ``+x`` and rows along ``+y``. For an SDF object ``frame`` names the
  model's frame at the tag centre in pupil-apriltags' tag convention (``z``
  into the tag, ``x`` towards the tag image's left, ``y`` up the image); the
  SDF draws the tag itself (a textured quad,
  :func:`ijpf_drake.sim.model_files.TagImage` makes the texture).
- ``grasp``: ``offset``, the object frame's position in the hand frame at the
  start of the grasp, ``[x, y, z]``: ``x`` and ``y`` off the palm centre
  (the grasp's centring keeps the object's ``y`` there) and ``z`` the
  centre's height above the palm face (> 0).

The grasp sequence (:mod:`ijpf_drake.sim.grasp`) closes the fingers on the
object at that start pose. When a grasp is simulated for ``ijpf sim grasp``
or ``ijpf run``, the tag's black square must project inside the palm
camera's image at the settled grasp (:func:`ijpf_drake.sim.pom.CheckTagInView`):
a ``ValueError`` says by how much it misses otherwise.

The catalogue
-------------

The paper's eight objects are the files ``models/objects/<name>.yaml`` (one
object each, in this format; their numbers' sources are comments there),
ordered by tag id (the paper's order): :data:`OBJECT_NAMES`. Their SDFs,
meshes and tag textures (``models/objects/<name>.sdf``, ``meshes/``,
``tags/``) are generated from them by ``scripts/generate_models.py``
(:func:`ijpf_drake.sim.model_files.GenerateModelFiles`); a file added there
joins the catalogue (run the script to write its files). A primitive object
from any other file has its files generated when it is loaded, into a
folder named by their content hash under the temporary directory
(``<tmp>/ijpf_objects/``).
"""


import dataclasses
import functools
import hashlib
import math
import os
import pathlib
import re
import tempfile
import typing

from pydrake.common.yaml import yaml_load, yaml_load_typed

#: The repository's ``models/`` directory (the ``ijpf_drake`` package).
MODELS_DIR = pathlib.Path(__file__).resolve().parent.parent.parent / "models"

#: The shipped catalogue: one object file per object.
CATALOGUE_DIR = MODELS_DIR / "objects"

#: tag36h11 has 587 codes.
TAG36H11_CODES = 587

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_DEFAULT_COLOR = (0.8, 0.8, 0.8, 1.0)


@dataclasses.dataclass
class Box:
    """A box of edges ``size`` = [x, y, z] (m) centred on the object frame."""

    size: list[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Cylinder:
    """A cylinder along ``z`` (m)."""

    radius: float = 0.0
    length: float = 0.0


@dataclasses.dataclass
class Sphere:
    """A sphere (m)."""

    radius: float = 0.0


@dataclasses.dataclass
class Capsule:
    """A capsule along ``z``; ``length`` between the cap centres (m)."""

    radius: float = 0.0
    length: float = 0.0


@dataclasses.dataclass
class ConvexMesh:
    """The convex hull of an OBJ ``file`` (relative to the object file), scaled."""

    file: str = ""
    scale: float = 1.0


@dataclasses.dataclass
class EllipsePrism:
    """An elliptic prism along ``z``: ``semi_axes`` [a, b] along x, y (m)."""

    semi_axes: list[float] = dataclasses.field(default_factory=list)
    height: float = 0.0


@dataclasses.dataclass
class HexagonPrism:
    """A regular hexagonal prism along ``z``, a vertex on ``+x`` (m)."""

    circumradius: float = 0.0
    height: float = 0.0


@dataclasses.dataclass
class TrianglePrism:
    """An equilateral triangular prism along ``z``, a vertex towards ``+y`` (m)."""

    side: float = 0.0
    height: float = 0.0


@dataclasses.dataclass
class Pear:
    """Two spheres along ``x`` (radii ``radius`` and 0.68 ``radius``, ``length``
    end to end) and a boss under the tag (m)."""

    length: float = 0.0
    radius: float = 0.0


@dataclasses.dataclass
class Brush:
    """A ``handle`` box [x, y, z] with a ``head`` box [x, y, z] on top (``+z``) (m)."""

    handle: list[float] = dataclasses.field(default_factory=list)
    head: list[float] = dataclasses.field(default_factory=list)


Shape = (Box | Cylinder | Sphere | Capsule | ConvexMesh | EllipsePrism | HexagonPrism
         | TrianglePrism | Pear | Brush)
SHAPES: tuple[type, ...] = typing.get_args(Shape)
#: The shapes whose contact geometry is a generated convex mesh.
PRISMS: tuple[type, ...] = (EllipsePrism, HexagonPrism, TrianglePrism)


@dataclasses.dataclass
class TagPlacement:
    """The AprilTag: tag36h11 ``id``, black-square ``size`` (m), and either its
    centre ``position`` on the ``-z`` face (primitive objects) or the SDF's tag
    ``frame`` (see the module docstring)."""

    id: int = -1
    size: float = 0.0
    position: list[float] = dataclasses.field(default_factory=list)
    frame: str = ""


@dataclasses.dataclass
class GraspPlacement:
    """Where the hand grasps the object: the object frame's ``offset`` [x, y, z]
    in the hand frame at the start of the grasp (m)."""

    offset: list[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class ObjectDescription:
    """One object of an object file (see the module docstring): a ``shape``
    with ``mass`` and ``color``, or an ``sdf`` (with its ``body``)."""

    shape: Shape | None = None
    sdf: str = ""
    body: str = ""
    mass: float = 0.0
    friction: float = 0.0
    color: list[float] = dataclasses.field(default_factory=lambda: list(_DEFAULT_COLOR))
    tag: TagPlacement = dataclasses.field(default_factory=TagPlacement)
    grasp: GraspPlacement = dataclasses.field(default_factory=GraspPlacement)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """What a caller needs to load, grasp and track one object.

    Args:
        name: the object's name (its model instance's and, for a primitive,
            its body's).
        sdf_url: ``package://ijpf_drake/objects/<name>.sdf`` for a catalogue
            object, a ``file://`` URL otherwise.
        sdf_path: the same file on disk.
        body_name: the object's rigid body.
        pom_frame_name: the POM frame (tag centre) in the object's model.
        tag_id: its tag36h11 id.
        tag_size_m: edge of the tag's black square (m), the pupil-apriltags
            ``tag_size``.
        tag_position_m: the tag centre in the object's body frame (m).
        mass_kg: its mass.
        friction: its Coulomb friction.
        grasp_offset_m: the object's position in the hand frame at the start
            of the grasp (m).
        source: the object file it came from.
        description: the object's entry in that file.
    """

    name: str
    sdf_url: str
    sdf_path: pathlib.Path
    body_name: str
    pom_frame_name: str
    tag_id: int
    tag_size_m: float
    tag_position_m: tuple[float, float, float]
    mass_kg: float
    friction: float
    grasp_offset_m: tuple[float, float, float]
    source: pathlib.Path
    description: ObjectDescription


def _fields(schema) -> list[str]:
    return [field.name for field in dataclasses.fields(schema)]


class _Where:
    """Names a place in an object file for error messages."""

    def __init__(self, path: pathlib.Path, key: str):
        self.path, self.key = path, key

    def __call__(self, field: str) -> str:
        return f"{self.path}: {self.key}.{field}" if field else f"{self.path}: {self.key}"

    def fail(self, field: str, problem: str, expected: str) -> ValueError:
        return ValueError(f"{self(field)}: {problem}; expected {expected}")


def _check_keys(raw, schema, where: _Where, field: str, required: tuple[str, ...]) -> None:
    """Raises for a value of ``field`` that is not a mapping, has a key unknown to
    ``schema`` or lacks one of ``required``."""
    if not isinstance(raw, dict):
        raise where.fail(field, f"{raw!r} is not a mapping",
                         f"a mapping with the keys {_fields(schema)}")
    known = _fields(schema)
    for key in raw:
        if key != "_tag" and key not in known:
            raise where.fail(f"{field}.{key}" if field else key, "unknown key",
                             f"one of {known}")
    for key in required:
        if key not in raw:
            raise where.fail(f"{field}.{key}" if field else key, "missing",
                             f"the keys {list(required)}")


def _type_name(kind) -> str:
    return {float: "a number", int: "an integer", str: "a string"}[kind]


def _is_number(value) -> bool:
    """A YAML number (YAML 1.1 reads ``1e-3``, without a dot, as a string, which the
    typed loader converts)."""
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return False
        return True
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_types(raw: dict, schema, where: _Where, field: str) -> None:
    """Raises for a value in ``raw`` whose YAML type does not fit ``schema``'s field
    (a number, an integer, a string or a list of numbers), naming the field."""
    hints = typing.get_type_hints(schema)
    for key, value in raw.items():
        if key == "_tag":
            continue
        name = f"{field}.{key}" if field else key
        kind = hints[key]
        if kind is float:
            ok = _is_number(value)
        elif kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif kind is str:
            ok = isinstance(value, str)
        elif kind == list[float]:
            ok = isinstance(value, list) and all(_is_number(v) for v in value)
            if not ok:
                raise where.fail(name, f"{value!r} is not a list of numbers",
                                 "a list of numbers, e.g. [0.0, 0.0, 0.0]")
            continue
        else:  # a nested dataclass or the shape union, checked by the caller
            continue
        if not ok:
            raise where.fail(name, f"{value!r} is not {_type_name(kind)}", _type_name(kind))


def _check_raw(raw, where: _Where) -> None:
    """The structure of one object's untyped YAML: keys, the shape's tag,
    primitive or SDF (see the module docstring)."""
    _check_keys(raw, ObjectDescription, where, "", ())
    _check_types(raw, ObjectDescription, where, "")
    if "shape" in raw and "sdf" in raw:
        raise where.fail("sdf", "given with shape",
                         "either a shape (a primitive object) or an sdf, not both")
    if "sdf" in raw:
        for key in ("mass", "color"):
            if key in raw:
                raise where.fail(key, "given for an sdf object",
                                 f"no {key} (the SDF's own is used)")
        required = ("sdf", "friction", "tag", "grasp")
        tag_required = ("id", "size", "frame")
        tag_forbidden = "position"
    else:
        if "body" in raw:
            raise where.fail("body", "given for a primitive object",
                             "no body (the body is named like the object)")
        required = ("shape", "mass", "friction", "tag", "grasp")
        tag_required = ("id", "size", "position")
        tag_forbidden = "frame"
    if "shape" not in raw and "sdf" not in raw:
        raise where.fail("shape", "missing",
                         "a shape (a primitive object: " + ", ".join(
                             f"!{schema.__name__}" for schema in SHAPES)
                         + ") or an sdf file")
    for key in required:
        if key not in raw:
            raise where.fail(key, "missing", f"the keys {list(required)}")
    _check_keys(raw["tag"], TagPlacement, where, "tag", tag_required)
    if tag_forbidden in raw["tag"]:
        raise where.fail(f"tag.{tag_forbidden}", "given",
                         f"the keys {list(tag_required)} for "
                         f"{'an sdf' if 'sdf' in raw else 'a primitive'} object")
    _check_types(raw["tag"], TagPlacement, where, "tag")
    _check_keys(raw["grasp"], GraspPlacement, where, "grasp", ("offset",))
    _check_types(raw["grasp"], GraspPlacement, where, "grasp")
    if "shape" in raw:
        shape = raw["shape"]
        names = [f"!{schema.__name__}" for schema in SHAPES]
        if not isinstance(shape, dict) or "_tag" not in shape:
            raise where.fail("shape", f"{shape!r} has no shape tag",
                             f"one of {', '.join(names)} with its fields, e.g. "
                             "!Box {size: [0.04, 0.04, 0.06]}")
        if shape["_tag"] not in names:
            raise where.fail("shape", f"unknown shape {shape['_tag']}",
                             f"one of {', '.join(names)}")
        schema = SHAPES[names.index(shape["_tag"])]
        optional = ("scale",) if schema is ConvexMesh else ()
        _check_keys(shape, schema, where, "shape",
                    tuple(name for name in _fields(schema) if name not in optional))
        _check_types(shape, schema, where, "shape")


def _positive(where: _Where, field: str, value, unit: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise where.fail(field, f"{value!r} is not positive", f"a {unit} > 0")


def _vector(where: _Where, field: str, values, size: int, what: str,
            positive: bool = False) -> None:
    if len(values) != size or not all(math.isfinite(v) for v in values) or (
            positive and not all(v > 0.0 for v in values)):
        raise where.fail(field, f"{values!r} is not {size} {'positive ' if positive else ''}"
                         "finite numbers", what)


def _check_values(description: ObjectDescription, where: _Where, base_dir: pathlib.Path) -> None:
    """The typed values: sizes, mass and friction positive, a tag36h11 id, a mesh
    or SDF that exists."""
    shape = description.shape
    if isinstance(shape, Box):
        _vector(where, "shape.size", shape.size, 3, "three lengths > 0 (m)", positive=True)
    elif isinstance(shape, (Cylinder, Capsule)):
        _positive(where, "shape.radius", shape.radius, "radius (m)")
        _positive(where, "shape.length", shape.length, "length (m)")
    elif isinstance(shape, Sphere):
        _positive(where, "shape.radius", shape.radius, "radius (m)")
    elif isinstance(shape, ConvexMesh):
        _positive(where, "shape.scale", shape.scale, "scale")
        mesh = base_dir / shape.file
        if not shape.file.lower().endswith(".obj"):
            raise where.fail("shape.file", f"{shape.file!r} is not an OBJ file",
                             "a path ending in .obj, relative to the object file")
        if not mesh.is_file():
            raise where.fail("shape.file", f"{shape.file!r} does not exist ({mesh})",
                             "an OBJ file, relative to the object file")
    elif isinstance(shape, EllipsePrism):
        _vector(where, "shape.semi_axes", shape.semi_axes, 2, "two semi-axes > 0 (m)",
                positive=True)
        _positive(where, "shape.height", shape.height, "height (m)")
    elif isinstance(shape, HexagonPrism):
        _positive(where, "shape.circumradius", shape.circumradius, "circumradius (m)")
        _positive(where, "shape.height", shape.height, "height (m)")
    elif isinstance(shape, TrianglePrism):
        _positive(where, "shape.side", shape.side, "side (m)")
        _positive(where, "shape.height", shape.height, "height (m)")
    elif isinstance(shape, Pear):
        _positive(where, "shape.length", shape.length, "length (m)")
        _positive(where, "shape.radius", shape.radius, "radius (m)")
    elif isinstance(shape, Brush):
        _vector(where, "shape.handle", shape.handle, 3, "three lengths > 0 (m)", positive=True)
        _vector(where, "shape.head", shape.head, 3, "three lengths > 0 (m)", positive=True)
    if shape is not None:
        _positive(where, "mass", description.mass, "mass (kg)")
        _vector(where, "color", description.color, 4, "RGBA, four numbers in [0, 1]")
        if not all(0.0 <= c <= 1.0 for c in description.color):
            raise where.fail("color", f"{description.color!r} is outside [0, 1]",
                             "RGBA, four numbers in [0, 1]")
        _vector(where, "tag.position", description.tag.position, 3,
                "the tag centre [x, y, z] in the object frame (m)")
    else:
        sdf = base_dir / description.sdf
        if not sdf.is_file():
            raise where.fail("sdf", f"{description.sdf!r} does not exist ({sdf})",
                             "an SDF file, relative to the object file")
    _positive(where, "friction", description.friction, "friction coefficient")
    tag = description.tag
    if not 0 <= tag.id < TAG36H11_CODES:
        raise where.fail("tag.id", f"{tag.id!r} is not a tag36h11 id",
                         f"an integer from 0 to {TAG36H11_CODES - 1}")
    _positive(where, "tag.size", tag.size, "black-square edge (m)")
    _vector(where, "grasp.offset", description.grasp.offset, 3,
            "the object's start position [x, y, z] in the hand frame (m)")
    if not description.grasp.offset[2] > 0.0:
        raise where.fail("grasp.offset", f"{description.grasp.offset!r} has z <= 0",
                         "z, the object centre's height above the palm face, > 0 (m)")


def _read_file(path: pathlib.Path) -> dict[str, ObjectDescription]:
    """The checked descriptions of an object file, by name, in file order."""
    if not path.is_file():
        raise ValueError(f"{path}: object file does not exist; expected a YAML object file "
                         "(ijpf_drake.sim.objects)")
    try:
        raw = yaml_load(filename=str(path))
    except Exception as error:  # the YAML parser's own exceptions
        raise ValueError(f"{path}: not YAML ({' '.join(str(error).split())}); expected "
                         "an object file (ijpf_drake.sim.objects)") from None
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"{path}: {raw!r} is not a mapping of object names; expected "
                         "'name: {shape: ..., mass: ..., ...}' (ijpf_drake.sim.objects)")
    descriptions = {}
    for key, value in raw.items():
        where = _Where(path, str(key))
        if not isinstance(key, str) or not _NAME.match(key):
            raise ValueError(f"{path}: object name {key!r} is not a name; expected letters, "
                             "digits and _, starting with a letter")
        _check_raw(value, where)
        try:
            description = yaml_load_typed(schema=ObjectDescription, filename=str(path),
                                          child_name=key)
        except (RuntimeError, ValueError, TypeError) as error:
            raise ValueError(f"{where('')}: {' '.join(str(error).split())}") from None
        _check_values(description, where, path.parent)
        descriptions[key] = description
    seen: dict[int, str] = {}
    for key, description in descriptions.items():
        other = seen.setdefault(description.tag.id, key)
        if other != key:
            raise _Where(path, key).fail(
                "tag.id", f"{description.tag.id} is also the tag of {other!r} in this file",
                "a tag id used by one object only")
    return descriptions


def _catalogue_spec(name: str, description: ObjectDescription,
                    source: pathlib.Path) -> ObjectSpec:
    return ObjectSpec(
        name=name,
        sdf_url=f"package://ijpf_drake/objects/{name}.sdf",
        sdf_path=CATALOGUE_DIR / f"{name}.sdf",
        body_name=name,
        pom_frame_name="pom",
        tag_id=description.tag.id,
        tag_size_m=description.tag.size,
        tag_position_m=tuple(description.tag.position),
        mass_kg=description.mass,
        friction=description.friction,
        grasp_offset_m=tuple(description.grasp.offset),
        source=source,
        description=description,
    )


def _load_catalogue() -> tuple[ObjectSpec, ...]:
    specs = []
    for path in sorted(CATALOGUE_DIR.glob("*.yaml")):
        for name, description in _read_file(path).items():
            specs.append(_catalogue_spec(name, description, path))
    specs.sort(key=lambda spec: spec.tag_id)
    for first, second in zip(specs, specs[1:]):
        if first.tag_id == second.tag_id:
            raise ValueError(f"{second.source}: {second.name}.tag.id: {second.tag_id} is also "
                             f"the tag of {first.name!r} ({first.source}); expected a tag id "
                             "used by one catalogue object only")
    names = [spec.name for spec in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"{CATALOGUE_DIR}: an object name is used twice in {names}")
    return tuple(specs)


#: The shipped catalogue, ordered by tag id (the paper's order).
CATALOGUE: tuple[ObjectSpec, ...] = _load_catalogue()

OBJECT_NAMES: tuple[str, ...] = tuple(spec.name for spec in CATALOGUE)


def _write_generated(name: str, files: dict[str, bytes]) -> pathlib.Path:
    """Writes ``files`` into ``<tmp>/ijpf_objects/<name>_<hash>/`` (once: the folder
    is named by their content) and returns that folder."""
    digest = hashlib.sha256()
    for relative in sorted(files):
        digest.update(relative.encode() + b"\0" + files[relative] + b"\0")
    root = pathlib.Path(tempfile.gettempdir()) / "ijpf_objects"
    folder = root / f"{name}_{digest.hexdigest()[:16]}"
    if folder.is_dir():
        return folder
    root.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{name}_", dir=root))
    for relative, contents in files.items():
        target = staging / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(contents)
    try:
        os.rename(staging, folder)
    except OSError:  # another process wrote the same folder first
        import shutil

        shutil.rmtree(staging, ignore_errors=True)
    return folder


def _sdf_spec(name: str, description: ObjectDescription, path: pathlib.Path) -> ObjectSpec:
    """The spec of an SDF object; parses the SDF to check its body and tag frame."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from ijpf_drake.sim.scene import ConfigureParser

    where = _Where(path, name)
    sdf = (path.parent / description.sdf).resolve()
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    ConfigureParser(parser)
    try:
        instances = parser.AddModels(file_name=str(sdf))
    except Exception as error:  # Drake's parser reports a bad SDF as RuntimeError
        raise where.fail("sdf", f"{description.sdf!r} does not parse "
                         f"({' '.join(str(error).split())[:300]})", "a Drake-readable SDF") from None
    if len(instances) != 1:
        raise where.fail("sdf", f"{description.sdf!r} has {len(instances)} models",
                         "one model")
    (instance,) = instances
    bodies = [plant.get_body(index).name() for index in plant.GetBodyIndices(instance)]
    body = description.body or (bodies[0] if len(bodies) == 1 else "")
    if body not in bodies:
        raise where.fail("body", f"{description.body!r} is not a body of {description.sdf!r}"
                         if description.body else f"missing ({description.sdf!r} has "
                         f"{len(bodies)} bodies)", f"one of {bodies}")
    frames = [plant.get_frame(index).name() for index in plant.GetFrameIndices(instance)]
    if description.tag.frame not in frames:
        raise where.fail("tag.frame", f"{description.tag.frame!r} is not a frame of "
                         f"{description.sdf!r}", f"one of {sorted(set(frames))}")
    frame = plant.GetFrameByName(description.tag.frame, instance)
    if frame.body().name() != body:
        raise where.fail("tag.frame", f"{description.tag.frame!r} is attached to "
                         f"{frame.body().name()!r}", f"a frame on the body {body!r}")
    return ObjectSpec(
        name=name,
        sdf_url=sdf.as_uri(),
        sdf_path=sdf,
        body_name=body,
        pom_frame_name=description.tag.frame,
        tag_id=description.tag.id,
        tag_size_m=description.tag.size,
        tag_position_m=tuple(frame.GetFixedPoseInBodyFrame().translation().tolist()),
        mass_kg=plant.GetBodyByName(body, instance).default_mass(),
        friction=description.friction,
        grasp_offset_m=tuple(description.grasp.offset),
        source=path,
        description=description,
    )


def _primitive_spec(name: str, description: ObjectDescription,
                    path: pathlib.Path) -> ObjectSpec:
    """The spec of a primitive object from a user file, its files generated."""
    from ijpf_drake.sim.model_files import GenerateObjectFiles

    files = GenerateObjectFiles(name, description, source=str(path), base_dir=path.parent,
                                absolute_mesh_uris=True)
    sdf = _write_generated(name, files) / f"{name}.sdf"
    spec = _catalogue_spec(name, description, path)
    return dataclasses.replace(spec, sdf_url=sdf.as_uri(), sdf_path=sdf)


@functools.lru_cache(maxsize=32)
def _load_objects(path: pathlib.Path, modified_ns: int) -> tuple[ObjectSpec, ...]:
    del modified_ns  # part of the cache key only: an edited file is read again
    specs = []
    by_tag = {spec.tag_id: spec for spec in CATALOGUE}
    for name, description in _read_file(path).items():
        where = _Where(path, name)
        if name in OBJECT_NAMES:
            raise where.fail("", "the name of a catalogue object",
                             f"a name not in {list(OBJECT_NAMES)}")
        if description.tag.id in by_tag:
            other = by_tag[description.tag.id]
            raise where.fail(
                "tag.id", f"{description.tag.id} is the tag of catalogue object "
                f"{other.name!r} ({other.source})",
                f"a tag id no catalogue object uses (they use "
                f"{sorted(by_tag)})")
        if description.shape is None:
            specs.append(_sdf_spec(name, description, path))
        else:
            specs.append(_primitive_spec(name, description, path))
    return tuple(specs)


def load_objects(path: str | os.PathLike) -> tuple[ObjectSpec, ...]:
    """Every object of the object file ``path`` (relative to the working directory),
    checked (see the module docstring); raises ``ValueError`` naming the file, the
    field and the problem."""
    resolved = pathlib.Path(path).expanduser().resolve()
    modified = resolved.stat().st_mtime_ns if resolved.is_file() else -1
    return _load_objects(resolved, modified)


def is_object_file(name_or_path: str | os.PathLike) -> bool:
    """Whether ``name_or_path`` names an object file (ends in .yaml or .yml) rather
    than a catalogue object."""
    return str(name_or_path).lower().endswith((".yaml", ".yml"))


def get_object(name_or_path: str | os.PathLike) -> ObjectSpec:
    """The :class:`ObjectSpec` of a catalogue name (one of :data:`OBJECT_NAMES`) or
    of the one object in an object file (a path ending in .yaml or .yml)."""
    for spec in CATALOGUE:
        if spec.name == name_or_path:
            return spec
    if not is_object_file(name_or_path):
        raise ValueError(f"unknown object {str(name_or_path)!r}; expected one of "
                         f"{list(OBJECT_NAMES)} or an object file (a .yaml path)")
    specs = load_objects(name_or_path)
    if len(specs) != 1:
        raise ValueError(f"{name_or_path}: holds {len(specs)} objects "
                         f"{[spec.name for spec in specs]}; expected one object per file "
                         "where one object is named")
    return specs[0]
