"""POM estimators: the pose of the point of manipulation in the camera frame.

Two systems with the same outputs, ``pom.pose`` (``[x, y, z, qw, qx, qy, qz]``,
metres, camera optical frame) and ``pom.valid`` (a 1-vector, 1.0 when the pose
is current):

- :class:`AprilTagPomEstimator` detects the configured AprilTag in
  ``camera.rgb_image`` with pupil-apriltags, as on the real hand.
- :class:`GroundTruthPomEstimator` reads the true POM pose of the simulation
  and adds seeded Gaussian noise (position and rotation), for fast runs; it can
  also simulate the tag being hidden during given time windows.

Both sample periodically (a camera's frame rate) and hold the last sample in
the Context, so the rest of the Diagram sees a piecewise-constant signal like
the real camera's. When the tag is not seen, ``pom.pose`` keeps the last
detection and ``pom.valid`` is 0.0; consumers must check it.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

from ijpf_drake.apriltag_detector import MakeAprilTagDetector
from ijpf_drake.core.pose import (
    quaternion_multiply,
    rotation_vector_to_quaternion,
    validate_pose,
)
from ijpf_drake.core.seeds import derive_rng
from ijpf_drake.scenario import CameraPom, GroundTruthPom

_logger = logging.getLogger(__name__)


def rotation_matrix_to_quaternion(rotation) -> np.ndarray:
    """``[qw, qx, qy, qz]`` (qw >= 0) of a 3x3 rotation matrix."""
    matrix = np.asarray(rotation, dtype=float)
    # Re-orthonormalise: detector rotations are only approximately orthogonal.
    u, _, vt = np.linalg.svd(matrix)
    matrix = u @ vt
    if np.linalg.det(matrix) < 0:
        raise ValueError(f"not a rotation (det < 0): {rotation!r}")
    q = RotationMatrix(matrix).ToQuaternion().wxyz()
    return q if q[0] >= 0 else -q


class _SampledPoseSystem(LeafSystem):
    """Shared plumbing: a periodic sample held in abstract state, two outputs."""

    def __init__(self, *, period: float):
        super().__init__()
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be a positive number of seconds, got {period!r}")
        self._period = float(period)

    def _declare_outputs(self, initial):
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareVectorOutputPort("pom.pose", 7, self._calc_pose, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("pom.valid", 1, self._calc_valid,
                                     prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._tick)

    def _mutable(self, next_state):
        return next_state.get_mutable_abstract_state(self._state_index).get_mutable_value()

    def get_sample(self, context):
        return context.get_abstract_state(self._state_index).get_value()

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(self.get_sample(context).pose)

    def _calc_valid(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self.get_sample(context).valid else 0.0)


@dataclasses.dataclass
class _PoseSample:
    pose: np.ndarray
    valid: bool = False
    detections: int = 0
    misses: int = 0
    rng: np.random.Generator | None = None


_IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


class AprilTagPomEstimator(_SampledPoseSystem):
    """Detects one AprilTag in the palm-camera image and outputs its pose.

    .. pydrake_system::

        name: AprilTagPomEstimator
        input_ports:
        - camera.rgb_image
        output_ports:
        - pom.pose
        - pom.valid

    The pose is pupil-apriltags' ``pose_R, pose_t`` of the tag frame in the
    camera optical frame (x right, y down, z forward), so the POM is the tag
    centre.

    Args:
        config: the :class:`~ijpf_drake.scenario.CameraPom` (the scenario's
            ``pom: !CameraPom``) with its tag resolved: ``tag_id`` (>= 0) the
            id of the tag to follow (other tags are ignored), ``tag_size`` (>
            0) the edge of its black square (m); ``family`` the AprilTag
            family (``"tag36h11"``), ``period`` the sampling period (s, e.g.
            1/30 for a 30 fps camera), ``quad_decimate`` and ``threads``
            pupil-apriltags detector options.
        camera_info: Drake ``CameraInfo`` (pinhole intrinsics) of the
            undistorted image, in the detector's pixel convention (the centre
            of the top-left pixel at (0, 0), as OpenCV calibrations are).
    """

    def __init__(self, *, config: CameraPom, camera_info: CameraInfo):
        if not isinstance(config, CameraPom):
            raise ValueError(f"config must be CameraPom(...), got {config!r}")
        super().__init__(period=config.period)
        tag_id, tag_size, family = config.tag_id, config.tag_size, config.family
        quad_decimate, threads = config.quad_decimate, config.threads
        if not (np.isfinite(tag_size) and tag_size > 0):
            raise ValueError(f"tag_size must be a positive length in metres, got {tag_size!r}")
        if int(tag_id) < 0:
            raise ValueError(f"tag_id must be >= 0, got {tag_id!r}")
        self._tag_id = int(tag_id)
        self._tag_size = float(tag_size)
        if not isinstance(camera_info, CameraInfo):
            raise ValueError(f"camera_info must be a pydrake CameraInfo, got {camera_info!r}")
        self._camera_info = camera_info
        try:
            self._detector = MakeAprilTagDetector(
                families=family, nthreads=int(threads), quad_decimate=float(quad_decimate))
        except Exception as error:  # pupil raises a bare RuntimeError for bad families
            raise ValueError(
                f"cannot make an AprilTag detector for family {family!r}: {error}") from error
        self.DeclareAbstractInputPort("camera.rgb_image", AbstractValue.Make(
            ImageRgba8U(camera_info.width(), camera_info.height())))
        self._declare_outputs(_PoseSample(pose=_IDENTITY_POSE.copy()))

    def detect(self, image) -> np.ndarray | None:
        """The tag pose in ``image`` (ImageRgba8U or HxWx3/4 uint8 array), or None."""
        pixels = image.data if isinstance(image, ImageRgba8U) else np.asarray(image)
        if pixels.ndim != 3 or pixels.shape[2] not in (3, 4) or pixels.dtype != np.uint8:
            raise ValueError(f"expected an HxWx3 or HxWx4 uint8 image, got {pixels.shape!r} "
                             f"{pixels.dtype}")
        info = self._camera_info
        if pixels.shape[:2] != (info.height(), info.width()):
            raise ValueError(
                f"image is {pixels.shape[1]}x{pixels.shape[0]} but the intrinsics are for "
                f"{info.width()}x{info.height()}")
        rgb = pixels[:, :, :3].astype(np.float32)
        gray = np.ascontiguousarray(
            (0.299 * rgb[:, :, 0] + 0.587 * rgb[:, :, 1] + 0.114 * rgb[:, :, 2]).astype(np.uint8))
        detections = self._detector.detect(
            gray, estimate_tag_pose=True,
            camera_params=(info.focal_x(), info.focal_y(), info.center_x(), info.center_y()),
            tag_size=self._tag_size)
        for detection in detections:
            if detection.tag_id == self._tag_id and detection.pose_t is not None:
                position = np.asarray(detection.pose_t, dtype=float).reshape(3)
                quaternion = rotation_matrix_to_quaternion(detection.pose_R)
                return np.concatenate([position, quaternion])
        return None

    def _tick(self, context, next_state):
        sample = self._mutable(next_state)
        image = self.get_input_port(0).Eval(context)
        pose = self.detect(image)
        if pose is None:
            if sample.valid:
                _logger.info("tag %d lost at t = %.3f s", self._tag_id, context.get_time())
            sample.valid = False
            sample.misses += 1
        else:
            sample.pose = pose
            sample.valid = True
            sample.detections += 1
        return EventStatus.Succeeded()


class GroundTruthPomEstimator(_SampledPoseSystem):
    """The simulation's true POM pose plus seeded Gaussian noise.

    .. pydrake_system::

        name: GroundTruthPomEstimator
        input_ports:
        - pom.true_pose
        output_ports:
        - pom.pose
        - pom.valid

    Args:
        config: the :class:`~ijpf_drake.scenario.GroundTruthPom` (the
            scenario's ``pom: !GroundTruthPom``; its defaults when None):
            ``position_noise`` the standard deviation of the position noise
            per axis (m), ``rotation_noise`` that of a rotation-vector
            perturbation per axis (rad), ``period`` the sampling period (s),
            ``hidden_intervals`` ``[[start, end], ...]`` times (s) during
            which the tag counts as not seen (``pom.valid`` = 0), to exercise
            lost-tag handling.
        random_seed: seeds the noise (its stream ``"pom_noise"`` of
            :func:`ijpf_drake.core.seeds.derive_rng`).
    """

    def __init__(self, *, config: GroundTruthPom | None = None, random_seed: int = 0):
        config = GroundTruthPom() if config is None else config
        if not isinstance(config, GroundTruthPom):
            raise ValueError(f"config must be GroundTruthPom(...), got {config!r}")
        super().__init__(period=config.period)
        position_noise, rotation_noise = config.position_noise, config.rotation_noise
        hidden_intervals = config.hidden_intervals
        for name, value in (("position_noise", position_noise),
                            ("rotation_noise", rotation_noise)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a standard deviation >= 0, got {value!r}")
        intervals = [tuple(map(float, interval)) for interval in hidden_intervals]
        for start, end in intervals:
            if not end > start:
                raise ValueError(f"hidden interval ({start!r}, {end!r}) must have end > start")
        self._position_noise = float(position_noise)
        self._rotation_noise = float(rotation_noise)
        self._hidden = intervals
        self.DeclareVectorInputPort("pom.true_pose", 7)
        self._declare_outputs(_PoseSample(pose=_IDENTITY_POSE.copy(),
                                          rng=derive_rng(int(random_seed), "pom_noise")))

    def _tick(self, context, next_state):
        sample = self._mutable(next_state)
        time = context.get_time()
        if any(start <= time < end for start, end in self._hidden):
            sample.valid = False
            sample.misses += 1
            return EventStatus.Succeeded()
        truth = validate_pose(self.get_input_port(0).Eval(context), name="pom.true_pose")
        noise = sample.rng.standard_normal(6)
        position = truth[:3] + self._position_noise * noise[:3]
        rotation = rotation_vector_to_quaternion(self._rotation_noise * noise[3:])
        quaternion = quaternion_multiply(truth[3:], rotation)
        quaternion /= np.linalg.norm(quaternion)
        sample.pose = np.concatenate([position, quaternion])
        sample.valid = True
        sample.detections += 1
        return EventStatus.Succeeded()
