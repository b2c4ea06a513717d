"""Checkerboard calibration on synthetic views of a board with known intrinsics."""

import cv2
import numpy as np
import pytest

from ijpf_drake import cli
from ijpf_drake.hardware.calibrate import CalibrateCheckerboard, CalibrationError
from ijpf_drake.hardware.camera import LoadCameraCalibration

WIDTH, HEIGHT = 640, 480
K = np.array([[600.0, 0.0, 322.0], [0.0, 600.0, 238.0], [0.0, 0.0, 1.0]])
ROWS, COLS, SQUARE = 6, 9, 0.02  # inner corners; metres
PIXELS_PER_SQUARE = 40


def _Board() -> np.ndarray:
    squares = np.indices((ROWS + 1, COLS + 1)).sum(axis=0) % 2
    board = np.kron(squares, np.ones((PIXELS_PER_SQUARE, PIXELS_PER_SQUARE)))
    board = (255 * (1 - board)).astype(np.uint8)
    return cv2.copyMakeBorder(board, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)


def RenderViews() -> list[np.ndarray]:
    board = _Board()
    metres_per_pixel = SQUARE / PIXELS_PER_SQUARE
    # Board pixels -> board plane (m), centred on the board.
    to_plane = np.array(
        [
            [metres_per_pixel, 0, -board.shape[1] / 2 * metres_per_pixel],
            [0, metres_per_pixel, -board.shape[0] / 2 * metres_per_pixel],
            [0, 0, 1],
        ]
    )
    views = []
    for tilt_x, tilt_y, distance in [
        (0.0, 0.0, 0.40),
        (0.35, 0.0, 0.42),
        (-0.35, 0.1, 0.45),
        (0.0, 0.4, 0.40),
        (0.1, -0.4, 0.43),
        (0.3, 0.3, 0.47),
        (-0.3, -0.3, 0.44),
        (0.2, -0.2, 0.38),
    ]:
        rotation, _ = cv2.Rodrigues(np.array([tilt_x, tilt_y, 0.05]))
        translation = np.array([0.005, -0.004, distance])
        homography = K @ np.column_stack([rotation[:, 0], rotation[:, 1], translation]) @ to_plane
        views.append(cv2.warpPerspective(board, homography, (WIDTH, HEIGHT), borderValue=255))
    return views


@pytest.fixture(scope="module")
def views():
    return RenderViews()


def test_calibration_recovers_the_intrinsics(views):
    calibration, rms = CalibrateCheckerboard(views, rows=ROWS, cols=COLS, square_size=SQUARE)
    matrix = calibration.intrinsic_matrix()
    assert rms < 1.0
    assert matrix[0, 0] == pytest.approx(K[0, 0], rel=0.03)
    assert matrix[1, 1] == pytest.approx(K[1, 1], rel=0.03)
    assert matrix[0, 2] == pytest.approx(K[0, 2], abs=10)
    assert matrix[1, 2] == pytest.approx(K[1, 2], abs=10)
    assert (calibration.image_width, calibration.image_height) == (WIDTH, HEIGHT)


def test_too_few_views_is_an_error(views):
    blank = [np.full((HEIGHT, WIDTH), 255, np.uint8)] * 3
    with pytest.raises(CalibrationError, match="found in 1 of 4"):
        CalibrateCheckerboard(blank + views[:1], rows=ROWS, cols=COLS, square_size=SQUARE)
    with pytest.raises(ValueError, match="square_size -1"):
        CalibrateCheckerboard(views, rows=ROWS, cols=COLS, square_size=-1)


def test_cli_writes_a_camera_info_yaml(views, tmp_path, capsys):
    folder = tmp_path / "views"
    folder.mkdir()
    for index, view in enumerate(views):
        cv2.imwrite(str(folder / f"view_{index:02d}.png"), view)
    output = tmp_path / "calibration.yaml"
    status = cli.main(
        [
            "hardware", "calibrate", "--source", str(folder), "--rows", str(ROWS),
            "--cols", str(COLS), "--square_size", str(SQUARE), "--output", str(output),
        ]
    )  # fmt: skip
    assert status == 0
    assert "RMS reprojection error" in capsys.readouterr().out
    calibration = LoadCameraCalibration(output)
    assert calibration.camera_name == "palm_camera"
    assert calibration.intrinsic_matrix()[0, 0] == pytest.approx(600.0, rel=0.03)
