"""The emulator's model of out-of-limit goals, its goal record and its fault schedule."""

import csv
import select
import signal
import subprocess
import sys

import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncWrite,
    PacketHandler,
)

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel_bus import MakePortHandler
from ijpf_drake.hardware.emulator import (
    DynamixelEmulator,
    FaultSchedule,
    ParseHardwareError,
    ParseTimeoutBurst,
)
from tests.hardware.emulated_hand import LATENCY_MS


def _Open(emulator, protocol):
    port = MakePortHandler(emulator.port_name, LATENCY_MS)
    assert port.openPort() and port.setBaudRate(57600)
    return port, PacketHandler(float(protocol))


def test_protocol2_refuses_a_goal_outside_the_position_limits():
    with DynamixelEmulator(ids=[1, 2], model="XM430-W350") as emulator:
        port, ph = _Open(emulator, 2)
        try:
            assert ph.write4ByteTxRx(port, 1, 52, 1000) == (COMM_SUCCESS, 0)  # min limit
            assert ph.write4ByteTxRx(port, 1, 48, 3000) == (COMM_SUCCESS, 0)  # max limit
            assert ph.write4ByteTxRx(port, 1, 116, 2000) == (COMM_SUCCESS, 0)
            result, error = ph.write4ByteTxRx(port, 1, 116, 3500)
            assert result == COMM_SUCCESS and error == dxl.STATUS_ERROR_DATA_LIMIT
            assert "limit" in ph.getRxPacketError(error)
            assert emulator.peek(1, "goal_position") == 2000  # refused: unchanged
            # A sync write past the limit is ignored too (there is no status to refuse it).
            write = GroupSyncWrite(port, ph, 116, 4)
            write.addParam(1, list((999).to_bytes(4, "little")))
            write.addParam(2, list((999).to_bytes(4, "little")))  # motor 2 keeps 0..4095
            assert write.txPacket() == COMM_SUCCESS
            assert ph.ping(port, 1)[1] == COMM_SUCCESS  # the sync write has been handled
            assert emulator.peek(1, "goal_position") == 2000
            assert emulator.peek(2, "goal_position") == 999
            # Current-based position mode does not use the limits, as on the real motor.
            assert ph.write1ByteTxRx(port, 1, 11, 5) == (COMM_SUCCESS, 0)
            assert ph.write4ByteTxRx(port, 1, 116, 3500) == (COMM_SUCCESS, 0)
        finally:
            port.closePort()
    record = [
        (g.motor_id, g.ticks, g.within_limits, g.accepted, g.instruction)
        for g in emulator.goal_record
    ]
    assert record == [
        (1, 2000, True, True, "write"),
        (1, 3500, False, False, "write"),
        (1, 999, False, False, "sync_write"),
        (2, 999, True, True, "sync_write"),
        (1, 3500, True, True, "write"),  # no limits in mode 5
    ]
    assert emulator.goal_record[1].limits == (1000, 3000)
    assert emulator.goal_record[4].limits is None
    assert len(emulator.goals_outside_limits()) == 2


def test_protocol1_flags_a_goal_outside_the_angle_limits():
    with DynamixelEmulator(ids=[1], model="MX-28") as emulator:
        port, ph = _Open(emulator, 1)
        try:
            assert ph.write2ByteTxRx(port, 1, 6, 1000) == (COMM_SUCCESS, 0)  # CW limit
            assert ph.write2ByteTxRx(port, 1, 8, 3000) == (COMM_SUCCESS, 0)  # CCW limit
            result, error = ph.write2ByteTxRx(port, 1, 30, 500)
            assert result == COMM_SUCCESS and error == dxl.PROTOCOL1_ANGLE_LIMIT_BIT
            assert "Angle limit" in ph.getRxPacketError(error)
            assert emulator.peek(1, "goal_position") == 2048  # kept
            # The bit stays in every status packet until a goal within the limits.
            assert ph.read2ByteTxRx(port, 1, 36)[2] == dxl.PROTOCOL1_ANGLE_LIMIT_BIT
            assert ph.write2ByteTxRx(port, 1, 30, 2500) == (COMM_SUCCESS, 0)
            assert ph.read2ByteTxRx(port, 1, 36)[2] == 0
        finally:
            port.closePort()
    assert [g.within_limits for g in emulator.goal_record] == [False, True]


def test_the_speed_item_bounds_the_motion():
    model = dxl.GetMotorModel("XM430-W350")
    with DynamixelEmulator(ids=[1], model=model.name, speed_rad_per_s=50.0) as emulator:
        motor = emulator.motors[1]
        assert motor.speed_ticks() == pytest.approx(50.0 * 4096 / (2 * 3.141592653589793))
        emulator.poke(1, "profile_velocity", 10)  # 10 * 0.229 rpm
        assert motor.speed_ticks() == pytest.approx(10 * 0.229 * 4096 / 60.0)


def test_goal_record_csv(tmp_path):
    path = tmp_path / "goals.csv"
    with DynamixelEmulator(ids=[1], record_file=path) as emulator:
        port, ph = _Open(emulator, 2)
        try:
            assert ph.write4ByteTxRx(port, 1, 116, 1234) == (COMM_SUCCESS, 0)
        finally:
            port.closePort()
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 1 and rows[0]["motor_id"] == "1" and rows[0]["goal_ticks"] == "1234"
    assert rows[0]["limit_low_ticks"] == "0" and rows[0]["limit_high_ticks"] == "4095"
    assert (rows[0]["within_limits"], rows[0]["accepted"], rows[0]["instruction"]) == (
        "1",
        "1",
        "write",
    )


def _Pings(schedule, count=60, protocol=2):
    model = "XM430-W350" if protocol == 2 else "MX-28"
    with DynamixelEmulator(ids=[1], model=model, faults=schedule) as emulator:
        port, ph = _Open(emulator, protocol)
        try:
            results = [
                ph.read1ByteTxRx(port, 1, 3 if protocol == 1 else 7)[1] for _ in range(count)
            ]
        finally:
            port.closePort()
    return results, emulator


def test_corruption_is_deterministic_for_a_seed():
    first, emulator = _Pings(FaultSchedule(corrupt_every=5, seed=3))
    again, _ = _Pings(FaultSchedule(corrupt_every=5, seed=3))
    other, _ = _Pings(FaultSchedule(corrupt_every=5, seed=4))
    assert first == again and first != other
    assert set(first) == {COMM_SUCCESS, COMM_RX_CORRUPT}
    assert first.count(COMM_RX_CORRUPT) == emulator.faults_injected["checksum"]
    assert 3 <= first.count(COMM_RX_CORRUPT) <= 30  # about every 5th of 60


@pytest.mark.parametrize("protocol", [1, 2])
def test_timeout_bursts_and_drop_after_count_packets(protocol):
    results, emulator = _Pings(
        FaultSchedule(timeout_bursts=[(3, 2), (10, 1)], drop_after=15), count=20, protocol=protocol
    )
    timeouts = [index for index, result in enumerate(results) if result == COMM_RX_TIMEOUT]
    assert timeouts == [3, 4, 10, *range(15, 20)]
    assert emulator.packets_received == 20
    assert emulator.faults_injected["timeout"] == 3
    assert emulator.faults_injected["disconnect"] == 5


def test_a_scheduled_hardware_error_lands_at_its_time():
    results, emulator = _Pings(FaultSchedule(hardware_errors=[(1, 5, 0.0)]), count=1)
    assert emulator.peek(1, "hardware_error_status") == 0x20
    assert emulator.faults_injected["hardware_error"] == 1
    with pytest.raises(ValueError, match="not a hardware error bit of protocol 1.0"):
        DynamixelEmulator(ids=[1], model="MX-28", faults=FaultSchedule(hardware_errors=[(1, 1, 0)]))
    with pytest.raises(ValueError, match="no motor with id 9"):
        DynamixelEmulator(ids=[1], faults=FaultSchedule(hardware_errors=[(9, 0, 0.0)]))


def test_parse_fault_options():
    assert ParseTimeoutBurst("500:12") == (500, 12)
    assert ParseHardwareError("2:5@3.5") == (2, 5, 3.5)
    for bad in ("500", "a:1", "5:0", "-1:3"):
        with pytest.raises(ValueError, match="AT"):
            ParseTimeoutBurst(bad)
    for bad in ("2:5", "2@1", "2:9@1", "2:5@-1"):
        with pytest.raises(ValueError, match="BIT"):
            ParseHardwareError(bad)


def test_emulate_command_injects_faults_and_records_goals(tmp_path):
    record = tmp_path / "goals.csv"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ijpf_drake.cli",
            "hardware",
            "emulate",
            "--motors",
            "2",
            "--start_ticks",
            "100",
            "200",
            "--timeout_burst",
            "0:1",
            "--record",
            str(record),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([process.stdout], [], [], 60.0)
        assert ready, "no output from ijpf hardware emulate"
        path = process.stdout.readline().strip()
        port = MakePortHandler(path, LATENCY_MS)
        assert port.openPort() and port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        try:
            assert ph.read4ByteTxRx(port, 2, 132)[1] == COMM_RX_TIMEOUT  # packet 0: the burst
            assert ph.read4ByteTxRx(port, 2, 132) == (200, COMM_SUCCESS, 0)
            assert ph.write4ByteTxRx(port, 1, 116, 321) == (COMM_SUCCESS, 0)
        finally:
            port.closePort()
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0
        assert "'timeout': 1" in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    rows = list(csv.DictReader(record.open()))
    assert [(r["motor_id"], r["goal_ticks"]) for r in rows] == [("1", "321")]


def test_emulate_command_rejects_bad_fault_options():
    from ijpf_drake import cli

    assert cli.main(["hardware", "emulate", "--timeout_burst", "x"]) == 2
    assert cli.main(["hardware", "emulate", "--protocol", "1", "--hardware_error", "1:3@0"]) == 2
    assert cli.main(["hardware", "emulate", "--motors", "2", "--start_ticks", "1"]) == 2
