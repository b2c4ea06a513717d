"""The Yale Model O's Dynamixel motors as a Drake system: :class:`DynamixelHandDriver`.

Recommended use (a Diagram that drives the real hand)::

    from ijpf_drake.hardware.dynamixel import DynamixelHandDriver
    from ijpf_drake.hardware.dynamixel_bus import DynamixelConfig

    config = DynamixelConfig(port="/dev/ttyUSB0")       # the defaults: a Model O
    with DynamixelHandDriver(config=config) as driver:  # starts the motors
        builder.AddSystem(driver)
        ...                                             # connect hand.position
        simulator.AdvanceTo(t_final)
    # leaving the block (normally, by an exception or by Ctrl-C) holds the
    # motors where they are, switches their torque off and closes the port.

The configuration (:class:`~ijpf_drake.hardware.dynamixel_bus.DynamixelConfig`),
the bus (:class:`~ijpf_drake.hardware.dynamixel_bus.DynamixelBus`) and the
errors (:class:`~ijpf_drake.hardware.dynamixel_bus.DynamixelError` and its
subclasses) are :mod:`ijpf_drake.hardware.dynamixel_bus`'s; this module
imports them, so ``from ijpf_drake.hardware.dynamixel import DynamixelConfig``
works too.

:class:`DynamixelHandDriver`
    the Drake ``LeafSystem`` (input ``hand.position``, the three finger
    goals; output ``hand.position_measured``), which owns a bus: it starts
    the motors when constructed, every period (``update_rate_hz``) clips the
    requested goals into ``[finger_goal_min, finger_goal_max]`` (each clamp
    counted and the first per finger logged), writes them with the held
    abduction angle and reads the positions back. :func:`CloseAllDrivers`
    closes every driver still open (torque off).
"""

import logging
import weakref

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ijpf_drake.hardware.dynamixel_bus import (  # noqa: F401  (the bus's names, for users)
    CURRENT_BASED_POSITION_MODE,
    FAULT_KINDS,
    FINGER_NAMES,
    MOTOR_NAMES,
    POSITION_MODE,
    DynamixelBus,
    DynamixelCommunicationError,
    DynamixelConfig,
    DynamixelError,
    DynamixelHardwareError,
    DynamixelRangeError,
    MakePortHandler,
    ValidateDynamixelConfig,
)

_logger = logging.getLogger(__name__)


_OPEN_DRIVERS: "weakref.WeakSet[DynamixelHandDriver]" = weakref.WeakSet()


def CloseAllDrivers() -> dict[str, list[int]]:
    """Close every :class:`DynamixelHandDriver` not yet closed (torque off).

    Returns, per port, the ids whose torque could not be confirmed off.
    """
    return {driver.config.port: driver.close() for driver in list(_OPEN_DRIVERS)}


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
            :meth:`DynamixelBus.start`) when the system is constructed; if
            that fails, the bus is shut down and the error raised carries
            ``torque_on_at_exit`` and ``bus_faults``.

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
        except BaseException as error:
            torque_on = self.close()
            if isinstance(error, DynamixelError):
                error.torque_on_at_exit = torque_on
                error.bus_faults = bus.fault_report()
            raise
        _OPEN_DRIVERS.add(self)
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

    @property
    def torque_on_at_exit(self) -> list[int] | None:
        """After :meth:`close`, the ids whose torque could not be confirmed off."""
        return self._bus.torque_on_at_exit

    def fault_report(self) -> dict:
        """The bus's faults so far (:meth:`DynamixelBus.fault_report`)."""
        return self._bus.fault_report()

    def clamp_count(self, context) -> int:
        """How many finger goals have been clamped so far (from ``context``)."""
        return int(self._State(context, self._clamp_count_index)[0])

    def goal_sent(self, context) -> np.ndarray:
        """The finger goals (rad) written by the last update (from ``context``)."""
        return self._State(context, self._goal_index).copy()

    def close(self) -> list[int]:
        """Hold, switch the torque off, close the port (idempotent).

        Returns the ids whose torque could not be confirmed off.
        """
        self._finalizer()
        _OPEN_DRIVERS.discard(self)
        return list(self._bus.torque_on_at_exit or [])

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
        except DynamixelError as error:
            error.args = (
                f"{error}; at t = {context.get_time():.3f} s; no further goals are sent, "
                "the motors hold their last goal",
            )
            raise
        state.get_mutable_discrete_state(self._goal_index).SetFromVector(goal)
        state.get_mutable_discrete_state(self._measured_index).SetFromVector(measured)
        state.get_mutable_discrete_state(self._clamp_count_index).SetFromVector([count])
        state.get_mutable_discrete_state(self._clamped_index).SetFromVector(clamped.astype(float))
        return EventStatus.Succeeded()
