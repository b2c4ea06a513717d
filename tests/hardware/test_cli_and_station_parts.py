"""``ijpf hardware check`` / ``emulate`` and AddHardwareHand, against the emulator."""

import json
import os
import select
import signal
import subprocess
import sys

import cv2
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ijpf_drake import cli
from ijpf_drake.hardware.camera import UsbCameraConfig
from ijpf_drake.hardware.check import CheckMotors
from ijpf_drake.hardware.station_parts import AddHardwareHand, CloseHardwareHand
from tests.hardware.emulated_hand import LATENCY_MS, START_ANGLES


def test_check_json(bus_and_config, capsys):
    emulator, config = bus_and_config
    emulator.poke(3, "present_temperature", 41)
    status = cli.main(
        ["hardware", "check", "--port", config.port, "--json", "--latency_ms", str(LATENCY_MS)]
    )
    assert status == 0
    reports = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in reports] == [1, 2, 3, 4]
    for report in reports:
        assert report["model_number"] == 1020 and report["model"] == "XM430-W350"
        assert report["hardware_error"] == 0 and report["error"] is None
        assert report["position_ticks"] == emulator.peek(report["id"], "present_position")
        assert report["position_rad"] == report["position_ticks"] * 2 * np.pi / 4096
    assert reports[2]["temperature_c"] == 41
    assert emulator.peek(1, "torque_enable") == 0  # the check changes nothing


def test_check_reports_faults(bus_and_config, capsys):
    emulator, config = bus_and_config
    emulator.set_hardware_error(2, 0x01)
    reports = CheckMotors(port=config.port, ids=[1, 2, 7], latency_timer_ms=LATENCY_MS)
    assert reports[0]["error"] is None
    assert reports[1]["hardware_error"] == 1
    assert "input voltage" in reports[1]["hardware_error_text"]
    assert reports[2]["model_number"] is None and "motor id 7" in reports[2]["error"]
    status = cli.main(
        ["hardware", "check", "--port", config.port, "--ids", "1", "2",
         "--latency_ms", str(LATENCY_MS)]
    )  # fmt: skip
    assert status == 1
    assert "input voltage" in capsys.readouterr().out


def test_check_protocol1(bus_and_config_protocol1):
    emulator, config = bus_and_config_protocol1
    reports = CheckMotors(port=config.port, protocol=1, latency_timer_ms=LATENCY_MS)
    assert [r["model_number"] for r in reports] == [29, 29, 29, 29]
    assert all(r["error"] is None and r["hardware_error"] == 0 for r in reports)


def test_emulate_prints_its_path_first():
    process = subprocess.Popen(
        [sys.executable, "-m", "ijpf_drake.cli", "hardware", "emulate", "--motors", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        ready, _, _ = select.select([process.stdout], [], [], 60.0)
        assert ready, "no output from ijpf hardware emulate"
        path = process.stdout.readline().strip()
        assert path.startswith("/dev/") and os.path.exists(path)
        reports = CheckMotors(port=path, ids=[1, 2], latency_timer_ms=LATENCY_MS)
        assert [r["model_number"] for r in reports] == [1020, 1020]
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_add_hardware_hand(bus_and_config, tmp_path):
    emulator, config = bus_and_config
    video = tmp_path / "frames.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for value in (50, 100, 150):
        writer.write(np.full((480, 640, 3), value, np.uint8))
    writer.release()
    builder = DiagramBuilder()
    parts = AddHardwareHand(
        builder,
        dynamixel_config=config,
        camera_config=UsbCameraConfig(source=str(video), undistort=False),
    )
    try:
        assert parts["hand.position"].size() == 3
        assert parts["hand.position_measured"].size() == 3
        assert parts["camera_info"].focal_x() == 622.0
        source = builder.AddSystem(ConstantVectorSource([0.5, 0.6, 0.7]))
        builder.Connect(source.get_output_port(), parts["hand.position"])
        builder.ExportOutput(parts["hand.position_measured"], "hand.position_measured")
        builder.ExportOutput(parts["camera.rgb_image"], "camera.rgb_image")
        diagram = builder.Build()
        assert diagram.HasSubsystemNamed("dynamixel_hand_driver")
        assert diagram.HasSubsystemNamed("usb_camera")
        simulator = Simulator(diagram)
        simulator.AdvanceTo(0.05)
        context = simulator.get_context()
        measured = diagram.GetOutputPort("hand.position_measured").Eval(context)
        np.testing.assert_allclose(measured, START_ANGLES[1:], atol=0.05)
        image = diagram.GetOutputPort("camera.rgb_image").Eval(context)
        assert (image.width(), image.height()) == (640, 480)
    finally:
        CloseHardwareHand(parts)
    assert [emulator.peek(i, "torque_enable") for i in config.ids] == [0, 0, 0, 0]


def test_check_finds_the_protocol_that_answers(bus_and_config_protocol1, capsys):
    emulator, config = bus_and_config_protocol1
    status = cli.main(
        ["hardware", "check", "--port", config.port, "--protocol", "2",
         "--latency_ms", str(LATENCY_MS)]
    )  # fmt: skip
    assert status == 1
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == 1 + 4  # the header, then one line per motor
    for motor_id, line in zip(config.ids, lines[1:]):
        assert line.split()[0] == str(motor_id) and "no status packet" in line
    assert (
        "motor id(s) 1, 2, 3, 4 answered with protocol 1.0 at 57600 baud: "
        "rerun with --protocol 1 --baud 57600" in captured.err
    )


def test_check_says_when_no_motor_answers(capsys):
    from ijpf_drake.hardware.emulator import DynamixelEmulator

    with DynamixelEmulator(ids=[7]) as emulator:
        status = cli.main(
            ["hardware", "check", "--port", emulator.port_name, "--ids", "1", "2",
             "--latency_ms", "5"]
        )  # fmt: skip
    assert status == 1
    err = capsys.readouterr().err
    assert "no motor answered" in err and "nor with protocol 1.0 or 2.0 at 57600" in err
