"""Write the Graphviz picture of a scenario's Diagram (``ijpf diagram``)."""

from __future__ import annotations

import argparse
import shutil
import subprocess
from pathlib import Path

from ijpf_drake.scenario import LoadScenario, scenario_names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario_file")
    parser.add_argument("--scenario", dest="scenario_name", default=None)
    parser.add_argument("--scenario_text", default="{}")
    parser.add_argument("--out", default="out/diagram.svg",
                        help="output file: .dot, .svg or .png (svg/png need Graphviz's dot)")
    parser.add_argument("--max-depth", type=int, default=1,
                        help="how many levels of nested diagrams to expand")


def run_cli(args: argparse.Namespace) -> int:
    from ijpf_drake.diagram import BuildHandDiagram

    name = args.scenario_name or scenario_names(args.scenario_file)[0]
    scenario = LoadScenario(filename=args.scenario_file, scenario_name=name,
                            scenario_text=args.scenario_text)
    handles = BuildHandDiagram(scenario)
    dot = handles.diagram.GetGraphvizString(max_depth=args.max_depth)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".dot":
        out.write_text(dot)
    elif out.suffix in (".svg", ".png"):
        executable = shutil.which("dot")
        if executable is None:
            raise SystemExit("Graphviz 'dot' is not installed (apt-get install graphviz); "
                             "write a .dot file instead with --out diagram.dot")
        subprocess.run([executable, f"-T{out.suffix[1:]}", "-o", str(out)], input=dot.encode(),
                       check=True)
    else:
        raise SystemExit(f"--out must end in .dot, .svg or .png, got {str(out)!r}")
    handles.station.close()
    print(out)
    return 0
