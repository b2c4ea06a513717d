"""``ijpf sim reach``: the region of POM positions a settled grasp can reach, one object or all.

Usage::

    ijpf sim reach --object white_cuboid                 # tables: box, rays, settled grasp
    ijpf sim reach --object all --json                   # one record per catalogue object
    ijpf sim reach --object all models/examples/sphere_45mm.yaml --write models/reach.json \\
        --report docs/results/reach.md
    ijpf sim reach --object yellow_cylinder --rays +y,-y --max_mm 4 --plot out/reach.png

How the reach is measured is :mod:`ijpf_drake.sim.reach`'s, the box and the
table :mod:`ijpf_drake.core.reach`'s, and each record's fields
:mod:`ijpf_drake.experiments.reach`'s. ``--json`` prints the records as strict
JSON (one record for one object, a list otherwise); ``--write TABLE`` adds
them to the reach table ``TABLE`` (replacing its records of the same objects),
which ``ijpf run`` and ``ijpf experiment writing`` check their paths against;
``--plot`` draws them; ``--report`` writes the results page with its figures.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from ijpf_drake.commands import UsageError, arguments_checked, checking
from ijpf_drake.commands.sim_grasp import add_plant_arguments, plant_config_from_arguments
from ijpf_drake.core.records import dumps_strict


def _defaults():
    from ijpf_drake.sim.reach import ReachOptions

    return ReachOptions()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    from ijpf_drake.sim.objects import OBJECT_NAMES

    defaults = _defaults()
    parser.add_argument("--object", nargs="+", default=["white_cuboid"], metavar="NAME",
                        help=f"objects: {', '.join(OBJECT_NAMES)}, all (the catalogue), or "
                             "object files (.yaml paths; format in ijpf_drake/sim/objects.py); "
                             "default white_cuboid")
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--plot", default=None, metavar="PATH_OR_DIR",
                        help="draw the reach: a .png file (all objects in one figure) or a "
                             "folder (reach.png and reach_<object>.png)")
    parser.add_argument("--write", default=None, metavar="TABLE",
                        help="add the records to this reach table (JSON), e.g. "
                             "models/reach.json, which ijpf run checks paths against")
    parser.add_argument("--report", default=None, metavar="PATH",
                        help="also write the results page (tables, figures, conditions) here, "
                             "e.g. docs/results/reach.md")
    parser.add_argument("--max_mm", type=float, default=defaults.max_mm,
                        help=f"longest ray (mm, default {defaults.max_mm:g})")
    parser.add_argument("--step_mm", type=float, default=defaults.step_mm,
                        help=f"POM increment per step (mm, default {defaults.step_mm:g})")
    parser.add_argument("--hold_time", type=float, default=defaults.hold_time,
                        help=f"seconds each step is held (default {defaults.hold_time:g})")
    parser.add_argument("--jacobian_step", type=float, default=defaults.jacobian_step,
                        help="motor step of the central-difference Jacobian (rad, default "
                             f"{defaults.jacobian_step:g})")
    parser.add_argument("--jacobian_hold", type=float, default=defaults.jacobian_hold,
                        help="seconds each Jacobian step is held (default "
                             f"{defaults.jacobian_hold:g})")
    parser.add_argument("--relinearise_mm", type=float, default=defaults.relinearise_mm,
                        help="re-linearise after this much progress along a ray (mm, default "
                             f"{defaults.relinearise_mm:g})")
    parser.add_argument("--off_ray_mm", type=float, default=defaults.off_ray_mm,
                        help="how far the POM may stray from the ray (mm, default "
                             f"{defaults.off_ray_mm:g}, the paper's waypoint tolerance)")
    parser.add_argument("--slack_tension", type=float, default=defaults.slack_tension,
                        help="a tendon below this tension is slack (N, default "
                             f"{defaults.slack_tension:g})")
    parser.add_argument("--stall_steps", type=int, default=defaults.stall_steps,
                        help="steps in a row without progress that end a ray (default "
                             f"{defaults.stall_steps})")
    parser.add_argument("--plane", default=defaults.plane, choices=("xy", "xz", "yz"),
                        help=f"the writing plane whose diagonals are driven (default "
                             f"{defaults.plane})")
    parser.add_argument("--rays", default=None,
                        help="comma-separated rays to drive, e.g. +x,-x (default: all ten; the "
                             "box needs the six axis rays)")
    parser.add_argument("--no_progress", action="store_true",
                        help="no line on stderr per object")
    add_plant_arguments(parser)


def _objects(names: list[str]) -> list[str]:
    from ijpf_drake.sim.grasp_report import ObjectsToMeasure

    result = []
    for name in names:
        for item in ObjectsToMeasure(name):
            if item in result:
                raise UsageError(f"--object: {item!r} is named twice in {names}; name each once")
            result.append(item)
    return result


def _options(args: argparse.Namespace):
    from ijpf_drake.core import reach as core_reach
    from ijpf_drake.sim.reach import CheckReachOptions, ReachOptions

    rays = ()
    if args.rays is not None:
        rays = tuple(core_reach.check_ray_labels(
            [label for label in args.rays.split(",") if label.strip()], args.plane))
    options = ReachOptions(max_mm=args.max_mm, step_mm=args.step_mm, hold_time=args.hold_time,
                           jacobian_step=args.jacobian_step, jacobian_hold=args.jacobian_hold,
                           relinearise_mm=args.relinearise_mm, off_ray_mm=args.off_ray_mm,
                           slack_tension=args.slack_tension, stall_steps=args.stall_steps,
                           plane=args.plane, rays=rays)
    CheckReachOptions(options)
    if (args.write or args.report) and rays and not set(core_reach.AXIS_RAYS) <= set(rays):
        raise UsageError(f"--write and --report need the box, i.e. the six axis rays "
                         f"{list(core_reach.AXIS_RAYS)}; --rays {args.rays!r} lacks some")
    return options


def run_cli(args: argparse.Namespace) -> int:
    """Measures, prints, writes; returns 0."""
    from ijpf_drake.core import reach as core_reach
    from ijpf_drake.experiments import common, report
    from ijpf_drake.experiments import reach as study
    from ijpf_drake.sim.pom import TagNotInViewError

    config = plant_config_from_arguments(args)
    with checking():
        names = _objects(args.object)
        options = _options(args)
        table = None
        if args.write and Path(args.write).exists():
            table = core_reach.load_table(args.write)
    arguments_checked()
    command = common.invoked_command()

    def progress(label: str) -> None:
        if not args.no_progress:
            print(f"reach: {label}", file=sys.stderr, flush=True)

    try:
        records = study.measure_objects(names, config=config, options=options,
                                        progress=progress)
    except TagNotInViewError as error:
        raise UsageError(str(error)) from None
    for record in records:
        if not args.no_progress:
            print(f"reach: {record['object']}: {record['sim_seconds']:.1f} s simulated, "
                  f"{record['wall_seconds']:.1f} s wall", file=sys.stderr)
    if args.json:
        several = len(records) > 1 or "all" in args.object
        print(dumps_strict(records if several else records[0], indent=2))
    else:
        print(study.format_tables(records), end="")
    figures = []
    if args.plot:
        figures = study.write_figures(records, args.plot)
        print(f"wrote {', '.join(str(path) for path in figures)}", file=sys.stderr)
    if args.report:
        with tempfile.TemporaryDirectory() as folder:
            if not figures:
                figures = study.write_figures(records, folder)
            page = report.write_page(args.report, title=study.TITLE, command=command,
                                     body=study.page_body(records),
                                     figures=study.figure_captions(figures, records))
        print(f"wrote {page}", file=sys.stderr)
    # The table last: the page's conditions name the checkout as it was when it ran.
    if args.write:
        merged = core_reach.merge_records(table or core_reach.empty_table(), records)
        core_reach.write_table(args.write, merged)
        print(f"wrote {args.write} ({len(merged['records'])} records)", file=sys.stderr)
    return 0
