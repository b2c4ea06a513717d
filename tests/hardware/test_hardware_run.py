"""``ijpf run diagrams/hardware.yaml`` against the emulator: exit codes, what a fault
writes, and the torque off on every way out (fault, exception, SIGINT, SIGTERM)."""

import json
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from ijpf_drake import cli
from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.emulator import FaultSchedule
from ijpf_drake.run import EXIT_DONE, EXIT_FAULT, EXIT_NOT_COMPLETE, exit_code, run
from tests.hardware.emulated_hand import (
    DONE_EXTRA,
    HardwareScenario,
    MakeEmulatorAndConfig,
)


def _RunCli(config, media, tmp_path, *, duration, extra=""):
    """``ijpf run diagrams/hardware.yaml`` in this process: (exit status, summary or None)."""
    scenario = HardwareScenario(config, media, duration=duration, extra=extra)
    from pydrake.common.yaml import yaml_dump_typed

    text = yaml_dump_typed(scenario)
    out = tmp_path / "out"
    status = cli.main(
        [
            "run",
            "diagrams/hardware.yaml",
            "--scenario_text",
            text,
            "--out",
            str(out),
            "--no_progress",
            "--no_replay",
        ]
    )
    summary_file = out / "summary.json"
    return status, (json.loads(summary_file.read_text()) if summary_file.exists() else None), out


def test_exit_code_rule():
    assert exit_code({"completed": True, "fault": None}) == EXIT_DONE == 0
    assert exit_code({"completed": False, "fault": None}) == EXIT_NOT_COMPLETE == 1
    assert exit_code({"completed": True, "fault": "x"}) == EXIT_FAULT == 3
    assert exit_code({"completed": True, "fault": None, "torque_on_at_exit": [2]}) == 3


def test_run_exits_0_when_done(replay_media, tmp_path):
    emulator, config = MakeEmulatorAndConfig()
    with emulator:
        status, summary, out = _RunCli(
            config, replay_media, tmp_path, duration=8.0, extra=DONE_EXTRA
        )
        assert emulator.torque_enabled() == []
    assert status == 0 and summary["completed"] and summary["fault"] is None
    assert summary["torque_on_at_exit"] == [] and summary["interrupted"] is None
    assert (out / "log.npz").exists()


def test_run_exits_1_when_not_complete(replay_media, tmp_path):
    emulator, config = MakeEmulatorAndConfig(faults=FaultSchedule(corrupt_every=40, seed=1))
    with emulator:
        status, summary, _ = _RunCli(config, replay_media, tmp_path, duration=1.0)
        assert emulator.torque_enabled() == []
    assert status == 1 and not summary["completed"] and summary["fault"] is None
    assert summary["stop_reason"] in ("identifying_at_duration", "duration")
    # Recovered faults are counted, per kind and per motor. (A corrupted status packet
    # behind a failed one of the same sync read is discarded unread, so counted <= injected.)
    counted = summary["bus_faults"]["by_kind"]
    assert 0 < counted["checksum"] <= emulator.faults_injected["checksum"]
    assert counted["retry"] > 0
    assert (
        sum(m["checksum"] for m in summary["bus_faults"]["by_motor"].values())
        == (counted["checksum"])
    )


@pytest.mark.parametrize("protocol, model", [(2, "XM430-W350"), (1, "MX-28")])
def test_a_fatal_fault_exits_3_and_keeps_summary_and_log(
    replay_media, tmp_path, capsys, protocol, model
):
    # 12 timeouts from packet 200 on, a second or so into the run.
    emulator, config = MakeEmulatorAndConfig(
        faults=FaultSchedule(timeout_bursts=[(200, 12)]), protocol=protocol, motor_model=model
    )
    config.shutdown_timeout_s = 6.0  # 100 ms latency timer: 202 ms a timeout
    with emulator:
        status, summary, out = _RunCli(config, replay_media, tmp_path, duration=3.0)
        assert emulator.torque_enabled() == []
    assert status == 3
    assert summary["fault_kind"] == "hardware" and summary["started"]
    assert summary["stop_reason"] == "fault"
    assert summary["re_identifications"] == 0 and summary["disturbances"] == []
    detail = summary["fault_detail"]
    assert detail["port"] == config.port and detail["motor_id"] == 1
    assert detail["operation"].endswith("reading present_position")
    assert "no status packet" in detail["sdk_message"]
    lines = [line for line in capsys.readouterr().err.splitlines() if "FAULT" in line]
    assert len(lines) == 1
    for part in (repr(config.port), "motor id 1", "reading present_position", "no status packet"):
        assert part in lines[0]
    assert summary["torque_on_at_exit"] == []
    # The log holds the run up to the fault.
    log = np.load(out / "log.npz")
    times = log["hand_position_measured_time"]
    assert 0.2 < times[-1] < 3.0 and len(times) > 10
    assert summary["sim_seconds"] == pytest.approx(times[-1], abs=0.05)


def test_a_dead_bus_exits_3_and_names_the_motors_left_on(replay_media, tmp_path, capsys):
    emulator, config = MakeEmulatorAndConfig(faults=FaultSchedule(drop_after=150))
    config.shutdown_timeout_s = 0.3
    with emulator:
        status, summary, _ = _RunCli(config, replay_media, tmp_path, duration=3.0)
        assert emulator.torque_enabled() == [1, 2, 3, 4]
    assert status == 3 and summary["torque_on_at_exit"] == [1, 2, 3, 4]
    assert "TORQUE STILL ON for motor id(s) 1, 2, 3, 4" in capsys.readouterr().err


def test_a_start_outside_the_range_exits_3_with_a_summary(replay_media, tmp_path, capsys):
    angles = [math.radians(45.0), 0.5, -0.25, 0.7]
    emulator, config = MakeEmulatorAndConfig(angles=angles)
    with emulator:
        status, summary, out = _RunCli(config, replay_media, tmp_path, duration=1.0)
        assert emulator.torque_enabled() == []
    assert status == 3 and summary["started"] is False
    assert summary["re_identifications"] == 0 and summary["stop_reason"] == "fault"
    assert "the left motor (id 3) is at -0.250 rad" in summary["fault"]
    assert not (out / "log.npz").exists()
    assert emulator.goals_outside_limits() == [] and emulator.goal_record == []
    err = capsys.readouterr().err
    assert "FAULT (hardware): Dynamixel start refused" in err and "\nTraceback" not in err


def test_an_exception_anywhere_in_the_diagram_switches_off_and_keeps_the_data(
    replay_media, tmp_path, monkeypatch
):
    from ijpf_drake.systems.pom_estimator import AprilTagPomEstimator

    detect = AprilTagPomEstimator.detect
    calls = []

    def Detect(self, image):
        calls.append(1)
        if len(calls) == 20:
            raise RuntimeError("injected: the detector broke")
        return detect(self, image)

    monkeypatch.setattr(AprilTagPomEstimator, "detect", Detect)
    emulator, config = MakeEmulatorAndConfig()
    with emulator:
        scenario = HardwareScenario(config, replay_media, duration=3.0)
        result = run(scenario=scenario, out_dir=tmp_path, progress=False)
        assert emulator.torque_enabled() == []
    summary = result.summary
    assert exit_code(summary) == 3 and summary["fault_kind"] == "exception"
    assert summary["fault"] == "RuntimeError: injected: the detector broke"
    assert "injected" in (tmp_path / "fault_traceback.txt").read_text()
    assert (tmp_path / "log.npz").exists() and json.loads((tmp_path / "summary.json").read_text())


def test_a_build_failure_after_the_motors_started_switches_them_off(replay_media, tmp_path):
    emulator, config = MakeEmulatorAndConfig()
    with emulator:
        scenario = HardwareScenario(config, replay_media, extra="prior_file: /nonexistent.npz")
        with pytest.raises(Exception, match="nonexistent"):
            run(scenario=scenario, out_dir=tmp_path, progress=False)
        assert emulator.torque_enabled() == []
        # The motors had been started: the torque was on before the failure.
        torque = dxl.GetMotorModel(config.motor_model).item("torque_enable").address
        assert any(
            instruction == dxl.INSTRUCTION_WRITE and params[0] == torque and params[2] == 1
            for instruction, _, params in emulator.log
        )


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_with_the_torque_off(replay_media, tmp_path, signal_number):
    emulator, config = MakeEmulatorAndConfig()
    received = []
    previous = signal.signal(signal_number, lambda *_: received.append("outside the run"))
    stop = threading.Event()

    def SendWhenRunning():  # once the Diagram is writing goals
        while not stop.is_set():
            if (
                sum(1 for entry in list(emulator.log) if entry[0] == dxl.INSTRUCTION_SYNC_WRITE)
                > 20
            ):
                os.kill(os.getpid(), signal_number)
                return
            time.sleep(0.01)

    sender = threading.Thread(target=SendWhenRunning)
    try:
        with emulator:
            sender.start()
            scenario = HardwareScenario(config, replay_media, duration=30.0)
            result = run(scenario=scenario, out_dir=tmp_path, progress=False)
            stop.set()
            sender.join()
            assert emulator.torque_enabled() == []
    finally:
        stop.set()
        signal.signal(signal_number, previous)
    summary = result.summary
    assert summary["interrupted"] == signal.Signals(signal_number).name and not received
    assert exit_code(summary) == 1 and summary["sim_seconds"] < 30.0
    assert (tmp_path / "summary.json").exists() and (tmp_path / "log.npz").exists()
