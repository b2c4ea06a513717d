"""The ``ijpf`` subcommands: one thin module per command, over the library.

A command module (registered in :data:`ijpf_drake.cli.COMMANDS`, named after
its command with underscores: ``ijpf sim grasp`` is
:mod:`ijpf_drake.commands.sim_grasp`) has a one-line ``__doc__`` and two
functions::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run_cli(args: argparse.Namespace) -> int: ...

``run_cli`` checks its arguments, calls the library (``core``, ``sim``,
``hardware``, ``prior_sampling``, ``experiments``: none of them imports
argparse) and returns the exit status: 0 done, 1 ran but did not complete,
2 bad input, 3 fault. Flags follow Drake's style: underscores in every
multi-word flag (``--scenario_file``, ``--no_progress``), booleans as a
``--name`` / ``--no_name`` pair (:func:`add_switch`).

Bad input (:class:`UsageError`) ends the command with one line,
``ijpf: error: MESSAGE``, and exit status 2 (:func:`ijpf_drake.cli.main`).
A command raises it itself, or checks inside :func:`checking`, which turns
the ``ValueError``, ``FileNotFoundError`` and pydrake YAML errors raised
there into it. Once a command has checked its input it calls
:func:`arguments_checked`: an error after that is a fault of the run (its
traceback is printed, exit status 3), never disguised as bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import contextvars
from pathlib import Path


class UsageError(ValueError):
    """Bad input to a command: the message says what was wrong and what was expected."""


_checked = contextvars.ContextVar("ijpf_arguments_checked", default=False)


def arguments_checked() -> None:
    """Marks the end of the current command's checks (see the module doc)."""
    _checked.set(True)


def past_checks() -> bool:
    """Whether the current command has called :func:`arguments_checked`."""
    return _checked.get()


def reset_checks() -> contextvars.Token:
    """Starts a command's checking phase (``cli.main`` calls it for each command and
    hands the token back to :func:`restore_checks` when the command ends)."""
    return _checked.set(False)


def restore_checks(token: contextvars.Token) -> None:
    """Ends the phase that :func:`reset_checks` started."""
    _checked.reset(token)


def is_yaml_error(error: BaseException) -> bool:
    """Whether ``error`` is pydrake's YAML reader refusing a document (unknown or
    missing keys, wrong types): a ``RuntimeError`` whose message says YAML."""
    text = str(error)
    return isinstance(error, RuntimeError) and ("YAML" in text or "yaml" in text)


def one_line(error: BaseException) -> str:
    """The message of ``error`` on one line (whitespace runs become single spaces)."""
    text = str(error.args[0]) if (isinstance(error, KeyError) and error.args) else str(error)
    return " ".join(text.split()) or type(error).__name__


@contextlib.contextmanager
def checking():
    """Within it, ``ValueError``, ``FileNotFoundError`` and pydrake YAML errors are
    bad input: they leave as :class:`UsageError` with the same one-line message."""
    try:
        yield
    except UsageError:
        raise
    except (ValueError, FileNotFoundError) as error:
        raise UsageError(one_line(error)) from error
    except RuntimeError as error:
        if is_yaml_error(error):
            raise UsageError(one_line(error)) from error
        raise


def add_switch(parser, name: str, *, default: bool, help: str) -> None:  # noqa: A002
    """``--NAME`` and ``--no_NAME`` (Drake's underscores, unlike argparse's
    ``BooleanOptionalAction``, which adds ``--no-NAME``), both setting ``NAME``."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(f"--{name}", dest=name, action="store_true", default=default,
                       help=f"{help} (default {'on' if default else 'off'})")
    group.add_argument(f"--no_{name}", dest=name, action="store_false",
                       help=f"the opposite of --{name}")


def _cluster_argument(text: str) -> str:
    from ijpf_drake import cluster

    try:
        cluster.parse_cluster(text)
        cluster.require_distributed()
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _scheduler_argument(text: str) -> str:
    from ijpf_drake import cluster

    if not text.strip():
        raise argparse.ArgumentTypeError("--scheduler needs an address, e.g. tcp://host:8786")
    try:
        cluster.require_distributed()
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text.strip()


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS`` and ``--cluster local:N`` (one or the other), read back by
    :func:`executor_from_args` (:mod:`ijpf_drake.cluster`)."""
    from ijpf_drake.cluster import INSTALL

    group = parser.add_mutually_exclusive_group()
    group.add_argument("--scheduler", type=_scheduler_argument, default=None, metavar="ADDRESS",
                       help="run the chunks on the Dask scheduler at ADDRESS, e.g. "
                            f"tcp://10.0.0.5:8786 (needs {INSTALL})")
    group.add_argument("--cluster", type=_cluster_argument, default=None, metavar="local:N",
                       help="run the chunks on a Dask LocalCluster of N worker processes "
                            f"(needs {INSTALL})")


@contextlib.contextmanager
def executor_from_args(args: argparse.Namespace):
    """:func:`ijpf_drake.cluster.open_executor` of parsed ``--scheduler`` / ``--cluster``:
    a scheduler that cannot be reached is bad input (:class:`UsageError`)."""
    from ijpf_drake import cluster

    try:
        manager = cluster.open_executor(scheduler=getattr(args, "scheduler", None),
                                        cluster=getattr(args, "cluster", None))
        executor = manager.__enter__()
    except ValueError as error:
        raise UsageError(one_line(error)) from None
    try:
        yield executor
    except BaseException as error:
        if not manager.__exit__(type(error), error, error.__traceback__):
            raise
    else:
        manager.__exit__(None, None, None)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """Drake's scenario options: ``--scenario_file``, ``--scenario_name`` (or
    ``--scenario``) and ``--scenario_text``, plus the file as an optional positional
    shorthand (read back by :func:`load_scenario_from_args`)."""
    parser.add_argument("scenario_file_positional", nargs="?", default=None,
                        metavar="SCENARIO_FILE", help="shorthand for --scenario_file")
    parser.add_argument("--scenario_file", default=None,
                        help="a YAML file of named scenarios, e.g. diagrams/simulation.yaml")
    parser.add_argument("--scenario_name", "--scenario", dest="scenario_name", default=None,
                        help="the scenario in the file (default: the first one)")
    parser.add_argument("--scenario_text", default="{}",
                        help="YAML overrides merged on top, e.g. '{random_seed: 3}'")


def scenario_file_from_args(args: argparse.Namespace) -> str | None:
    """The scenario file of :func:`add_scenario_arguments`' options (None: none given).

    Raises:
        UsageError: the positional file and ``--scenario_file`` name different files.
    """
    positional, option = args.scenario_file_positional, args.scenario_file
    if positional is not None and option is not None and positional != option:
        raise UsageError(f"two scenario files, {positional!r} and --scenario_file {option!r}; "
                         "give one")
    return option if option is not None else positional


def load_scenario_from_args(args: argparse.Namespace):
    """``(name, scenario)`` of :func:`add_scenario_arguments`' options, loaded and
    validated (``ijpf_drake.scenario.LoadScenario``); the name is the file's first
    scenario where none is given, ``"default"`` without a file.

    Raises:
        UsageError: a missing file, an unknown scenario name (the message lists the
            file's), YAML that does not match the schema, or an invalid scenario.
    """
    from ijpf_drake.scenario import LoadScenario, scenario_names

    with checking():
        filename = scenario_file_from_args(args)
        name = args.scenario_name
        if filename is not None and name is None:
            if not Path(filename).is_file():
                raise FileNotFoundError(f"scenario file {filename!r} does not exist")
            name = scenario_names(filename)[0]
        if filename is None and name is not None:
            raise UsageError(f"--scenario_name {name!r} needs a --scenario_file to look it up in")
        scenario = LoadScenario(filename=filename, scenario_name=name,
                                scenario_text=args.scenario_text)
    return name or "default", scenario
