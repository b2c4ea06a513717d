"""Objects as data: the object file format, its errors, the catalogue, user objects."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from ijpf_drake.scenario import LoadScenario
from ijpf_drake.sim import AddModelOScene, ConfigureParser, HandSimulationConfig
from ijpf_drake.sim.model_files import GenerateObjectSdf
from ijpf_drake.sim.objects import (
    CATALOGUE,
    OBJECT_NAMES,
    ObjectDescription,
    get_object,
    load_objects,
)
from ijpf_drake.sim.pom import CheckTagInView, TagNotInViewError
from tests.command_line import BadInput

REPOSITORY = pathlib.Path(__file__).resolve().parents[2]

BOX = """\
my_box:
  shape: !Box {size: [0.036, 0.036, 0.050]}
  mass: 0.030
  friction: 0.6
  color: [0.2, 0.6, 0.9, 1.0]
  tag: {id: 12, size: 0.014, position: [0.0, 0.0, -0.025]}
  grasp: {offset: [0.0, 0.005, 0.099]}
"""


def _write(folder: pathlib.Path, text: str, name: str = "my_object.yaml") -> pathlib.Path:
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _replace(line_start: str, line: str) -> str:
    """:data:`BOX` with its line that starts with ``line_start`` replaced (or
    dropped when ``line`` is empty)."""
    lines = [text for text in BOX.splitlines() if not text.startswith(line_start)]
    return "\n".join(lines + ([line] if line else [])) + "\n"


def _parse(sdf_url: str) -> tuple[MultibodyPlant, object]:
    plant, _ = AddMultibodyPlantSceneGraph(DiagramBuilder(), 0.0)
    parser = Parser(plant)
    ConfigureParser(parser)
    (instance,) = parser.AddModels(url=sdf_url)
    plant.Finalize()
    return plant, instance


def test_a_primitive_object_loads_into_a_spec_and_a_drake_model(tmp_path):
    spec = get_object(_write(tmp_path, BOX))
    assert (spec.name, spec.body_name, spec.pom_frame_name) == ("my_box", "my_box", "pom")
    assert (spec.tag_id, spec.tag_size_m, spec.mass_kg, spec.friction) == (12, 0.014, 0.03, 0.6)
    assert spec.grasp_offset_m == (0.0, 0.005, 0.099)
    assert spec.source == tmp_path / "my_object.yaml"
    # Generated outside the repository, with its own tag texture.
    assert spec.sdf_path.is_file() and REPOSITORY not in spec.sdf_path.parents
    assert (spec.sdf_path.parent / "tags" / "tag36h11_00012.png").is_file()
    plant, instance = _parse(spec.sdf_url)
    body = plant.GetBodyByName("my_box", instance)
    assert body.default_mass() == pytest.approx(0.03)
    pom = plant.GetFrameByName("pom", instance).GetFixedPoseInBodyFrame()
    assert np.allclose(pom.translation(), [0.0, 0.0, -0.025], atol=1e-3)
    # Loading again gives the same files.
    assert get_object(tmp_path / "my_object.yaml").sdf_path == spec.sdf_path


def test_a_relative_path_is_resolved_against_the_working_directory(tmp_path, monkeypatch):
    _write(tmp_path / "objects", BOX)
    monkeypatch.chdir(tmp_path)
    assert get_object("objects/my_object.yaml").source == tmp_path / "objects/my_object.yaml"


@pytest.mark.parametrize("shape, moments", [
    ("!Sphere {radius: 0.02}", [0.4 * 0.05 * 0.02**2] * 3),
    ("!Cylinder {radius: 0.02, length: 0.06}",
     [0.05 * (3 * 0.02**2 + 0.06**2) / 12] * 2 + [0.05 * 0.02**2 / 2]),
    ("!Capsule {radius: 0.015, length: 0.04}", None),
    ("!ConvexMesh {file: cube.obj, scale: 0.02}", [0.05 * (2 * 0.02**2) / 12] * 3),
])
def test_every_primitive_shape_parses_with_its_mass_and_inertia(tmp_path, shape, moments):
    # A unit cube centred on the origin (scaled to 20 mm above).
    corners = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    faces = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    (tmp_path / "cube.obj").write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in corners)
        + "".join("f " + " ".join(map(str, face)) + "\n" for face in faces))
    text = f"""\
thing:
  shape: {shape}
  mass: 0.05
  friction: 0.5
  tag: {{id: 20, size: 0.012, position: [0.0, 0.0, -0.01]}}
  grasp: {{offset: [0.002, 0.004, 0.1]}}
"""
    spec = get_object(_write(tmp_path, text))
    plant, instance = _parse(spec.sdf_url)
    body = plant.GetBodyByName("thing", instance)
    inertia = body.default_spatial_inertia()
    assert inertia.get_mass() == pytest.approx(0.05)
    assert np.allclose(inertia.get_com(), 0.0, atol=1e-9)
    about_com = inertia.CalcRotationalInertia().CopyToFullMatrix3()
    if moments is not None:
        assert np.allclose(np.diag(about_com), moments, rtol=1e-6)
    else:  # the capsule: between the cylinder of its length and of its full length
        low, high = (0.05 * (3 * 0.015**2 + length**2) / 12 for length in (0.04, 0.07))
        assert low < about_com[0, 0] < high
    assert np.allclose(about_com - np.diag(np.diag(about_com)), 0.0, atol=1e-12)
    assert len(plant.GetCollisionGeometriesForBody(body)) == 1


def test_the_catalogue_is_the_eight_paper_objects_in_tag_order():
    assert [spec.tag_id for spec in CATALOGUE] == list(range(8))
    for spec in CATALOGUE:
        assert spec.source == REPOSITORY / "models" / "objects" / f"{spec.name}.yaml"


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_a_catalogue_entry_round_trips_through_yaml_to_the_same_sdf(tmp_path, name):
    spec = get_object(name)
    dumped = yaml_dump_typed(spec.description)
    assert yaml_load_typed(schema=ObjectDescription, data=dumped) == spec.description
    source = f"models/objects/{name}.yaml"
    assert GenerateObjectSdf(name, spec.description, source=source,
                             base_dir=spec.source.parent) == spec.sdf_path.read_text()


def test_an_sdf_object_takes_its_body_mass_and_tag_frame_from_the_sdf(tmp_path):
    (tmp_path / "mug.sdf").write_text("""<?xml version="1.0"?>
<sdf version="1.9"><model name="mug">
<link name="handle"><inertial><mass>0.01</mass></inertial></link>
<link name="cup"><inertial><mass>0.08</mass></inertial>
<collision name="c"><geometry><cylinder><radius>0.03</radius><length>0.08</length></cylinder>
</geometry></collision></link>
<joint name="weld" type="fixed"><parent>cup</parent><child>handle</child></joint>
<frame name="tag" attached_to="cup"><pose>0.001 0.002 -0.04 0 0 3.141592653589793</pose></frame>
</model></sdf>
""")
    text = """\
my_mug:
  sdf: mug.sdf
  body: cup
  friction: 0.7
  tag: {id: 30, size: 0.016, frame: tag}
  grasp: {offset: [0.0, 0.004, 0.08]}
"""
    spec = get_object(_write(tmp_path, text))
    assert (spec.body_name, spec.pom_frame_name, spec.mass_kg) == ("cup", "tag", 0.08)
    assert spec.sdf_path == tmp_path / "mug.sdf"
    assert np.allclose(spec.tag_position_m, [0.001, 0.002, -0.04])
    with pytest.raises(ValueError, match=r"my_mug.tag.frame: 'lid' is not a frame .*'tag'"):
        get_object(_write(tmp_path, text.replace("frame: tag", "frame: lid"), "lid.yaml"))
    with pytest.raises(ValueError, match=r"my_mug.body: missing \('mug.sdf' has 2 bodies\)"):
        get_object(_write(tmp_path, text.replace("  body: cup\n", ""), "nobody.yaml"))
    with pytest.raises(ValueError, match=r"my_mug.mass: given for an sdf object"):
        get_object(_write(tmp_path, text + "  mass: 0.1\n", "mass.yaml"))


@pytest.mark.parametrize("line_start, line, message", [
    ("  shape:", "  shape: !Teapot {size: [0.03, 0.03, 0.05]}",
     r"my_box.shape: unknown shape !Teapot; expected one of !Box, !Cylinder"),
    ("  shape:", "  shape: {size: [0.03, 0.03, 0.05]}", r"my_box.shape: .* has no shape tag"),
    ("  shape:", "  shape: !Box {size: [0.03, -0.01, 0.05]}",
     r"my_box.shape.size: \[0.03, -0.01, 0.05\] is not 3 positive .*expected three lengths > 0"),
    ("  shape:", "  shape: !Cylinder {radius: 0.0, length: 0.05}",
     r"my_box.shape.radius: 0.0 is not positive; expected a radius \(m\) > 0"),
    ("  shape:", "  shape: !Box {size: [0.03, 0.03]}", r"my_box.shape.size: \[0.03, 0.03\]"),
    ("  shape:", "  shape: !ConvexMesh {file: nope.obj}",
     r"my_box.shape.file: 'nope.obj' does not exist \(.*nope.obj\); expected an OBJ file"),
    ("  shape:", "  shape: !Box {sizes: [0.03, 0.03, 0.05]}",
     r"my_box.shape.sizes: unknown key; expected one of \['size'\]"),
    ("  mass:", "  mass: 0", r"my_box.mass: 0.0 is not positive; expected a mass \(kg\) > 0"),
    ("  mass:", "  mass: -0.1", r"my_box.mass: -0.1 is not positive"),
    ("  mass:", "  mass: heavy", r"my_box.mass: 'heavy' is not a number; expected a number"),
    ("  mass:", "", r"my_box.mass: missing; expected the keys \['shape', 'mass'"),
    ("  grasp:", "", r"my_box.grasp: missing"),
    ("  tag:", "  tag: {id: 12, size: 0.014}", r"my_box.tag.position: missing"),
    ("  tag:", "  tag: {id: 600, size: 0.014, position: [0, 0, -0.025]}",
     r"my_box.tag.id: 600 is not a tag36h11 id; expected an integer from 0 to 586"),
    ("  tag:", "  tag: {id: 1, size: 0.014, position: [0, 0, -0.025]}",
     r"my_box.tag.id: 1 is the tag of catalogue object 'yellow_cylinder'"),
    ("  color:", "  colour: [0.2, 0.6, 0.9, 1.0]",
     r"my_box.colour: unknown key; expected one of \['shape', 'sdf'"),
    ("  grasp:", "  grasp: {offset: [0.0, 0.005, 0.0]}", r"my_box.grasp.offset: .* has z <= 0"),
    ("  friction:", "  friction: -1", r"my_box.friction: -1.0 is not positive"),
])
def test_a_bad_object_file_gets_a_one_line_error(tmp_path, line_start, line, message):
    path = _write(tmp_path, _replace(line_start, line), "bad_object.yaml")
    with pytest.raises(ValueError, match=message) as error:
        get_object(path)
    text = str(error.value)
    assert text.startswith(f"{path}: ") and "\n" not in text and "expected" in text


def test_two_objects_of_one_file_may_not_share_a_tag(tmp_path):
    other = BOX.replace("my_box", "my_other_box")
    path = _write(tmp_path, BOX + other)
    with pytest.raises(ValueError, match=r"my_other_box.tag.id: 12 is also the tag of 'my_box'"):
        load_objects(path)
    two = _write(tmp_path, BOX + other.replace("id: 12", "id: 13"), "two.yaml")
    assert [spec.name for spec in load_objects(two)] == ["my_box", "my_other_box"]
    with pytest.raises(ValueError, match=r"holds 2 objects \['my_box', 'my_other_box'\]"):
        get_object(two)


def test_a_user_object_may_not_take_a_catalogue_name_and_names_must_exist(tmp_path):
    with pytest.raises(ValueError, match="green_cube: the name of a catalogue object"):
        get_object(_write(tmp_path, BOX.replace("my_box", "green_cube")))
    with pytest.raises(ValueError, match="object file does not exist"):
        get_object(tmp_path / "missing.yaml")
    with pytest.raises(ValueError, match=r"unknown object 'teapot'.*or an object file"):
        get_object("teapot")


def _scene(object_name: str):
    builder = DiagramBuilder()
    scene = AddModelOScene(builder, config=HandSimulationConfig(object_name=object_name,
                                                                camera_enabled=False))
    diagram = builder.Build()
    return scene, diagram.CreateDefaultContext()


def test_the_tag_must_project_into_the_camera_image(tmp_path):
    # Both at the start pose (the object's default pose): the catalogue's cuboid
    # and a box whose tag sits 60 mm off the camera's axis.
    scene, context = _scene("white_cuboid")
    CheckTagInView(scene, context)
    far = _write(tmp_path, _replace("  tag:", "  tag: {id: 12, size: 0.014, "
                                    "position: [0.06, 0.0, -0.025]}"))
    scene, context = _scene(str(far))
    assert scene.object_spec.name == "my_box"
    with pytest.raises(TagNotInViewError, match=r"my_box.tag: the tag \(id 12\) is \d+ px "
                       r"outside the 640 x 480 palm camera image") as error:
        CheckTagInView(scene, context)
    assert isinstance(error.value, ValueError) and str(far) in str(error.value)


def test_a_scenario_names_a_user_object_by_its_file(tmp_path):
    path = _write(tmp_path, BOX)
    scenario = LoadScenario(filename=REPOSITORY / "diagrams" / "simulation.yaml",
                            scenario_name="write_I_cylinder_truth",
                            scenario_text=f"{{station: !SimulationStation {{object_name: {path}}}}}")
    assert scenario.station.object_name == str(path)
    scene, _ = _scene(scenario.station.object_name)
    assert scene.object_body.name() == "my_box"


def test_sim_grasp_refuses_an_object_whose_tag_is_out_of_view(tmp_path, capsys):
    far = _write(tmp_path, _replace("  tag:", "  tag: {id: 12, size: 0.014, "
                                    "position: [0.06, 0.0, -0.025]}"))
    BadInput(capsys, ["sim", "grasp", "--object", str(far), "--hold_time", "0.1"],
             r"^ijpf: error: .*my_box.tag: .* px outside")


def test_sim_grasp_rejects_a_bad_object_file_before_simulating(tmp_path, capsys):
    bad = _write(tmp_path, _replace("  mass:", "  mass: -1"))
    BadInput(capsys, ["sim", "grasp", "--object", str(bad)],
             r"^ijpf: error: .*my_box.mass: -1.0 is not positive")


def test_sim_grasp_holds_a_user_object_from_outside_the_repository(tmp_path):
    """``ijpf sim grasp --object objects/my_object.yaml --json`` in a folder outside
    the repository grasps a box that is not in the catalogue."""
    _write(tmp_path / "objects", BOX)
    environment = dict(os.environ)
    environment["PYTHONPATH"] = os.pathsep.join(
        [str(REPOSITORY)] + [p for p in environment.get("PYTHONPATH", "").split(os.pathsep) if p])
    command = [sys.executable, "-m", "ijpf_drake.cli", "sim", "grasp", "--object",
               "objects/my_object.yaml", "--json", "--hold_time", "0.5", "--step_time", "0.1"]
    done = subprocess.run(command, cwd=tmp_path, env=environment, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["object"] == "my_box"
    assert report["holds"]
    assert report["tag_in_view"] and report["tag_detected"]
    assert report["tag_error_mm"] < 0.5
    assert all(tension > 0.0 for tension in report["tendon_tensions_n"])
    assert np.linalg.matrix_rank(np.array(report["jacobian_mm_per_rad"])) == 3
