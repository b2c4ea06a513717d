"""Results pages: the complete Markdown page of one experiment or benchmark.

Every ``ijpf experiment ...`` and ``ijpf bench ...`` command takes
``--report PATH`` and writes its page there, so refreshing a page is one
command and nothing in it is written by hand::

    ijpf experiment writing --seeds 3 --report docs/results/writing.md

or from Python::

    from ijpf_drake.experiments import report
    report.write_page("docs/results/writing.md", title="Writing experiments",
                      command="ijpf experiment writing --seeds 3", body=results.tables,
                      figures=[(results.out / "figures" / "writing.png", "Every pair.")])

A page (:func:`format_page`) has, in this order: the title; a conditions
table (:func:`conditions`: the command line as run, the git commit, marked
when the checkout has uncommitted changes, the UTC date, the machine's CPU,
cores, OS, Python and Drake versions, and :func:`hand_parameters_hash`, a hash
of the simulated hand's parameters); the body (the command's tables, as it
also writes them to ``tables.md``); and the figures, each with the fixed
one-line caption the command gives it. :func:`write_page` copies each figure
to ``figures/<page name>/`` next to the page and links it relative to the
page, so a page and its figures move together. Apart from the date and the
commit, the page depends only on what the command computed.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import platform
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

#: The repository this package was loaded from (a git checkout, or not).
_REPOSITORY = Path(__file__).resolve().parents[2]


def hand_parameters_hash() -> str:
    """The first 12 hex digits of the sha256 of the simulated hand's parameters.

    The values of :data:`ijpf_drake.sim.model_o_parameters.MODEL_O` (every
    field of the frozen dataclasses, nested ones included), written as JSON
    with sorted keys, so the hash changes exactly when a number of the hand
    does.
    """
    from ijpf_drake.sim.model_o_parameters import MODEL_O

    text = json.dumps(dataclasses.asdict(MODEL_O), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _git(*arguments: str) -> str:
    result = subprocess.run(["git", "-C", str(_REPOSITORY), *arguments], capture_output=True,
                            text=True, timeout=30, check=True)
    return result.stdout.strip()


def git_commit(*, ignore: Sequence[Path] = ()) -> str:
    """The checkout's short commit hash, with ``" (uncommitted changes)"`` where a
    tracked file differs from it; ``"unknown (not a git checkout)"`` outside one.

    ``ignore``: folders whose changes do not count (the results pages being
    written: a page refreshed a moment ago does not change the next page's
    numbers).
    """
    try:
        commit = _git("rev-parse", "--short", "HEAD")
        excluded = []
        for folder in ignore:
            try:
                relative = Path(folder).resolve().relative_to(_REPOSITORY)
            except ValueError:
                continue  # outside the checkout: git does not see it anyway
            excluded.append(f":(exclude){relative.as_posix()}")
        changes = _git("status", "--porcelain", "--untracked-files=no", "--", ".", *excluded)
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return commit + (" (uncommitted changes)" if changes else "")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _version(distribution: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "not installed"


def conditions(command: str, *, ignore: Sequence[Path] = ()) -> list[tuple[str, str]]:
    """The rows of a page's conditions table, ``(name, value)`` in page order."""
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return [
        ("command", f"`{command}`"),
        ("commit", git_commit(ignore=ignore)),
        ("date", date),
        ("CPU", f"{_cpu_model()}, {os.cpu_count()} logical cores"),
        ("OS", platform.platform()),
        ("Python", platform.python_version()),
        ("Drake", _version("drake")),
        ("hand parameters", f"sha256 `{hand_parameters_hash()}` "
                            "(`ijpf_drake/sim/model_o_parameters.py`)"),
    ]


def _check_line(name: str, text: str) -> str:
    if not isinstance(text, str) or not text.strip() or "\n" in text:
        raise ValueError(f"a page's {name} must be one non-empty line, got {text!r}")
    return text.strip()


def format_page(*, title: str, rows: Sequence[tuple[str, str]], body: str,
                figures: Sequence[tuple[str, str]] = ()) -> str:
    """The Markdown of a page: title, conditions ``rows``, ``body``, ``figures``.

    ``figures``: ``(link relative to the page, one-line caption)``. The same
    arguments give the same page.

    Raises:
        ValueError: an empty or multi-line title, caption or condition.
    """
    title = _check_line("title", title)
    lines = [f"# {title}", "",
             "<!-- Generated by the command in the table below: rerun it to refresh this "
             "page, do not edit it. -->", "",
             "| condition | value |", "| --- | --- |"]
    for name, value in rows:
        lines.append(f"| {_check_line('condition name', name)} | "
                     f"{_check_line('condition ' + repr(name), value).replace('|', '/')} |")
    body = body.strip("\n")
    if body:
        lines += ["", body]
    if figures:
        lines += ["", "## Figures"]
        for link, caption in figures:
            caption = _check_line("caption", caption)
            lines += ["", f"![{caption}]({link})", "", caption]
    return "\n".join(lines) + "\n"


def write_page(path, *, title: str, command: str, body: str,
               figures: Sequence[tuple[Path, str]] = ()) -> Path:
    """Writes the page of ``command`` to ``path`` and copies its figures next to it.

    Args:
        path: the Markdown file, e.g. ``docs/results/writing.md``.
        title: the page's title (one line).
        command: the command line as run (the first condition).
        body: the command's tables (Markdown).
        figures: ``(PNG file, one-line caption)``; each is copied to
            ``figures/<page stem>/`` beside the page.

    Returns:
        ``path``.

    Raises:
        FileNotFoundError: a figure that is not there.
        ValueError: see :func:`format_page`.
    """
    path = Path(path)
    folder = path.parent / "figures" / path.stem
    figures = [(Path(source), caption) for source, caption in figures]
    for source, _ in figures:
        if not source.is_file():
            raise FileNotFoundError(f"figure {str(source)!r} of the page {str(path)!r} is not "
                                    "there")
    rows = conditions(command, ignore=[path.parent])
    links = [(f"figures/{path.stem}/{source.name}", caption) for source, caption in figures]
    text = format_page(title=title, rows=rows, body=body, figures=links)
    if figures:
        folder.mkdir(parents=True, exist_ok=True)
        for source, _ in figures:
            if source.resolve() != (folder / source.name).resolve():
                shutil.copyfile(source, folder / source.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
