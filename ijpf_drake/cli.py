"""The ``ijpf`` command.

Usage::

    ijpf COMMAND [options]          # ijpf COMMAND --help for its options
    ijpf --debug COMMAND [options]  # bad input also prints its traceback (or IJPF_DEBUG=1)

Each subcommand lives in its own module of :mod:`ijpf_drake.commands`, imported
only when it runs (so that ``ijpf bench filter`` does not pay for importing
Drake). A module registered in :data:`COMMANDS` provides two functions::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run_cli(args: argparse.Namespace) -> int: ...

and a one-line ``__doc__``.

Exit status (:data:`EXIT_CODES`, also listed by ``ijpf --help``):

- 0 done;
- 1 ran but did not complete (not converged, path not finished, a motor
  that did not answer);
- 2 bad input;
- 3 fault (a hardware error, a dropped object, an error raised while running).

Bad input prints one line, ``ijpf: error: MESSAGE``, on stderr and exits 2,
with no traceback: an option argparse refuses (every subcommand's parser is
an :class:`ArgumentParser`, whose ``error()`` does this), a
:class:`~ijpf_drake.commands.UsageError` raised anywhere, and a
``ValueError``, ``FileNotFoundError`` or pydrake YAML error raised while the
command checks its arguments and scenario, i.e. before it calls
:func:`~ijpf_drake.commands.arguments_checked`. An error after that is a
fault of the run, not bad input: its traceback is printed and the exit status
is 3.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from ijpf_drake import commands

EXIT_DONE = 0
EXIT_NOT_COMPLETE = 1
EXIT_BAD_INPUT = 2
EXIT_FAULT = 3

EXIT_CODES = {
    EXIT_DONE: "done",
    EXIT_NOT_COMPLETE: "ran but did not complete (not converged, path not finished)",
    EXIT_BAD_INPUT: "bad input (one line: ijpf: error: ...)",
    EXIT_FAULT: "fault (hardware error, dropped object, an error while running)",
}

# (group, command) or (command,) -> (module, one-line help).
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("run",): (
        "ijpf_drake.commands.run",
        "build and run a scenario's Diagram: grasp, self-identify, write the path",
    ),
    ("diagram",): (
        "ijpf_drake.commands.diagram",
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
    ("experiment", "scenarios"): (
        "ijpf_drake.commands.experiment_scenarios",
        "every named scenario of a scenario file, one run each: the scenarios page",
    ),
    ("sim", "grasp"): (
        "ijpf_drake.commands.sim_grasp",
        "grasp quality of the simulated Model O: holding, drift, Jacobian, tag (one object or all)",
    ),
    ("sim", "step"): (
        "ijpf_drake.commands.sim_step",
        "the time course of one motor step of the simulated grasp: POM, motors, tendons, joints",
    ),
    ("sim", "reach"): (
        "ijpf_drake.commands.sim_reach",
        "the reach of a settled grasp: how far its POM can go, every tendon taut (box, rays, plot)",
    ),
    ("prior", "sample"): (
        "ijpf_drake.commands.prior_sample",
        "sample the Model O inverse-Jacobian prior from the plant (chunked, resumable, parallel)",
    ),
    ("prior", "validate"): (
        "ijpf_drake.commands.prior_validate",
        "score a prior against inverse Jacobians measured in the contact simulation",
    ),
    ("bench", "prior"): (
        "ijpf_drake.commands.bench_prior",
        "quasi-static prior-sampling throughput (samples per second)",
    ),
    ("hardware", "check"): (
        "ijpf_drake.commands.hardware_check",
        "ping and read the Dynamixel motors on a serial port",
    ),
    ("hardware", "emulate"): (
        "ijpf_drake.commands.hardware_emulate",
        "serve an emulated Dynamixel bus on a pseudo-terminal (prints its path)",
    ),
    ("hardware", "calibrate"): (
        "ijpf_drake.commands.hardware_calibrate",
        "checkerboard camera calibration, written as a camera_info YAML",
    ),
    ("hardware", "soak"): (
        "ijpf_drake.commands.hardware_soak",
        "the hardware Diagram against an emulated bus with seeded random faults, for S seconds",
    ),
}


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose errors are :class:`~ijpf_drake.commands.UsageError`
    (one line and exit status 2 from :func:`main`) instead of a usage block."""

    def error(self, message: str):
        raise commands.UsageError(f"{self.prog}: {commands.one_line(ValueError(message))}")


def _usage() -> str:
    lines = ["usage: ijpf [--debug] COMMAND [options]   (ijpf COMMAND --help for its options)",
             "", "commands:"]
    for key, (_, summary) in COMMANDS.items():
        lines.append(f"  {' '.join(key):<22} {summary}")
    lines += ["", "exit status:"]
    lines += [f"  {code}  {meaning}" for code, meaning in EXIT_CODES.items()]
    return "\n".join(lines)


def _find(argv: list[str]) -> tuple[tuple[str, ...], list[str]]:
    for length in (2, 1):
        key = tuple(argv[:length])
        if len(key) == length and key in COMMANDS:
            return key, argv[length:]
    raise KeyError(" ".join(argv[:2]))


def _fail(message: str, debug: bool) -> int:
    if debug:
        traceback.print_exc()
    print(f"ijpf: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def main(argv: list[str] | None = None) -> int:
    """Runs one ``ijpf`` command line; returns its exit status (module doc)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("IJPF_DEBUG", "") not in ("", "0")
    while argv and argv[0] == "--debug":
        debug = True
        argv.pop(0)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return EXIT_DONE
    try:
        key, rest = _find(argv)
    except KeyError:
        return _fail(f"unknown command {' '.join(argv[:2])!r}; expected one of "
                     f"{[' '.join(key) for key in COMMANDS]!r} (ijpf --help)", False)
    module_name, summary = COMMANDS[key]
    module = importlib.import_module(module_name)
    parser = ArgumentParser(prog="ijpf " + " ".join(key), description=summary)
    module.add_arguments(parser)
    token = commands.reset_checks()
    try:
        args = parser.parse_args(rest)
        return int(module.run_cli(args) or 0)
    except commands.UsageError as error:
        return _fail(commands.one_line(error), debug)
    except (ValueError, FileNotFoundError, RuntimeError) as error:
        checking = not commands.past_checks()
        if checking and (not isinstance(error, RuntimeError) or commands.is_yaml_error(error)):
            return _fail(commands.one_line(error), debug)
        return _fault(error)
    except Exception as error:  # a bug or a failure while running: never bad input
        return _fault(error)
    finally:
        commands.restore_checks(token)


def _fault(error: BaseException) -> int:
    traceback.print_exc()
    print(f"ijpf: fault: {type(error).__name__}: {commands.one_line(error)}", file=sys.stderr)
    return EXIT_FAULT


if __name__ == "__main__":
    sys.exit(main())
