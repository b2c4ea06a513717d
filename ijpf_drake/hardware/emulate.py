"""``ijpf hardware emulate``: an emulated Dynamixel bus on a pseudo-terminal.

Usage::

    $ ijpf hardware emulate --motors 4 --protocol 2
    /dev/pts/7
    $ ijpf hardware check --port /dev/pts/7        # in another shell

The first line of the output is the path to open as the serial port (it is
flushed at once, so a script can read it from a pipe); the emulator then
serves until Ctrl-C (or SIGTERM). Motors get ids 1..N; protocol 2 emulates
XM430-W350 motors, protocol 1 MX-28 motors (``--model`` picks another one).
See :mod:`ijpf_drake.hardware.emulator`.
"""

import argparse
import signal
import sys
import threading

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.emulator import DynamixelEmulator

_DEFAULT_MODEL = {2: "XM430-W350", 1: "MX-28"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--motors", type=int, default=4, help="number of motors (ids 1..N)")
    parser.add_argument("--protocol", type=int, choices=(1, 2), default=2, help="default 2")
    parser.add_argument(
        "--model",
        choices=sorted(dxl.MOTOR_MODELS),
        default=None,
        help="motor model (default: XM430-W350 for protocol 2, MX-28 for protocol 1)",
    )
    parser.add_argument(
        "--speed", type=float, default=6.0, help="motor speed toward the goal (rad/s)"
    )


def run_cli(args: argparse.Namespace) -> int:
    if not 1 <= args.motors <= 252:
        print(f"ijpf hardware emulate: --motors {args.motors!r} must be in 1..252", file=sys.stderr)
        return 2
    model = args.model or _DEFAULT_MODEL[args.protocol]
    if dxl.GetMotorModel(model).protocol != args.protocol:
        print(
            f"ijpf hardware emulate: {model} does not speak protocol {args.protocol}",
            file=sys.stderr,
        )
        return 2
    stop = threading.Event()
    for signal_number in (signal.SIGINT, signal.SIGTERM):  # also when started with SIGINT ignored
        signal.signal(signal_number, lambda *_: stop.set())
    with DynamixelEmulator(
        ids=range(1, args.motors + 1), model=model, speed_rad_per_s=args.speed
    ) as emulator:
        print(emulator.port_name, flush=True)
        print(
            f"emulating {args.motors} {model} motor(s), protocol {args.protocol}, ids "
            f"1..{args.motors}; Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        while not stop.wait(1.0):
            pass
    return 0
