"""``ijpf hardware check``: ping and read the Dynamixel motors on a serial port.

What is read, and the fallback probe of the other protocol and rates, is
:mod:`ijpf_drake.hardware.check`'s. Exit status 0 when every motor answered
with no hardware error, 1 when one did not, 3 when the port cannot be opened.
"""

from __future__ import annotations

import argparse
import logging
import sys

from ijpf_drake.commands import arguments_checked
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.hardware.check import PROBE_BAUD_RATES, CheckMotors, ProbeBus
from ijpf_drake.hardware.dynamixel import DynamixelError

EXIT_FAULT = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0")
    parser.add_argument("--baud", type=int, default=57600, help="baud rate (default 57600)")
    parser.add_argument(
        "--protocol", type=int, choices=(1, 2), default=2, help="Dynamixel protocol (default 2)"
    )
    parser.add_argument(
        "--ids", type=int, nargs="+", default=[1, 2, 3, 4], help="motor ids (default 1 2 3 4)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--latency_ms", type=float, default=16.0, help="USB latency timer (default 16 ms)"
    )


def _PrintTable(reports: list[dict]) -> None:
    print(
        f"{'id':>3} {'model':<11} {'number':>6} {'ticks':>6} {'rad':>7} {'temp':>5} "
        f"{'torque':>6}  errors"
    )
    for report in reports:
        if report["error"]:
            print(
                f"{report['id']:>3} {report['model'] or '?':<11} "
                f"{report['model_number'] if report['model_number'] is not None else '-':>6}"
                f"  {report['error']}"
            )
            continue
        print(
            f"{report['id']:>3} {report['model']:<11} {report['model_number']:>6} "
            f"{report['position_ticks']:>6} {report['position_rad']:>7.3f} "
            f"{report['temperature_c']:>4}C {'on' if report['torque_enabled'] else 'off':>6}  "
            f"{report['hardware_error_text']}"
        )


def run_cli(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING)
    arguments_checked()
    bus = dict(port=args.port, baud_rate=args.baud, protocol=args.protocol, ids=args.ids,
               latency_timer_ms=args.latency_ms)
    try:
        reports = CheckMotors(**bus)
    except DynamixelError as error:
        print(f"ijpf hardware check: {error}", file=sys.stderr)
        return EXIT_FAULT
    if all(report["model_number"] is None for report in reports):
        found = ProbeBus(**bus)
        setting = f"protocol {args.protocol}.0 at {args.baud} baud"
        if found is None:
            print(
                f"ijpf hardware check: no motor answered on {args.port!r} with {setting}, nor "
                f"with protocol 1.0 or 2.0 at {', '.join(map(str, PROBE_BAUD_RATES))} baud: "
                "check the power, the cable and the ids",
                file=sys.stderr,
            )
        else:
            probe_protocol, rate, answered = found
            print(
                f"ijpf hardware check: no motor answered with {setting}, but motor id(s) "
                f"{', '.join(map(str, answered))} answered with protocol {probe_protocol}.0 at "
                f"{rate} baud: rerun with --protocol {probe_protocol} --baud {rate}",
                file=sys.stderr,
            )
    if args.json:
        print(dumps_strict(reports, indent=2))
    else:
        _PrintTable(reports)
    healthy = all(not r["error"] and not r["hardware_error"] for r in reports)
    return 0 if healthy else 1
