"""The UsbCamera LeafSystem replaying a video of rendered AprilTag frames."""

import logging

import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import ImageRgba8U

from ijpf_drake.apriltag_detector import MakeAprilTagDetector
from ijpf_drake.hardware.camera import (
    DEFAULT_CALIBRATION_FILE,
    CameraCalibration,
    CameraError,
    LoadCameraCalibration,
    SaveCameraCalibration,
    UsbCamera,
    UsbCameraConfig,
    WriteVideoFile,
)

WIDTH, HEIGHT = 640, 480
K = np.array([[622.0, 0.0, 319.8], [0.0, 622.0, 241.3], [0.0, 0.0, 1.0]])
TAG_ID, TAG_SIZE = 5, 0.03  # metres, the black square
POSITIONS = [(0.0, 0.0, 0.30), (0.02, -0.01, 0.28), (-0.015, 0.02, 0.32), (0.01, 0.01, 0.25)]


def RenderTagFrame(position, *, yaw=0.2) -> np.ndarray:
    """A BGR frame: the tag, facing the camera, at ``position`` (camera frame, m)."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, TAG_ID, 240)
    half = TAG_SIZE / 2
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    points = np.column_stack([corners @ rotation.T, np.zeros(4)]) + np.asarray(position)
    projected = (K @ points.T).T
    destination = (projected[:, :2] / projected[:, 2:]).astype(np.float32)
    size = marker.shape[0]
    source = np.float32(
        [[-0.5, -0.5], [size - 0.5, -0.5], [size - 0.5, size - 0.5], [-0.5, size - 0.5]]
    )
    homography = cv2.getPerspectiveTransform(source, destination)
    gray = cv2.warpPerspective(
        marker, homography, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR, borderValue=255
    )
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)


@pytest.fixture(scope="module")
def tag_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "palm_camera.avi"
    frames = [cv2.cvtColor(RenderTagFrame(p), cv2.COLOR_BGR2RGB) for p in POSITIONS]
    assert WriteVideoFile(frames, path) == len(POSITIONS)
    return path


@pytest.fixture(scope="module")
def zero_distortion_calibration(tmp_path_factory):
    path = tmp_path_factory.mktemp("calibration") / "rendered.yaml"
    calibration = CameraCalibration.FromIntrinsics(
        width=WIDTH, height=HEIGHT, matrix=K, distortion=np.zeros(5), camera_name="rendered"
    )
    SaveCameraCalibration(calibration, path)
    return path


def _Run(camera):
    builder = DiagramBuilder()
    builder.AddSystem(camera)
    simulator = Simulator(builder.Build())
    context = camera.GetMyContextFromRoot(simulator.get_context())
    return simulator, context


def test_replay_outputs_images_from_which_the_tag_pose_is_recovered(
    tag_video, zero_distortion_calibration, caplog
):
    config = UsbCameraConfig(
        source=str(tag_video), calibration_file=str(zero_distortion_calibration), undistort=False
    )
    detector = MakeAprilTagDetector(families="tag36h11", nthreads=1)
    with UsbCamera(config=config) as camera:
        info = camera.camera_info()
        assert (info.width(), info.height(), info.focal_x()) == (WIDTH, HEIGHT, 622.0)
        simulator, context = _Run(camera)
        image_port = camera.GetOutputPort("camera.rgb_image")
        valid_port = camera.GetOutputPort("camera.frame_valid")
        assert valid_port.Eval(context)[0] == 0.0  # nothing grabbed yet
        period = 1.0 / config.fps
        for index, position in enumerate(POSITIONS):
            simulator.AdvanceTo(index * period + 1e-6)
            image = image_port.Eval(context)
            assert isinstance(image, ImageRgba8U)
            assert (image.width(), image.height()) == (WIDTH, HEIGHT)
            assert valid_port.Eval(context)[0] == 1.0
            rgba = image.data
            assert rgba.shape == (HEIGHT, WIDTH, 4) and np.all(rgba[:, :, 3] == 255)
            gray = cv2.cvtColor(np.ascontiguousarray(rgba[:, :, :3]), cv2.COLOR_RGB2GRAY)
            detections = detector.detect(
                gray,
                estimate_tag_pose=True,
                camera_params=(info.focal_x(), info.focal_y(), info.center_x(), info.center_y()),
                tag_size=TAG_SIZE,
            )
            assert [d.tag_id for d in detections] == [TAG_ID]
            np.testing.assert_allclose(detections[0].pose_t.ravel(), position, atol=0.004)
        assert camera.frames_received(context) == len(POSITIONS)
        assert camera.frames_failed(context) == 0

        # The video has ended: reported, counted, and an empty image, not garbage.
        with caplog.at_level(logging.WARNING, logger="ijpf_drake.hardware.camera"):
            simulator.AdvanceTo((len(POSITIONS) + 1) * period + 1e-6)
        assert valid_port.Eval(context)[0] == 0.0
        assert camera.frames_failed(context) == 2
        assert not np.any(image_port.Eval(context).data)
        assert len(caplog.records) == 1 and "no frame" in caplog.records[0].getMessage()


def test_undistortion_uses_the_calibration(tag_video):
    config = UsbCameraConfig(source=str(tag_video))  # the packaged C920 calibration
    calibration = LoadCameraCalibration(DEFAULT_CALIBRATION_FILE)
    with UsbCamera(config=config) as camera:
        np.testing.assert_allclose(camera.calibration.intrinsic_matrix(), K)
        np.testing.assert_allclose(camera.calibration.distortion(), [0.1208, -0.2616, 0, 0, 0.1031])
        np.testing.assert_array_equal(camera.distortion_coefficients(), np.zeros(5))
        simulator, context = _Run(camera)
        simulator.AdvanceTo(1e-6)
        output = camera.GetOutputPort("camera.rgb_image").Eval(context).data[:, :, :3]
    capture = cv2.VideoCapture(str(tag_video))
    ok, frame = capture.read()
    capture.release()
    assert ok
    expected = cv2.undistort(frame, K, calibration.distortion())
    difference = np.abs(output.astype(float) - cv2.cvtColor(expected, cv2.COLOR_BGR2RGB))
    assert difference.mean() < 1.0
    assert np.abs(output.astype(float) - cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)).mean() > 1.0


def test_frames_of_the_wrong_size_are_reported(tmp_path):
    path = tmp_path / "small.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    writer.write(np.full((240, 320, 3), 128, np.uint8))
    writer.release()
    with UsbCamera(config=UsbCameraConfig(source=str(path), undistort=False)) as camera:
        simulator, context = _Run(camera)
        simulator.AdvanceTo(1e-6)
        assert camera.GetOutputPort("camera.frame_valid").Eval(context)[0] == 0.0
        assert camera.frames_failed(context) == 1


def test_bad_configurations(tmp_path, tag_video):
    with pytest.raises(CameraError, match="nowhere.avi"):
        UsbCamera(config=UsbCameraConfig(source=str(tmp_path / "nowhere.avi")))
    with pytest.raises(ValueError, match="1280x720"):
        UsbCamera(config=UsbCameraConfig(source=str(tag_video), width=1280, height=720))
    with pytest.raises(ValueError, match="does not exist"):
        UsbCamera(config=UsbCameraConfig(source=str(tag_video), calibration_file="/no/such.yaml"))
    with pytest.raises(ValueError, match="fps 0"):
        UsbCamera(config=UsbCameraConfig(source=str(tag_video), fps=0))


def test_calibration_yaml_round_trip(tmp_path):
    calibration = LoadCameraCalibration(DEFAULT_CALIBRATION_FILE)
    assert (calibration.image_width, calibration.image_height) == (640, 480)
    assert calibration.distortion_model == "plumb_bob"
    path = tmp_path / "copy.yaml"
    SaveCameraCalibration(calibration, path)
    assert LoadCameraCalibration(path) == calibration
    # A ROS camera_info file with extra keys loads too.
    path.write_text(path.read_text() + "extra_key: 1\n")
    assert LoadCameraCalibration(path) == calibration


def test_video_files_replay_pixel_exact(tmp_path):
    rng = np.random.default_rng(7)
    frames = [ImageRgba8U(64, 48) for _ in range(2)]
    for frame in frames:
        frame.mutable_data[:] = rng.integers(0, 256, (48, 64, 4), dtype=np.uint8)
    path = tmp_path / "exact.avi"
    assert WriteVideoFile(frames, path) == 2
    capture = cv2.VideoCapture(str(path))
    for frame in frames:
        ok, bgr = capture.read()
        assert ok
        np.testing.assert_array_equal(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), frame.data[:, :, :3])
    capture.release()
    with pytest.raises(ValueError, match="float64"):
        WriteVideoFile([np.zeros((4, 4, 3))], tmp_path / "bad.avi")
