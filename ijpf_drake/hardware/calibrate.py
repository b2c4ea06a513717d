"""Checkerboard camera calibration with OpenCV (``ijpf hardware calibrate``).

Usage::

    ijpf hardware calibrate --source 0 --rows 6 --cols 9 --square_size 0.025 \\
        --output my_c920.yaml              # live camera: move the board around
    ijpf hardware calibrate --source shots/ --rows 6 --cols 9 --square_size 0.025 \\
        --output my_c920.yaml              # a folder of images (or a video file)

``--rows`` and ``--cols`` count the *inner* corners of the board (a board of
7 x 10 squares has 6 x 9 inner corners); ``--square_size`` is the edge of a
square in metres (it scales only the board poses, not the intrinsics). Views
where the whole board is found are used (at most ``--max_views``, every
``--every``-th frame of a camera or video); the result is written in the
OpenCV/ROS ``camera_info`` layout read by
:func:`ijpf_drake.hardware.camera.LoadCameraCalibration`, and the RMS
reprojection error (pixels) is printed; below about 0.5 px is a good
calibration.

In Python, :func:`CalibrateCheckerboard` takes any iterable of BGR or gray
images and returns ``(CameraCalibration, rms)``.
"""

import logging
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from ijpf_drake.hardware.camera import (
    CameraCalibration,
    OpenVideoSource,
)

_logger = logging.getLogger(__name__)
_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


class CalibrationError(RuntimeError):
    """Too few usable checkerboard views."""


def FindCheckerboard(image: np.ndarray, *, rows: int, cols: int) -> np.ndarray | None:
    """The ``rows * cols`` inner corners (sub-pixel, shape (N, 1, 2)) or ``None``."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)


def CalibrateCheckerboard(
    images: Iterable[np.ndarray],
    *,
    rows: int,
    cols: int,
    square_size: float,
    camera_name: str = "",
    max_views: int = 40,
    min_views: int = 5,
) -> tuple[CameraCalibration, float]:
    """Calibrate from checkerboard views; the calibration and the RMS error (px)."""
    if rows < 2 or cols < 2:
        raise ValueError(f"rows {rows!r} and cols {cols!r} (inner corners) must be >= 2")
    if not square_size > 0:
        raise ValueError(f"square_size {square_size!r} must be positive (metres)")
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_size
    object_points, image_points = [], []
    size = None
    seen = 0
    for image in images:
        seen += 1
        shape = image.shape[1::-1]
        if size is None:
            size = shape
        elif shape != size:
            raise ValueError(f"image {seen} is {shape!r}, the first was {size!r}")
        corners = FindCheckerboard(image, rows=rows, cols=cols)
        if corners is None:
            continue
        object_points.append(grid)
        image_points.append(corners)
        if len(image_points) >= max_views:
            break
    if len(image_points) < min_views:
        raise CalibrationError(
            f"the {rows}x{cols} checkerboard was found in {len(image_points)} of {seen} "
            f"images; at least {min_views} are needed"
        )
    rms, matrix, distortion, _, _ = cv2.calibrateCamera(
        object_points, image_points, size, None, None
    )
    calibration = CameraCalibration.FromIntrinsics(
        width=size[0],
        height=size[1],
        matrix=matrix,
        distortion=distortion.ravel()[:5],
        camera_name=camera_name,
    )
    return calibration, float(rms)


def IterateImages(source: str, *, every: int = 1) -> Iterator[np.ndarray]:
    """Images from a folder (sorted by name), a video file, or a camera."""
    path = Path(source)
    if path.is_dir():
        for file in sorted(path.iterdir()):
            if file.suffix.lower() in _IMAGE_SUFFIXES:
                image = cv2.imread(str(file))
                if image is None:
                    _logger.warning("cannot read %s; skipped", file)
                    continue
                yield image
        return
    capture = OpenVideoSource(source)
    try:
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                return
            if index % every == 0:
                yield frame
            index += 1
    finally:
        capture.release()
