"""Runs ``ijpf`` command lines in a test and checks how bad input ends."""

import re

from ijpf_drake.cli import main


def BadInput(capsys, argv: list[str], match: str) -> str:
    """Runs ``ijpf argv``; asserts exit status 2 and exactly one stderr line,
    ``ijpf: error: ...``, that matches the regular expression ``match``; returns it."""
    capsys.readouterr()
    assert main(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("ijpf: error: "), lines[0]
    assert re.search(match, lines[0]), (match, lines[0])
    return lines[0]
