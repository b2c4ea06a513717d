"""The Yale Model O's Dynamixel motors: configuration, bus and Drake driver.

Recommended use (a Diagram that drives the real hand)::

    from ijpf_drake.hardware.dynamixel import DynamixelConfig, DynamixelHandDriver

    config = DynamixelConfig(port="/dev/ttyUSB0")       # the defaults: a Model O
    with DynamixelHandDriver(config=config) as driver:  # starts the motors
        builder.AddSystem(driver)
        ...                                             # connect hand.position
        simulator.AdvanceTo(t_final)
    # leaving the block (normally, by an exception or by Ctrl-C) holds the
    # motors where they are, switches their torque off and closes the port.

Three layers, each usable on its own:

:class:`DynamixelConfig`
    plain fields (YAML friendly: ``pydrake.common.yaml.yaml_load_typed``).
    The defaults follow the open-source Model O driver: port
    ``/dev/ttyUSB0``, 57600 baud, protocol 2.0, XM430-W350 motors, motor
    order ``[abduction, right, left, thumb]`` with ids ``[1, 2, 3, 4]`` and
    directions ``[+1, +1, -1, +1]``.

    Angles are *joint angles* in radians, ``theta = direction * (phi -
    offset)`` where ``phi`` is the motor shaft angle (``ticks * 2 pi /
    ticks_per_turn``, so tick 0 is shaft angle 0) and ``offset`` is the shaft
    angle at which the joint reads zero (see
    :func:`~ijpf_drake.hardware.dynamixel_protocol.RadiansToTicks`, the one
    conversion). For a finger, zero is the open finger and a positive angle
    winds the tendon (closes). The default offsets are an assumption (they
    put each range in the middle of the encoder); calibrate them per hand.

    The abduction motor is not commanded by the Diagram: it is held at
    ``abduction_angle`` (default 45 degrees = 0.785 rad, a joint angle in the
    convention above, i.e. measured from the abduction offset), which is
    written with every goal.

:class:`DynamixelBus`
    the motors over dynamixel-sdk (``PortHandler``, ``PacketHandler``,
    ``GroupSyncWrite``, ``GroupSyncRead``; protocol 1.0 has no sync read,
    so positions are read motor by motor there). :meth:`DynamixelBus.start`
    opens the port, pings every motor and checks its model number, switches
    the torque off, sets the operating mode, the current limit and the
    position limits, sets each goal to the present position and enables the
    torque, then returns the measured joint angles (so the hand does not
    jump). :meth:`DynamixelBus.shutdown` holds (goal = present position),
    switches the torque off and closes the port; it is idempotent and does
    what it can on a broken bus (failures are logged).

    Every transaction is retried ``retries`` times on a communication
    failure (timeout, corrupted status packet, CRC error reported by the
    motor); then :class:`DynamixelCommunicationError` names the port, the
    motor id and the SDK's text (``getTxRxResult`` / ``getRxPacketError``).
    A motor that reports a hardware error (protocol 2.0: the alert bit, then
    the hardware error status at address 70; protocol 1.0: the voltage,
    overheating or overload bit of the status byte) raises
    :class:`DynamixelHardwareError` with its meaning; it is never retried.

:class:`DynamixelHandDriver`
    the LeafSystem. Input ``hand.position``: the three finger goals (rad,
    order ``[right, left, thumb]``); output ``hand.position_measured``: the
    three measured finger angles (rad). A periodic unrestricted update at
    ``update_rate_hz`` clamps the goals into ``[finger_goal_min,
    finger_goal_max]`` (a warning is logged when a motor starts being
    clamped; every clamped goal is counted in the Context, see
    :meth:`DynamixelHandDriver.clamp_count`), sync-writes them with the
    abduction angle, and reads the positions back into the Context state.

    Before the first update the output is the measured start-up position
    (read again by an initialization event when the simulator initializes).
    The goal sent by the first update is the input's value at that time;
    if ``hand.position`` is not connected, the goal stays the start-up
    position (the hand holds still). A non-finite goal raises ``ValueError``.
    When an update fails (communication or hardware error), no further goal
    is sent, so the motors hold their last goal, and the exception ends the
    simulation; then close the driver (the ``with`` block does it).

Errors derive from :class:`DynamixelError` (a ``RuntimeError``).
"""

import dataclasses
import logging
import math
import select
import weakref

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ijpf_drake.hardware import dynamixel_protocol as dxl

_logger = logging.getLogger(__name__)

MOTOR_NAMES = ("abduction", "right", "left", "thumb")
FINGER_NAMES = MOTOR_NAMES[1:]
POSITION_MODE = 3
CURRENT_BASED_POSITION_MODE = 5


@dataclasses.dataclass
class DynamixelConfig:
    """The Model O motors. Lists are in motor order ``[abduction, right, left, thumb]``.

    Attributes:
        port: the serial device of the USB-to-Dynamixel adapter.
        baud_rate: one of the standard rates (57600 as set on the Model O).
        protocol: 2 (X series) or 1 (MX/RX series); must match the model.
        motor_model: a name in
            :data:`~ijpf_drake.hardware.dynamixel_protocol.MOTOR_MODELS`.
        ids: the four motor ids (``[2, 1, 3, 4]`` on older RX builds).
        directions: +1 or -1 per motor (see the module docstring).
        offsets: shaft angle (rad) of each joint's zero.
        abduction_angle: the joint angle (rad) at which the abduction motor
            is held; 45 degrees.
        abduction_range: ``[min, max]`` abduction joint angles (rad) written
            as the abduction motor's position limits; default 0.37 of a turn,
            the range of the open-source driver.
        finger_goal_min: the smallest goal per finger (rad), order
            ``[right, left, thumb]``; default 0 (open).
        finger_goal_max: the largest goal per finger (rad); default 0.7 of a
            turn (4.40 rad), the range of the open-source driver.
        operating_mode: 3 (position) or 5 (current-based position); protocol
            2.0 only.
        current_limit_ma: the current limit written before the torque is
            enabled (mA; protocol 2.0 models with a current limit). In mode 5
            it bounds the grip force.
        update_rate_hz: goals written and positions read per second.
        retries: extra attempts after a failed transaction.
        latency_timer_ms: the USB adapter's latency timer; the SDK's status
            timeout is ``2 * latency + 2 ms`` plus the transfer time (the
            SDK's own constant is 16 ms, the Linux FTDI default).
    """

    port: str = "/dev/ttyUSB0"
    baud_rate: int = 57600
    protocol: int = 2
    motor_model: str = "XM430-W350"
    ids: list[int] = dataclasses.field(default_factory=lambda: [1, 2, 3, 4])
    directions: list[int] = dataclasses.field(default_factory=lambda: [1, 1, -1, 1])
    offsets: list[float] = dataclasses.field(
        default_factory=lambda: [1.0, 0.9, 2.0 * math.pi - 0.9, 0.9]
    )
    abduction_angle: float = math.radians(45.0)
    abduction_range: list[float] = dataclasses.field(
        default_factory=lambda: [0.0, 0.37 * 2.0 * math.pi]
    )
    finger_goal_min: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    finger_goal_max: list[float] = dataclasses.field(
        default_factory=lambda: [0.7 * 2.0 * math.pi] * 3
    )
    operating_mode: int = POSITION_MODE
    current_limit_ma: float = 1000.0
    update_rate_hz: float = 50.0
    retries: int = 3
    latency_timer_ms: float = 16.0


class DynamixelError(RuntimeError):
    """A failure of the Dynamixel bus."""


class DynamixelCommunicationError(DynamixelError):
    """A transaction failed after its retries (or a motor refused it).

    Attributes: ``port``, ``motor_id``, ``sdk_message``.
    """

    def __init__(self, message: str, *, port: str, motor_id: int | None, sdk_message: str):
        super().__init__(message)
        self.port = port
        self.motor_id = motor_id
        self.sdk_message = sdk_message


class DynamixelHardwareError(DynamixelError):
    """A motor reported a hardware error.

    Attributes: ``port``, ``motor_id``, ``bits`` (the raw error bits),
    ``meaning`` (words from
    :func:`~ijpf_drake.hardware.dynamixel_protocol.DescribeHardwareError`).
    """

    def __init__(self, message: str, *, port: str, motor_id: int, bits: int, meaning: str):
        super().__init__(message)
        self.port = port
        self.motor_id = motor_id
        self.bits = bits
        self.meaning = meaning


def ValidateDynamixelConfig(config: DynamixelConfig) -> dxl.MotorModel:
    """Check ``config`` and return its motor model; ``ValueError`` on a bad field."""
    model = dxl.GetMotorModel(config.motor_model)
    if config.protocol != model.protocol:
        raise ValueError(
            f"protocol {config.protocol!r} does not match motor model "
            f"{config.motor_model!r}, which speaks protocol {model.protocol}"
        )
    for name in ("ids", "directions", "offsets"):
        value = getattr(config, name)
        if len(value) != len(MOTOR_NAMES):
            raise ValueError(f"{name} {value!r} must have one entry per motor {MOTOR_NAMES}")
    if len(set(config.ids)) != len(config.ids) or not all(0 <= i <= 252 for i in config.ids):
        raise ValueError(f"ids {config.ids!r} must be distinct ids in 0..252")
    for direction in config.directions:
        if direction not in (1, -1):
            raise ValueError(f"directions {config.directions!r} must each be +1 or -1")
    for name in ("finger_goal_min", "finger_goal_max"):
        value = getattr(config, name)
        if len(value) != len(FINGER_NAMES) or not np.all(np.isfinite(value)):
            raise ValueError(f"{name} {value!r} must hold 3 finite angles {FINGER_NAMES}")
    if np.any(np.asarray(config.finger_goal_min) > np.asarray(config.finger_goal_max)):
        raise ValueError(
            f"finger_goal_min {config.finger_goal_min!r} exceeds "
            f"finger_goal_max {config.finger_goal_max!r}"
        )
    low, high = (list(config.abduction_range) + [math.nan, math.nan])[:2]
    if len(config.abduction_range) != 2 or not low <= config.abduction_angle <= high:
        raise ValueError(
            f"abduction_angle {config.abduction_angle!r} must lie in "
            f"abduction_range {config.abduction_range!r} ([min, max], rad)"
        )
    for motor, (lo, hi) in enumerate(_JointRanges(config)):
        ticks = [
            dxl.RadiansToTicks(
                angle, model=model, direction=config.directions[motor], offset=config.offsets[motor]
            )
            for angle in (lo, hi)
        ]
        if min(ticks) < 0 or max(ticks) > model.max_ticks:
            raise ValueError(
                f"the {MOTOR_NAMES[motor]} motor's range [{lo!r}, {hi!r}] rad maps to ticks "
                f"{ticks!r}, outside 0..{model.max_ticks} of the {model.name}; "
                f"check offsets {config.offsets!r} and directions {config.directions!r}"
            )
    if model.protocol == 2 and config.operating_mode not in (
        POSITION_MODE,
        CURRENT_BASED_POSITION_MODE,
    ):
        raise ValueError(
            f"operating_mode {config.operating_mode!r} must be {POSITION_MODE} (position) or "
            f"{CURRENT_BASED_POSITION_MODE} (current-based position)"
        )
    if not config.current_limit_ma > 0:
        raise ValueError(f"current_limit_ma {config.current_limit_ma!r} must be positive")
    if not config.update_rate_hz > 0:
        raise ValueError(f"update_rate_hz {config.update_rate_hz!r} must be positive")
    if config.retries < 0:
        raise ValueError(f"retries {config.retries!r} must be >= 0")
    if not config.latency_timer_ms >= 0:
        raise ValueError(f"latency_timer_ms {config.latency_timer_ms!r} must be >= 0")
    return model


def _JointRanges(config: DynamixelConfig) -> list[tuple[float, float]]:
    return [tuple(config.abduction_range)] + list(
        zip(config.finger_goal_min, config.finger_goal_max)
    )


def MakePortHandler(port_name: str, latency_timer_ms: float):
    """A dynamixel-sdk ``PortHandler`` with a configurable latency and no busy wait.

    The SDK polls a non-blocking serial port in a tight loop while it waits
    for a status packet, and fixes its timeout to a 16 ms latency timer. This
    subclass waits in ``select`` for bytes (up to the packet timeout, so no
    latency is added) and uses ``latency_timer_ms``.
    """
    from dynamixel_sdk import PortHandler

    class QuietPortHandler(PortHandler):
        def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = (
                self.tx_time_per_byte * packet_length + 2.0 * latency_timer_ms + 2.0
            )

        def readPort(self, length):  # noqa: N802 (SDK name)
            fd = getattr(self.ser, "fd", None)
            if fd is not None and self.ser.in_waiting == 0:
                remaining_ms = self.packet_timeout - self.getTimeSinceStart()
                if remaining_ms > 0:
                    select.select([fd], [], [], remaining_ms / 1000.0)
            return super().readPort(length)

    return QuietPortHandler(port_name)


class DynamixelBus:
    """The Model O motors on one serial port (plain Python over dynamixel-sdk).

    Args:
        config: the :class:`DynamixelConfig`.

    Use as a context manager, or call :meth:`start` and :meth:`shutdown`.
    Positions and goals are joint angles (rad) in motor order.
    """

    def __init__(self, *, config: DynamixelConfig):
        self.model = ValidateDynamixelConfig(config)
        self.config = config
        self._port = None
        self._packet = None
        self._sync_write = None
        self._sync_read = None
        self._closed = False

    # ------------------------------------------------------------- properties
    @property
    def port_name(self) -> str:
        return self.config.port

    @property
    def is_open(self) -> bool:
        return self._port is not None and bool(self._port.is_open) and not self._closed

    # -------------------------------------------------------------- lifecycle
    def open(self) -> None:
        """Open the serial port at the configured baud rate."""
        from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler

        if self._closed:
            raise DynamixelError(f"the bus on {self.port_name!r} is closed; make a new one")
        if self.is_open:
            return
        port = MakePortHandler(self.config.port, self.config.latency_timer_ms)
        try:
            opened = port.openPort()
        except Exception as error:  # pyserial raises SerialException (an OSError)
            raise DynamixelCommunicationError(
                f"cannot open Dynamixel port {self.port_name!r}: {error}",
                port=self.port_name,
                motor_id=None,
                sdk_message=str(error),
            ) from error
        if not opened or not port.setBaudRate(self.config.baud_rate):
            if port.is_open:
                port.closePort()
            raise DynamixelCommunicationError(
                f"cannot set baud rate {self.config.baud_rate!r} on Dynamixel port "
                f"{self.port_name!r} (not a standard rate?)",
                port=self.port_name,
                motor_id=None,
                sdk_message="setBaudRate failed",
            )
        self._port = port
        self._packet = PacketHandler(float(self.config.protocol))
        goal = self.model.item("goal_position")
        present = self.model.item("present_position")
        self._sync_write = GroupSyncWrite(port, self._packet, goal.address, goal.size)
        if self.config.protocol == 2:
            self._sync_read = GroupSyncRead(port, self._packet, present.address, present.size)
            for motor_id in self.config.ids:
                self._sync_read.addParam(motor_id)

    def start(self) -> np.ndarray:
        """Open, check the models, configure, hold, enable torque; the measured angles."""
        self.open()
        self.check_models()
        self.configure()
        self.hold()
        self.enable_torque()
        return self.read_positions()

    def shutdown(self) -> None:
        """Hold, switch the torque off and close the port; idempotent, best effort."""
        if self._closed:
            return
        if self.is_open:
            self._port.is_using = False  # an interrupted transaction leaves it set
            for motor_id in self.config.ids:
                for what, step in (("hold", self._HoldOne), ("torque off", self._TorqueOffOne)):
                    try:
                        step(motor_id)
                    except DynamixelError as error:
                        _logger.warning(
                            "Dynamixel shutdown (%s) of motor id %d on %r: %s",
                            what,
                            motor_id,
                            self.port_name,
                            error,
                        )
        self.close()

    def _HoldOne(self, motor_id: int) -> None:
        present = self.read_item(motor_id, "present_position", retries=1, check_hardware=False)
        self.write_item(motor_id, "goal_position", present, retries=1, check_hardware=False)

    def _TorqueOffOne(self, motor_id: int) -> None:
        self.write_item(motor_id, "torque_enable", 0, retries=1, check_hardware=False)

    def close(self) -> None:
        """Close the port without touching the motors (idempotent)."""
        if self._port is not None and self._port.is_open:
            self._port.closePort()
        self._closed = True

    def __enter__(self) -> "DynamixelBus":
        return self

    def __exit__(self, *exc_info) -> None:
        self.shutdown()

    # ------------------------------------------------------------ start-up
    def check_models(self) -> dict[int, int]:
        """Ping every motor; ``DynamixelError`` if a model number is not the configured one."""
        numbers = {}
        for motor_id in self.config.ids:
            number = self.ping(motor_id)
            if number != self.model.model_number:
                try:
                    found = dxl.MotorModelFromNumber(number).name
                except ValueError:
                    found = "an unknown model"
                raise DynamixelError(
                    f"motor id {motor_id} on {self.port_name!r} has model number {number!r} "
                    f"({found}), but the config expects {self.model.name!r} "
                    f"(model number {self.model.model_number})"
                )
            numbers[motor_id] = number
        return numbers

    def configure(self) -> None:
        """Torque off, then operating mode, current limit and position limits."""
        self.disable_torque()
        model = self.model
        for motor, (motor_id, (low, high)) in enumerate(
            zip(self.config.ids, _JointRanges(self.config))
        ):
            ticks = sorted(self._ToTicks(motor, np.array([low, high])).tolist())
            if model.protocol == 2:
                self.write_item(motor_id, "operating_mode", self.config.operating_mode)
                if model.current_unit_ma > 0:
                    units = round(self.config.current_limit_ma / model.current_unit_ma)
                    self.write_item(motor_id, "current_limit", units)
                self.write_item(motor_id, "min_position_limit", ticks[0])
                self.write_item(motor_id, "max_position_limit", ticks[1])
            else:
                self.write_item(motor_id, "cw_angle_limit", ticks[0])
                self.write_item(motor_id, "ccw_angle_limit", ticks[1])

    def enable_torque(self) -> None:
        """Switch every motor's torque on."""
        for motor_id in self.config.ids:
            self.write_item(motor_id, "torque_enable", 1)

    def disable_torque(self, *, retries: int | None = None, check_hardware: bool = True) -> None:
        """Switch every motor's torque off (all are tried; the first failure is raised)."""
        self._ForEachMotor(
            lambda motor_id: self.write_item(
                motor_id, "torque_enable", 0, retries=retries, check_hardware=check_hardware
            )
        )

    def hold(self, *, retries: int | None = None, check_hardware: bool = True) -> None:
        """Set each motor's goal to its present position (all are tried)."""

        def Hold(motor_id):
            present = self.read_item(
                motor_id, "present_position", retries=retries, check_hardware=check_hardware
            )
            self.write_item(
                motor_id, "goal_position", present, retries=retries, check_hardware=check_hardware
            )

        self._ForEachMotor(Hold)

    def _ForEachMotor(self, action) -> None:
        failures = []
        for motor_id in self.config.ids:
            try:
                action(motor_id)
            except DynamixelError as error:
                failures.append(error)
        if failures:
            raise failures[0]

    # ------------------------------------------------------------- run time
    def read_positions(self) -> np.ndarray:
        """The measured joint angles (rad, motor order)."""
        ticks = self.sync_read("present_position")
        return np.array(
            [
                self._ToRadians(motor, ticks[motor_id])
                for motor, motor_id in enumerate(self.config.ids)
            ]
        )

    def write_goals(self, angles) -> None:
        """Sync-write goal joint angles (rad, motor order); clamp beforehand."""
        angles = np.asarray(angles, dtype=float)
        if angles.shape != (len(MOTOR_NAMES),) or not np.all(np.isfinite(angles)):
            raise ValueError(f"goals {angles!r} must be 4 finite angles (rad) {MOTOR_NAMES}")
        ticks = [int(self._ToTicks(motor, angle)) for motor, angle in enumerate(angles)]
        self.sync_write("goal_position", dict(zip(self.config.ids, ticks)))

    def read_hardware_errors(self) -> dict[int, int]:
        """Each motor's hardware error bits, by id (see :meth:`read_hardware_error`)."""
        return {motor_id: self.read_hardware_error(motor_id) for motor_id in self.config.ids}

    def read_hardware_error(self, motor_id: int) -> int:
        """One motor's hardware error bits (2.0: address 70; 1.0: from the status byte)."""
        if self.model.protocol == 2:
            return self.read_item(motor_id, "hardware_error_status", check_hardware=False)
        address = self.model.item("present_temperature").address

        def Read():
            _, result, error = self._packet.read1ByteTxRx(self._port, motor_id, address)
            return result, error, error

        status = self._Transact(motor_id, "reading the status", Read, check_hardware=False)
        return status & dxl.PROTOCOL1_HARDWARE_ERROR_MASK

    # ---------------------------------------------------------- transactions
    def ping(self, motor_id: int, *, check_hardware: bool = True) -> int:
        """The model number of motor ``motor_id``."""

        def Ping():
            number, result, error = self._packet.ping(self._port, motor_id)
            return result, error, number

        return self._Transact(motor_id, "pinging", Ping, check_hardware=check_hardware)

    def read_item(
        self,
        motor_id: int,
        name: str,
        *,
        retries: int | None = None,
        check_hardware: bool = True,
    ) -> int:
        """Read control item ``name`` (unsigned value) of one motor."""
        item = self.model.item(name)
        read = {
            1: self._packet.read1ByteTxRx,
            2: self._packet.read2ByteTxRx,
            4: self._packet.read4ByteTxRx,
        }[item.size]

        def Read():
            value, result, error = read(self._port, motor_id, item.address)
            return result, error, value

        return self._Transact(
            motor_id, f"reading {name}", Read, retries=retries, check_hardware=check_hardware
        )

    def write_item(
        self,
        motor_id: int,
        name: str,
        value: int,
        *,
        retries: int | None = None,
        check_hardware: bool = True,
    ) -> None:
        """Write control item ``name`` of one motor (and wait for its status)."""
        item = self.model.item(name)
        write = {
            1: self._packet.write1ByteTxRx,
            2: self._packet.write2ByteTxRx,
            4: self._packet.write4ByteTxRx,
        }[item.size]
        raw = dxl.ToUnsigned(value, item.size)

        def Write():
            result, error = write(self._port, motor_id, item.address, raw)
            return result, error, None

        self._Transact(
            motor_id,
            f"writing {name}={value}",
            Write,
            retries=retries,
            check_hardware=check_hardware,
        )

    def sync_write(self, name: str, values: dict[int, int]) -> None:
        """Sync-write control item ``name`` (broadcast: no status packets)."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite

        self._RequireOpen()
        item = self.model.item(name)
        group = (
            self._sync_write
            if name == "goal_position"
            else GroupSyncWrite(self._port, self._packet, item.address, item.size)
        )
        group.clearParam()
        for motor_id, value in values.items():
            raw = dxl.ToUnsigned(value, item.size)
            group.addParam(motor_id, list(raw.to_bytes(item.size, "little")))
        result = COMM_SUCCESS - 1
        for _ in range(self.config.retries + 1):
            result = group.txPacket()
            if result == COMM_SUCCESS:
                return
        raise DynamixelCommunicationError(
            f"sync write of {name} on Dynamixel port {self.port_name!r} failed: "
            f"{self._packet.getTxRxResult(result)}",
            port=self.port_name,
            motor_id=None,
            sdk_message=self._packet.getTxRxResult(result),
        )

    def sync_read(self, name: str) -> dict[int, int]:
        """Read control item ``name`` (unsigned) of every motor.

        Protocol 2.0: one sync read (``GroupSyncRead`` sends it; the status
        packets are collected with ``readRx`` so that their error bytes, and
        so a hardware alert, are seen). Protocol 1.0: motor by motor.
        """
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

        if self.config.protocol == 1:
            return {motor_id: self.read_item(motor_id, name) for motor_id in self.config.ids}
        self._RequireOpen()
        item = self.model.item(name)
        group = self._sync_read
        if name != "present_position":
            group = GroupSyncRead(self._port, self._packet, item.address, item.size)
            for motor_id in self.config.ids:
                group.addParam(motor_id)
        failed_id, result, error = None, COMM_SUCCESS, 0
        for attempt in range(self.config.retries + 1):
            result = group.txPacket()
            if result != COMM_SUCCESS:
                failed_id = None
                continue
            values, errors = {}, {}
            for motor_id in self.config.ids:
                data, result, error = self._packet.readRx(self._port, motor_id, item.size)
                if result != COMM_SUCCESS:
                    failed_id = motor_id
                    break
                values[motor_id] = int.from_bytes(bytes(data), "little")
                errors[motor_id] = error
            else:
                for motor_id, error in errors.items():
                    self._CheckStatusError(motor_id, error, f"sync reading {name}")
                return values
            _logger.info(
                "Dynamixel sync read of %s on %r, attempt %d: motor %s: %s",
                name,
                self.port_name,
                attempt + 1,
                failed_id,
                self._packet.getTxRxResult(result),
            )
        text = self._packet.getTxRxResult(result)
        raise DynamixelCommunicationError(
            f"Dynamixel motor id {failed_id} on port {self.port_name!r}: sync reading {name} "
            f"failed {self.config.retries + 1} times: {text}",
            port=self.port_name,
            motor_id=failed_id,
            sdk_message=text,
        )

    # ------------------------------------------------------------- internal
    def _RequireOpen(self) -> None:
        if not self.is_open:
            raise DynamixelError(f"the Dynamixel port {self.port_name!r} is not open")

    def _ToTicks(self, motor: int, angle):
        return dxl.RadiansToTicks(
            angle,
            model=self.model,
            direction=self.config.directions[motor],
            offset=self.config.offsets[motor],
        )

    def _ToRadians(self, motor: int, raw: int) -> float:
        ticks = dxl.ToSigned(raw, self.model.item("present_position").size)
        return dxl.TicksToRadians(
            ticks,
            model=self.model,
            direction=self.config.directions[motor],
            offset=self.config.offsets[motor],
        )

    def _Transact(self, motor_id, what, transaction, *, retries=None, check_hardware=True):
        from dynamixel_sdk import COMM_SUCCESS

        self._RequireOpen()
        retries = self.config.retries if retries is None else retries
        text = ""
        for attempt in range(retries + 1):
            result, error, value = transaction()
            if result != COMM_SUCCESS:
                text = self._packet.getTxRxResult(result)
            elif error and self._IsRetryableStatus(error):
                text = self._packet.getRxPacketError(error)
            else:
                self._CheckStatusError(motor_id, error, what, check_hardware=check_hardware)
                return value
            _logger.info(
                "Dynamixel motor id %d on %r, %s, attempt %d: %s",
                motor_id,
                self.port_name,
                what,
                attempt + 1,
                text,
            )
        raise DynamixelCommunicationError(
            f"Dynamixel motor id {motor_id} on port {self.port_name!r}: {what} failed "
            f"{retries + 1} times: {text}",
            port=self.port_name,
            motor_id=motor_id,
            sdk_message=text,
        )

    def _IsRetryableStatus(self, error: int) -> bool:
        # The motor received a corrupted instruction packet.
        if self.config.protocol == 2:
            return (error & ~dxl.STATUS_ALERT_BIT) == dxl.STATUS_ERROR_CRC
        return bool(error & 0x10)

    def _CheckStatusError(
        self, motor_id: int, error: int, what: str, *, check_hardware: bool = True
    ) -> None:
        if not error:
            return
        if self.config.protocol == 2:
            instruction_error = error & ~dxl.STATUS_ALERT_BIT
            hardware = bool(error & dxl.STATUS_ALERT_BIT)
        else:
            instruction_error = error & ~dxl.PROTOCOL1_HARDWARE_ERROR_MASK & 0x7F
            hardware = bool(error & dxl.PROTOCOL1_HARDWARE_ERROR_MASK)
        if instruction_error:
            text = self._packet.getRxPacketError(instruction_error)
            raise DynamixelCommunicationError(
                f"Dynamixel motor id {motor_id} on port {self.port_name!r} refused {what}: {text}",
                port=self.port_name,
                motor_id=motor_id,
                sdk_message=text,
            )
        if not (hardware and check_hardware):
            return
        if self.config.protocol == 2:
            bits = self.read_item(motor_id, "hardware_error_status", check_hardware=False)
        else:
            bits = error & dxl.PROTOCOL1_HARDWARE_ERROR_MASK
        meaning = dxl.DescribeHardwareError(bits, protocol=self.config.protocol)
        raise DynamixelHardwareError(
            f"Dynamixel motor id {motor_id} on port {self.port_name!r} reports a hardware "
            f"error (bits {bits:#04x}): {meaning}",
            port=self.port_name,
            motor_id=motor_id,
            bits=bits,
            meaning=meaning,
        )


class DynamixelHandDriver(LeafSystem):
    """The Model O's finger motors as a Drake system (see the module docstring).

    .. pydrake_system::

        name: DynamixelHandDriver
        input_ports:
        - hand.position
        output_ports:
        - hand.position_measured

    Args:
        config: the :class:`DynamixelConfig`. The motors are started (see
            :meth:`DynamixelBus.start`) when the system is constructed.

    The system owns the serial port: call :meth:`close` (or use it as a
    context manager) when the run ends; closing also happens, as a last
    resort, when the object is garbage collected or Python exits.
    """

    def __init__(self, *, config: DynamixelConfig):
        super().__init__()
        self._config = config
        bus = DynamixelBus(config=config)
        self._bus = bus
        self._finalizer = weakref.finalize(self, bus.shutdown)
        try:
            measured = bus.start()
        except BaseException:
            self.close()
            raise
        period = 1.0 / config.update_rate_hz
        fingers = measured[1:]
        self._measured_index = self.DeclareDiscreteState(BasicVector(fingers))
        self._goal_index = self.DeclareDiscreteState(BasicVector(fingers))
        self._clamp_count_index = self.DeclareDiscreteState(1)
        self._clamped_index = self.DeclareDiscreteState(len(FINGER_NAMES))
        self._goal_input = self.DeclareVectorInputPort("hand.position", len(FINGER_NAMES))
        self.DeclareVectorOutputPort(
            "hand.position_measured",
            len(FINGER_NAMES),
            self._CalcMeasured,
            prerequisites_of_calc={self.discrete_state_ticket(self._measured_index)},
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._Update)

    # ----------------------------------------------------------------- public
    @property
    def config(self) -> DynamixelConfig:
        return self._config

    @property
    def bus(self) -> "DynamixelBus":
        """The :class:`DynamixelBus` (the hardware handle this system owns)."""
        return self._bus

    def clamp_count(self, context) -> int:
        """How many finger goals have been clamped so far (from ``context``)."""
        return int(self._State(context, self._clamp_count_index)[0])

    def goal_sent(self, context) -> np.ndarray:
        """The finger goals (rad) written by the last update (from ``context``)."""
        return self._State(context, self._goal_index).copy()

    def close(self) -> None:
        """Hold, switch the torque off, close the port (idempotent)."""
        self._finalizer()

    def __enter__(self) -> "DynamixelHandDriver":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # --------------------------------------------------------------- internal
    def _State(self, context, index) -> np.ndarray:
        return context.get_discrete_state(index).get_value()

    def _CalcMeasured(self, context, output) -> None:
        output.SetFromVector(self._State(context, self._measured_index))

    def _Initialize(self, context, state) -> EventStatus:
        fingers = self._bus.read_positions()[1:]
        state.get_mutable_discrete_state(self._measured_index).SetFromVector(fingers)
        state.get_mutable_discrete_state(self._goal_index).SetFromVector(fingers)
        return EventStatus.Succeeded()

    def _Update(self, context, state) -> EventStatus:
        config = self._config
        if self._goal_input.HasValue(context):
            requested = np.array(self._goal_input.Eval(context), dtype=float)
        else:
            requested = self._State(context, self._goal_index).copy()
        if not np.all(np.isfinite(requested)):
            raise ValueError(
                f"hand.position {requested!r} must be finite finger goals (rad) {FINGER_NAMES}"
            )
        low = np.asarray(config.finger_goal_min, dtype=float)
        high = np.asarray(config.finger_goal_max, dtype=float)
        goal = np.clip(requested, low, high)
        clamped = goal != requested
        was_clamped = self._State(context, self._clamped_index) > 0.5
        count = self.clamp_count(context) + int(np.count_nonzero(clamped))
        for finger in np.flatnonzero(clamped & ~was_clamped):
            _logger.warning(
                "Dynamixel %s finger goal %r rad is outside [%r, %r]; clamped to %r "
                "(%d goals clamped so far)",
                FINGER_NAMES[finger],
                float(requested[finger]),
                float(low[finger]),
                float(high[finger]),
                float(goal[finger]),
                count,
            )
        try:
            self._bus.write_goals(np.concatenate([[config.abduction_angle], goal]))
            measured = self._bus.read_positions()[1:]
        except DynamixelCommunicationError as error:
            raise DynamixelCommunicationError(
                f"{error}; at t = {context.get_time():.3f} s; no further goals are sent, "
                f"the motors hold their last goal",
                port=error.port,
                motor_id=error.motor_id,
                sdk_message=error.sdk_message,
            ) from error
        state.get_mutable_discrete_state(self._goal_index).SetFromVector(goal)
        state.get_mutable_discrete_state(self._measured_index).SetFromVector(measured)
        state.get_mutable_discrete_state(self._clamp_count_index).SetFromVector([count])
        state.get_mutable_discrete_state(self._clamped_index).SetFromVector(clamped.astype(float))
        return EventStatus.Succeeded()
