"""Runs one ``ijpf`` command's module on a command line and checks that it refuses it."""

import argparse
import importlib

import pytest

from ijpf_drake.cli import COMMANDS


def Refuses(argv: list[str], match: str) -> str:
    """Asserts that the command of ``argv`` (e.g. ``["bench", "filter", "--repeats", "0"]``)
    raises ValueError matching ``match`` (``ijpf_drake.cli.main`` turns it into one line,
    ``ijpf: error: ...``, and exit status 2); returns the message."""
    length = 2 if tuple(argv[:2]) in COMMANDS else 1
    module = importlib.import_module(COMMANDS[tuple(argv[:length])][0])
    parser = argparse.ArgumentParser(prog="ijpf " + " ".join(argv[:length]))
    module.add_arguments(parser)
    with pytest.raises(ValueError, match=match) as raised:
        module.run_cli(parser.parse_args(argv[length:]))
    message = str(raised.value)
    assert "\n" not in message, message
    return message
