"""The Drake-free parts of the reach (ijpf_drake.core.reach): rays, box, paths, table."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ijpf_drake.core import reach
from ijpf_drake.core.paths import make_path

EXTENTS = {"+x": 4.0, "-x": 3.0, "+y": 5.5, "-y": 6.0, "+z": 1.0, "-z": 0.5,
           "+x+y": 7.0, "+x-y": 7.0, "-x+y": 7.0, "-x-y": 7.0}
SHORT_DIAGONALS = {**EXTENTS, "+x+y": 4.0, "+x-y": 4.0, "-x+y": 4.0, "-x-y": 4.0}


def test_the_rays_are_the_six_axes_then_the_writing_plane_s_diagonals():
    rays = reach.ray_directions("xy")
    assert list(rays) == ["+x", "-x", "+y", "-y", "+z", "-z", "+x+y", "+x-y", "-x+y", "-x-y"]
    for direction in rays.values():
        assert np.linalg.norm(direction) == pytest.approx(1.0)
    np.testing.assert_allclose(rays["-x+y"], [-math.sqrt(0.5), math.sqrt(0.5), 0.0])
    np.testing.assert_allclose(rays["-z"], [0.0, 0.0, -1.0])
    assert list(reach.ray_directions("xz"))[6:] == ["+x+z", "+x-z", "-x+z", "-x-z"]
    with pytest.raises(ValueError, match="unknown plane 'ab'"):
        reach.ray_directions("ab")
    assert reach.check_ray_labels(["+y", "-x"]) == ["+y", "-x"]
    with pytest.raises(ValueError, match=r"unknown ray '\+w'"):
        reach.check_ray_labels(["+w"])
    with pytest.raises(ValueError, match="named twice"):
        reach.check_ray_labels(["+y", "+y"])


def test_the_box_spans_the_axis_rays_extents():
    box_min, box_max = reach.reach_box(EXTENTS)
    np.testing.assert_array_equal(box_min, [-3.0, -6.0, -0.5])
    np.testing.assert_array_equal(box_max, [4.0, 5.5, 1.0])
    partial = {key: value for key, value in EXTENTS.items() if key != "-z"}
    with pytest.raises(ValueError, match=r"'-z' is missing"):
        reach.reach_box(partial)
    with pytest.raises(ValueError, match="not a distance"):
        reach.reach_box({**EXTENTS, "+y": -1.0})


def test_a_path_inside_the_box_and_one_that_leaves_it_by_a_known_amount():
    box_min, box_max = reach.reach_box(EXTENTS)
    # The 10 mm letter I, centred: y from -5 to +5 mm, x from -1.67 to +1.67 mm.
    letter = 1e3 * make_path("letter_I", size=0.01, anchor="centre")
    fit = reach.path_in_reach("letter_I", letter, box_min, box_max, EXTENTS)
    assert fit.inside_box and fit.worst_axis is None and fit.worst_mm == 0.0
    assert fit.waypoints_outside_box == 0 and fit.inside_ray_polygon is True
    big = 1e3 * make_path("letter_I", size=0.013, anchor="centre")  # y +/- 6.5 mm
    fit = reach.path_in_reach("letter_I", big, box_min, box_max, EXTENTS)
    assert not fit.inside_box
    assert fit.outside_mm["y"] == pytest.approx([0.5, 1.0])
    assert (fit.worst_axis, fit.worst_side, fit.worst_mm) == ("y", "max", pytest.approx(1.0))
    assert fit.outside_mm["x"] == [0.0, 0.0] and fit.outside_mm["z"] == [0.0, 0.0]
    assert fit.waypoints_outside_box > 0
    assert fit.path_min_mm[1] == pytest.approx(-6.5) and fit.path_max_mm[1] == pytest.approx(6.5)


def test_the_ray_polygon_catches_a_corner_the_box_lets_through():
    box_min, box_max = reach.reach_box(EXTENTS)
    # A 6 mm square centred on the POM: corners (+/-3, +/-3), in the box, but the
    # diagonals reach only 4 mm (2.83 mm on each axis).
    square = 1e3 * make_path("square", size=0.006, anchor="centre")
    fit = reach.path_in_reach("square", square, box_min, box_max, SHORT_DIAGONALS)
    assert fit.inside_box and fit.inside_ray_polygon is False
    fit = reach.path_in_reach("square", square, box_min, box_max, EXTENTS)
    assert fit.inside_box and fit.inside_ray_polygon is True
    fit = reach.path_in_reach("square", square, box_min, box_max, None)
    assert fit.inside_ray_polygon is None


def test_how_far_a_corner_leaves_the_ray_polygon():
    box_min, box_max = reach.reach_box(EXTENTS)
    square = 1e3 * make_path("square", size=0.006, anchor="centre")
    fit = reach.path_in_reach("square", square, box_min, box_max, SHORT_DIAGONALS)
    # The corner (3, 3) lies beyond the polygon's vertex (2.83, 2.83), the nearest point of
    # both edges that meet there.
    assert fit.outside_ray_polygon_mm == pytest.approx(math.sqrt(2.0) * (3.0 - 2 * math.sqrt(2.0)))
    inside = reach.path_in_reach("square", square, box_min, box_max, EXTENTS)
    assert inside.outside_ray_polygon_mm == 0.0
    unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(reach.distance_to_polygon([[2.0, 0.5], [0.5, 0.5]], unit),
                               [1.0, 0.5])


def test_inside_polygon_counts_edges_as_inside():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    inside = reach.inside_polygon([[0.5, 0.5], [1.0, 0.5], [1.5, 0.5], [0.0, 0.0], [-0.1, 0.5]],
                                  square)
    assert inside.tolist() == [True, True, False, True, False]


def test_contains_all_is_none_without_paths():
    box_min, box_max = reach.reach_box(EXTENTS)
    small = reach.path_in_reach("a", np.zeros((2, 3)), box_min, box_max)
    large = reach.path_in_reach("b", [[0.0, 9.0, 0.0]], box_min, box_max)
    assert reach.contains_all([]) is None
    assert reach.contains_all([small]) is True
    assert reach.contains_all([small, large]) is False
    assert reach.contains_all([{"inside_box": True}]) is True


def test_the_stop_reasons_are_a_fixed_set():
    assert set(reach.STOP_REASONS) == {"max_distance", "tendon_slack", "motor_limit",
                                       "no_progress", "off_ray", "object_lost"}


def test_hashes_ignore_int_against_float_and_see_every_value(tmp_path):
    assert reach.config_sha256({"t": [80, 80]}) == reach.config_sha256({"t": [80.0, 80.0]})
    assert reach.config_sha256({"t": [80, 80]}) != reach.config_sha256({"t": [80, 81]})
    assert reach.config_sha256({"a": True}) != reach.config_sha256({"a": 1.0})
    first, second = tmp_path / "a", tmp_path / "b"
    first.write_text("one")
    second.write_text("two")
    assert reach.files_sha256([first, second]) != reach.files_sha256([second, first])


KEYS = {"hand_parameters_sha256": "aaa", "station_sha256": "bbb", "object_sha256": "ccc"}


def _record(name: str, box_min=(-3.0, -6.0, -0.5), box_max=(4.0, 5.5, 1.0), **keys) -> dict:
    return {"object": name, "box_min_mm": list(box_min), "box_max_mm": list(box_max),
            **{**KEYS, **keys}}


def test_the_table_round_trips_merges_and_is_checked(tmp_path):
    path = tmp_path / "reach.json"
    table = reach.merge_records(reach.empty_table(), [_record("b"), _record("a")])
    reach.write_table(path, table)
    loaded = reach.load_table(path)
    assert [record["object"] for record in loaded["records"]] == ["a", "b"]
    merged = reach.merge_records(loaded, [_record("a", box_max=(1.0, 1.0, 1.0))])
    assert len(merged["records"]) == 2 and merged["records"][0]["box_max_mm"] == [1.0, 1.0, 1.0]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        reach.load_table(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="is not JSON"):
        reach.load_table(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"records": []}))
    with pytest.raises(ValueError, match="is not a reach table"):
        reach.load_table(tmp_path / "other.json")
    (tmp_path / "short.json").write_text(json.dumps(
        {**reach.empty_table(), "records": [{"object": "a"}]}))
    with pytest.raises(ValueError, match=r"record 0 lacks \['box_min_mm'"):
        reach.load_table(tmp_path / "short.json")


def test_lookup_needs_the_object_and_every_key():
    table = reach.merge_records(reach.empty_table(), [_record("a")])
    record, why = reach.lookup(table, object_name="a", keys=KEYS)
    assert record["object"] == "a" and why == ""
    record, why = reach.lookup(table, object_name="z", keys=KEYS, table_name="T")
    assert record is None and why == "T has no record of 'z'"
    record, why = reach.lookup(table, object_name="a", keys={**KEYS, "hand_parameters_sha256": "x"},
                               table_name="T")
    assert record is None
    assert why == "T's record of 'a' was measured with hand parameters sha256 aaa, not this run's x"
    record, why = reach.lookup(table, object_name="a", keys={**KEYS, "station_sha256": "y"})
    assert record is None and "simulated station" in why


def test_the_verdict_names_the_object_the_path_the_axis_and_the_distance():
    record = _record("white_cuboid", box_max=(4.0, 4.25, 1.0))
    waypoints = make_path("letter_I", size=0.01, anchor="centre")
    verdict = reach.judge_path(record, object_name="white_cuboid", path_name="letter_I",
                               waypoints_m=waypoints, table_name="models/reach.json")
    assert verdict.status == "outside"
    assert verdict.message.startswith(
        "path 'letter_I' leaves the reach of 'white_cuboid' on y by 0.75 mm (path -5.00..+5.00 mm,"
        " reach -6.00..+4.25 mm from the settled POM; models/reach.json)")
    assert "\n" not in verdict.message
    inside = reach.judge_path(_record("white_cuboid"), object_name="white_cuboid",
                              path_name="letter_I", waypoints_m=waypoints)
    assert inside.status == "inside"
    rays = [{"ray": label, "extent_mm": extent} for label, extent in SHORT_DIAGONALS.items()]
    corner = reach.judge_path({**_record("white_cuboid"), "rays": rays, "options": {"plane": "xy"}},
                              object_name="white_cuboid", path_name="letter_I",
                              waypoints_m=waypoints)
    assert corner.status == "corner" and corner.fit.inside_box
    assert corner.message.startswith("path 'letter_I' lies in the reach box of 'white_cuboid' "
                                     "but up to 0.78 mm outside its ray polygon in the xy plane")
    unknown = reach.judge_path(None, object_name="white_cuboid", path_name="letter_I",
                               waypoints_m=waypoints, why_unknown="T has no record")
    assert unknown.status == "unknown" and "(T has no record)" in unknown.message
