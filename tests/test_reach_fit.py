"""Fitting a path to its grasp's reach (core.reach.fit_path, --fit_reach)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import ijpf_drake.run
from ijpf_drake.cli import main
from ijpf_drake.core import reach as core_reach
from ijpf_drake.core.paths import make_path
from ijpf_drake.experiments import reach as study
from ijpf_drake.experiments import writing
from ijpf_drake.sim.scene import HandSimulationConfig

# A reach that goes 5 mm each way in x and from -9 to +3 mm in y, diagonals as far.
EXTENTS = {"+x": 5.0, "-x": 5.0, "+y": 3.0, "-y": 9.0, "+z": 1.0, "-z": 1.0,
           "+x+y": 4.0, "+x-y": 7.0, "-x+y": 4.0, "-x-y": 7.0}
BOX_MIN, BOX_MAX = core_reach.reach_box(EXTENTS)


def square(size_mm, offset_mm):
    """A square of side ``size_mm`` centred on ``offset_mm``: its four corners and midpoints."""
    unit = np.array([[-1, -1], [0, -1], [1, -1], [1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0]])
    points = np.zeros((len(unit), 3))
    points[:, :2] = 0.5 * size_mm * unit
    return points + np.asarray(offset_mm, dtype=float)


def _fit(make=square, size=4.0, offset=(0.0, 0.0, 0.0), **options):
    return core_reach.fit_path("square", make, size_mm=size, offset_mm=offset,
                               box_min_mm=BOX_MIN, box_max_mm=BOX_MAX, extents=EXTENTS,
                               **options)


def _clearance(points, extents=EXTENTS):
    vertices = core_reach.ray_polygon(extents)
    flat = points[:, :2]
    assert core_reach.inside_polygon(flat, vertices).all()
    return min(core_reach.distance_to_polygon(flat, vertices).min(),
               (flat - BOX_MIN[:2]).min(), (BOX_MAX[:2] - flat).min())


def test_a_path_that_clears_its_reach_is_left_as_asked():
    fit = _fit(size=2.0)
    assert not fit.changed and fit.size_mm == 2.0 and fit.offset_mm == [0.0, 0.0, 0.0]
    assert fit.clearance_mm == fit.asked_clearance_mm >= core_reach.FIT_CLEARANCE_MM
    assert "as asked" in fit.describe()


def test_a_path_too_near_the_edge_is_moved_where_the_reach_is_deep():
    # 6 mm centred: its top edge is at +3 mm, on the +y face. The reach is deep along -y,
    # so the fit keeps the size and moves the square down until it clears by 1 mm or more.
    fit = _fit(size=6.0)
    assert fit.changed and fit.size_mm == 6.0 and fit.asked_clearance_mm <= 0.0
    assert fit.offset_mm[0] == 0.0 and fit.offset_mm[1] < -1.0 and fit.offset_mm[2] == 0.0
    assert fit.clearance_mm >= core_reach.FIT_CLEARANCE_MM
    assert _clearance(square(fit.size_mm, fit.offset_mm)) == pytest.approx(fit.clearance_mm)
    assert "fitted to its reach: 6 mm (asked 6), shifted by (+0.00, -" in fit.describe()


def test_a_path_wider_than_its_reach_is_shrunk_in_steps_until_it_clears():
    fit = _fit(size=10.0)  # 10 mm: as wide as the box in x
    assert fit.changed and fit.size_mm < 10.0
    assert (10.0 - fit.size_mm) % core_reach.FIT_SIZE_STEP_MM == pytest.approx(0.0)
    assert fit.clearance_mm >= core_reach.FIT_CLEARANCE_MM
    assert _clearance(square(fit.size_mm, fit.offset_mm)) >= core_reach.FIT_CLEARANCE_MM
    # The next size up clears at no shift on the grid.
    bigger = _fit(size=fit.size_mm + core_reach.FIT_SIZE_STEP_MM)
    assert bigger.size_mm == fit.size_mm


def test_the_clearance_asked_for_is_the_clearance_kept():
    loose, tight = _fit(size=8.0, clearance_mm=0.25), _fit(size=8.0, clearance_mm=1.5)
    assert loose.clearance_mm >= 0.25 and tight.clearance_mm >= 1.5
    assert tight.size_mm < loose.size_mm


def test_a_path_of_its_own_size_is_only_moved_or_not_fitted():
    def fixed(size_mm, offset_mm):
        return square(6.0, offset_mm)  # ignores the size, as the hearts do

    fit = _fit(make=fixed, size=10.0)
    assert fit.own_size and fit.size_mm == 10.0 and fit.offset_mm[1] < 0.0
    assert _clearance(fixed(0, fit.offset_mm)) >= core_reach.FIT_CLEARANCE_MM
    assert "fitted to its reach: its own size, shifted by (+0.00, -" in fit.describe()
    assert _fit(make=fixed, size=10.0, offset=fit.offset_mm).describe().endswith(
        "as asked")  # no size said for a path of its own size
    assert not _fit(size=2.0).own_size

    def huge(size_mm, offset_mm):
        return square(12.0, offset_mm)

    assert _fit(make=huge) is None


def test_the_box_alone_fits_a_path_when_the_rays_are_not_all_measured():
    fit = core_reach.fit_path("square", square, size_mm=6.0, offset_mm=[0.0, 0.0, 0.0],
                              box_min_mm=BOX_MIN, box_max_mm=BOX_MAX, extents=None)
    box_only = np.min([fit.offset_mm[1] - 3.0 - BOX_MIN[1], BOX_MAX[1] - fit.offset_mm[1] - 3.0])
    assert fit.changed and box_only == pytest.approx(fit.clearance_mm)


def test_a_path_out_of_the_box_across_its_plane_or_bad_options_are_refused():
    assert _fit(offset=(0.0, 0.0, 2.0)) is None  # z is 2 mm, the box ends at 1 mm
    with pytest.raises(ValueError, match="size must be a positive length in mm, got -1"):
        _fit(size=-1.0)
    with pytest.raises(ValueError, match="clearance must be a length >= 0 mm"):
        _fit(clearance_mm=-0.5)
    with pytest.raises(ValueError, match="unknown plane 'ab'"):
        _fit(plane="ab")


# The commands: a table with rays for the white cuboid.

SIMULATION = "diagrams/simulation.yaml"
SCENARIO = "write_I_cuboid_truth"  # the white cuboid, the 10 mm letter I: y from -5 to +5 mm


def _table(tmp_path: Path, objects=("white_cuboid",)) -> str:
    records = []
    for name in objects:
        records.append({
            "object": name, "box_min_mm": BOX_MIN.tolist(), "box_max_mm": BOX_MAX.tolist(),
            "rays": [{"ray": ray, "extent_mm": extent} for ray, extent in EXTENTS.items()],
            "options": {"plane": "xy"},
            **study.reach_keys(name, HandSimulationConfig(object_name=name))})
    path = tmp_path / "reach.json"
    core_reach.write_table(path, core_reach.merge_records(core_reach.empty_table(), records))
    return str(path)


def test_ijpf_run_fit_reach_runs_the_fitted_path_and_says_so(tmp_path, capsys, monkeypatch):
    calls = []

    def run(**kwargs):
        calls.append(kwargs)
        return SimpleNamespace(summary={"completed": True}, out_dir=None)

    monkeypatch.setattr(ijpf_drake.run, "run", run)
    argv = ["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", _table(tmp_path),
            "--no_progress", "--no_replay", "--out", str(tmp_path / "out")]
    assert main(argv + ["--fit_reach", "--strict"]) == 0
    err = capsys.readouterr().err
    (note,) = [line for line in err.splitlines() if "note:" in line]
    assert note.startswith("ijpf run: note: path 'letter_I' of 'white_cuboid' fitted to its "
                           "reach: ")
    assert "warning" not in err
    path = calls[0]["scenario"].path
    assert path.size < 0.01 and path.offset[1] < 0.0  # smaller, and down where it is deep
    waypoints = 1e3 * make_path("letter_I", size=path.size, spacing=path.spacing,
                                offset=path.offset, anchor=path.anchor)
    assert _clearance(waypoints) >= core_reach.FIT_CLEARANCE_MM - 1e-9
    assert main(argv) == 0  # without it: the 10 mm I as asked, and the warning
    assert calls[1]["scenario"].path.size == 0.01
    assert ("warning: path 'letter_I' leaves the reach of 'white_cuboid' on y by 2.00 mm"
            in capsys.readouterr().err)


def test_the_writing_experiment_passes_each_pairs_fit_to_its_runs(tmp_path, capsys,
                                                                 monkeypatch):
    calls = []

    def run_writing(**kwargs):
        calls.append(kwargs)
        return SimpleNamespace(tables="", out=tmp_path, records=[], figures=[], body="")

    monkeypatch.setattr(writing, "run_writing", run_writing)
    argv = ["experiment", "writing", "--objects", "white_cuboid,yellow_cylinder", "--paths",
            "letter_I", "--seeds", "1", "--reach_table", _table(tmp_path), "--no_progress",
            "--fit_reach"]
    assert main(argv) == 0
    lines = capsys.readouterr().err.splitlines()
    assert any(line.startswith("ijpf experiment writing: note: path 'letter_I' of "
                               "'white_cuboid' fitted to its reach: ") for line in lines)
    assert any("warning: the reach of 'yellow_cylinder' is unknown" in line and
               "runs as asked" in line for line in lines)
    (overrides,) = calls[0]["path_overrides"].items()
    (pair, fitted) = overrides
    assert pair == ("white_cuboid", "letter_I")
    assert set(fitted) == {"path"} and fitted["path"]["size"] < 0.01
    json.dumps(fitted)  # what the runs get, in the YAML schema


def test_run_writing_refuses_overrides_of_pairs_it_does_not_run():
    with pytest.raises(ValueError, match=r"path_overrides for pairs that do not run: "
                                         r"\[\('brush', 'letter_I'\)\]"):
        writing.run_writing(objects="white_cuboid", paths="letter_I", seeds=1,
                            path_overrides={("brush", "letter_I"): {"path": {"size": 0.005}}})
