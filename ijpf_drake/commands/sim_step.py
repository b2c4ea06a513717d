"""``ijpf sim step``: the time course of one motor step of the simulated grasp.

What is sampled, and when, is :func:`ijpf_drake.sim.step_trace.TraceMotorStep`'s
(its module doc); ``--json`` prints the trace as strict JSON.
"""

from __future__ import annotations

import argparse
import dataclasses

from ijpf_drake.commands import UsageError, arguments_checked, checking
from ijpf_drake.commands.sim_grasp import add_plant_arguments, plant_config_from_arguments
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.sim.objects import OBJECT_NAMES
from ijpf_drake.sim.step_trace import CheckStepOptions, FormatTrace, TraceMotorStep


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--object", default="yellow_cylinder",
                        help=f"one of {', '.join(OBJECT_NAMES)}")
    parser.add_argument("--motor", default="thumb", help="right, left or thumb (default thumb)")
    parser.add_argument("--step", type=float, default=0.02,
                        help="goal step (rad, default 0.02)")
    parser.add_argument("--duration", type=float, default=1.6,
                        help="seconds the step is held, and then the return (default 1.6)")
    parser.add_argument("--settle", type=float, default=1.0,
                        help="seconds at the settled goals before the step (default 1)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    add_plant_arguments(parser)


def run_cli(args: argparse.Namespace) -> int:
    """Runs the trace; returns 0."""
    if args.object not in OBJECT_NAMES:
        raise UsageError(f"unknown object {args.object!r}; expected one of {list(OBJECT_NAMES)}")
    config = plant_config_from_arguments(args)
    with checking():
        CheckStepOptions(motor=args.motor, step=args.step, duration=args.duration,
                         settle=args.settle)
    arguments_checked()
    trace = TraceMotorStep(args.object, motor=args.motor, step=args.step,
                           duration=args.duration, settle=args.settle, config=config)
    print(dumps_strict(dataclasses.asdict(trace), indent=2) if args.json else FormatTrace(trace))
    return 0
