"""``ijpf hardware check``: ping and read every motor on a Dynamixel bus.

Usage::

    ijpf hardware check --port /dev/ttyUSB0                 # a table
    ijpf hardware check --port /dev/ttyUSB0 --json          # for scripts
    ijpf hardware check --port /dev/ttyUSB0 --protocol 1 --ids 2 1 3 4

For each id it pings the motor (model number), then reads the present
position, temperature, torque state and hardware error bits. It changes
nothing on the motors. ``position_rad`` is the raw motor shaft angle
(``ticks * 2 pi / ticks_per_turn``, direction +1, offset 0), since the check
does not know the hand's calibration; ``position_ticks`` is the register.
``--json`` prints a list of objects with ``id``, ``model_number``, ``model``,
``position_ticks``, ``position_rad``, ``temperature_c``, ``torque_enabled``,
``hardware_error`` (the bits), ``hardware_error_text`` and ``error`` (null,
or why the motor could not be read). The exit status is 0 when every motor
answered with the expected kind of model and no hardware error, else 1.

When no motor answers, the bus may speak the other protocol or another
baud rate: the check then pings the ids with the other protocol at the same
rate, then with both protocols at the other rates of :data:`PROBE_BAUD_RATES`
(stopping at the first setting that any motor answers), and says on stderr
which setting answered (and the options to rerun with) or that none did
(:func:`ProbeBus`).
"""

import argparse
import json
import logging
import sys

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel_bus import DynamixelBus, DynamixelConfig, DynamixelError

_DEFAULT_MODEL = {2: "XM430-W350", 1: "MX-28"}

PROBE_BAUD_RATES = (57600, 1_000_000, 115200)
"""The rates tried when no motor answers: the Model O's 57600 (the driver's default)
and the 1 Mbps and 115200 that ROBOTIS tools often leave set. (The open-source
driver's other default, 57142, is not a rate the SDK can set.)"""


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
        "--latency-ms", type=float, default=16.0, help="USB latency timer (default 16 ms)"
    )


def CheckMotors(
    *,
    port: str,
    baud_rate: int = 57600,
    protocol: int = 2,
    ids=(1, 2, 3, 4),
    latency_timer_ms: float = 16.0,
) -> list[dict]:
    """Ping and read each motor; one dict per id (see the module docstring)."""
    bus = _Bus(port, baud_rate, protocol, latency_timer_ms, retries=1)
    reports = []
    try:
        bus.open()
        for motor_id in ids:
            reports.append(_CheckOne(bus, motor_id, protocol))
    finally:
        bus.close()
    return reports


def ProbeBus(
    *,
    port: str,
    baud_rate: int = 57600,
    protocol: int = 2,
    ids=(1, 2, 3, 4),
    latency_timer_ms: float = 16.0,
) -> tuple[int, int, list[int]] | None:
    """The first other (protocol, baud rate) at which any of ``ids`` answers a ping.

    Returns ``(protocol, baud_rate, ids that answered)`` or ``None``. The
    order: the other protocol at ``baud_rate``, then each other rate of
    :data:`PROBE_BAUD_RATES` with ``protocol``, then with the other protocol.
    One ping per id and setting, no retries; nothing is written.
    """
    other = 3 - protocol
    settings = [(other, baud_rate)]
    for rate in PROBE_BAUD_RATES:
        if rate != baud_rate:
            settings += [(protocol, rate), (other, rate)]
    for probe_protocol, rate in settings:
        bus = _Bus(port, rate, probe_protocol, latency_timer_ms, retries=0)
        answered = []
        try:
            bus.open()
            for motor_id in ids:
                try:
                    bus.ping(motor_id, check_hardware=False)
                    answered.append(motor_id)
                except DynamixelError:
                    pass
        except DynamixelError:
            continue  # a rate this port cannot take
        finally:
            bus.close()
        if answered:
            return probe_protocol, rate, answered
    return None


def _Bus(port: str, baud_rate: int, protocol: int, latency_timer_ms: float, *,
         retries: int) -> DynamixelBus:
    """An unopened bus on ``port`` at that rate and protocol, with its default motor model."""
    return DynamixelBus(config=DynamixelConfig(
        port=port, baud_rate=baud_rate, protocol=protocol, motor_model=_DEFAULT_MODEL[protocol],
        latency_timer_ms=latency_timer_ms, retries=retries))


def _CheckOne(bus: DynamixelBus, motor_id: int, protocol: int) -> dict:
    report = {
        "id": motor_id,
        "model_number": None,
        "model": None,
        "position_ticks": None,
        "position_rad": None,
        "temperature_c": None,
        "torque_enabled": None,
        "hardware_error": None,
        "hardware_error_text": None,
        "error": None,
    }
    try:
        number = bus.ping(motor_id, check_hardware=False)
        report["model_number"] = number
        model = dxl.MotorModelFromNumber(number)
        report["model"] = model.name
        if model.protocol != protocol:
            raise ValueError(f"{model.name} does not speak protocol {protocol}")
        # Read with this motor's own table (an RX-28 on an MX-28 bus, say).
        bus.model = model
        bits = bus.read_hardware_error(motor_id)
        ticks = dxl.ToSigned(
            bus.read_item(motor_id, "present_position", check_hardware=False),
            model.item("present_position").size,
        )
        report["position_ticks"] = ticks
        report["position_rad"] = dxl.TicksToRadians(ticks, model=model)
        report["temperature_c"] = bus.read_item(
            motor_id, "present_temperature", check_hardware=False
        )
        report["torque_enabled"] = bool(
            bus.read_item(motor_id, "torque_enable", check_hardware=False)
        )
        report["hardware_error"] = bits
        report["hardware_error_text"] = dxl.DescribeHardwareError(bits, protocol=protocol)
    except (DynamixelError, ValueError) as error:
        report["error"] = str(error)
    return report


def run_cli(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING)
    try:
        reports = CheckMotors(
            port=args.port,
            baud_rate=args.baud,
            protocol=args.protocol,
            ids=args.ids,
            latency_timer_ms=args.latency_ms,
        )
    except DynamixelError as error:
        print(f"ijpf hardware check: {error}", file=sys.stderr)
        return 1
    if all(report["model_number"] is None for report in reports):
        found = ProbeBus(
            port=args.port,
            baud_rate=args.baud,
            protocol=args.protocol,
            ids=args.ids,
            latency_timer_ms=args.latency_ms,
        )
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
        print(json.dumps(reports, indent=2))
    else:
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
    healthy = all(not r["error"] and not r["hardware_error"] for r in reports)
    return 0 if healthy else 1
