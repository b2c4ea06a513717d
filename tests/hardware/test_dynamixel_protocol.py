"""The motor-model table, the unit conversion, the CRC and the packet framing."""

import math

import numpy as np
import pytest
from dynamixel_sdk import PacketHandler
from hypothesis import given
from hypothesis import strategies as st

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel import DynamixelConfig, ValidateDynamixelConfig


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_matches_the_sdk(data, start):
    sdk = PacketHandler(2.0)
    assert dxl.Crc16(data, start) == sdk.updateCRC(start, list(data), len(data))


def test_crc_known_value():
    # The ping example of the ROBOTIS protocol 2.0 e-manual: id 1 -> CRC 0x4E19.
    assert dxl.Crc16(bytes([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01])) == 0x4E19


@given(st.binary(max_size=60).map(lambda body: b"\x03" + body))
def test_stuffing_round_trip(body):
    stuffed = dxl.AddStuffing(body)
    assert dxl.RemoveStuffing(stuffed) == body
    # No unstuffed FF FF FD is left: every FF FF FD is followed by FD.
    for index in range(len(stuffed) - 2):
        if stuffed[index : index + 3] == b"\xff\xff\xfd":
            assert stuffed[index + 3 : index + 4] == b"\xfd"


def test_stuffing_example():
    assert dxl.AddStuffing(b"\x55\x00\xff\xff\xfd\x00") == b"\x55\x00\xff\xff\xfd\xfd\x00"


def test_control_tables():
    xm = dxl.GetMotorModel("XM430-W350")
    assert (xm.model_number, xm.protocol, xm.ticks_per_turn) == (1020, 2, 4096)
    expected = {
        "operating_mode": (11, 1),
        "current_limit": (38, 2),
        "max_position_limit": (48, 4),
        "min_position_limit": (52, 4),
        "torque_enable": (64, 1),
        "hardware_error_status": (70, 1),
        "goal_position": (116, 4),
        "moving": (122, 1),
        "present_position": (132, 4),
        "present_temperature": (146, 1),
    }
    for name, (address, size) in expected.items():
        assert xm.item(name) == dxl.ControlItem(address, size), name
    mx = dxl.GetMotorModel("MX-28")
    assert (mx.model_number, mx.protocol) == (29, 1)
    for name, (address, size) in {
        "torque_enable": (24, 1),
        "goal_position": (30, 2),
        "moving_speed": (32, 2),
        "torque_limit": (34, 2),
        "present_position": (36, 2),
        "present_temperature": (43, 1),
    }.items():
        assert mx.item(name) == dxl.ControlItem(address, size), name
    rx = dxl.GetMotorModel("RX-28")
    assert (rx.model_number, rx.max_ticks) == (28, 1023)
    assert dxl.MotorModelFromNumber(1020) is xm


def test_unknown_names_are_rejected():
    with pytest.raises(ValueError, match="'XM999'"):
        dxl.GetMotorModel("XM999")
    with pytest.raises(ValueError, match="1234"):
        dxl.MotorModelFromNumber(1234)
    with pytest.raises(ValueError, match="'operating_mode'"):
        dxl.GetMotorModel("MX-28").item("operating_mode")


@given(
    st.floats(-3.0, 3.0),
    st.sampled_from([1, -1]),
    st.floats(0.0, 2 * math.pi),
    st.sampled_from(sorted(dxl.MOTOR_MODELS)),
)
def test_radians_ticks_round_trip(angle, direction, offset, name):
    model = dxl.GetMotorModel(name)
    ticks = dxl.RadiansToTicks(angle, model=model, direction=direction, offset=offset)
    back = dxl.TicksToRadians(ticks, model=model, direction=direction, offset=offset)
    assert abs(back - angle) <= math.pi / model.ticks_per_turn + 1e-12


def test_conversion_convention():
    xm = dxl.GetMotorModel("XM430-W350")
    assert dxl.RadiansToTicks(0.0, model=xm, offset=math.pi) == 2048
    assert dxl.RadiansToTicks(math.pi / 2, model=xm, offset=math.pi) == 3072
    assert dxl.RadiansToTicks(math.pi / 2, model=xm, direction=-1, offset=math.pi) == 1024
    np.testing.assert_array_equal(dxl.RadiansToTicks(np.array([0.0, math.pi]), model=xm), [0, 2048])
    rx = dxl.GetMotorModel("RX-28")
    assert dxl.RadiansToTicks(math.radians(300.0), model=rx) == 1024  # 1024 units span 300 deg
    with pytest.raises(ValueError, match="0"):
        dxl.RadiansToTicks(1.0, model=xm, direction=0)


def test_hardware_error_meanings():
    assert dxl.DescribeHardwareError(0, protocol=2) == "no error"
    text = dxl.DescribeHardwareError(0b100100, protocol=2)
    assert "overheating" in text and "overload" in text
    assert "input voltage" in dxl.DescribeHardwareError(1, protocol=2)
    assert "motor encoder" in dxl.DescribeHardwareError(8, protocol=2)
    assert "electrical shock" in dxl.DescribeHardwareError(16, protocol=2)
    assert "angle limit" in dxl.DescribeHardwareError(2, protocol=1)
    assert "overload" in dxl.DescribeHardwareError(32, protocol=1)


def test_config_defaults_follow_the_model_o_driver():
    config = DynamixelConfig()
    assert config.port == "/dev/ttyUSB0"
    assert (config.baud_rate, config.protocol, config.motor_model) == (57600, 2, "XM430-W350")
    assert config.ids == [1, 2, 3, 4]
    assert config.directions == [1, 1, -1, 1]
    assert config.abduction_angle == pytest.approx(math.radians(45))
    assert ValidateDynamixelConfig(config).name == "XM430-W350"


@pytest.mark.parametrize(
    "fields, match",
    [
        (dict(protocol=1), "protocol 1"),
        (dict(ids=[1, 2, 3]), r"\[1, 2, 3\]"),
        (dict(ids=[1, 1, 2, 3]), "distinct"),
        (dict(directions=[1, 1, 0, 1]), r"\[1, 1, 0, 1\]"),
        (dict(finger_goal_min=[1.0, 0.0, 0.0], finger_goal_max=[0.5, 1.0, 1.0]), "exceeds"),
        (dict(finger_goal_max=[20.0, 1.0, 1.0]), "20.0"),
        (dict(abduction_angle=3.0), "3.0"),
        (dict(operating_mode=1), "operating_mode 1"),
        (dict(update_rate_hz=0.0), "update_rate_hz 0.0"),
        (dict(motor_model="XL-320"), "'XL-320'"),
    ],
)
def test_bad_config_is_rejected(fields, match):
    with pytest.raises(ValueError, match=match):
        ValidateDynamixelConfig(DynamixelConfig(**fields))


def test_configs_load_from_yaml():
    from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

    from ijpf_drake.hardware.camera import UsbCameraConfig

    config = yaml_load_typed(
        schema=DynamixelConfig, data="port: /dev/ttyUSB1\nids: [2, 1, 3, 4]\noperating_mode: 5\n"
    )
    assert (config.port, config.ids, config.operating_mode) == ("/dev/ttyUSB1", [2, 1, 3, 4], 5)
    assert yaml_load_typed(schema=DynamixelConfig, data=yaml_dump_typed(config)) == config
    camera = yaml_load_typed(schema=UsbCameraConfig, data="source: /dev/video2\nundistort: false\n")
    assert (camera.source, camera.undistort, camera.width) == ("/dev/video2", False, 640)
