"""The ``ijpf`` command.

Each subcommand lives in its own module, imported only when it runs (so that
``ijpf bench filter`` does not pay for importing Drake). A module registered
in :data:`COMMANDS` provides two functions::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run_cli(args: argparse.Namespace) -> int: ...

and a one-line ``__doc__`` summary used by ``ijpf --help``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (group, command) or (command,) -> (module, one-line help).
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("run",): (
        "ijpf_drake.experiments.run_command",
        "build and run a scenario's Diagram: grasp, self-identify, write the path",
    ),
    ("diagram",): (
        "ijpf_drake.experiments.diagram_command",
        "write the Graphviz picture of a scenario's Diagram",
    ),
    ("bench", "filter"): (
        "ijpf_drake.commands.bench_filter",
        "particle-filter iterations per second against a filterpy reference",
    ),
    ("bench", "identification"): (
        "ijpf_drake.commands.bench_identification",
        "every estimator against the exact posterior on 240 synthetic stress problems",
    ),
    ("experiment", "writing"): (
        "ijpf_drake.commands.experiment_writing",
        "the paper's writing tests in simulation: Table II, waypoint error, iterations, Fig. 4/5",
    ),
    ("experiment", "convergence"): (
        "ijpf_drake.commands.experiment_convergence",
        "particle filter against Broyden, RLS and Kalman on the same grasps",
    ),
    ("experiment", "residuals"): (
        "ijpf_drake.commands.experiment_residuals",
        "exploratory moves against the central-difference and secant Jacobians: residuals, bias, "
        "history",
    ),
    ("experiment", "identification"): (
        "ijpf_drake.commands.experiment_identification",
        "every estimator on recorded exploration of the simulated hand, against both truths",
    ),
    ("experiment", "frequency"): (
        "ijpf_drake.commands.experiment_frequency",
        "the paper's Table III: filter iterations per second, CPU and GPU",
    ),
    ("sim", "grasp"): (
        "ijpf_drake.sim.grasp_report",
        "grasp quality of the simulated Model O: holding, drift, Jacobian, tag (one object or all)",
    ),
    ("sim", "step"): (
        "ijpf_drake.sim.step_trace",
        "the time course of one motor step of the simulated grasp: POM, motors, tendons, joints",
    ),
    ("prior", "sample"): (
        "ijpf_drake.prior_sampling.sample_cli",
        "sample the Model O inverse-Jacobian prior from the plant (chunked, resumable, parallel)",
    ),
    ("prior", "validate"): (
        "ijpf_drake.prior_sampling.validate_cli",
        "score a prior against inverse Jacobians measured in the contact simulation",
    ),
    ("bench", "prior"): (
        "ijpf_drake.commands.bench_prior",
        "quasi-static prior-sampling throughput (samples per second)",
    ),
    ("hardware", "check"): (
        "ijpf_drake.hardware.check",
        "ping and read the Dynamixel motors on a serial port",
    ),
    ("hardware", "emulate"): (
        "ijpf_drake.hardware.emulate",
        "serve an emulated Dynamixel bus on a pseudo-terminal (prints its path)",
    ),
    ("hardware", "calibrate"): (
        "ijpf_drake.hardware.calibrate",
        "checkerboard camera calibration, written as a camera_info YAML",
    ),
    ("hardware", "soak"): (
        "ijpf_drake.hardware.soak",
        "the hardware Diagram against an emulated bus with seeded random faults, for S seconds",
    ),
}


def _usage() -> str:
    lines = ["usage: ijpf COMMAND [options]   (ijpf COMMAND --help for its options)", "", "commands:"]
    for key, (_, summary) in COMMANDS.items():
        lines.append(f"  {' '.join(key):<22} {summary}")
    return "\n".join(lines)


def _find(argv: list[str]) -> tuple[tuple[str, ...], list[str]]:
    for length in (2, 1):
        key = tuple(argv[:length])
        if len(key) == length and key in COMMANDS:
            return key, argv[length:]
    raise KeyError(" ".join(argv[:2]))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    try:
        key, rest = _find(argv)
    except KeyError:
        print(f"ijpf: unknown command {' '.join(argv[:2])!r}\n", file=sys.stderr)
        print(_usage(), file=sys.stderr)
        return 2
    module_name, summary = COMMANDS[key]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog="ijpf " + " ".join(key), description=summary)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    return int(module.run_cli(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
