"""``ijpf sim grasp``: grasp quality of the simulated Model O, one object or all.

The measurements are :func:`ijpf_drake.sim.grasp_report.MeasureGraspQuality`'s
(its module doc says what each number is); ``--json`` prints them as strict
JSON (:mod:`ijpf_drake.core.records`): one object, or a list for ``--object all``.
"""

from __future__ import annotations

import argparse
import dataclasses

from ijpf_drake.commands import UsageError, add_switch, arguments_checked, checking
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.sim.grasp_report import (
    CheckMeasurementTimes,
    FormatTable,
    MeasureGraspQuality,
    ObjectsToMeasure,
)
from ijpf_drake.sim.model_o_parameters import MODEL_O
from ijpf_drake.sim.objects import OBJECT_NAMES
from ijpf_drake.sim.pom import TagNotInViewError
from ijpf_drake.sim.scene import CheckHandSimulationConfig, HandSimulationConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--object", default="white_cuboid",
                        help=f"one of {', '.join(OBJECT_NAMES)}, all, or an object file "
                             "(a .yaml path; format in ijpf_drake/sim/objects.py)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--hold_time", type=float, default=10.0,
                        help="seconds at constant goals for drift and holding (default 10)")
    parser.add_argument("--step", type=float, default=0.02,
                        help="motor step for the Jacobian (rad, default 0.02)")
    parser.add_argument("--step_time", type=float, default=0.4,
                        help="seconds each step and each return is held (default 0.4); "
                             "settling time and return error are measured within it")
    add_plant_arguments(parser)


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    """The plant options shared by the ``ijpf sim`` commands: ``--time_step``,
    ``--contact_model``, ``--pad_stiction`` / ``--no_pad_stiction`` and
    ``--grasp_tensions`` (read back by :func:`plant_config_from_arguments`)."""
    defaults = HandSimulationConfig()
    parser.add_argument("--time_step", type=float, default=defaults.time_step,
                        help=f"plant time step (s, default {defaults.time_step})")
    parser.add_argument("--contact_model", default=defaults.contact_model,
                        help=f"plant contact model (default {defaults.contact_model})")
    add_switch(parser, "pad_stiction", default=defaults.pad_stiction,
               help="the stiction contact model: stiction springs between the pads and the "
                    "object once the grasp has settled, and SAP's relaxation time "
                    f"{MODEL_O.contact.stiction_relaxation_time:g} s (ijpf_drake.sim.stiction; "
                    "--no_pad_stiction leaves SAP's regularised friction alone)")
    parser.add_argument("--grasp_tensions", type=float, nargs=3, metavar=("RIGHT", "LEFT", "THUMB"),
                        default=list(defaults.grasp_tensions),
                        help="tendon tensions the fingers close to (N; the thumb's goal "
                             "centres the object instead, its entry is not used; default "
                             f"{' '.join(f'{t:g}' for t in defaults.grasp_tensions)})")


def plant_config_from_arguments(args: argparse.Namespace) -> HandSimulationConfig:
    """The checked :class:`HandSimulationConfig` of :func:`add_plant_arguments`' options.

    Raises:
        UsageError: a value that ``CheckHandSimulationConfig`` refuses.
    """
    config = HandSimulationConfig(time_step=args.time_step, contact_model=args.contact_model,
                                  pad_stiction=args.pad_stiction,
                                  grasp_tensions=list(args.grasp_tensions))
    with checking():
        CheckHandSimulationConfig(config)
    return config


def run_cli(args: argparse.Namespace) -> int:
    """Runs the report; returns 0."""
    config = plant_config_from_arguments(args)
    with checking():
        names = ObjectsToMeasure(args.object)
        CheckMeasurementTimes(hold_time=args.hold_time, step=args.step,
                              step_time=args.step_time)
    arguments_checked()
    try:
        results = [MeasureGraspQuality(name, config=config, hold_time=args.hold_time,
                                       step=args.step, step_time=args.step_time)
                   for name in names]
    except TagNotInViewError as error:
        # An object file whose tag the camera cannot see at the settled grasp: bad
        # input, though it shows only once the object is grasped.
        raise UsageError(str(error)) from None
    if args.json:
        payload = [dataclasses.asdict(r) for r in results]
        print(dumps_strict(payload if args.object == "all" else payload[0], indent=2))
    else:
        print(FormatTable(results))
    return 0
