"""The emulated bus, spoken to by the real dynamixel-sdk through the pseudo-terminal."""

import os
import select
import tty

import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel_bus import MakePortHandler
from ijpf_drake.hardware.emulator import DynamixelEmulator
from tests.hardware.emulated_hand import LATENCY_MS


@pytest.fixture
def sdk2():
    with DynamixelEmulator(ids=[1, 2, 3], model="XM430-W350") as emulator:
        port = MakePortHandler(emulator.port_name, LATENCY_MS)
        assert port.openPort() and port.setBaudRate(57600)
        yield emulator, port, PacketHandler(2.0)
        port.closePort()


@pytest.fixture
def sdk1():
    with DynamixelEmulator(ids=[1, 2], model="MX-28") as emulator:
        port = MakePortHandler(emulator.port_name, LATENCY_MS)
        assert port.openPort() and port.setBaudRate(57600)
        yield emulator, port, PacketHandler(1.0)
        port.closePort()


def _Capture(send):
    """The bytes the SDK writes for ``send(port)``, read from a bare pty."""
    master, slave = os.openpty()
    tty.setraw(slave)
    port = MakePortHandler(os.ttyname(slave), 0.0)
    try:
        assert port.openPort()
        send(port)
        data = b""
        while select.select([master], [], [], 0.2)[0]:
            data += os.read(master, 1024)
        return data
    finally:
        port.closePort()
        os.close(master)
        os.close(slave)


def test_packets_match_the_sdk_byte_for_byte():
    ph2 = PacketHandler(2.0)
    written = _Capture(lambda port: ph2.write4ByteTxOnly(port, 7, 116, 0x01020304))
    assert written == dxl.MakePacket2(7, dxl.INSTRUCTION_WRITE, bytes([116, 0, 4, 3, 2, 1]))
    ph1 = PacketHandler(1.0)
    written = _Capture(lambda port: ph1.write2ByteTxOnly(port, 3, 30, 0x0123))
    assert written == dxl.MakePacket1(3, dxl.INSTRUCTION_WRITE, bytes([30, 0x23, 0x01]))


def test_protocol2_ping_read_write(sdk2):
    emulator, port, ph = sdk2
    number, result, error = ph.ping(port, 2)
    assert (number, result, error) == (1020, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 11) == (3, COMM_SUCCESS, 0)  # operating mode
    assert ph.write1ByteTxRx(port, 2, 11, 5) == (COMM_SUCCESS, 0)
    assert emulator.peek(2, "operating_mode") == 5
    assert ph.write4ByteTxRx(port, 2, 116, 2500) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 2, 116) == (2500, COMM_SUCCESS, 0)
    # EEPROM is locked while the torque is on: the SDK reports the access error.
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (COMM_SUCCESS, 0)
    result, error = ph.write1ByteTxRx(port, 2, 11, 3)
    assert result == COMM_SUCCESS and "not available" in ph.getRxPacketError(error)
    # An id that is not on the bus does not answer.
    assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT


def test_protocol2_status_packets_are_stuffed(sdk2):
    emulator, port, ph = sdk2
    emulator.poke(1, "present_position", 0x00FDFFFF)  # FF FF FD 00 on the wire
    value, result, _ = ph.read4ByteTxRx(port, 1, 132)
    assert (value, result) == (0x00FDFFFF, COMM_SUCCESS)


def test_protocol2_sync_write_and_sync_read(sdk2):
    emulator, port, ph = sdk2
    write = GroupSyncWrite(port, ph, 116, 4)
    for motor_id, goal in [(1, 1000), (2, 2000), (3, 3000)]:
        write.addParam(motor_id, list(goal.to_bytes(4, "little")))
    assert write.txPacket() == COMM_SUCCESS
    read = GroupSyncRead(port, ph, 116, 4)
    for motor_id in (1, 2, 3):
        read.addParam(motor_id)
    assert read.txRxPacket() == COMM_SUCCESS
    assert [read.getData(i, 116, 4) for i in (1, 2, 3)] == [1000, 2000, 3000]


def test_present_position_follows_goal_with_torque_on(sdk2):
    emulator, port, ph = sdk2
    assert ph.write4ByteTxRx(port, 1, 116, 2148)[0] == COMM_SUCCESS
    assert emulator.peek(1, "present_position") == 2048  # torque off: no motion
    assert ph.write1ByteTxRx(port, 1, 64, 1)[0] == COMM_SUCCESS
    for _ in range(100):
        if emulator.peek(1, "present_position") == 2148:
            break
        select.select([], [], [], 0.01)
    assert ph.read4ByteTxRx(port, 1, 132)[0] == 2148
    assert ph.read1ByteTxRx(port, 1, 122)[0] == 0  # no longer moving


def test_fault_injection(sdk2):
    emulator, port, ph = sdk2
    emulator.drop_replies(1)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    emulator.drop_replies(1, motor_id=2)
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    emulator.corrupt_replies(1)
    assert ph.ping(port, 3)[1] == COMM_RX_CORRUPT
    assert ph.ping(port, 3)[1] == COMM_SUCCESS
    emulator.set_silent(3)
    assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT
    emulator.set_silent(3, False)
    emulator.set_hardware_error(3, 0x20)
    _, result, error = ph.ping(port, 3)
    assert result == COMM_SUCCESS and error & 0x80
    assert ph.read1ByteTxRx(port, 3, 70)[0] == 0x20


def test_protocol1_ping_read_write_sync_write(sdk1):
    emulator, port, ph = sdk1
    assert ph.ping(port, 1) == (29, COMM_SUCCESS, 0)  # the SDK reads address 0 after the ping
    assert ph.write2ByteTxRx(port, 2, 30, 1234) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 2, 30) == (1234, COMM_SUCCESS, 0)
    write = GroupSyncWrite(port, ph, 30, 2)
    write.addParam(1, [0x10, 0x02])
    write.addParam(2, [0x20, 0x03])
    assert write.txPacket() == COMM_SUCCESS
    assert ph.read2ByteTxRx(port, 1, 30)[0] == 0x0210
    assert ph.read2ByteTxRx(port, 2, 30)[0] == 0x0320
    emulator.corrupt_replies(1)
    assert ph.read2ByteTxRx(port, 1, 36)[1] == COMM_RX_CORRUPT
    emulator.set_hardware_error(1, 0x04)
    _, result, error = ph.read2ByteTxRx(port, 1, 36)
    assert result == COMM_SUCCESS and "Overheat" in ph.getRxPacketError(error)
    assert ph.read2ByteTxRx(port, 9, 36)[1] == COMM_RX_TIMEOUT


def test_emulator_stops_cleanly_and_is_reusable_as_context():
    emulator = DynamixelEmulator(ids=[5])
    with emulator:
        path = emulator.port_name
        assert os.path.exists(path)
    emulator.stop()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        emulator.start()
    with pytest.raises(ValueError, match=r"\[1, 1\]"):
        DynamixelEmulator(ids=[1, 1])
