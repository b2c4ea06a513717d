"""Ping and read every motor on a Dynamixel bus (what ``ijpf hardware check`` does).

Usage::

    ijpf hardware check --port /dev/ttyUSB0                 # a table
    ijpf hardware check --port /dev/ttyUSB0 --json          # for scripts
    ijpf hardware check --port /dev/ttyUSB0 --protocol 1 --ids 2 1 3 4

For each id it pings the motor (model number), then reads the present
position, temperature, torque state and hardware error bits. It changes
nothing on the motors. ``position_rad`` is the raw motor shaft angle
(``ticks * 2 pi / ticks_per_turn``, direction +1, offset 0), since the check
does not know the hand's calibration; ``position_ticks`` is the register.
Each report (``--json`` prints the list) is a dict with ``id``, ``model_number``, ``model``,
``position_ticks``, ``position_rad``, ``temperature_c``, ``torque_enabled``,
``hardware_error`` (the bits), ``hardware_error_text`` and ``error`` (null,
or why the motor could not be read). The command exits 0 when every motor
answered with the expected kind of model and no hardware error, else 1
(3 when the port cannot be opened).

When no motor answers, the bus may speak the other protocol or another
baud rate: the check then pings the ids with the other protocol at the same
rate, then with both protocols at the other rates of :data:`PROBE_BAUD_RATES`
(stopping at the first setting that any motor answers), and says on stderr
which setting answered (and the options to rerun with) or that none did
(:func:`ProbeBus`).
"""

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel_bus import DynamixelBus, DynamixelConfig, DynamixelError

_DEFAULT_MODEL = {2: "XM430-W350", 1: "MX-28"}

PROBE_BAUD_RATES = (57600, 1_000_000, 115200)
"""The rates tried when no motor answers: the Model O's 57600 (the driver's default)
and the 1 Mbps and 115200 that ROBOTIS tools often leave set. (The open-source
driver's other default, 57142, is not a rate the SDK can set.)"""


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
