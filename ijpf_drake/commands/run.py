"""``ijpf run``: build and run a scenario's Diagram: grasp, self-identify, write the path.

Usage::

    ijpf run diagrams/simulation.yaml                       # the file's first scenario
    ijpf run --scenario_file diagrams/simulation.yaml --scenario_name write_I_cuboid_truth \\
        --scenario_text '{random_seed: 3}' --out out/cuboid
    ijpf run diagrams/simulation.yaml --list                # the file's scenario names

The scenario is loaded and validated (:func:`ijpf_drake.scenario.ValidateScenario`)
before anything is built, so a bad name, field or value ends the command at once
with one line and exit status 2. A simulated scenario's path is then checked
against its object's reach (:mod:`ijpf_drake.commands._reach_check`: one warning
line on stderr when it leaves the reach box or the reach is unknown; with
``--strict`` exit status 2 instead; hardware scenarios are not checked); with
``--fit_reach`` the path is first fitted to that reach (its size and its place
in the writing plane, one note line on stderr). The
run itself is :func:`ijpf_drake.run.run`; its summary's headline numbers are printed as strict JSON, the files it wrote and any
fault to stderr. Exit status 0 done, 1 ran but did not complete, 3 fault.
"""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import (
    UsageError,
    add_scenario_arguments,
    arguments_checked,
    checking,
    load_scenario_from_args,
    scenario_file_from_args,
)
from ijpf_drake.commands._reach_check import add_reach_arguments, check_scenarios, fit_scenarios
from ijpf_drake.core.records import dumps_strict

#: The summary keys ``ijpf run`` prints.
HEADLINE_KEYS = (
    "converged", "iterations", "waypoints_reached", "waypoints_total",
    "waypoint_error_mm_mean", "waypoint_error_mm_std", "step_error_mm_mean",
    "sim_seconds", "wall_seconds")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--out", default=None,
                        help="output folder (default: out/SCENARIO_NAME)")
    parser.add_argument("--meshcat", action="store_true", help="visualise in Meshcat")
    parser.add_argument("--no_replay", action="store_true",
                        help="do not write replay.html (the run's Meshcat recording)")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")
    parser.add_argument("--list", action="store_true", help="list the file's scenarios")
    add_reach_arguments(parser)


def run_cli(args: argparse.Namespace) -> int:
    if args.list:
        from ijpf_drake.scenario import scenario_names

        with checking():
            filename = scenario_file_from_args(args)
            if filename is None:
                raise UsageError("--list needs a scenario file")
            print("\n".join(scenario_names(filename)))
        return 0
    name, scenario = load_scenario_from_args(args)
    with checking():
        (scenario,), _ = fit_scenarios([scenario], args, prog="ijpf run")
        check_scenarios([scenario], args, prog="ijpf run")
    arguments_checked()
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    from ijpf_drake.run import run

    out = args.out or f"out/{name}"
    result = run(scenario=scenario, out_dir=out, meshcat=meshcat,
                 progress=not args.no_progress, replay=not args.no_replay)
    summary = result.summary
    print(dumps_strict({key: summary.get(key) for key in HEADLINE_KEYS}, indent=2))
    return ReportRun(result)


def ReportRun(result, stream=None) -> int:
    """Print a run's fault and torque lines and the files written; return
    :func:`ijpf_drake.run.exit_code` (0 done, 1 not complete, 3 fault)."""
    stream = sys.stderr if stream is None else stream
    summary = result.summary
    if summary.get("fault"):
        print(f"ijpf run: FAULT ({summary.get('fault_kind')}): {summary['fault']}", file=stream)
    torque_on = summary.get("torque_on_at_exit") or []
    if torque_on:
        port = (summary.get("fault_detail") or {}).get("port") or "the bus"
        print(f"ijpf run: TORQUE STILL ON for motor id(s) {', '.join(map(str, torque_on))} on "
              f"{port}: the shutdown could not switch it off; switch off the motor power",
              file=stream)
    if summary.get("interrupted"):
        print(f"ijpf run: stopped by {summary['interrupted']}", file=stream)
    if result.out_dir is not None:
        written = [name for name in ("summary.json", "log.npz", "path.png", "replay.html")
                   if (result.out_dir / name).exists()]
        print(f"wrote {', '.join(f'{result.out_dir}/{name}' for name in written)}", file=stream)
    from ijpf_drake.run import exit_code

    return exit_code(summary)
