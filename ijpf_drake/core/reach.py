"""The reach of a grasp, Drake-free: rays, stop reasons, the box, paths against it, the table.

Recommended import::

    from ijpf_drake.core import reach

    directions = reach.ray_directions("xy")          # {"+x": unit vector, ...}
    box_min, box_max = reach.reach_box(extents)      # extents: {"+x": mm, ...}
    fit = reach.path_in_reach("letter_I", waypoints_mm, box_min, box_max, extents)
    table = reach.load_table("models/reach.json")
    record, why = reach.lookup(table, object_name="white_cuboid", keys=keys)

What is measured (:mod:`ijpf_drake.sim.reach` drives the simulated grasp):
from the settled POM, the grasp is driven along *rays*, straight lines in the
palm camera's optical frame (``x`` right, ``y`` down, ``z`` forward), the frame
in which :func:`ijpf_drake.core.paths.make_path` writes its waypoints and the
controller adds them to the POM where control starts. The rays
(:func:`ray_directions`) are the six axis directions ``+x``, ``-x``, ``+y``,
``-y``, ``+z``, ``-z`` and the four diagonals of the writing plane (for
``"xy"``: ``+x+y``, ``+x-y``, ``-x+y``, ``-x-y``, unit vectors). Each ray
ends with one of :data:`STOP_REASONS` and an *extent*: how far along the ray
(mm) the POM got with every tendon taut, every motor goal within its limits
and the POM on the ray.

The box (:func:`reach_box`): on each axis ``a``, ``box_max_mm[a]`` is the
extent of the ``+a`` ray and ``box_min_mm[a]`` minus the extent of the ``-a``
ray: the axis-aligned box spanned by the six axis rays' end points, in mm
from the settled POM. The diagonals do not enter the box; they are the
corners of the *ray polygon* of the writing plane (:func:`ray_polygon`: the
eight in-plane rays' end points, ``extent * direction``, in angular order),
a second, tighter check: the reach is not a box, and a path inside the box
can still pass a corner that the grasp cannot reach.

A path is *inside* the reach when every waypoint offset lies in the closed
box (:func:`path_in_reach`; :class:`PathReach` also says by how much it
leaves the box on each axis and side, and whether it stays in the ray
polygon). Waypoint offsets are those of :func:`~ijpf_drake.core.paths.make_path`
(m, converted to mm), relative to the POM where control starts.

The table (:func:`load_table`, :func:`write_table`, :func:`merge_records`,
:func:`lookup`): a JSON file, ``{"format": "ijpf reach table", "version": 1,
"records": [...]}``, one record per object as ``ijpf sim reach --json``
prints it; a record applies to a run when its object's name and its
:data:`KEY_FIELDS` (the hand's parameters, the simulated station's
configuration and the object's files, each a sha256) equal the run's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ijpf_drake.core.records import dumps_strict

#: Why a ray stopped; every ray ends with exactly one of these.
STOP_REASONS: dict[str, str] = {
    "max_distance": "the POM got as far as asked (--max_mm) with every tendon taut",
    "tendon_slack": "a tendon's tension fell below the slack threshold (--slack_tension)",
    "motor_limit": "the next step would move a motor goal past its limit",
    "no_progress": "the POM stopped moving along the ray (steps without progress, "
                   "after re-linearising)",
    "off_ray": "the POM strayed from the ray beyond the tolerance (--off_ray_mm) and "
               "re-linearising did not bring it back",
    "object_lost": "the POM ended far from where it was driven (the object slipped or "
                   "dropped)",
}

#: The axis names of the camera frame.
AXES = ("x", "y", "z")

#: The writing planes of :func:`ijpf_drake.core.paths.make_path` and their axes.
PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}

#: The axis rays, in the order they are driven.
AXIS_RAYS = ("+x", "-x", "+y", "-y", "+z", "-z")

#: The table file's ``format`` and ``version``.
TABLE_FORMAT = "ijpf reach table"
TABLE_VERSION = 1

#: The fields of a record that must equal a run's for the record to apply to it.
KEY_FIELDS = ("hand_parameters_sha256", "station_sha256", "object_sha256")

#: What a key field says, for the messages of :func:`lookup`.
_KEY_MEANING = {"hand_parameters_sha256": "hand parameters",
                "station_sha256": "simulated station (plant options, grasp)",
                "object_sha256": "object files"}


def ray_directions(plane: str = "xy") -> dict[str, np.ndarray]:
    """The rays: the six axis directions, then the writing ``plane``'s four diagonals
    (``{label: unit vector}``, labels such as ``"+x"`` and ``"+x-y"``)."""
    if plane not in PLANES:
        raise ValueError(f"unknown plane {plane!r}; expected one of {tuple(PLANES)!r}")
    rays = {}
    for label in AXIS_RAYS:
        direction = np.zeros(3)
        direction[AXES.index(label[1])] = 1.0 if label[0] == "+" else -1.0
        rays[label] = direction
    first, second = PLANES[plane]
    for sign_first in (+1, -1):
        for sign_second in (+1, -1):
            direction = np.zeros(3)
            direction[first], direction[second] = sign_first, sign_second
            label = (f"{'+' if sign_first > 0 else '-'}{AXES[first]}"
                     f"{'+' if sign_second > 0 else '-'}{AXES[second]}")
            rays[label] = direction / math.sqrt(2.0)
    return rays


def check_ray_labels(labels: Sequence[str], plane: str = "xy") -> list[str]:
    """``labels`` if each is a ray of :func:`ray_directions` (``plane``) named once,
    else ``ValueError`` listing the rays."""
    known = list(ray_directions(plane))
    labels = [str(label).strip() for label in labels]
    for index, label in enumerate(labels):
        if label not in known:
            raise ValueError(f"unknown ray {label!r}; expected some of {known} "
                             f"(plane {plane!r})")
        if label in labels[:index]:
            raise ValueError(f"ray {label!r} is named twice in {labels}; name each once")
    if not labels:
        raise ValueError(f"expected at least one ray of {known}")
    return labels


def reach_box(extents: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """``(box_min_mm, box_max_mm)`` of the six axis rays' ``extents`` (mm, >= 0):
    ``box_max[a] = extents["+a"]``, ``box_min[a] = -extents["-a"]`` (module doc).

    Raises:
        ValueError: an axis ray missing, or an extent that is negative or not finite.
    """
    box_min, box_max = np.zeros(3), np.zeros(3)
    for label in AXIS_RAYS:
        if label not in extents:
            raise ValueError(f"the box needs the six axis rays {list(AXIS_RAYS)}; "
                             f"{label!r} is missing from {sorted(extents)}")
        extent = float(extents[label])
        if not (math.isfinite(extent) and extent >= 0.0):
            raise ValueError(f"ray {label!r}: extent {extent!r} is not a distance >= 0 mm")
        axis = AXES.index(label[1])
        if label[0] == "+":
            box_max[axis] = extent
        else:
            box_min[axis] = -extent
    return box_min, box_max


def ray_polygon(extents: Mapping[str, float], plane: str = "xy") -> np.ndarray:
    """The writing ``plane``'s ray polygon (module doc): (8, 2) vertices in mm, in
    counter-clockwise angular order; the in-plane rays must all be in ``extents``."""
    first, second = PLANES[plane]
    vertices = []
    for label, direction in ray_directions(plane).items():
        if direction[3 - first - second] != 0.0:
            continue  # the axis out of the plane
        if label not in extents:
            raise ValueError(f"the ray polygon of plane {plane!r} needs ray {label!r}")
        point = float(extents[label]) * direction
        vertices.append((point[first], point[second]))
    vertices = np.array(vertices)
    angles = np.arctan2(vertices[:, 1], vertices[:, 0])
    return vertices[np.argsort(angles)]


def inside_polygon(points: np.ndarray, vertices: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Whether each 2-D point (n, 2) lies in the closed polygon ``vertices`` (k, 2)
    (crossing number; a point within ``tolerance`` of an edge is inside)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    vertices = np.asarray(vertices, dtype=float)
    inside = np.zeros(len(points), dtype=bool)
    near = np.zeros(len(points), dtype=bool)
    for start, end in zip(vertices, np.roll(vertices, -1, axis=0)):
        edge = end - start
        length = float(edge @ edge)
        t = np.clip(((points - start) @ edge) / length, 0.0, 1.0) if length > 0 else 0.0
        closest = start + np.outer(t, edge) if length > 0 else np.broadcast_to(start, points.shape)
        near |= np.linalg.norm(points - closest, axis=1) <= tolerance
        crosses = (start[1] > points[:, 1]) != (end[1] > points[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = start[0] + (points[:, 1] - start[1]) * edge[0] / edge[1]
        inside ^= crosses & (points[:, 0] < x_cross)
    return inside | near


def distance_to_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """The distance of each 2-D point (n, 2) to the closed polygon ``vertices``'s
    boundary (0 for a point on it)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    vertices = np.asarray(vertices, dtype=float)
    distance = np.full(len(points), np.inf)
    for start, end in zip(vertices, np.roll(vertices, -1, axis=0)):
        edge = end - start
        length = float(edge @ edge)
        t = (np.clip(((points - start) @ edge) / length, 0.0, 1.0) if length > 0
             else np.zeros(len(points)))
        distance = np.minimum(distance, np.linalg.norm(points - (start + np.outer(t, edge)),
                                                       axis=1))
    return distance


@dataclasses.dataclass
class PathReach:
    """One path against one reach (:func:`path_in_reach`); lengths in mm.

    Attributes:
        path: the path's name.
        inside_box: every waypoint lies in the closed box.
        outside_mm: ``{axis: [below box_min, above box_max]}``, how far the path
            passes each face of the box (0 where it does not).
        worst_axis, worst_side, worst_mm: the face it passes furthest
            (``"min"`` or ``"max"``; None and 0 when inside).
        waypoints_outside_box: how many waypoints lie outside the box.
        waypoints: how many waypoints the path has.
        path_min_mm, path_max_mm: the path's extent on each axis.
        inside_ray_polygon: every waypoint lies in the writing plane's ray
            polygon (None when the rays of the polygon were not all measured).
        outside_ray_polygon_mm: how far the waypoint furthest outside that
            polygon lies from it (0 inside; None with ``inside_ray_polygon``).
        scenario: the scenario the path was built from (None if not from one).
    """

    path: str
    inside_box: bool
    outside_mm: dict[str, list[float]]
    worst_axis: str | None
    worst_side: str | None
    worst_mm: float
    waypoints_outside_box: int
    waypoints: int
    path_min_mm: list[float]
    path_max_mm: list[float]
    inside_ray_polygon: bool | None
    outside_ray_polygon_mm: float | None = None
    scenario: str | None = None


def path_in_reach(path: str, waypoints_mm, box_min_mm, box_max_mm,
                  extents: Mapping[str, float] | None = None, *, plane: str = "xy",
                  scenario: str | None = None, tolerance_mm: float = 1e-6) -> PathReach:
    """How the waypoint offsets ``waypoints_mm`` (k, 3) lie against the box (and,
    with ``extents``, the ray polygon of ``plane``); see :class:`PathReach`. A
    waypoint within ``tolerance_mm`` of a face counts as inside."""
    waypoints = np.asarray(waypoints_mm, dtype=float).reshape(-1, 3)
    if not len(waypoints) or not np.all(np.isfinite(waypoints)):
        raise ValueError(f"path {path!r}: expected finite waypoints (k, 3), got {waypoints!r}")
    box_min, box_max = np.asarray(box_min_mm, dtype=float), np.asarray(box_max_mm, dtype=float)
    below = np.maximum(0.0, box_min - waypoints.min(axis=0))
    above = np.maximum(0.0, waypoints.max(axis=0) - box_max)
    below[below <= tolerance_mm] = 0.0
    above[above <= tolerance_mm] = 0.0
    outside = {axis: [float(below[i]), float(above[i])] for i, axis in enumerate(AXES)}
    worst_axis = worst_side = None
    worst = 0.0
    for axis in AXES:
        for side, value in zip(("min", "max"), outside[axis]):
            if value > worst:
                worst_axis, worst_side, worst = axis, side, value
    out_of_box = np.any((waypoints < box_min - tolerance_mm) | (waypoints > box_max + tolerance_mm),
                        axis=1)
    in_polygon = polygon_excess = None
    if extents is not None:
        try:
            vertices = ray_polygon(extents, plane)
        except ValueError:
            vertices = None
        if vertices is not None:
            first, second = PLANES[plane]
            flat = waypoints[:, [first, second]]
            inside = inside_polygon(flat, vertices, tolerance=tolerance_mm)
            in_polygon = bool(np.all(inside))
            polygon_excess = (0.0 if in_polygon else
                              float(np.max(distance_to_polygon(flat[~inside], vertices))))
    return PathReach(path=path, inside_box=bool(worst == 0.0), outside_mm=outside,
                     worst_axis=worst_axis, worst_side=worst_side, worst_mm=float(worst),
                     waypoints_outside_box=int(np.count_nonzero(out_of_box)),
                     waypoints=len(waypoints), path_min_mm=waypoints.min(axis=0).tolist(),
                     path_max_mm=waypoints.max(axis=0).tolist(),
                     inside_ray_polygon=in_polygon, outside_ray_polygon_mm=polygon_excess,
                     scenario=scenario)


def contains_all(paths: Sequence[PathReach | Mapping]) -> bool | None:
    """True when every path is inside its box, False when one is not, None for no paths."""
    if not paths:
        return None
    return all(bool(p.inside_box if isinstance(p, PathReach) else p["inside_box"])
               for p in paths)


def config_sha256(values: Mapping) -> str:
    """The first 12 hex digits of the sha256 of ``values`` as JSON with sorted keys
    (ints written as floats, so ``80`` and ``80.0`` hash alike)."""
    def normal(value):
        if isinstance(value, bool) or value is None or isinstance(value, str):
            return value
        if isinstance(value, (int, float, np.integer, np.floating)):
            return float(value)
        if isinstance(value, Mapping):
            return {str(key): normal(item) for key, item in value.items()}
        if isinstance(value, (list, tuple, np.ndarray)):
            return [normal(item) for item in value]
        raise TypeError(f"cannot hash {value!r}")

    text = json.dumps(normal(values), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def contents_sha256(contents: Sequence[bytes]) -> str:
    """The first 12 hex digits of the sha256 of ``contents``, in order, each ended by a
    zero byte."""
    digest = hashlib.sha256()
    for content in contents:
        digest.update(content)
        digest.update(b"\0")
    return digest.hexdigest()[:12]


def files_sha256(paths: Sequence[str | os.PathLike]) -> str:
    """The first 12 hex digits of the sha256 of the files' bytes, in order."""
    return contents_sha256([Path(path).read_bytes() for path in paths])


def empty_table() -> dict:
    """A table with no records."""
    return {"format": TABLE_FORMAT, "version": TABLE_VERSION, "records": []}


def load_table(path: str | os.PathLike) -> dict:
    """The table in ``path`` (module doc), checked.

    Raises:
        FileNotFoundError: no file there.
        ValueError: not JSON, or not a reach table (one line naming the file).
    """
    path = Path(path)
    try:
        table = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"reach table {str(path)!r} does not exist; write it with "
                                "ijpf sim reach --object all --write PATH") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"reach table {str(path)!r} is not JSON ({error})") from None
    if (not isinstance(table, dict) or table.get("format") != TABLE_FORMAT
            or not isinstance(table.get("records"), list)):
        raise ValueError(f"{str(path)!r} is not a reach table; expected JSON with "
                         f"format {TABLE_FORMAT!r} and a list of records "
                         "(ijpf sim reach --write)")
    if table.get("version") != TABLE_VERSION:
        raise ValueError(f"reach table {str(path)!r} is version {table.get('version')!r}; "
                         f"this code reads version {TABLE_VERSION}")
    for index, record in enumerate(table["records"]):
        missing = [key for key in ("object", "box_min_mm", "box_max_mm", *KEY_FIELDS)
                   if not isinstance(record, dict) or key not in record]
        if missing:
            raise ValueError(f"reach table {str(path)!r}: record {index} lacks {missing}")
    return table


def merge_records(table: Mapping, records: Sequence[Mapping]) -> dict:
    """``table`` with ``records`` added; a record replaces the table's record of the
    same object (records ordered by object name)."""
    merged = {record["object"]: dict(record) for record in table.get("records", [])}
    for record in records:
        merged[record["object"]] = dict(record)
    result = empty_table()
    result["records"] = [merged[name] for name in sorted(merged)]
    return result


def write_table(path: str | os.PathLike, table: Mapping) -> Path:
    """Writes ``table`` to ``path`` as strict JSON (indented, one trailing newline)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps_strict(table, indent=1) + "\n")
    return path


def lookup(table: Mapping, *, object_name: str, keys: Mapping[str, str],
           table_name: str = "the reach table") -> tuple[dict | None, str]:
    """``(record, "")`` of ``object_name`` whose :data:`KEY_FIELDS` equal ``keys``, else
    ``(None, why)``: no record of the object, or one measured with another hand,
    station or object file (``why`` names the field and both hashes)."""
    for record in table.get("records", []):
        if record.get("object") != object_name:
            continue
        for field in KEY_FIELDS:
            if record.get(field) != keys.get(field):
                return None, (f"{table_name}'s record of {object_name!r} was measured with "
                              f"{_KEY_MEANING[field]} sha256 {record.get(field)}, not this "
                              f"run's {keys.get(field)}")
        return dict(record), ""
    return None, f"{table_name} has no record of {object_name!r}"


@dataclasses.dataclass
class ReachVerdict:
    """A path checked against an object's reach (:func:`judge_path`).

    Attributes:
        status: ``"inside"``, ``"corner"`` (in the box, outside the ray
            polygon of the record's writing plane), ``"outside"`` (the path
            leaves the box) or ``"unknown"`` (no applicable record).
        object: the object's name.
        path: the path's name.
        message: one line saying what was found.
        fit: the :class:`PathReach` (None when unknown).
    """

    status: str
    object: str
    path: str
    message: str
    fit: PathReach | None = None


def judge_path(record: Mapping | None, *, object_name: str, path_name: str, waypoints_m,
               why_unknown: str = "", table_name: str = "the reach table") -> ReachVerdict:
    """The verdict on a path (waypoint offsets ``waypoints_m``, m) against the
    table's ``record`` of its object (None: unknown, ``why_unknown`` says why)."""
    if record is None:
        return ReachVerdict(status="unknown", object=object_name, path=path_name,
                            message=(f"the reach of {object_name!r} is unknown ({why_unknown}); "
                                     f"path {path_name!r} not checked against it (ijpf sim "
                                     f"reach --object {object_name} --write TABLE measures it)"))
    box_min = np.asarray(record["box_min_mm"], dtype=float)
    box_max = np.asarray(record["box_max_mm"], dtype=float)
    waypoints_mm = 1e3 * np.asarray(waypoints_m, dtype=float)
    extents = {ray["ray"]: ray["extent_mm"] for ray in record.get("rays", [])} or None
    plane = record.get("options", {}).get("plane", "xy")
    fit = path_in_reach(path_name, waypoints_mm, box_min, box_max, extents, plane=plane)
    if fit.inside_box and fit.inside_ray_polygon is False:
        return ReachVerdict(
            status="corner", object=object_name, path=path_name, fit=fit,
            message=(f"path {path_name!r} lies in the reach box of {object_name!r} but up to "
                     f"{fit.outside_ray_polygon_mm:.2f} mm outside its ray polygon in the "
                     f"{plane} plane (the corners between the axis rays; {table_name})"))
    if fit.inside_box:
        return ReachVerdict(status="inside", object=object_name, path=path_name, fit=fit,
                            message=f"path {path_name!r} lies inside the reach of "
                                    f"{object_name!r} ({table_name})")
    axis = AXES.index(fit.worst_axis)
    others = [f"{name} by {max(values):.2f} mm" for name, values in fit.outside_mm.items()
              if name != fit.worst_axis and max(values) > 0.0]
    message = (f"path {path_name!r} leaves the reach of {object_name!r} on {fit.worst_axis} by "
               f"{fit.worst_mm:.2f} mm (path {fit.path_min_mm[axis]:+.2f}..{fit.path_max_mm[axis]:+.2f}"
               f" mm, reach {box_min[axis]:+.2f}..{box_max[axis]:+.2f} mm from the settled POM"
               + (f"; also {', '.join(others)}" if others else "") + f"; {table_name})")
    return ReachVerdict(status="outside", object=object_name, path=path_name, fit=fit,
                        message=message)


#: The clearance (mm) :func:`fit_path` leaves between a fitted path and its
#: reach: every waypoint at least this far inside the ray polygon and the box.
#: From the grasps' own inverse Jacobians (``ijpf experiment writing --oracle``,
#: seed 0): the white cuboid's A completed 14 of 14 waypoints centred at 7 mm
#: (0.92 mm of clearance) and 12 of 16 at 8 mm (0.35 mm), and 19 of 19 at 10 mm
#: when shifted 3 mm along -y (1.13 mm); its 10 mm I reached 8 of 12 centred
#: (0.33 mm outside). The rays measure straight moves from the settled POM; a
#: path drifts off them, so it needs this margin.
FIT_CLEARANCE_MM = 1.0

#: The steps of :func:`fit_path`'s search: sizes (mm) down from the asked one,
#: and shifts (mm) of the path in its writing plane.
FIT_SIZE_STEP_MM = 0.5
FIT_SHIFT_STEP_MM = 0.25

#: The smallest size (mm) :func:`fit_path` tries before it gives up.
FIT_MIN_SIZE_MM = 2.0


@dataclasses.dataclass
class PathFit:
    """Where and how large a path fits its reach (:func:`fit_path`); lengths in mm.

    Attributes:
        path: the path's name.
        asked_size_mm, size_mm: the size asked for and the size fitted.
        asked_offset_mm, offset_mm: the path's offset (3,) asked for and fitted
            (the asked one shifted in the writing plane).
        asked_clearance_mm, clearance_mm: how far inside the reach the path's
            waypoint nearest its edge lies, as asked and as fitted (negative:
            outside).
        changed: whether the fit moved or shrank the path (False when the path
            as asked already cleared its reach by the required clearance).
        own_size: the path's waypoints do not change with its size (the
            hearts): it is only moved, and its size is not said.
    """

    path: str
    asked_size_mm: float
    size_mm: float
    asked_offset_mm: list[float]
    offset_mm: list[float]
    asked_clearance_mm: float
    clearance_mm: float
    changed: bool
    own_size: bool = False

    def describe(self, object_name: str | None = None) -> str:
        """One line: what was fitted, from what (of ``object_name``'s grasp, if given)."""
        whose = f"path {self.path!r}" + (f" of {object_name!r}" if object_name else "")
        if not self.changed:
            return (f"{whose} clears its reach by {self.clearance_mm:.2f} mm as asked"
                    + ("" if self.own_size else f" ({self.size_mm:g} mm)"))
        shift = np.subtract(self.offset_mm, self.asked_offset_mm)
        size = ("its own size" if self.own_size else
                f"{self.size_mm:g} mm (asked {self.asked_size_mm:g})")
        return (f"{whose} fitted to its reach: {size}, shifted by ({shift[0]:+.2f}, {shift[1]:+.2f}, "
                f"{shift[2]:+.2f}) mm, {self.clearance_mm:.2f} mm clear (asked: "
                f"{self.asked_clearance_mm:+.2f})")


def _clearances(points: np.ndarray, shifts: np.ndarray, vertices: np.ndarray,
                low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """For each in-plane shift (s, 2), the least signed clearance (mm) of the
    shifted points (k, 2) inside both the polygon and the box [low, high]."""
    moved = (shifts[:, None, :] + points[None, :, :]).reshape(-1, 2)
    clearance = np.minimum(moved - low, high - moved).min(axis=1)
    if vertices is not None:
        inside = inside_polygon(moved, vertices)
        edge = distance_to_polygon(moved, vertices)
        clearance = np.minimum(clearance, np.where(inside, edge, -edge))
    return clearance.reshape(len(shifts), len(points)).min(axis=1)


def fit_path(path: str, make_waypoints, *, size_mm: float, offset_mm, box_min_mm, box_max_mm,
             extents: Mapping[str, float] | None = None, plane: str = "xy",
             clearance_mm: float = FIT_CLEARANCE_MM) -> PathFit | None:
    """The largest size, and the shift in its writing ``plane``, at which a path
    clears its reach by ``clearance_mm``: every waypoint that far inside the ray
    polygon (of ``extents``; the box alone when they are None or lack a ray of
    the plane) and the box, in the plane's two axes (the axis out of the plane
    is left as asked, and must be inside the box).

    ``make_waypoints(size_mm, offset_mm)`` returns the path's waypoint offsets
    (k, 3) in mm for a size and offset (mm). A path that already clears its
    reach as asked is returned unchanged; otherwise, from ``size_mm`` down in
    steps of :data:`FIT_SIZE_STEP_MM`, every shift on a grid of
    :data:`FIT_SHIFT_STEP_MM` that keeps the path in the box is tried, and the
    first size with a shift that clears is fitted at the shift that clears most
    (the smallest shift among equals); a path whose waypoints do not change
    with its size (the hearts) is only shifted. None when no size down to
    :data:`FIT_MIN_SIZE_MM` clears, or the path leaves the box out of the plane.

    Raises:
        ValueError: a non-positive size or a negative clearance.
    """
    if not (math.isfinite(size_mm) and size_mm > 0.0):
        raise ValueError(f"path {path!r}: size must be a positive length in mm, got {size_mm!r}")
    if not (math.isfinite(clearance_mm) and clearance_mm >= 0.0):
        raise ValueError(f"clearance must be a length >= 0 mm, got {clearance_mm!r}")
    if plane not in PLANES:
        raise ValueError(f"unknown plane {plane!r}; expected one of {tuple(PLANES)!r}")
    first, second = PLANES[plane]
    normal = 3 - first - second
    try:
        vertices = None if extents is None else ray_polygon(extents, plane)
    except ValueError:
        vertices = None  # not every ray of the plane measured: the box alone
    box_min, box_max = np.asarray(box_min_mm, dtype=float), np.asarray(box_max_mm, dtype=float)
    low, high = box_min[[first, second]], box_max[[first, second]]
    asked_offset = np.asarray(offset_mm, dtype=float)

    def flat(size):
        waypoints = np.asarray(make_waypoints(size, asked_offset), dtype=float).reshape(-1, 3)
        return waypoints, waypoints[:, [first, second]]

    waypoints, points = flat(size_mm)
    smaller = size_mm - FIT_SIZE_STEP_MM
    own_size = bool(smaller > 0.0 and np.allclose(flat(smaller)[0], waypoints))
    asked = float(_clearances(points, np.zeros((1, 2)), vertices, low, high)[0])
    out_of_plane = waypoints[:, normal]
    if np.any(out_of_plane < box_min[normal]) or np.any(out_of_plane > box_max[normal]):
        return None

    def fitted(size, shift, clearance):
        offset = asked_offset.copy()
        offset[[first, second]] += shift
        return PathFit(path=path, asked_size_mm=float(size_mm), size_mm=float(size),
                       asked_offset_mm=asked_offset.tolist(), offset_mm=offset.tolist(),
                       asked_clearance_mm=asked, clearance_mm=float(clearance),
                       changed=bool(size != size_mm or np.any(shift != 0.0)),
                       own_size=own_size)

    if asked >= clearance_mm:
        return fitted(size_mm, np.zeros(2), asked)
    sizes = np.arange(size_mm, FIT_MIN_SIZE_MM - 1e-9, -FIT_SIZE_STEP_MM)
    if own_size:
        sizes = sizes[:1]  # a path of its own size (the hearts): shifts only
    for size in sizes:
        _, points = flat(float(size))
        lower = np.ceil((low - points.min(axis=0)) / FIT_SHIFT_STEP_MM)
        upper = np.floor((high - points.max(axis=0)) / FIT_SHIFT_STEP_MM)
        if np.any(lower > upper):
            continue  # wider than the box in the plane
        grid = [FIT_SHIFT_STEP_MM * np.arange(lo, hi + 1) for lo, hi in zip(lower, upper)]
        shifts = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1).reshape(-1, 2)
        clearance = _clearances(points, shifts, vertices, low, high)
        best = clearance.max()
        if best >= clearance_mm:
            ties = np.flatnonzero(clearance >= best - 1e-9)
            pick = ties[np.argmin(np.linalg.norm(shifts[ties], axis=1))]
            return fitted(float(size), shifts[pick], best)
    return None
