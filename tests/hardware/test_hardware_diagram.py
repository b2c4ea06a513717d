"""The hardware scenario's Diagram against the emulated bus and a video of rendered
palm-camera frames: its ports equal the simulation station's, it runs, and the
POM estimator recovers the rendered tag poses from the replayed video."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ijpf_drake.diagram import BuildHandDiagram
from ijpf_drake.hardware.camera import (
    CameraCalibration,
    SaveCameraCalibration,
    UsbCamera,
    UsbCameraConfig,
    WriteVideoFile,
)
from ijpf_drake.scenario import CameraPom, LoadScenario
from ijpf_drake.station import (
    SIMULATION_ONLY_PORTS,
    STATION_PORTS,
    MakeHandStation,
    StationPortSizes,
)
from ijpf_drake.systems.pom_estimator import AprilTagPomEstimator
from tests.hardware.emulated_hand import LATENCY_MS, MakeEmulatorAndConfig


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A short lossless video of the simulated palm camera, its truth and calibration."""
    folder = tmp_path_factory.mktemp("rendered")
    scenario = LoadScenario(filename="diagrams/simulation.yaml",
                            scenario_name="write_I_oval_camera",
                            scenario_text="{station: !SimulationStation {object_name: white_cuboid}}")
    station = MakeHandStation(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("hand.position").FixValue(context, np.zeros(3))
    frames, truths = [], []
    for k in range(4):
        simulator.AdvanceTo(0.02 * (k + 1))
        frames.append(station.GetOutputPort("camera.rgb_image").Eval(context))
        truths.append(station.GetOutputPort("sim.pom_true_pose").Eval(context).copy())
    video = folder / "frames.mkv"
    assert WriteVideoFile(frames, video) == 4
    info = station.camera_info  # the detector's pixel convention, as a calibration is
    calibration = CameraCalibration.FromIntrinsics(
        width=info.width(), height=info.height(), matrix=info.intrinsic_matrix(),
        distortion=np.zeros(5), camera_name="simulated_palm_camera")
    calibration_file = folder / "simulated_camera.yaml"
    SaveCameraCalibration(calibration, calibration_file)
    spec = station.scene.object_spec
    return dict(video=video, calibration=calibration_file, truths=np.array(truths),
                tag_id=spec.tag_id, tag_size=spec.tag_size_m)


def test_replayed_rendered_frames_give_back_the_tag_poses(rendered):
    config = UsbCameraConfig(source=str(rendered["video"]),
                             calibration_file=str(rendered["calibration"]), undistort=False)
    # The camera grabs a frame each period; the estimator detects the tag in it.
    builder = DiagramBuilder()
    camera = builder.AddSystem(UsbCamera(config=config))
    estimator = builder.AddSystem(AprilTagPomEstimator(
        config=CameraPom(tag_id=rendered["tag_id"], tag_size=rendered["tag_size"],
                         period=1.0 / 30.0),
        camera_info=camera.camera_info()))
    builder.Connect(camera.GetOutputPort("camera.rgb_image"),
                    estimator.GetInputPort("camera.rgb_image"))
    pose_log = LogVectorOutput(estimator.GetOutputPort("pom.pose"), builder, 1.0 / 30.0)
    valid_log = LogVectorOutput(estimator.GetOutputPort("pom.valid"), builder, 1.0 / 30.0)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(6.5 / 30.0)
    camera.close()
    context = simulator.get_context()
    valid = valid_log.FindLog(context).data()[0] > 0.5
    poses = pose_log.FindLog(context).data().T[valid]
    assert len(poses) >= 3
    # Every detected pose is one of the rendered truths, within half a millimetre.
    for pose in poses:
        errors = np.linalg.norm(rendered["truths"][:, :3] - pose[:3], axis=1)
        assert errors.min() < 5e-4
    # Past the end of the video no frame arrives: the tag counts as not seen.
    assert not valid[-1]


def test_hardware_diagram_runs_against_the_emulator_with_the_station_ports(rendered):
    emulator, dynamixel = MakeEmulatorAndConfig()
    with emulator:
        override = (
            f"{{station: !HardwareStation {{dynamixel: {{port: {dynamixel.port}, "
            f"latency_timer_ms: {LATENCY_MS}}}, camera: {{source: {rendered['video']}, "
            f"calibration_file: {rendered['calibration']}, undistort: false}}}}, "
            f"pom: !CameraPom {{tag_id: {rendered['tag_id']}, tag_size: {rendered['tag_size']}}}, "
            "simulator_config: {target_realtime_rate: 0.0}, filter: {n_particles: 500}}")
        scenario = LoadScenario(filename="diagrams/hardware.yaml", scenario_text=override)
        handles = BuildHandDiagram(scenario)
        try:
            sizes = StationPortSizes(handles.station)
            assert sizes["inputs"] == STATION_PORTS["inputs"]
            assert sizes["outputs"] == STATION_PORTS["outputs"]
            sim_scenario = LoadScenario(filename="diagrams/simulation.yaml",
                                        scenario_name="write_I_cylinder_truth")
            sim_sizes = StationPortSizes(MakeHandStation(sim_scenario))
            for key in ("inputs", "outputs"):
                common = {name: size for name, size in sim_sizes[key].items()
                          if name not in SIMULATION_ONLY_PORTS}
                assert sizes[key] == common
            simulator = Simulator(handles.diagram)
            simulator.AdvanceTo(0.3)
            context = simulator.get_context()
            measured = handles.station.GetOutputPort("hand.position_measured").Eval(
                handles.station.GetMyContextFromRoot(context))
            # The hand did not jump: goals are latched from the measured start angles.
            goals = handles.self_identification.GetOutputPort("ijpf.motor_goals").Eval(
                handles.self_identification.GetMyContextFromRoot(context))
            assert np.all(np.isfinite(measured)) and np.all(np.isfinite(goals))
            assert np.max(np.abs(goals - measured)) < 0.2
        finally:
            handles.station.close()
        # Shutdown disabled the torque of every motor.
        for motor_id in dynamixel.ids:
            assert emulator.peek(motor_id, "torque_enable") == 0
