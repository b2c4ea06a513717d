"""``ijpf hardware calibrate``: checkerboard camera calibration, written as a camera_info YAML.

The views and the fit are :mod:`ijpf_drake.hardware.calibrate`'s. Exit status
0 when the calibration was written, 1 when too few views showed the board.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from ijpf_drake.commands import UsageError, arguments_checked
from ijpf_drake.hardware.calibrate import CalibrateCheckerboard, CalibrationError, IterateImages
from ijpf_drake.hardware.camera import SaveCameraCalibration


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source", required=True, help="camera index, device path, video file or image folder"
    )
    parser.add_argument("--rows", type=int, required=True, help="inner corners per column")
    parser.add_argument("--cols", type=int, required=True, help="inner corners per row")
    parser.add_argument("--square_size", type=float, required=True, help="square edge in metres")
    parser.add_argument("--output", required=True, help="calibration YAML to write")
    parser.add_argument("--camera_name", default="palm_camera")
    parser.add_argument("--max_views", type=int, default=40)
    parser.add_argument(
        "--every", type=int, default=10, help="use every N-th frame of a camera or video"
    )


def run_cli(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO)
    if args.every < 1:
        raise UsageError(f"--every must be >= 1, got {args.every!r}")
    arguments_checked()
    try:
        calibration, rms = CalibrateCheckerboard(
            IterateImages(args.source, every=args.every),
            rows=args.rows,
            cols=args.cols,
            square_size=args.square_size,
            camera_name=args.camera_name,
            max_views=args.max_views,
        )
    except (CalibrationError, ValueError, RuntimeError) as error:
        print(f"ijpf hardware calibrate: {error}")
        return 1
    SaveCameraCalibration(calibration, args.output)
    matrix = calibration.intrinsic_matrix()
    print(
        f"wrote {args.output}: {calibration.image_width}x{calibration.image_height}, "
        f"fx={matrix[0, 0]:.1f} fy={matrix[1, 1]:.1f} cx={matrix[0, 2]:.1f} "
        f"cy={matrix[1, 2]:.1f}, distortion {np.round(calibration.distortion(), 4).tolist()}, "
        f"RMS reprojection error {rms:.3f} px"
    )
    return 0
