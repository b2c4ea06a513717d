"""The driver's safety: torque off at every exit, never a goal outside the limits, faults counted."""

import logging
import math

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
    DynamixelRangeError,
)
from ijpf_drake.hardware.emulator import DynamixelEmulator, FaultSchedule
from tests.hardware.emulated_hand import (
    EmulatorFor,
    MakeEmulatorAndConfig,
)

PROTOCOLS = [
    pytest.param(2, "XM430-W350", id="protocol2"),
    pytest.param(1, "MX-28", id="protocol1"),
]


def _Simulator(driver, goals):
    builder = DiagramBuilder()
    builder.AddSystem(driver)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(goals, dtype=float)))
    builder.Connect(source.get_output_port(), driver.GetInputPort("hand.position"))
    return Simulator(builder.Build())




@pytest.mark.parametrize("protocol, model", PROTOCOLS)
def test_a_12_timeout_burst_then_shutdown_leaves_every_torque_off(protocol, model):
    # The case: protocol 1.0 (and 2.0), a corrupted reply about every 50th,
    # and a burst of 12 timeouts during the run.
    _, config = MakeEmulatorAndConfig(protocol=protocol, motor_model=model)
    # The tests' latency timer (100 ms) makes each timeout 202 ms, six times the
    # default's: the torque-off window grows with it.
    config.shutdown_timeout_s = 6.0
    emulator = EmulatorFor(config, faults=FaultSchedule(corrupt_every=50, seed=7))
    with emulator:
        driver = DynamixelHandDriver(config=config)
        simulator = _Simulator(driver, [0.5, 0.6, 0.7])
        simulator.AdvanceTo(0.1)
        emulator.drop_replies(12)
        with pytest.raises(DynamixelCommunicationError, match="hold their last goal"):
            simulator.AdvanceTo(0.5)
        assert driver.close() == []
        assert driver.torque_on_at_exit == []
        assert emulator.torque_enabled() == []
    counted = driver.fault_report()["by_kind"]
    # Every timeout the emulator injected was seen and counted (on a loaded machine the
    # emulator's thread can also answer after the latency timer, a real timeout more:
    # 12 counted against 11 injected under a load of 11), and so was every corrupted
    # status packet (none was discarded unread with this seed).
    assert counted["timeout"] >= emulator.faults_injected["timeout"] >= 8
    assert counted["checksum"] == emulator.faults_injected["checksum"]
    assert counted["retry"] >= 3  # the run's read was retried before it gave up


def test_a_dead_bus_is_reported_as_torque_still_on(bus_and_config, caplog):
    emulator, config = bus_and_config
    config.shutdown_timeout_s = 0.5
    driver = DynamixelHandDriver(config=config)
    emulator.set_silent(2)
    emulator.set_silent(4)
    with caplog.at_level(logging.ERROR, logger="ijpf_drake.hardware.dynamixel_bus"):
        assert driver.close() == [2, 4]
    assert driver.close() == [2, 4]  # idempotent
    assert emulator.torque_enabled() == [2, 4]
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 2 and all(e.startswith("TORQUE STILL ON") for e in errors)
    assert "motor id 2" in errors[0] and repr(config.port) in errors[0]


@pytest.mark.parametrize("protocol, model", PROTOCOLS)
def test_a_start_outside_the_range_writes_no_out_of_range_goal(protocol, model):
    _, config = MakeEmulatorAndConfig(protocol=protocol, motor_model=model)
    angles = [math.radians(45.0), -0.3, 0.6, config.finger_goal_max[2] + 0.2]
    with EmulatorFor(config, angles) as emulator:
        with pytest.raises(DynamixelRangeError) as caught:
            DynamixelHandDriver(config=config)
        assert emulator.torque_enabled() == []
    message = str(caught.value)
    assert "\n" not in message
    assert repr(config.port) in message
    # The angles the motors were started at, read back through their ticks.
    high = config.finger_goal_max[2]
    assert "the right motor (id 2) is at -0.300 rad" in message
    assert f"the thumb motor (id 4) is at {high + 0.2:.3f} rad" in message
    assert f"outside its range [0.000, {high:.3f}] rad" in message
    assert "move_into_range" in message
    assert caught.value.motor_id == 2 and caught.value.torque_on_at_exit == []
    # The old start-up wrote the present positions (391 and 3651 ticks here) as goals.
    assert emulator.goal_record == []
    assert emulator.goals_outside_limits() == []


@pytest.mark.parametrize("protocol, model", PROTOCOLS)
def test_move_into_range_moves_in_slowly_and_within_the_limits(protocol, model):
    _, config = MakeEmulatorAndConfig(protocol=protocol, motor_model=model)
    config.move_into_range = True
    config.move_in_speed_rad_per_s = 1.0
    angles = [math.radians(45.0), -0.2, 0.6, 0.7]
    bus_model = dxl.GetMotorModel(model)
    speed_item = bus_model.speed_item()
    with EmulatorFor(config, angles) as emulator:
        with DynamixelHandDriver(config=config) as driver:
            low, high = driver.bus.tick_limits[1]
            assert low <= emulator.peek(2, "present_position") <= high
            assert emulator.peek(2, speed_item) == 0  # restored after the move
            assert driver.bus.read_positions()[1] == pytest.approx(0.0, abs=2e-3)
        # The move was made at the configured speed by the servo itself.
        item = bus_model.item(speed_item)
        writes = [
            int.from_bytes(bytes(parameters[-item.size :]), "little")
            for instruction, motor_id, parameters in emulator.log
            if instruction == dxl.INSTRUCTION_WRITE
            and motor_id == 2
            and parameters[0] | (parameters[1] << 8 if protocol == 2 else 0) == item.address
        ]
        units = round(60.0 / (2.0 * math.pi) / bus_model.velocity_unit_rpm)
        assert writes == [units, 0]
    assert emulator.goals_outside_limits() == []
    assert emulator.goal_record[0].motor_id == 2 and emulator.goal_record[0].ticks == low


def test_goals_are_clipped_to_the_tick_limits(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelBus(config=config) as bus:
        bus.start()
        # Past the range by less than half a tick in radians, and far past it.
        bus.write_goals([config.abduction_angle, -1e-9, 100.0, config.finger_goal_max[2]])
        assert bus.read_positions() is not None
        assert emulator.peek(2, "goal_position") == bus.tick_limits[1][0]
        assert emulator.peek(3, "goal_position") == bus.tick_limits[2][0]  # direction -1
    assert emulator.goals_outside_limits() == []


def test_a_limit_refusal_is_a_clear_error_and_counted(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelBus(config=config) as bus:
        bus.start()
        with pytest.raises(DynamixelCommunicationError, match="refused writing goal_position=10"):
            bus.write_item(2, "goal_position", 10)
        assert bus.fault_report()["by_motor"]["2"]["limit_error"] == 1


def test_faults_are_counted_per_motor_and_kind_and_warned_once_per_kind(bus_and_config, caplog):
    emulator, config = bus_and_config
    with DynamixelBus(config=config) as bus:
        bus.start()
        with caplog.at_level(logging.WARNING, logger="ijpf_drake.hardware.dynamixel_bus"):
            for _ in range(2):
                emulator.corrupt_replies(1)
                assert bus.read_item(4, "present_temperature") == 35
            emulator.drop_replies(2)
            assert bus.ping(3) == 1020
            emulator.corrupt_replies(1)  # motor 1's status of the next sync read
            bus.read_positions()
        report = bus.fault_report()
    assert report["by_motor"]["4"] == {
        **dict.fromkeys(report["by_kind"], 0),
        "checksum": 2,
        "retry": 2,
    }
    assert report["by_motor"]["3"]["timeout"] == 2 and report["by_motor"]["3"]["retry"] == 2
    assert report["by_motor"]["1"]["checksum"] == 1
    assert report["by_kind"]["checksum"] == 3 and report["by_kind"]["timeout"] == 2
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert "checksum fault" in warnings[0] and "motor id 4" in warnings[0]
    assert "timeout fault" in warnings[1] and "summary.json" in warnings[1]


def test_a_hardware_error_is_counted(bus_and_config):
    emulator, config = bus_and_config
    with DynamixelHandDriver(config=config) as driver:
        simulator = _Simulator(driver, [0.5, 0.6, 0.7])
        simulator.AdvanceTo(0.04)
        emulator.set_hardware_error(2, 0x04)
        with pytest.raises(Exception, match="overheating"):
            simulator.AdvanceTo(0.2)
    assert driver.fault_report()["by_motor"]["2"]["hardware_error"] >= 1
    assert emulator.torque_enabled() == []


def test_a_motor_that_never_answered_is_not_reported_on(caplog):
    _, config = MakeEmulatorAndConfig()
    with DynamixelEmulator(ids=[1, 2, 4], initial_positions_ticks=[2048] * 3) as emulator:
        config.port = emulator.port_name
        with caplog.at_level(logging.WARNING, logger="ijpf_drake.hardware.dynamixel_bus"):
            with pytest.raises(
                DynamixelCommunicationError, match="motor id 3 .* pinging"
            ) as caught:
                DynamixelHandDriver(config=config)
        assert emulator.torque_enabled() == []
    assert caught.value.torque_on_at_exit == []
    assert any(
        "motor id 3" in r.getMessage() and "never answered" in r.getMessage()
        for r in caplog.records
    )
