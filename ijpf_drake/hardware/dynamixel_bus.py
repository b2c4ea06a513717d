"""The Yale Model O's Dynamixel motors: their configuration and the bus (no Drake).

Recommended use (the motors without a Diagram, as ``ijpf hardware check`` does)::

    from ijpf_drake.hardware.dynamixel_bus import DynamixelBus, DynamixelConfig

    with DynamixelBus(config=DynamixelConfig(port="/dev/ttyUSB0")) as bus:
        angles = bus.start()          # joint angles (rad), torque on, holding
        bus.write_goals(angles)
    # leaving the block holds the motors, switches their torque off, closes the port.

The Drake system that drives the hand with them is
:class:`ijpf_drake.hardware.dynamixel.DynamixelHandDriver`. Two layers here:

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
    position limits, checks that every motor is within its range, sets each
    goal to the present position and enables the torque, then returns the
    measured joint angles (so the hand does not jump).

    Never outside the limits: every goal the bus writes lies within the
    motor's configured range (:attr:`DynamixelBus.tick_limits`, the position
    limits it writes at start-up): :meth:`DynamixelBus.write_goals` clips
    into it, the hold at start-up and at shutdown never writes the position
    of a motor that is outside it, and a motor that starts outside its range
    stops the start with :class:`DynamixelRangeError` (one line: which motor,
    where it is, its range), its torque off. With ``move_into_range`` the
    start moves such a motor in instead, slowly: the servo's own speed bound
    (``profile_velocity`` / ``moving_speed``) is set to
    ``move_in_speed_rad_per_s``, its goal to the nearest end of its range,
    and the start waits until it is inside.

    Torque off, guaranteed: :meth:`DynamixelBus.shutdown` holds (one pass,
    given up at the first failure), then switches every motor's torque off,
    retrying each motor that did not acknowledge, round after round with a
    growing pause (10 ms doubling to 200 ms), until all have or
    ``shutdown_timeout_s`` has passed; SIGINT and SIGTERM wait until it is
    done (:class:`~ijpf_drake.hardware.signals.DeferSignals`). It returns
    the ids whose torque could not be confirmed off (also
    :attr:`DynamixelBus.torque_on_at_exit`) and logs an error naming each;
    a motor that never answered in this session (so was never switched on by
    it: a wrong id or protocol) is tried once and not counted. It is
    idempotent.

    Every transaction is retried ``retries`` times on a communication
    failure (timeout, corrupted status packet, CRC error reported by the
    motor); then :class:`DynamixelCommunicationError` names the port, the
    motor id, the operation and the SDK's text (``getTxRxResult`` /
    ``getRxPacketError``). A motor that reports a hardware error (protocol
    2.0: the alert bit, then the hardware error status at address 70;
    protocol 1.0: the voltage, overheating or overload bit of the status
    byte) raises :class:`DynamixelHardwareError` with its meaning; it is
    never retried. Every fault seen is counted, per motor and per kind
    (:data:`FAULT_KINDS`; :meth:`DynamixelBus.fault_report`), and the first
    of each kind is logged as a warning.

Errors derive from :class:`DynamixelError` (a ``RuntimeError``).
"""


import dataclasses
import logging
import math
import select
import time

import numpy as np

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.signals import DeferSignals

_logger = logging.getLogger(__name__)

MOTOR_NAMES = ("abduction", "right", "left", "thumb")
FINGER_NAMES = MOTOR_NAMES[1:]
POSITION_MODE = 3
CURRENT_BASED_POSITION_MODE = 5

FAULT_KINDS = ("checksum", "timeout", "hardware_error", "limit_error", "other", "retry")
"""The kinds of fault the bus counts: ``checksum`` (a corrupted status packet, or a
motor that received a corrupted instruction), ``timeout`` (no status packet),
``hardware_error`` (a status packet with the hardware-error bits),
``limit_error`` (a motor refused a value beyond a limit), ``other`` (a failed
transmission, a busy port, another instruction error) and ``retry`` (each
repeated attempt)."""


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
        move_into_range: a motor outside its range at start-up is moved in
            slowly (True) instead of refusing the start (False, the
            default).
        move_in_speed_rad_per_s: the speed of that move (rad/s of the shaft).
        shutdown_timeout_s: how long the shutdown keeps retrying the
            torque-off of a motor that does not acknowledge it (s).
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
    move_into_range: bool = False
    move_in_speed_rad_per_s: float = 0.2
    shutdown_timeout_s: float = 2.0


class DynamixelError(RuntimeError):
    """A failure of the Dynamixel bus; its message is one line.

    Attributes (``None`` where they do not apply): ``port``, ``motor_id``,
    ``operation`` (what was being done, e.g. ``"reading present_position"``),
    ``sdk_message`` (the SDK's text); and, when a failed start shut the bus
    down, ``torque_on_at_exit`` (ids) and ``bus_faults``
    (:meth:`DynamixelBus.fault_report`).
    """

    def __init__(
        self,
        message: str,
        *,
        port: str | None = None,
        motor_id: int | None = None,
        operation: str | None = None,
        sdk_message: str | None = None,
    ):
        super().__init__(message)
        self.port = port
        self.motor_id = motor_id
        self.operation = operation
        self.sdk_message = sdk_message
        self.torque_on_at_exit: list[int] | None = None
        self.bus_faults: dict | None = None


class DynamixelCommunicationError(DynamixelError):
    """A transaction failed after its retries (or a motor refused it)."""


class DynamixelHardwareError(DynamixelError):
    """A motor reported a hardware error.

    Attributes (besides :class:`DynamixelError`'s): ``bits`` (the raw error
    bits), ``meaning`` (words from
    :func:`~ijpf_drake.hardware.dynamixel_protocol.DescribeHardwareError`).
    """

    def __init__(self, message: str, *, bits: int, meaning: str, **kwargs):
        super().__init__(message, **kwargs)
        self.bits = bits
        self.meaning = meaning


class DynamixelRangeError(DynamixelError):
    """A motor is outside its configured range at start-up (the start is refused)."""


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
    if not config.move_in_speed_rad_per_s > 0:
        raise ValueError(
            f"move_in_speed_rad_per_s {config.move_in_speed_rad_per_s!r} must be positive"
        )
    if not config.shutdown_timeout_s >= 0:
        raise ValueError(f"shutdown_timeout_s {config.shutdown_timeout_s!r} must be >= 0")
    return model


def _Times(count: int) -> str:
    return f"{count} time" if count == 1 else f"{count} times"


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


class _FaultCounter:
    """Faults seen on one bus, per motor id (``None``: the bus itself) and per kind."""

    def __init__(self, port_name: str, ids):
        self._port_name = port_name
        self._counts: dict[int | None, dict[str, int]] = {
            motor_id: dict.fromkeys(FAULT_KINDS, 0) for motor_id in ids
        }
        self._warned: set[str] = set()

    def add(self, motor_id: int | None, kind: str, what: str, text: str) -> None:
        counts = self._counts.setdefault(motor_id, dict.fromkeys(FAULT_KINDS, 0))
        counts[kind] += 1
        if kind in self._warned or kind == "retry":
            return
        self._warned.add(kind)
        where = "the bus" if motor_id is None else f"motor id {motor_id}"
        _logger.warning(
            "Dynamixel %s fault on port %r, %s, %s: %s (every fault is counted in the run's "
            "summary.json, bus_faults; this kind is not logged again)",
            kind,
            self._port_name,
            where,
            what,
            text,
        )

    def report(self) -> dict:
        by_kind = dict.fromkeys(FAULT_KINDS, 0)
        by_motor = {}
        for motor_id, counts in self._counts.items():
            by_motor["bus" if motor_id is None else str(motor_id)] = dict(counts)
            for kind, count in counts.items():
                by_kind[kind] += count
        return {"by_kind": by_kind, "by_motor": by_motor}


class DynamixelBus:
    """The Model O motors on one serial port (plain Python over dynamixel-sdk).

    Args:
        config: the :class:`DynamixelConfig`.

    Use as a context manager, or call :meth:`start` and :meth:`shutdown`.
    Positions and goals are joint angles (rad) in motor order.

    Attributes:
        tick_limits: per motor (motor order), the ``(low, high)`` goal ticks
            of its configured range, the position limits written at start-up.
        torque_on_at_exit: after :meth:`shutdown`, the ids whose torque could
            not be confirmed off; ``None`` before.
    """

    def __init__(self, *, config: DynamixelConfig):
        self.model = ValidateDynamixelConfig(config)
        self.config = config
        self.tick_limits = [
            tuple(sorted(int(t) for t in self._ToTicks(motor, np.array(joint_range))))
            for motor, joint_range in enumerate(_JointRanges(config))
        ]
        self.torque_on_at_exit: list[int] | None = None
        self._faults = _FaultCounter(config.port, config.ids)
        self._port = None
        self._packet = None
        self._sync_write = None
        self._sync_read = None
        self._closed = False
        self._torque_may_be_on = False
        self._answered: set[int] = set()  # the motors that answered in this session

    # ------------------------------------------------------------- properties
    @property
    def port_name(self) -> str:
        return self.config.port

    @property
    def is_open(self) -> bool:
        return self._port is not None and bool(self._port.is_open) and not self._closed

    def fault_report(self) -> dict:
        """The faults seen so far: ``{"by_kind": {kind: n}, "by_motor": {"id": {kind: n}}}``.

        Kinds are :data:`FAULT_KINDS`; ``by_motor`` has every configured id
        (as a string) and ``"bus"`` for a sync write that failed to go out.
        """
        return self._faults.report()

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
                operation="opening the port",
                sdk_message=str(error),
            ) from error
        if not opened or not port.setBaudRate(self.config.baud_rate):
            if port.is_open:
                port.closePort()
            raise DynamixelCommunicationError(
                f"cannot set baud rate {self.config.baud_rate!r} on Dynamixel port "
                f"{self.port_name!r} (not a standard rate?)",
                port=self.port_name,
                operation="setting the baud rate",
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
        """Open, check the models, configure, check the ranges, hold, enable torque.

        Returns the measured angles. A motor outside its range raises
        :class:`DynamixelRangeError` (or is moved in, with ``move_into_range``).
        """
        self.open()
        self._torque_may_be_on = True  # until configure() has switched it off
        self.check_models()
        self.configure()
        self._torque_may_be_on = False
        self.check_ranges()
        self.hold()
        self._torque_may_be_on = True
        self.enable_torque()
        return self.read_positions()

    def shutdown(self) -> list[int]:
        """Hold, switch every torque off (retried, see the module docstring), close.

        Returns the ids whose torque could not be confirmed off. Idempotent;
        never raises a :class:`DynamixelError`.
        """
        if self._closed:
            return list(self.torque_on_at_exit or [])
        with DeferSignals():
            pending = []
            if self.is_open:
                self._port.is_using = False  # an interrupted transaction leaves it set
                if self._torque_may_be_on:  # else nothing can move: no goal to write
                    self._HoldForShutdown()
                pending = self._TorqueOffAll()
            elif self._torque_may_be_on:
                pending = [i for i in self.config.ids if i in self._answered]
            self.torque_on_at_exit = pending
            self.close()
        return list(pending)

    def _HoldForShutdown(self) -> None:
        """Goal = present position for each motor in its range; stops at the first failure."""
        for motor, motor_id in enumerate(self.config.ids):
            try:
                present = self._PresentTicks(motor_id, retries=0)
                low, high = self.tick_limits[motor]
                if low <= present <= high:
                    self.write_item(
                        motor_id, "goal_position", present, retries=0, check_hardware=False
                    )
            except DynamixelError as error:
                _logger.warning(
                    "Dynamixel shutdown on %r: hold skipped from motor id %d on (%s); "
                    "switching the torque off",
                    self.port_name,
                    motor_id,
                    error,
                )
                return

    def _TorqueOffAll(self) -> list[int]:
        from dynamixel_sdk import COMM_SUCCESS

        address = self.model.item("torque_enable").address
        deadline = time.monotonic() + self.config.shutdown_timeout_s
        pending = list(self.config.ids)
        texts: dict[int, str] = {}
        pause = 0.01
        first_round = True
        while pending:
            for motor_id in list(pending):
                if not first_round:
                    self._faults.add(motor_id, "retry", "switching the torque off", "")
                self._port.is_using = False
                result, error = self._packet.write1ByteTxRx(self._port, motor_id, address, 0)
                if result == COMM_SUCCESS and not self._TorqueOffRefused(error):
                    self._answered.add(motor_id)
                    pending.remove(motor_id)
                    continue
                if result == COMM_SUCCESS:
                    text = self._packet.getRxPacketError(error)
                    kind = "checksum" if self._IsRetryableStatus(error) else "other"
                else:
                    text = self._packet.getTxRxResult(result)
                    kind = self._ResultKind(result)
                texts[motor_id] = text
                self._faults.add(motor_id, kind, "switching the torque off", text)
            if first_round:
                for motor_id in [i for i in pending if i not in self._answered]:
                    # Never switched on by this session; nothing says it is on.
                    _logger.warning(
                        "Dynamixel motor id %d on %r never answered: its torque state is "
                        "unknown (this session did not switch it on)",
                        motor_id,
                        self.port_name,
                    )
                    pending.remove(motor_id)
            first_round = False
            remaining = deadline - time.monotonic()
            if not pending or remaining <= 0:
                break
            time.sleep(min(pause, remaining))
            pause = min(2.0 * pause, 0.2)
        for motor_id in pending:
            _logger.error(
                "TORQUE STILL ON: Dynamixel motor id %d on port %r did not acknowledge its "
                "torque-off for %.1f s (%s); it may still hold its goal: switch off its power",
                motor_id,
                self.port_name,
                self.config.shutdown_timeout_s,
                texts.get(motor_id, "no attempt"),
            )
        return pending

    def _TorqueOffRefused(self, error: int) -> bool:
        """Whether a status error byte says the torque-off instruction was not carried out."""
        if self.config.protocol == 2:
            return bool(error & ~dxl.STATUS_ALERT_BIT)
        # Protocol 1.0: range, checksum and instruction errors reject the packet; the
        # other bits (voltage, angle limit, overheating, overload) are conditions.
        return bool(error & (0x08 | dxl.PROTOCOL1_CHECKSUM_BIT | 0x40))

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
                    f"(model number {self.model.model_number})",
                    port=self.port_name,
                    motor_id=motor_id,
                    operation="checking the model",
                )
            numbers[motor_id] = number
        return numbers

    def configure(self) -> None:
        """Torque off, then operating mode, current limit and position limits."""
        self.disable_torque()
        model = self.model
        for motor, motor_id in enumerate(self.config.ids):
            low, high = self.tick_limits[motor]
            if model.protocol == 2:
                self.write_item(motor_id, "operating_mode", self.config.operating_mode)
                if model.current_unit_ma > 0:
                    units = round(self.config.current_limit_ma / model.current_unit_ma)
                    self.write_item(motor_id, "current_limit", units)
            low_name, high_name = model.position_limit_items()
            self.write_item(motor_id, low_name, low)
            self.write_item(motor_id, high_name, high)

    def check_ranges(self) -> None:
        """Refuse a motor outside its range, or move it in (``move_into_range``).

        Call with the torque off (after :meth:`configure`).
        """
        outside = []
        for motor, motor_id in enumerate(self.config.ids):
            present = self._PresentTicks(motor_id)
            low, high = self.tick_limits[motor]
            if not low <= present <= high:
                outside.append((motor, present))
        if not outside:
            return
        if not self.config.move_into_range:
            parts = [self._DescribeOutside(motor, present) for motor, present in outside]
            first = outside[0][0]
            raise DynamixelRangeError(
                f"Dynamixel start refused on port {self.port_name!r}: {'; '.join(parts)}; "
                f"turn {'it' if len(outside) == 1 else 'them'} into range by hand (the torque "
                "is off) or set hardware.dynamixel.move_into_range: true to move in slowly",
                port=self.port_name,
                motor_id=self.config.ids[first],
                operation="checking the start-up position",
            )
        self._MoveIntoRange(outside)

    def _DescribeOutside(self, motor: int, present: int) -> str:
        low, high = self.tick_limits[motor]
        angles = sorted(self._TicksToRadians(motor, t) for t in (low, high))
        return (
            f"the {MOTOR_NAMES[motor]} motor (id {self.config.ids[motor]}) is at "
            f"{self._TicksToRadians(motor, present):.3f} rad ({present} ticks), outside its "
            f"range [{angles[0]:.3f}, {angles[1]:.3f}] rad ({low}..{high} ticks)"
        )

    def _MoveIntoRange(self, outside: list[tuple[int, int]]) -> None:
        model = self.model
        speed_item = model.speed_item()
        rpm = self.config.move_in_speed_rad_per_s * 60.0 / (2.0 * math.pi)
        units = max(1, round(rpm / model.velocity_unit_rpm))
        previous = {}
        distance = 0.0
        for motor, present in outside:
            motor_id = self.config.ids[motor]
            low, high = self.tick_limits[motor]
            target = low if present < low else high
            distance = max(distance, abs(target - present) * 2.0 * math.pi / model.ticks_per_turn)
            _logger.warning(
                "Dynamixel start on %r: %s; moving it to %d ticks at %.2f rad/s (move_into_range)",
                self.port_name,
                self._DescribeOutside(motor, present),
                target,
                self.config.move_in_speed_rad_per_s,
            )
            previous[motor_id] = self.read_item(motor_id, speed_item)
            self.write_item(motor_id, speed_item, units)
            self.write_item(motor_id, "goal_position", target)
            self._torque_may_be_on = True
            self.write_item(motor_id, "torque_enable", 1)
        timeout = 1.5 * distance / self.config.move_in_speed_rad_per_s + 2.0
        deadline = time.monotonic() + timeout
        waiting = list(outside)
        while waiting:
            waiting = [
                (motor, present)
                for motor, present in waiting
                if not self.tick_limits[motor][0]
                <= self._PresentTicks(self.config.ids[motor])
                <= self.tick_limits[motor][1]
            ]
            if waiting and time.monotonic() > deadline:
                motor = waiting[0][0]
                raise DynamixelRangeError(
                    f"Dynamixel start on port {self.port_name!r}: the {MOTOR_NAMES[motor]} motor "
                    f"(id {self.config.ids[motor]}) did not reach its range within "
                    f"{timeout:.1f} s (move_into_range); is it blocked?",
                    port=self.port_name,
                    motor_id=self.config.ids[motor],
                    operation="moving into range",
                )
            if waiting:
                time.sleep(0.02)
        for motor_id, value in previous.items():
            self.write_item(motor_id, speed_item, value)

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
        """Set each motor's goal to its present position, clipped into its range (all are tried)."""

        def Hold(motor, motor_id):
            present = self._PresentTicks(motor_id, retries=retries, check_hardware=check_hardware)
            low, high = self.tick_limits[motor]
            self.write_item(
                motor_id,
                "goal_position",
                min(max(present, low), high),
                retries=retries,
                check_hardware=check_hardware,
            )

        failures = []
        for motor, motor_id in enumerate(self.config.ids):
            try:
                Hold(motor, motor_id)
            except DynamixelError as error:
                failures.append(error)
        if failures:
            raise failures[0]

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
        """Sync-write goal joint angles (rad, motor order), clipped into :attr:`tick_limits`.

        Clamp beforehand (the driver does, and counts it); the clip here only
        keeps a rounded tick from passing a limit.
        """
        angles = np.asarray(angles, dtype=float)
        if angles.shape != (len(MOTOR_NAMES),) or not np.all(np.isfinite(angles)):
            raise ValueError(f"goals {angles!r} must be 4 finite angles (rad) {MOTOR_NAMES}")
        ticks = [
            min(max(int(self._ToTicks(motor, angle)), self.tick_limits[motor][0]),
                self.tick_limits[motor][1])
            for motor, angle in enumerate(angles)
        ]  # fmt: skip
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
    def ping(
        self, motor_id: int, *, check_hardware: bool = True, retries: int | None = None
    ) -> int:
        """The model number of motor ``motor_id``."""

        def Ping():
            number, result, error = self._packet.ping(self._port, motor_id)
            return result, error, number

        return self._Transact(
            motor_id, "pinging", Ping, retries=retries, check_hardware=check_hardware
        )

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
        what = f"sync writing {name}"
        result = COMM_SUCCESS - 1
        for attempt in range(self.config.retries + 1):
            if attempt:
                self._faults.add(None, "retry", what, "")
            result = group.txPacket()
            if result == COMM_SUCCESS:
                return
            self._faults.add(None, "other", what, self._packet.getTxRxResult(result))
        text = self._packet.getTxRxResult(result)
        raise DynamixelCommunicationError(
            f"{what} on Dynamixel port {self.port_name!r} failed: {text}",
            port=self.port_name,
            operation=what,
            sdk_message=text,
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
        what = f"sync reading {name}"
        failed_id, result, error = None, COMM_SUCCESS, 0
        for attempt in range(self.config.retries + 1):
            if attempt:
                self._faults.add(failed_id, "retry", what, "")
            result = group.txPacket()
            if result != COMM_SUCCESS:
                failed_id = None
                self._faults.add(None, "other", what, self._packet.getTxRxResult(result))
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
                self._answered.update(values)
                for motor_id, error in errors.items():
                    self._CheckStatusError(motor_id, error, what)
                return values
            text = self._packet.getTxRxResult(result)
            self._faults.add(failed_id, self._ResultKind(result), what, text)
            _logger.info(
                "Dynamixel %s on %r, attempt %d: motor %s: %s",
                what,
                self.port_name,
                attempt + 1,
                failed_id,
                text,
            )
        text = self._packet.getTxRxResult(result)
        raise DynamixelCommunicationError(
            f"Dynamixel motor id {failed_id} on port {self.port_name!r}: {what} "
            f"failed {_Times(self.config.retries + 1)}: {text}",
            port=self.port_name,
            motor_id=failed_id,
            operation=what,
            sdk_message=text,
        )

    # ------------------------------------------------------------- internal
    def _RequireOpen(self) -> None:
        if not self.is_open:
            raise DynamixelError(
                f"the Dynamixel port {self.port_name!r} is not open", port=self.port_name
            )

    def _PresentTicks(self, motor_id: int, **options) -> int:
        raw = self.read_item(motor_id, "present_position", **options)
        return dxl.ToSigned(raw, self.model.item("present_position").size)

    def _ToTicks(self, motor: int, angle):
        return dxl.RadiansToTicks(
            angle,
            model=self.model,
            direction=self.config.directions[motor],
            offset=self.config.offsets[motor],
        )

    def _TicksToRadians(self, motor: int, ticks: int) -> float:
        return dxl.TicksToRadians(
            ticks,
            model=self.model,
            direction=self.config.directions[motor],
            offset=self.config.offsets[motor],
        )

    def _ToRadians(self, motor: int, raw: int) -> float:
        return self._TicksToRadians(
            motor, dxl.ToSigned(raw, self.model.item("present_position").size)
        )

    @staticmethod
    def _ResultKind(result: int) -> str:
        from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT

        return {COMM_RX_TIMEOUT: "timeout", COMM_RX_CORRUPT: "checksum"}.get(result, "other")

    def _Transact(self, motor_id, what, transaction, *, retries=None, check_hardware=True):
        from dynamixel_sdk import COMM_SUCCESS

        self._RequireOpen()
        retries = self.config.retries if retries is None else retries
        text = ""
        for attempt in range(retries + 1):
            if attempt:
                self._faults.add(motor_id, "retry", what, "")
            result, error, value = transaction()
            if result != COMM_SUCCESS:
                text = self._packet.getTxRxResult(result)
                self._faults.add(motor_id, self._ResultKind(result), what, text)
            elif error and self._IsRetryableStatus(error):
                text = self._packet.getRxPacketError(error)
                self._faults.add(motor_id, "checksum", what, text)
            else:
                self._answered.add(motor_id)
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
            f"{_Times(retries + 1)}: {text}",
            port=self.port_name,
            motor_id=motor_id,
            operation=what,
            sdk_message=text,
        )

    def _IsRetryableStatus(self, error: int) -> bool:
        # The motor received a corrupted instruction packet.
        if self.config.protocol == 2:
            return (error & ~dxl.STATUS_ALERT_BIT) == dxl.STATUS_ERROR_CRC
        return bool(error & dxl.PROTOCOL1_CHECKSUM_BIT)

    def _CheckStatusError(
        self, motor_id: int, error: int, what: str, *, check_hardware: bool = True
    ) -> None:
        if not error:
            return
        if self.config.protocol == 2:
            instruction_error = error & ~dxl.STATUS_ALERT_BIT
            hardware = bool(error & dxl.STATUS_ALERT_BIT)
            limit = instruction_error in (dxl.STATUS_ERROR_DATA_LIMIT, dxl.STATUS_ERROR_DATA_RANGE)
        else:
            instruction_error = error & ~dxl.PROTOCOL1_HARDWARE_ERROR_MASK & 0x7F
            hardware = bool(error & dxl.PROTOCOL1_HARDWARE_ERROR_MASK)
            limit = bool(instruction_error & dxl.PROTOCOL1_ANGLE_LIMIT_BIT)
        if hardware:
            self._faults.add(motor_id, "hardware_error", what, f"status error byte {error:#04x}")
        if instruction_error:
            text = self._packet.getRxPacketError(instruction_error)
            self._faults.add(motor_id, "limit_error" if limit else "other", what, text)
            raise DynamixelCommunicationError(
                f"Dynamixel motor id {motor_id} on port {self.port_name!r} refused {what}: {text}",
                port=self.port_name,
                motor_id=motor_id,
                operation=what,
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
            f"error (bits {bits:#04x}) while {what}: {meaning}",
            port=self.port_name,
            motor_id=motor_id,
            operation=what,
            sdk_message=meaning,
            bits=bits,
            meaning=meaning,
        )
