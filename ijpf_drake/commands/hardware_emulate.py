"""``ijpf hardware emulate``: an emulated Dynamixel bus on a pseudo-terminal.

Usage::

    $ ijpf hardware emulate --motors 4 --protocol 2
    /dev/pts/7
    $ ijpf hardware check --port /dev/pts/7        # in another shell

The first line of the output is the path to open as the serial port (it is
flushed at once, so a script can read it from a pipe); the emulator then
serves until Ctrl-C (or SIGTERM). Motors get ids 1..N; protocol 2 emulates
XM430-W350 motors, protocol 1 MX-28 motors (``--model`` picks another one).

Faults, injected by the emulator itself (deterministic for a ``--seed``: the
same options give the same faults on the same sequence of packets).
Packets are instruction packets received, counted from 0 when the emulator
starts; times are seconds since it started:

- ``--corrupt_every N``: each status packet is sent with a wrong CRC or
  checksum with probability 1/N (about every Nth reply);
- ``--timeout_burst AT:COUNT`` (repeatable): packets AT .. AT+COUNT-1 are
  ignored, so the driver sees COUNT timeouts in a row;
- ``--hardware_error ID:BIT@TIME`` (repeatable): hardware error bit BIT
  (protocol 2.0: 0 input voltage, 2 overheating, 3 motor encoder,
  4 electrical shock, 5 overload; protocol 1.0: 0 input voltage,
  2 overheating, 5 overload) is raised on motor ID at the first packet
  TIME seconds or more after the start; the motor switches its torque off;
- ``--drop_after N``: every packet from number N on is ignored (the cable is
  pulled; the motors keep their torque);
- ``--record FILE``: every goal position written, one CSV row each
  (:data:`~ijpf_drake.hardware.emulator.GOAL_RECORD_COLUMNS`: time, motor,
  ticks, the motor's limits, within them or not, taken or not).

``--start_ticks`` sets the motors' positions at power-up (e.g. a finger
outside its range). On exit it prints what it injected, per kind, to
stderr. See :mod:`ijpf_drake.hardware.emulator` for how the motors answer a
goal outside their limits.
"""

import argparse
import signal
import sys
import threading

from ijpf_drake.commands import UsageError, arguments_checked, checking
from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.emulator import (
    DynamixelEmulator,
    FaultSchedule,
    ParseHardwareError,
    ParseTimeoutBurst,
)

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
    parser.add_argument(
        "--start_ticks", type=int, nargs="+", default=None,
        help="present position of each motor at power-up (ticks; default mid-range)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of the corruption draws")
    parser.add_argument(
        "--corrupt_every", type=int, default=0, metavar="N",
        help="corrupt each status packet with probability 1/N (0: never)",
    )  # fmt: skip
    parser.add_argument(
        "--timeout_burst", action="append", default=[], metavar="AT:COUNT",
        help="ignore packets AT..AT+COUNT-1 (packets counted from 0); repeatable",
    )  # fmt: skip
    parser.add_argument(
        "--hardware_error", action="append", default=[], metavar="ID:BIT@TIME",
        help="raise hardware error bit BIT on motor ID at TIME s after the start; repeatable",
    )  # fmt: skip
    parser.add_argument(
        "--drop_after", type=int, default=None, metavar="N",
        help="ignore every packet from number N on (a pulled cable)",
    )  # fmt: skip
    parser.add_argument(
        "--record", default=None, metavar="FILE", help="write every goal written to a CSV file"
    )


def run_cli(args: argparse.Namespace) -> int:
    if not 1 <= args.motors <= 252:
        raise UsageError(f"--motors {args.motors!r} must be in 1..252")
    model = args.model or _DEFAULT_MODEL[args.protocol]
    if dxl.GetMotorModel(model).protocol != args.protocol:
        raise UsageError(f"--model {model} does not speak --protocol {args.protocol}")
    if args.start_ticks is not None and len(args.start_ticks) != args.motors:
        raise UsageError(
            f"--start_ticks {args.start_ticks!r} needs one value per motor ({args.motors})"
        )
    with checking():
        schedule = FaultSchedule(
            corrupt_every=args.corrupt_every,
            timeout_bursts=[ParseTimeoutBurst(text) for text in args.timeout_burst],
            hardware_errors=[ParseHardwareError(text) for text in args.hardware_error],
            drop_after=args.drop_after,
            seed=args.seed,
        )
        emulator = DynamixelEmulator(
            ids=range(1, args.motors + 1),
            model=model,
            initial_positions_ticks=args.start_ticks,
            speed_rad_per_s=args.speed,
            faults=schedule,
            record_file=args.record,
        )
    arguments_checked()
    stop = threading.Event()
    for signal_number in (signal.SIGINT, signal.SIGTERM):  # also when started with SIGINT ignored
        signal.signal(signal_number, lambda *_: stop.set())
    with emulator:
        print(emulator.port_name, flush=True)
        print(
            f"emulating {args.motors} {model} motor(s), protocol {args.protocol}, ids "
            f"1..{args.motors}; Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        while not stop.wait(1.0):
            pass
    outside = len(emulator.goals_outside_limits())
    print(
        f"emulator: {emulator.packets_received} packets, {len(emulator.goal_record)} goals "
        f"({outside} outside the limits); injected {emulator.faults_injected}",
        file=sys.stderr,
    )
    return 0
