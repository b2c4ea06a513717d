"""The palm USB camera (or a replayed video) as a Drake system.

Recommended use::

    from ijpf_drake.hardware.camera import UsbCamera, UsbCameraConfig

    camera = builder.AddSystem(UsbCamera(config=UsbCameraConfig(source="0")))
    camera.camera_info()          # CameraInfo(640, 480, fx, fy, cx, cy) for the estimator

:class:`UsbCameraConfig` picks the source: a device index (``"0"``), a device
path (``"/dev/video2"``) or a video file (replayed one frame per update, for
tests and for rerunning recorded or simulated sessions), the resolution, the
frame rate and a calibration file in the OpenCV/ROS ``camera_info`` YAML
layout (``image_width``, ``image_height``, ``camera_name``,
``camera_matrix: {rows, cols, data}``, ``distortion_model``,
``distortion_coefficients``, ``rectification_matrix``,
``projection_matrix``), read by :func:`LoadCameraCalibration` and written by
``ijpf hardware calibrate``. Without a file, the packaged Logitech C920
calibration at 640 x 480 is used (:data:`DEFAULT_CALIBRATION_FILE`).

The system :class:`UsbCamera` grabs one frame per periodic update and
outputs it on ``camera.rgb_image`` as a ``pydrake.systems.sensors.ImageRgba8U``
(the type of Drake's ``RgbdSensor`` color output, alpha 255), so the POM
estimator takes the simulated and the real camera alike.

Distortion: the frames are *undistorted* here (``cv2.initUndistortRectifyMap``
with the calibrated matrix as the new matrix, then ``cv2.remap``), so the
image on the port is a pinhole image with the intrinsics of
:meth:`UsbCamera.camera_info` and no distortion, exactly like a rendered one.
Set ``undistort: false`` for a source that is already distortion-free (a
video of rendered frames); :meth:`UsbCamera.distortion_coefficients` then
reports the coefficients the estimator would have to apply itself.

A frame that fails to arrive (device error, end of the video, wrong size) is
never replaced by stale or invented content: ``camera.frame_valid`` (a
1-vector, 1.0 or 0.0) turns 0, the image becomes all zeros (transparent
black, in which no tag can be found, so the POM estimator reports
``pom.valid = false`` even if it ignores ``camera.frame_valid``), a warning is
logged when the frames stop, and the failure is counted in the Context
(:meth:`UsbCamera.frames_failed`). Before the first update the image is the
same empty image and ``camera.frame_valid`` is 0.
"""

import dataclasses
import logging
import weakref
from pathlib import Path

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

_logger = logging.getLogger(__name__)

DEFAULT_CALIBRATION_FILE = Path(__file__).with_name("c920_640x480.yaml")


@dataclasses.dataclass
class MatrixData:
    """A matrix in the ``camera_info`` YAML layout (row-major ``data``)."""

    rows: int = 0
    cols: int = 0
    data: list[float] = dataclasses.field(default_factory=list)

    def array(self) -> np.ndarray:
        values = np.asarray(self.data, dtype=float)
        if values.size != self.rows * self.cols:
            raise ValueError(
                f"a {self.rows}x{self.cols} matrix needs {self.rows * self.cols} values, "
                f"not {self.data!r}"
            )
        return values.reshape(self.rows, self.cols)

    @staticmethod
    def FromArray(array) -> "MatrixData":
        array = np.atleast_2d(np.asarray(array, dtype=float))
        return MatrixData(
            rows=array.shape[0], cols=array.shape[1], data=[float(x) for x in array.ravel()]
        )


@dataclasses.dataclass
class CameraCalibration:
    """A camera calibration in the OpenCV/ROS ``camera_info`` YAML layout.

    ``distortion_model`` ``plumb_bob`` has 5 coefficients ``[k1, k2, p1, p2,
    k3]`` (OpenCV's order); ``rational_polynomial`` has 8.
    """

    image_width: int = 0
    image_height: int = 0
    camera_name: str = ""
    camera_matrix: MatrixData = dataclasses.field(default_factory=MatrixData)
    distortion_model: str = "plumb_bob"
    distortion_coefficients: MatrixData = dataclasses.field(default_factory=MatrixData)
    rectification_matrix: MatrixData = dataclasses.field(
        default_factory=lambda: MatrixData.FromArray(np.eye(3))
    )
    projection_matrix: MatrixData = dataclasses.field(default_factory=MatrixData)

    def intrinsic_matrix(self) -> np.ndarray:
        matrix = self.camera_matrix.array()
        if matrix.shape != (3, 3):
            raise ValueError(f"camera_matrix must be 3x3, not {matrix.shape!r}")
        return matrix

    def distortion(self) -> np.ndarray:
        return np.asarray(self.distortion_coefficients.data, dtype=float)

    def camera_info(self) -> CameraInfo:
        k = self.intrinsic_matrix()
        return CameraInfo(
            width=self.image_width,
            height=self.image_height,
            focal_x=k[0, 0],
            focal_y=k[1, 1],
            center_x=k[0, 2],
            center_y=k[1, 2],
        )

    @staticmethod
    def FromIntrinsics(
        *, width: int, height: int, matrix, distortion, camera_name: str = ""
    ) -> "CameraCalibration":
        matrix = np.asarray(matrix, dtype=float).reshape(3, 3)
        distortion = np.asarray(distortion, dtype=float).ravel()
        projection = np.hstack([matrix, np.zeros((3, 1))])
        return CameraCalibration(
            image_width=int(width),
            image_height=int(height),
            camera_name=camera_name,
            camera_matrix=MatrixData.FromArray(matrix),
            distortion_model="plumb_bob" if distortion.size <= 5 else "rational_polynomial",
            distortion_coefficients=MatrixData.FromArray(distortion[None, :]),
            rectification_matrix=MatrixData.FromArray(np.eye(3)),
            projection_matrix=MatrixData.FromArray(projection),
        )


def LoadCameraCalibration(filename: str | Path) -> "CameraCalibration":
    """Read a ``camera_info`` YAML file (extra keys are ignored)."""
    path = Path(filename)
    if not path.is_file():
        raise ValueError(f"camera calibration file {str(filename)!r} does not exist")
    calibration = yaml_load_typed(
        schema=CameraCalibration, filename=str(path), allow_yaml_with_no_schema=True
    )
    if calibration.image_width <= 0 or calibration.image_height <= 0:
        raise ValueError(
            f"{str(filename)!r}: image_width {calibration.image_width!r} and image_height "
            f"{calibration.image_height!r} must be positive"
        )
    calibration.intrinsic_matrix()
    return calibration


def SaveCameraCalibration(calibration: CameraCalibration, filename: str | Path) -> None:
    """Write ``calibration`` as a ``camera_info`` YAML file."""
    Path(filename).write_text(yaml_dump_typed(calibration), encoding="utf-8")


@dataclasses.dataclass
class UsbCameraConfig:
    """The palm camera.

    Attributes:
        source: a device index (``"0"``), a device path (``"/dev/video0"``)
            or a video file to replay.
        width: image width (pixels); must equal the calibration's.
        height: image height (pixels); must equal the calibration's.
        fps: frames grabbed (periodic updates) per second.
        calibration_file: a ``camera_info`` YAML file; empty for the
            packaged Logitech C920 640 x 480 calibration.
        undistort: undistort the frames (see the module docstring).
    """

    source: str = "0"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    calibration_file: str = ""
    undistort: bool = True


class CameraError(RuntimeError):
    """The camera source could not be opened."""


def OpenVideoSource(
    source: str, *, width: int | None = None, height: int | None = None, fps: float | None = None
) -> cv2.VideoCapture:
    """A ``cv2.VideoCapture`` for a device index, device path or video file."""
    target = int(source) if str(source).isdigit() else str(source)
    capture = cv2.VideoCapture(target)
    if not capture.isOpened():
        raise CameraError(f"cannot open camera source {source!r}")
    is_device = isinstance(target, int) or str(target).startswith("/dev/")
    if is_device:
        if width:
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            capture.set(cv2.CAP_PROP_FPS, fps)
    return capture


class UsbCamera(LeafSystem):
    """A USB camera or a replayed video, undistorted, as a Drake image.

    .. pydrake_system::

        name: UsbCamera
        output_ports:
        - camera.rgb_image
        - camera.frame_valid

    Args:
        config: the :class:`UsbCameraConfig`. The source is opened when the
            system is constructed.

    The system owns the ``VideoCapture``: call :meth:`close` (or use it as a
    context manager) when the run ends.
    """

    def __init__(self, *, config: UsbCameraConfig):
        super().__init__()
        if config.width <= 0 or config.height <= 0:
            raise ValueError(
                f"width {config.width!r} and height {config.height!r} must be positive"
            )
        if not config.fps > 0:
            raise ValueError(f"fps {config.fps!r} must be positive")
        calibration = LoadCameraCalibration(config.calibration_file or DEFAULT_CALIBRATION_FILE)
        if (calibration.image_width, calibration.image_height) != (config.width, config.height):
            raise ValueError(
                f"the calibration {config.calibration_file or str(DEFAULT_CALIBRATION_FILE)!r} "
                f"is for {calibration.image_width}x{calibration.image_height}, but the camera "
                f"is configured for {config.width!r}x{config.height!r}"
            )
        self._config = config
        self._calibration = calibration
        matrix = calibration.intrinsic_matrix()
        self._maps = None
        if config.undistort:
            self._maps = cv2.initUndistortRectifyMap(
                matrix,
                calibration.distortion(),
                None,
                matrix,
                (config.width, config.height),
                cv2.CV_16SC2,
            )
        capture = OpenVideoSource(
            config.source, width=config.width, height=config.height, fps=config.fps
        )
        self._capture = capture
        self._finalizer = weakref.finalize(self, capture.release)

        empty = ImageRgba8U(config.width, config.height)
        self._image_index = self.DeclareAbstractState(AbstractValue.Make(empty))
        # [frame valid, frames received, frames failed]
        self._status_index = self.DeclareDiscreteState(3)
        self.DeclareAbstractOutputPort(
            "camera.rgb_image",
            lambda: AbstractValue.Make(ImageRgba8U(config.width, config.height)),
            self._CalcImage,
            prerequisites_of_calc={self.abstract_state_ticket(self._image_index)},
        )
        self.DeclareVectorOutputPort(
            "camera.frame_valid",
            1,
            self._CalcValid,
            prerequisites_of_calc={self.discrete_state_ticket(self._status_index)},
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.fps, 0.0, self._Grab)

    # ----------------------------------------------------------------- public
    @property
    def config(self) -> UsbCameraConfig:
        return self._config

    @property
    def calibration(self) -> "CameraCalibration":
        return self._calibration

    def camera_info(self) -> CameraInfo:
        """The pinhole intrinsics of the output image."""
        return self._calibration.camera_info()

    def distortion_coefficients(self) -> np.ndarray:
        """The distortion left in the output image (zeros when undistorting)."""
        distortion = self._calibration.distortion()
        return np.zeros_like(distortion) if self._config.undistort else distortion

    def frames_received(self, context) -> int:
        return int(self._Status(context)[1])

    def frames_failed(self, context) -> int:
        return int(self._Status(context)[2])

    def close(self) -> None:
        """Release the capture device (idempotent)."""
        self._finalizer()

    def __enter__(self) -> "UsbCamera":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # --------------------------------------------------------------- internal
    def _Status(self, context) -> np.ndarray:
        return context.get_discrete_state(self._status_index).get_value()

    def _CalcImage(self, context, output) -> None:
        output.set_value(context.get_abstract_state(self._image_index).get_value())

    def _CalcValid(self, context, output) -> None:
        output.SetFromVector(self._Status(context)[:1])

    def _Grab(self, context, state) -> EventStatus:
        valid, received, failed = self._Status(context)
        frame, reason = self._ReadFrame()
        image = ImageRgba8U(self._config.width, self._config.height)
        if frame is None:
            failed += 1
            if valid or failed == 1:
                _logger.warning(
                    "camera %r: no frame at t = %.3f s (%s); camera.frame_valid = 0 "
                    "(%d frames failed so far)",
                    self._config.source,
                    context.get_time(),
                    reason,
                    failed,
                )
            valid = 0.0
        else:
            image.mutable_data[:, :, :3] = frame
            image.mutable_data[:, :, 3] = 255
            received += 1
            valid = 1.0
        state.get_mutable_abstract_state(self._image_index).set_value(image)
        state.get_mutable_discrete_state(self._status_index).SetFromVector(
            [valid, received, failed]
        )
        return EventStatus.Succeeded()

    def _ReadFrame(self) -> tuple[np.ndarray | None, str]:
        if not self._finalizer.alive:
            return None, "the camera is closed"
        ok, frame = self._capture.read()
        if not ok or frame is None:
            return None, "no frame from the source (end of the video or a device error)"
        expected = (self._config.height, self._config.width)
        if frame.ndim != 3 or frame.shape[:2] != expected or frame.shape[2] != 3:
            return None, f"frame of shape {frame.shape!r}, expected {expected + (3,)!r}"
        if self._maps is not None:
            frame = cv2.remap(frame, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), ""


def WriteVideoFile(frames, filename: str | Path, *, fps: float = 30.0, fourcc: str = "FFV1"):
    """Write frames to a video file that :class:`UsbCamera` can replay.

    ``frames``: an iterable of ``ImageRgba8U`` (e.g. the simulated
    ``camera.rgb_image``), or ``uint8`` arrays of shape (H, W, 4) RGBA or
    (H, W, 3) RGB; all the same size. The default codec, FFV1 in an ``.avi``
    or ``.mkv``, is lossless, so the replay is pixel-exact; ``"MJPG"``
    gives smaller, lossy files like a webcam's. Returns the number of frames.
    """
    writer = None
    count = 0
    try:
        for frame in frames:
            pixels = np.asarray(frame.data if isinstance(frame, ImageRgba8U) else frame)
            if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] not in (3, 4):
                raise ValueError(
                    f"frame {count} has shape {pixels.shape!r} and dtype {pixels.dtype!r}; "
                    "expected uint8 (H, W, 3) RGB or (H, W, 4) RGBA"
                )
            bgr = cv2.cvtColor(np.ascontiguousarray(pixels[:, :, :3]), cv2.COLOR_RGB2BGR)
            if writer is None:
                size = (bgr.shape[1], bgr.shape[0])
                writer = cv2.VideoWriter(str(filename), cv2.VideoWriter_fourcc(*fourcc), fps, size)
                if not writer.isOpened():
                    raise CameraError(f"cannot write {str(filename)!r} with codec {fourcc!r}")
            elif (bgr.shape[1], bgr.shape[0]) != size:
                raise ValueError(
                    f"frame {count} is {bgr.shape[1]}x{bgr.shape[0]}, the first was {size!r}"
                )
            writer.write(bgr)
            count += 1
    finally:
        if writer is not None:
            writer.release()
    return count
