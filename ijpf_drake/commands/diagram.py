"""``ijpf diagram``: write the Graphviz picture of a scenario's Diagram (.dot, .svg or .png).

Usage::

    ijpf diagram diagrams/simulation.yaml --out out/diagram.svg --max_depth 2

The scenario options are ``ijpf run``'s; ``.svg`` and ``.png`` need Graphviz's
``dot`` on the path.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
from pathlib import Path

from ijpf_drake.commands import (
    UsageError,
    add_scenario_arguments,
    arguments_checked,
    load_scenario_from_args,
)

SUFFIXES = (".dot", ".svg", ".png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--out", default="out/diagram.svg",
                        help="output file: .dot, .svg or .png (svg/png need Graphviz's dot)")
    parser.add_argument("--max_depth", type=int, default=1,
                        help="how many levels of nested diagrams to expand")


def run_cli(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix not in SUFFIXES:
        raise UsageError(f"--out must end in .dot, .svg or .png, got {str(out)!r}")
    executable = shutil.which("dot")
    if out.suffix != ".dot" and executable is None:
        raise UsageError("Graphviz 'dot' is not installed (apt-get install graphviz); "
                         "write a .dot file instead with --out diagram.dot")
    _, scenario = load_scenario_from_args(args)
    arguments_checked()
    from ijpf_drake.diagram import BuildHandDiagram

    handles = BuildHandDiagram(scenario)
    try:
        dot = handles.diagram.GetGraphvizString(max_depth=args.max_depth)
    finally:
        handles.station.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".dot":
        out.write_text(dot)
    else:
        subprocess.run([executable, f"-T{out.suffix[1:]}", "-o", str(out)], input=dot.encode(),
                       check=True)
    print(out)
    return 0
