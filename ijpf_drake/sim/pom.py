"""The POM pose: ground truth from the plant, and AprilTag detection in an image.

Both return the project's pose 7-vector ``[x, y, z, qw, qx, qy, qz]`` (m) of
the POM frame (the tag centre) expressed in the palm camera's optical frame
(``x`` right, ``y`` down, ``z`` forward). The POM frame is the tag frame that
pupil-apriltags reports (``pose_R``, ``pose_t``, ``z`` into the tag) for the
shipped textures (checked by ``tests/sim``), so a detection and the truth are
directly comparable::

    truth = CalcPomPoseInCamera(scene, root_context)
    image = scene.rgb_image_output.Eval(camera_context)
    seen = DetectTagPose(image, tag_id=spec.tag_id, tag_size_m=spec.tag_size_m,
                         intrinsics=CAMERA_INTRINSICS)
    error_mm = 1e3 * np.linalg.norm(seen[:3] - truth[:3])
"""

from __future__ import annotations

import functools

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context
from pydrake.systems.sensors import ImageRgba8U

from ijpf_drake.apriltag_detector import MakeAprilTagDetector
from ijpf_drake.sim.model_o_parameters import MODEL_O
from ijpf_drake.sim.scene import CAMERA_INTRINSICS, CameraIntrinsics, ModelOScene

#: The detector's principal point is Drake's shifted by this much (pixels).
#: Measured: with 0 the rendered tags' lateral errors are a few micrometres,
#: with -0.5 (if Drake put a pixel's corner, not its centre, at integer
#: coordinates) they are 30-60 um; so the conventions agree.
DRAKE_TO_DETECTOR_PIXEL_OFFSET = 0.0


def PoseToVector(X: RigidTransform) -> np.ndarray:
    """``[x, y, z, qw, qx, qy, qz]`` of ``X`` (quaternion with ``qw >= 0``)."""
    q = X.rotation().ToQuaternion()
    quaternion = np.array([q.w(), q.x(), q.y(), q.z()])
    if quaternion[0] < 0.0:
        quaternion = -quaternion
    return np.concatenate([X.translation(), quaternion])


def VectorToPose(pose: np.ndarray) -> RigidTransform:
    """The inverse of :func:`PoseToVector` (the quaternion is normalised)."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose {pose!r} is not a finite 7-vector [x, y, z, qw, qx, qy, qz]")
    quaternion = pose[3:] / np.linalg.norm(pose[3:])
    return RigidTransform(Quaternion(quaternion), pose[:3])


def CalcPomPoseInCamera(scene: ModelOScene, root_context: Context) -> np.ndarray:
    """The true POM pose in the camera's optical frame, ``[x, y, z, qw, qx, qy, qz]``."""
    plant_context = scene.plant.GetMyContextFromRoot(root_context)
    X_CP = scene.plant.CalcRelativeTransform(plant_context, scene.camera_frame, scene.pom_frame)
    return PoseToVector(X_CP)


@functools.lru_cache(maxsize=1)
def _detector():
    return MakeAprilTagDetector(families="tag36h11", nthreads=1, quad_decimate=1.0, refine_edges=True)


def _grey(image) -> np.ndarray:
    if isinstance(image, ImageRgba8U):
        array = np.asarray(image.data)
    else:
        array = np.asarray(image)
    if array.ndim == 2:
        grey = array
    elif array.ndim == 3 and array.shape[2] in (3, 4):
        rgb = array[:, :, :3].astype(np.float32)
        grey = rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    else:
        raise ValueError(f"image of shape {array.shape!r} is neither grey (H, W) nor "
                         "RGB(A) (H, W, 3 or 4)")
    return np.ascontiguousarray(np.clip(grey, 0, 255).astype(np.uint8))


def DetectTagPose(image, *, tag_id: int, tag_size_m: float,
                  intrinsics: CameraIntrinsics) -> np.ndarray | None:
    """Detects tag36h11 ``tag_id`` in ``image`` and returns its pose in the camera frame.

    Args:
        image: an ``ImageRgba8U`` or an array (H x W grey, or H x W x 3/4 RGB(A)).
        tag_id: the tag to find.
        tag_size_m: edge of its black square (m).
        intrinsics: the camera (Drake pixel convention, see
            :data:`DRAKE_TO_DETECTOR_PIXEL_OFFSET`).

    Returns:
        ``[x, y, z, qw, qx, qy, qz]`` of the tag frame (pupil-apriltags
        convention, as the POM frame) in the camera frame, or None when the
        tag is not found.
    """
    if not tag_size_m > 0.0:
        raise ValueError(f"tag_size_m {tag_size_m!r} must be positive")
    grey = _grey(image)
    camera_params = (intrinsics.fx, intrinsics.fy,
                     intrinsics.cx + DRAKE_TO_DETECTOR_PIXEL_OFFSET,
                     intrinsics.cy + DRAKE_TO_DETECTOR_PIXEL_OFFSET)
    detections = _detector().detect(grey, estimate_tag_pose=True, camera_params=camera_params,
                                    tag_size=tag_size_m)
    for detection in detections:
        if detection.tag_id == tag_id:
            R = RotationMatrix.ProjectToRotationMatrix(np.asarray(detection.pose_R))
            return PoseToVector(RigidTransform(R, np.asarray(detection.pose_t).reshape(3)))
    return None


def ProjectTagCorners(pose: np.ndarray, *, full_edge_m: float,
                      intrinsics: CameraIntrinsics) -> np.ndarray:
    """Pixel coordinates (4 x 2, Drake convention) of a square of edge ``full_edge_m``
    centred on the tag frame ``pose`` (e.g. the tag with its white border)."""
    X_CT = VectorToPose(pose)
    half = full_edge_m / 2
    corners = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
    points = np.array([X_CT.multiply(corner) for corner in corners])
    u = intrinsics.fx * points[:, 0] / points[:, 2] + intrinsics.cx
    v = intrinsics.fy * points[:, 1] / points[:, 2] + intrinsics.cy
    return np.stack([u, v], axis=1)


class TagNotInViewError(ValueError):
    """The object's tag is not in the palm camera's image at the settled grasp."""


def CheckTagInView(scene: ModelOScene, root_context: Context) -> None:
    """Raises :class:`TagNotInViewError` (a ``ValueError``) unless the black square of
    the object's tag, at the object's pose in ``root_context`` (the settled grasp),
    lies in front of the palm camera and projects inside its image (intrinsics
    :data:`ijpf_drake.sim.scene.CAMERA_INTRINSICS`); the message names the object,
    its file and by how much the tag misses."""
    spec = scene.object_spec
    intrinsics = CAMERA_INTRINSICS
    pose = CalcPomPoseInCamera(scene, root_context)
    where = f"{spec.source}: {spec.name}.tag"
    expected = ("a tag position and grasp offset that put the tag in the palm camera's view "
                "(it looks along the palm's +z from the palm centre)")
    if pose[2] <= MODEL_O.camera.near:
        raise TagNotInViewError(
            f"{where}: the tag is {1e3 * pose[2]:.1f} mm along the camera's axis at the "
            f"settled grasp, not in front of the camera; expected {expected}")
    corners = ProjectTagCorners(pose, full_edge_m=spec.tag_size_m, intrinsics=intrinsics)
    outside = max(float(np.max(-corners[:, 0])), float(np.max(corners[:, 0] - intrinsics.width)),
                  float(np.max(-corners[:, 1])), float(np.max(corners[:, 1] - intrinsics.height)))
    if outside > 0.0:
        raise TagNotInViewError(
            f"{where}: the tag (id {spec.tag_id}) is {outside:.0f} px outside the "
            f"{intrinsics.width} x {intrinsics.height} palm camera image at the settled grasp "
            f"(corners at pixels {np.round(corners).astype(int).tolist()}); expected {expected}")
