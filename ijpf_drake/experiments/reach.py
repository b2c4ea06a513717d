"""The reach study: each object's reach, its paper paths against it, the table, the page.

Recommended import::

    from ijpf_drake.experiments import reach

    records = reach.measure_objects(["white_cuboid"], config=HandSimulationConfig(),
                                    options=ReachOptions())
    print(reach.format_tables(records))
    reach.write_figures(records, "out/reach")
    verdicts = reach.scenario_verdicts(scenario, table, table_name="models/reach.json")

What one record holds (``ijpf sim reach --json`` prints it; ``--write`` adds it
to a table, :mod:`ijpf_drake.core.reach`): the object and its file; the keys
that say what it was measured on (:data:`ijpf_drake.core.reach.KEY_FIELDS`:
:func:`ijpf_drake.experiments.report.hand_parameters_hash`, the sha256 of
the simulated station's configuration without its object, of the object's
files); ``box_min_mm`` and ``box_max_mm``; the settled grasp (POM, motor
goals and angles, each motor's margins to its limits, tendon tensions, the
Jacobian); every ray (:class:`ijpf_drake.sim.reach.RayReach`); the paper's
paths of the object (:func:`paper_paths`) against the box, as
``paper_paths`` (:class:`ijpf_drake.core.reach.PathReach` each) and
``contains_paper_path`` (true when every one lies in the box, null for an
object the paper did not write with); the options, the plant and the
simulated and wall-clock seconds it took.

The paper paths are built as their runs build them: the scenario of each
:data:`ijpf_drake.experiments.common.PAPER_PAIRS` pair of the object
(:func:`ijpf_drake.experiments.common.build_scenario`, from
``diagrams/simulation.yaml``: its size, spacing, plane, offset and anchor)
through :func:`ijpf_drake.diagram.ApplyPathConfig`. Its waypoints are offsets
from the POM where control starts; the box is measured from the settled POM.
The run starts control after self-identification's exploratory moves, which
stay within ``exploration.max_excursion`` (0.08 rad) of the settled goals, so
the two origins differ by up to about a millimetre.

The run check (:func:`scenario_verdicts`, what ``ijpf run`` and ``ijpf
experiment writing`` do before running): a simulated scenario's path against
the table's record of its object, when the record's keys equal the
scenario's; ``"unknown"`` when the table has no such record; no verdict for a
hardware scenario (its reach is not simulated). The fit
(:func:`scenario_path_fit`, ``--fit_reach`` of the same commands): the
path's size and offset at which it clears its reach by
:data:`ijpf_drake.core.reach.FIT_CLEARANCE_MM`, as overrides
(:func:`fit_overrides`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ijpf_drake.core import reach as core_reach

TITLE = "The reach of the simulated grasps"

#: The stations' fields that do not enter ``station_sha256``: the object is the
#: record's own key, and the camera (on in every station) renders only when asked.
_UNHASHED_STATION_FIELDS = ("object_name", "camera_enabled")

#: Short names of the stop reasons for the tables.
_SHORT = {"max_distance": "max", "tendon_slack": "slack", "motor_limit": "limit",
          "no_progress": "stall", "off_ray": "off", "object_lost": "lost"}


def station_sha256(config) -> str:
    """``station_sha256`` of a ``HandSimulationConfig`` (or ``SimulationStation``)."""
    values = dataclasses.asdict(config)
    for field in _UNHASHED_STATION_FIELDS:
        values.pop(field, None)
    return core_reach.config_sha256(values)


def reach_keys(object_name: str, config) -> dict[str, str]:
    """The :data:`~ijpf_drake.core.reach.KEY_FIELDS` of ``object_name`` (a catalogue
    name or an object file) on the station ``config``."""
    from ijpf_drake.experiments.report import hand_parameters_hash
    from ijpf_drake.sim.objects import get_object

    spec = get_object(object_name)
    return {"hand_parameters_sha256": hand_parameters_hash(),
            "station_sha256": station_sha256(config),
            "object_sha256": _object_sha256(spec)}


def _object_sha256(spec) -> str:
    """The object's source file and SDF; an SDF generated outside the repository (a user
    object's) is hashed without its comments, whose header names the checkout's folder."""
    import re

    root = Path(__file__).resolve().parents[2]
    sdf = Path(spec.sdf_path).resolve()
    if sdf.is_relative_to(root):
        return core_reach.files_sha256([spec.source, spec.sdf_path])
    return core_reach.contents_sha256([
        Path(spec.source).read_bytes(),
        re.sub(rb"<!--.*?-->", b"", sdf.read_bytes(), flags=re.DOTALL)])


def paper_paths(object_name: str, scenario_file=None) -> list[tuple[str, str, np.ndarray]]:
    """``(path name, scenario name, waypoint offsets in m)`` of each paper pair of
    ``object_name`` (module doc); empty for an object the paper did not write with."""
    from ijpf_drake.diagram import ApplyPathConfig
    from ijpf_drake.experiments import common

    result = []
    for pair in common.PAPER_PAIRS:
        if pair.object_name != object_name:
            continue
        scenario = common.build_scenario(object_name=pair.object_name,
                                         path_name=pair.path_name, seed=0,
                                         scenario_file=scenario_file)
        base = common.base_scenario_name(pair.path_name, scenario_file
                                         or common.SIMULATION_SCENARIOS)
        result.append((pair.path_name, base, ApplyPathConfig(scenario)))
    return result


def paper_path_fits(object_name: str, box_min_mm, box_max_mm, extents: Mapping[str, float],
                    plane: str) -> list[core_reach.PathReach]:
    """Each paper path of ``object_name`` against the box and ray polygon."""
    return [core_reach.path_in_reach(path, 1e3 * waypoints, box_min_mm, box_max_mm, extents,
                                     plane=plane, scenario=scenario)
            for path, scenario, waypoints in paper_paths(object_name)]


def _relative(path: str) -> str:
    """``path`` relative to the repository when it lies in it (a shipped table holds no
    machine's folders), else as given."""
    root = Path(__file__).resolve().parents[2]
    try:
        return Path(path).resolve().relative_to(root).as_posix()
    except ValueError:
        return str(path)


def make_record(measurement, *, keys: Mapping[str, str], config) -> dict:
    """The record (module doc) of a :class:`~ijpf_drake.sim.reach.ReachMeasurement`."""
    record = {"object": measurement.object, "source": _relative(measurement.source), **keys,
              "box_min_mm": measurement.box_min_mm, "box_max_mm": measurement.box_max_mm}
    if measurement.box_min_mm is None:
        fits = []
    else:
        fits = paper_path_fits(measurement.object, measurement.box_min_mm,
                               measurement.box_max_mm, measurement.extents,
                               measurement.options.plane)
    record["contains_paper_path"] = (core_reach.contains_all(fits)
                                     if measurement.box_min_mm is not None else None)
    record["paper_paths"] = [dataclasses.asdict(fit) for fit in fits]
    for field in ("settled_pom_mm", "motor_goals_rad", "motor_angles_rad",
                  "motor_margin_lower_rad", "motor_margin_upper_rad", "tendon_tensions_n",
                  "jacobian_mm_per_rad"):
        record[field] = getattr(measurement, field)
    record["rays"] = [dataclasses.asdict(ray) for ray in measurement.rays]
    record["options"] = dataclasses.asdict(measurement.options)
    plant = dataclasses.asdict(config)
    plant.pop("object_name", None)
    record["plant"] = plant
    record["sim_seconds"] = measurement.sim_seconds
    record["wall_seconds"] = measurement.wall_seconds
    return record


def measure_objects(names: Sequence[str], *, config, options,
                    progress: Callable[[str], None] | None = None) -> list[dict]:
    """One record per object of ``names`` (catalogue names or object files), in order;
    ``progress`` is called with ``"object ray"`` before each ray."""
    from ijpf_drake.sim.reach import MeasureReach

    records = []
    for name in names:
        def report(label, name=name):
            if progress is not None:
                progress(f"{name} {label}")

        measurement = MeasureReach(name, config=config, options=options, progress=report)
        object_config = dataclasses.replace(config, object_name=name, camera_enabled=True)
        records.append(make_record(measurement, keys=reach_keys(name, object_config),
                                   config=object_config))
    return records


#: The colour of each stop reason in the figures.
_COLOURS = {"max_distance": "tab:green", "tendon_slack": "tab:red", "motor_limit": "tab:orange",
            "no_progress": "tab:purple", "off_ray": "tab:brown", "object_lost": "black"}


def _path_cell(fit: Mapping) -> str:
    if fit["inside_box"]:
        verdict = "inside"
    else:
        verdict = f"out on {fit['worst_axis']} ({fit['worst_side']}) by {fit['worst_mm']:.2f} mm"
    polygon = fit.get("inside_ray_polygon")
    if polygon is not None:
        verdict += (", in ray polygon" if polygon else
                    f", {fit['outside_ray_polygon_mm']:.2f} mm outside ray polygon")
    return f"{fit['path']}: {verdict}"


def format_tables(records: Sequence[Mapping], *, command: str | None = None) -> str:
    """The Markdown tables of ``records``: the boxes and paper paths, every ray, and
    the settled grasps."""
    from ijpf_drake.experiments.common import markdown_table

    lines = []
    if command:
        lines += ["```", command, "```", ""]
    rows = []
    for record in records:
        box_min, box_max = record["box_min_mm"], record["box_max_mm"]
        extents = ["–"] * 3 if box_min is None else [
            f"{low:+.2f} .. {high:+.2f}" for low, high in zip(box_min, box_max)]
        contains = record["contains_paper_path"]
        paths = "; ".join(_path_cell(fit) for fit in record["paper_paths"]) or "–"
        rows.append([record["object"], *extents,
                     "–" if contains is None else ("yes" if contains else "no"), paths,
                     f"{record['sim_seconds']:.0f}", f"{record['wall_seconds']:.0f}"])
    lines.append("Box (mm from the settled POM, camera frame: x right, y down, z forward), "
                 "the paper paths against it, and the time each object took:")
    lines.append("")
    lines.append(markdown_table(["object", "x", "y", "z", "contains paper path", "paper paths",
                                 "sim s", "wall s"], rows))
    labels = []
    for record in records:
        for ray in record["rays"]:
            if ray["ray"] not in labels:
                labels.append(ray["ray"])
    rows = []
    for record in records:
        by_label = {ray["ray"]: ray for ray in record["rays"]}
        rows.append([record["object"]] + [
            f"{by_label[label]['extent_mm']:.2f} {_SHORT[by_label[label]['stop_reason']]}"
            if label in by_label else "–" for label in labels])
    lines += ["", "Extent of each ray (mm) and why it stopped ("
              + ", ".join(f"{short}: {name}" for name, short in _SHORT.items()) + "):", ""]
    lines.append(markdown_table(["object", *labels], rows))
    rows = []
    for record in records:
        rows.append([record["object"], _fixed(record["motor_goals_rad"], 3),
                     _fixed(record["motor_angles_rad"], 3),
                     _fixed(record["motor_margin_lower_rad"], 3),
                     _fixed(record["motor_margin_upper_rad"], 3),
                     _fixed(record["tendon_tensions_n"], 1)])
    lines += ["", "The settled grasps (motors right, left, thumb; margins to the goal limits):",
              ""]
    lines.append(markdown_table(["object", "goals rad", "angles rad", "above lower rad",
                                 "below upper rad", "tensions N"], rows))
    return "\n".join(lines) + "\n"


def _fixed(values, digits: int) -> str:
    return " ".join(f"{value:.{digits}f}" for value in values)


def page_body(records: Sequence[Mapping]) -> str:
    """The results page's body: how the reach is measured, then the tables."""
    options = records[0]["options"] if records else {}
    text = [
        "Each object's grasp is settled as a run settles it, then driven from the settled "
        "POM along ten rays of the camera frame (±x, ±y, ±z and the four diagonals of the "
        "writing plane, xy) with the plant's own central-difference Jacobian "
        f"(±{options.get('jacobian_step', 0):g} rad, held {options.get('jacobian_hold', 0):g} s), "
        f"{options.get('step_mm', 0):g} mm at a time, each step held "
        f"{options.get('hold_time', 0):g} s, until a tendon goes slack (below "
        f"{options.get('slack_tension', 0):g} N), a motor goal would pass its limit, the POM "
        f"stops progressing or strays more than {options.get('off_ray_mm', 0):g} mm off the "
        f"ray, the object is lost, or {options.get('max_mm', 0):g} mm is reached "
        "(`ijpf_drake/sim/reach.py`). The box spans the six axis rays' extents "
        "(`ijpf_drake/core/reach.py`); the diagonals give the ray polygon of the writing "
        "plane, a tighter check of the corners. A paper path is built as its run builds it "
        "and lies in the box when every waypoint does; its waypoints are offsets from the POM "
        "where control starts, after exploration, which may differ from the settled POM by up "
        "to about 1 mm. An extent of "
        f"{options.get('max_mm', 0):g} mm means at least that much.",
        "",
        format_tables(records),
    ]
    return "\n".join(text)


def draw_record(axes_plane, axes_side, record: Mapping) -> None:
    """The box (dashed), the rays' extents (dots coloured by stop reason), the ray
    polygon (dotted, writing plane only) and the paper paths of ``record``, in the
    writing plane (``axes_plane``) and in the plane of its second axis and the one out
    of it (``axes_side``)."""
    plane = record["options"]["plane"]
    first, second = core_reach.PLANES[plane]
    out = 3 - first - second
    colours = _COLOURS
    for axes, (a, b) in ((axes_plane, (first, second)), (axes_side, (second, out))):
        if axes is None:
            continue
        box_min, box_max = record["box_min_mm"], record["box_max_mm"]
        if box_min is not None:
            axes.add_patch(_rectangle(box_min, box_max, a, b))
        for ray in record["rays"]:
            end = np.asarray(ray["direction"]) * ray["extent_mm"]
            if abs(end[a]) + abs(end[b]) < 1e-12 and ray["extent_mm"] > 0:
                continue  # a ray along the axis out of this view
            axes.plot([0.0, end[a]], [0.0, end[b]], "-", color="0.75", linewidth=0.8)
            axes.plot(end[a], end[b], "o", markersize=4, color=colours[ray["stop_reason"]])
        extents = {ray["ray"]: ray["extent_mm"] for ray in record["rays"]}
        if axes is axes_plane and all(label in extents for label in core_reach.ray_directions(plane)):
            polygon = core_reach.ray_polygon(extents, plane)
            closed = np.vstack([polygon, polygon[:1]])
            axes.plot(closed[:, 0], closed[:, 1], ":", color="tab:blue", linewidth=0.8)
        for path, _, waypoints in paper_paths(record["object"]):
            mm = 1e3 * waypoints
            axes.plot(mm[:, a], mm[:, b], ".-", linewidth=0.8, markersize=2, label=path)
        axes.plot(0.0, 0.0, "k+", markersize=8)
        axes.set_aspect("equal", adjustable="datalim")
        axes.set_xlabel(f"{core_reach.AXES[a]} (mm)")
        axes.set_ylabel(f"{core_reach.AXES[b]} (mm)")
        if core_reach.AXES[b] == "y":
            axes.invert_yaxis()  # image y points down: the path as the camera sees it
        axes.grid(True, linewidth=0.3)
    if axes_plane is not None:
        axes_plane.set_title(f"{record['object']} ({plane})", fontsize=9)
        if record["paper_paths"]:
            axes_plane.legend(fontsize=6, loc="upper right")
    if axes_side is not None:
        axes_side.set_title(f"{record['object']} (side: {core_reach.AXES[second]}"
                            f"{core_reach.AXES[out]})", fontsize=9)


def _rectangle(box_min, box_max, a: int, b: int):
    from matplotlib.patches import Rectangle

    return Rectangle((box_min[a], box_min[b]), box_max[a] - box_min[a], box_max[b] - box_min[b],
                     fill=False, linestyle="--", edgecolor="tab:blue", linewidth=1.0)


#: The fixed captions of the figures (``write_figures``).
CAPTION_ALL = ("Each object's reach box (dashed), its rays' extents coloured by why they "
               "stopped, its ray polygon (dotted) and its paper paths, in the writing plane and "
               "from the side.")


def figure_captions(figures: Sequence[Path], records: Sequence[Mapping]) -> list:
    """``(figure, caption)`` of the files :func:`write_figures` wrote, for the page."""
    names = {f"reach_{_safe(record['object'])}.png": record["object"] for record in records}
    result = []
    for path in figures:
        path = Path(path)
        if path.name in names:
            result.append((path, f"{names[path.name]}: its reach box (dashed), its rays' "
                                 "extents, its ray polygon (dotted) and its paper paths."))
        else:
            result.append((path, CAPTION_ALL))
    return result


def write_figures(records: Sequence[Mapping], target) -> list[Path]:
    """Writes the figure of ``records``: to ``target`` when it ends in ``.png`` (all
    objects in one figure), else into the folder ``target``: ``reach.png`` (all) and
    ``reach_<object>.png`` (one each). Returns the files written."""
    from ijpf_drake.experiments.common import pyplot

    plt = pyplot()
    target = Path(target)
    single = target.suffix.lower() == ".png"
    folder = target.parent if single else target
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    columns = min(2, max(1, len(records)))
    rows = max(1, (len(records) + columns - 1) // columns)
    figure, axes = plt.subplots(rows, 2 * columns, figsize=(4.0 * columns * 2 / 1.6, 3.2 * rows),
                                squeeze=False)
    for index in range(rows * columns):
        row, column = divmod(index, columns)
        plane_axes, side_axes = axes[row, 2 * column], axes[row, 2 * column + 1]
        if index < len(records):
            draw_record(plane_axes, side_axes, records[index])
        else:
            plane_axes.axis("off")
            side_axes.axis("off")
    _legend(figure)
    figure.tight_layout(rect=(0, 0.03, 1, 1))
    path = target if single else folder / "reach.png"
    figure.savefig(path, dpi=110)
    plt.close(figure)
    written.append(path)
    if not single:
        for record in records:
            figure, (plane_axes, side_axes) = plt.subplots(1, 2, figsize=(8.0, 3.6))
            draw_record(plane_axes, side_axes, record)
            _legend(figure)
            figure.tight_layout(rect=(0, 0.06, 1, 1))
            path = folder / f"reach_{_safe(record['object'])}.png"
            figure.savefig(path, dpi=110)
            plt.close(figure)
            written.append(path)
    return written


def _legend(figure) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="o", linestyle="", color=colour, label=reason)
               for reason, colour in _COLOURS.items()]
    figure.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7,
                  frameon=False)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name)


def _scenario_record(scenario, table: Mapping, table_name: str):
    """``(object name, record or None, why it is None)`` of a simulated scenario."""
    from ijpf_drake.sim.objects import get_object

    station = scenario.station
    name = get_object(station.object_name).name
    record, why = core_reach.lookup(table, object_name=name,
                                    keys=reach_keys(station.object_name, station),
                                    table_name=table_name)
    return name, record, why


def scenario_path_fit(scenario, table: Mapping, *, table_name: str = "the reach table",
                      clearance_mm: float = core_reach.FIT_CLEARANCE_MM):
    """The path of a simulated ``scenario`` fitted to ``table``'s record of its
    object (:func:`ijpf_drake.core.reach.fit_path`: the largest size, and the
    shift in the writing plane, that keeps every waypoint ``clearance_mm`` inside
    the reach); ``(fit, message)``. ``fit`` is None, and ``message`` says why,
    when the reach is unknown or no size fits; for a hardware scenario both are
    None."""
    from ijpf_drake.core.paths import make_path
    from ijpf_drake.scenario import station_name

    if station_name(scenario) != "simulation":
        return None, None
    config = scenario.path
    name, record, why = _scenario_record(scenario, table, table_name)
    if record is None:
        return None, (f"the reach of {name!r} is unknown ({why}); path {config.name!r} "
                      "runs as asked")

    def waypoints_mm(size_mm, offset_mm):
        return 1e3 * make_path(config.name, size=1e-3 * size_mm, spacing=config.spacing,
                               plane=config.plane, offset=1e-3 * np.asarray(offset_mm),
                               anchor=config.anchor)

    extents = {ray["ray"]: ray["extent_mm"] for ray in record.get("rays", [])} or None
    plane = record.get("options", {}).get("plane", config.plane)
    if plane != config.plane:
        return None, (f"the reach of {name!r} was measured in the {plane} plane, path "
                      f"{config.name!r} is in {config.plane}; it runs as asked")
    fit = core_reach.fit_path(config.name, waypoints_mm, size_mm=1e3 * config.size,
                              offset_mm=1e3 * np.asarray(config.offset, dtype=float),
                              box_min_mm=record["box_min_mm"], box_max_mm=record["box_max_mm"],
                              extents=extents, plane=plane, clearance_mm=clearance_mm)
    if fit is None:
        return None, (f"path {config.name!r} fits the reach of {name!r} ({table_name}) at no "
                      f"size down to {core_reach.FIT_MIN_SIZE_MM:g} mm with "
                      f"{clearance_mm:g} mm of clearance; it runs as asked")
    return fit, f"{fit.describe(name)} ({table_name})"


def fit_overrides(fit: core_reach.PathFit) -> dict:
    """The scenario overrides (YAML schema, metres) that write a fitted path."""
    return {"path": {"size": 1e-3 * fit.size_mm,
                     "offset": [1e-3 * value for value in fit.offset_mm]}}


def scenario_verdicts(scenario, table: Mapping, *,
                      table_name: str = "the reach table") -> list[core_reach.ReachVerdict]:
    """The path of a simulated ``scenario`` against ``table``'s record of its object
    (module doc): one verdict, or none for a hardware scenario."""
    from ijpf_drake.diagram import ApplyPathConfig
    from ijpf_drake.scenario import station_name

    if station_name(scenario) != "simulation":
        return []
    name, record, why = _scenario_record(scenario, table, table_name)
    return [core_reach.judge_path(record, object_name=name, path_name=scenario.path.name,
                                  waypoints_m=ApplyPathConfig(scenario), why_unknown=why,
                                  table_name=table_name)]
