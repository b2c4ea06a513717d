"""The Dynamixel bus and the DynamixelHandDriver LeafSystem against the emulator."""

import logging

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel import DynamixelHandDriver
from ijpf_drake.hardware.dynamixel_bus import (
    DynamixelBus,
    DynamixelCommunicationError,
    DynamixelError,
    DynamixelHardwareError,
)
from tests.hardware.emulated_hand import START_ANGLES, StartTicks


def _Diagram(driver, goals):
    builder = DiagramBuilder()
    builder.AddSystem(driver)
    if goals is not None:
        source = builder.AddSystem(ConstantVectorSource(np.asarray(goals, dtype=float)))
        builder.Connect(source.get_output_port(), driver.GetInputPort("hand.position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = driver.GetMyContextFromRoot(simulator.get_context())
    return simulator, context


def _Measured(driver, context):
    return driver.GetOutputPort("hand.position_measured").Eval(context)


def _Instructions(emulator, instruction):
    return [entry for entry in emulator.log if entry[0] == instruction]


def test_start_up_sequence(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelHandDriver(config=config) as driver:
        log = [(instruction, motor_id, bytes(p)) for instruction, motor_id, p in emulator.log]
        pings = [
            motor_id for instruction, motor_id, _ in log if instruction == dxl.INSTRUCTION_PING
        ]
        assert pings == config.ids
        assert log[: len(config.ids)] == [(dxl.INSTRUCTION_PING, i, b"") for i in config.ids]

        def FirstWrite(address, value=None):
            for index, (instruction, _, params) in enumerate(log):
                if instruction == dxl.INSTRUCTION_WRITE and params[0] == address:
                    if value is None or params[2] == value:
                        return index
            raise AssertionError(f"no write to address {address}")

        torque_off, mode, current = FirstWrite(64, 0), FirstWrite(11), FirstWrite(38)
        limits, torque_on = FirstWrite(48), FirstWrite(64, 1)
        assert len(config.ids) <= torque_off < mode < torque_on
        assert current < torque_on and limits < torque_on
        for motor_id in config.ids:
            assert emulator.peek(motor_id, "torque_enable") == 1
            assert emulator.peek(motor_id, "operating_mode") == 3
            assert emulator.peek(motor_id, "current_limit") == round(1000.0 / 2.69)
        # The position limits bracket each motor's configured range.
        right_min = emulator.peek(2, "min_position_limit")
        right_max = emulator.peek(2, "max_position_limit")
        model = dxl.GetMotorModel(config.motor_model)
        assert right_min == dxl.RadiansToTicks(0.0, model=model, offset=config.offsets[1])
        assert right_max == dxl.RadiansToTicks(
            config.finger_goal_max[1], model=model, offset=config.offsets[1]
        )
        # The hand does not jump: goals were set to the present positions, and the
        # first output is the measured position.
        for motor_id, ticks in zip(config.ids, StartTicks(config)):
            assert emulator.peek(motor_id, "goal_position") == ticks
        simulator, context = _Diagram(driver, goals=None)
        np.testing.assert_allclose(_Measured(driver, context), START_ANGLES[1:], atol=2e-3)
        simulator.AdvanceTo(0.1)  # input not connected: the goal stays put
        np.testing.assert_allclose(_Measured(driver, context), START_ANGLES[1:], atol=2e-3)
        np.testing.assert_allclose(driver.goal_sent(context), START_ANGLES[1:], atol=2e-3)


def test_wrong_model_is_refused(bus_and_config):
    emulator, config = bus_and_config
    emulator.poke(3, "model_number", 1060)
    with pytest.raises(DynamixelError, match=r"motor id 3 .* 1060 .*'XM430-W350'"):
        DynamixelHandDriver(config=config)
    assert emulator.peek(1, "torque_enable") == 0


def test_goals_are_written_and_positions_read_through_a_diagram(bus_and_config):
    emulator, config = bus_and_config
    goals = [1.2, 1.0, 0.2]
    with DynamixelHandDriver(config=config) as driver:
        simulator, context = _Diagram(driver, goals)
        simulator.set_target_realtime_rate(1.0)
        simulator.AdvanceTo(0.04)
        early = _Measured(driver, context).copy()
        simulator.AdvanceTo(0.6)
        late = _Measured(driver, context).copy()
        assert np.all(np.abs(late - goals) <= np.abs(early - goals))
        np.testing.assert_allclose(late, goals, atol=5e-3)
        model = dxl.GetMotorModel(config.motor_model)
        for motor, (motor_id, angle) in enumerate(
            zip(config.ids, [config.abduction_angle] + goals)
        ):
            expected = dxl.RadiansToTicks(
                angle, model=model, direction=config.directions[motor], offset=config.offsets[motor]
            )
            assert emulator.peek(motor_id, "goal_position") == expected
        assert _Instructions(emulator, dxl.INSTRUCTION_SYNC_WRITE)
        assert _Instructions(emulator, dxl.INSTRUCTION_SYNC_READ)
        assert driver.clamp_count(context) == 0
    for motor_id in config.ids:
        assert emulator.peek(motor_id, "torque_enable") == 0


def test_goals_outside_the_range_are_clamped_counted_and_logged(bus_and_config, caplog):
    emulator, config = bus_and_config
    with DynamixelHandDriver(config=config) as driver:
        simulator, context = _Diagram(driver, [-1.0, 10.0, 0.5])
        with caplog.at_level(logging.WARNING, logger="ijpf_drake.hardware.dynamixel"):
            simulator.AdvanceTo(0.1)
        updates = len(_Instructions(emulator, dxl.INSTRUCTION_SYNC_WRITE))
        assert updates >= 5
        assert driver.clamp_count(context) == 2 * updates
        np.testing.assert_allclose(driver.goal_sent(context), [0.0, config.finger_goal_max[1], 0.5])
        warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 2  # once per finger, when it starts being clamped
        assert "right finger goal -1.0" in warnings[0]
        assert "left finger goal 10.0" in warnings[1]
        model = dxl.GetMotorModel(config.motor_model)
        assert emulator.peek(3, "goal_position") == dxl.RadiansToTicks(
            config.finger_goal_max[1], model=model, direction=-1, offset=config.offsets[2]
        )


def test_non_finite_goal_raises(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelHandDriver(config=config) as driver:
        simulator, _ = _Diagram(driver, [0.5, np.nan, 0.5])
        with pytest.raises(ValueError, match="nan"):
            simulator.AdvanceTo(0.05)


def test_shutdown_holds_and_disables_torque_after_an_exception(bus_and_config):
    emulator, config = bus_and_config
    with pytest.raises(KeyboardInterrupt):
        with DynamixelHandDriver(config=config) as driver:
            simulator, _ = _Diagram(driver, [3.0, 3.0, 3.0])
            simulator.AdvanceTo(0.02)
            raise KeyboardInterrupt  # as Ctrl-C would, mid-motion
    for motor_id in config.ids:
        assert emulator.peek(motor_id, "torque_enable") == 0
    # Held: the goal was set to where the motor was, not left at 3 rad.
    model = dxl.GetMotorModel(config.motor_model)
    far = dxl.RadiansToTicks(3.0, model=model, offset=config.offsets[1])
    assert emulator.peek(2, "goal_position") != far
    for motor_id in config.ids:  # within what the motor moves between the read and the write
        held = emulator.peek(motor_id, "goal_position")
        assert abs(held - emulator.peek(motor_id, "present_position")) <= 100
    assert not driver.bus.is_open
    driver.close()  # idempotent
    driver.close()


def test_a_timeout_holds_and_names_port_and_motor(bus_and_config):
    emulator, config = bus_and_config
    config.retries = 2
    with DynamixelHandDriver(config=config) as driver:
        simulator, _ = _Diagram(driver, [0.8, 0.8, 0.8])
        simulator.AdvanceTo(0.05)
        emulator.set_silent(3)
        with pytest.raises(DynamixelCommunicationError) as caught:
            simulator.AdvanceTo(0.2)
        error = caught.value
        assert error.port == config.port and error.motor_id == 3
        message = str(error)
        assert repr(config.port) in message and "motor id 3" in message
        assert "There is no status packet" in message and "3 times" in message
        assert "hold their last goal" in message
        writes = len(_Instructions(emulator, dxl.INSTRUCTION_SYNC_WRITE))
        goals = [emulator.peek(i, "goal_position") for i in config.ids]
    # Nothing more was sent as a goal; the reachable motors were switched off.
    assert len(_Instructions(emulator, dxl.INSTRUCTION_SYNC_WRITE)) == writes
    assert [emulator.peek(i, "goal_position") for i in (1, 2, 4)] == [goals[0], goals[1], goals[3]]
    assert [emulator.peek(i, "torque_enable") for i in (1, 2, 4)] == [0, 0, 0]


def test_a_corrupted_status_packet_is_retried(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelBus(config=config) as bus:
        bus.start()
        before = len(_Instructions(emulator, dxl.INSTRUCTION_SYNC_READ))
        emulator.corrupt_replies(1)  # motor 1's status packet
        np.testing.assert_allclose(bus.read_positions(), START_ANGLES, atol=2e-3)
        assert len(_Instructions(emulator, dxl.INSTRUCTION_SYNC_READ)) == before + 2
        emulator.drop_replies(1)
        assert bus.ping(2) == 1020
        emulator.corrupt_replies(1)
        assert bus.read_item(4, "present_temperature") == 35
    with DynamixelHandDriver(config=config) as driver:
        simulator, _ = _Diagram(driver, [0.5, 0.6, 0.7])
        simulator.AdvanceTo(0.04)
        emulator.corrupt_replies(1)
        simulator.AdvanceTo(0.1)  # no exception


def test_a_hardware_error_stops_the_run_with_its_meaning(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelHandDriver(config=config) as driver:
        simulator, _ = _Diagram(driver, [0.5, 0.6, 0.7])
        simulator.AdvanceTo(0.04)
        emulator.set_hardware_error(2, 0x24)
        with pytest.raises(DynamixelHardwareError) as caught:
            simulator.AdvanceTo(0.2)
        assert caught.value.motor_id == 2 and caught.value.bits == 0x24
        assert "overheating" in str(caught.value) and "overload" in str(caught.value)
        assert driver.bus.read_hardware_errors() == {1: 0, 2: 0x24, 3: 0, 4: 0}
    assert [emulator.peek(i, "torque_enable") for i in config.ids] == [0, 0, 0, 0]


def test_protocol1_motors(bus_and_config_protocol1):
    emulator, config = bus_and_config_protocol1
    goals = [1.0, 0.9, 0.3]
    with DynamixelHandDriver(config=config) as driver:
        assert emulator.peek(2, "ccw_angle_limit") > emulator.peek(2, "cw_angle_limit")
        simulator, context = _Diagram(driver, goals)
        np.testing.assert_allclose(_Measured(driver, context), START_ANGLES[1:], atol=2e-3)
        simulator.set_target_realtime_rate(1.0)
        simulator.AdvanceTo(0.5)
        np.testing.assert_allclose(_Measured(driver, context), goals, atol=5e-3)
        emulator.set_hardware_error(4, 0x20)
        with pytest.raises(DynamixelHardwareError, match="motor id 4 .* overload"):
            simulator.AdvanceTo(0.6)
    assert [emulator.peek(i, "torque_enable") for i in config.ids] == [0, 0, 0, 0]


def test_an_absent_port_is_a_clear_error(tmp_path):
    from ijpf_drake.hardware.dynamixel_bus import DynamixelConfig

    config = DynamixelConfig(port=str(tmp_path / "ttyUSB9"))
    with pytest.raises(DynamixelCommunicationError, match="ttyUSB9"):
        DynamixelHandDriver(config=config)
