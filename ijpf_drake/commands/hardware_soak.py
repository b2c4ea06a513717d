"""``ijpf hardware soak``: the hardware Diagram against an emulated bus with seeded faults.

The episodes and the checks are :mod:`ijpf_drake.hardware.soak`'s. The result
is printed (a table, or ``--json``: one strict JSON object) and written to
``OUT/soak.json``. Exit status 0 when every check held, else 1.
"""

from __future__ import annotations

import argparse
import sys

from ijpf_drake.commands import arguments_checked, checking
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.hardware.soak import CheckSoakOptions, Soak


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, required=True, help="wall-clock seconds")
    parser.add_argument("--seed", type=int, default=0, help="seed of the faults and episodes")
    parser.add_argument("--protocol", type=int, choices=(1, 2), default=2, help="default 2")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--out", default=None, help="output folder (default: out/soak_seed{SEED}_p{PROTOCOL})"
    )
    parser.add_argument(
        "--scenario_file", default="diagrams/hardware.yaml", help="the hardware scenario"
    )
    parser.add_argument(
        "--latency_ms", type=float, default=16.0, help="USB latency timer (default 16 ms)"
    )


def _PrintRun(record: dict) -> None:
    print(
        f"run {record['index']:3d} {record['kind']:<20} exit {record['exit_code']}  "
        f"goals {record['goals_written']:5d} (outside {record['goals_outside_limits']})  "
        f"torque on {record['torque_on_truth'] or '-'}  "
        f"{(record['fault'] or record['interrupted'] or '')[:90]}",
        file=sys.stderr,
        flush=True,
    )


def run_cli(args: argparse.Namespace) -> int:
    out = args.out or f"out/soak_seed{args.seed}_p{args.protocol}"
    with checking():
        CheckSoakOptions(seconds=args.seconds, protocol=args.protocol, latency_ms=args.latency_ms,
                         scenario_file=args.scenario_file)
    arguments_checked()
    result = Soak(
        seconds=args.seconds,
        seed=args.seed,
        protocol=args.protocol,
        out_dir=out,
        latency_ms=args.latency_ms,
        scenario_file=args.scenario_file,
        on_run=_PrintRun,
    )
    if args.json:
        print(dumps_strict(result))
    else:
        for key, value in result.items():
            print(f"{key:<28} {value}")
    return 0 if result["ok"] else 1
