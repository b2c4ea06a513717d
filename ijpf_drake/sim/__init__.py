"""The simulated Yale Model O: plant, objects, motors and tendons, palm camera.

Recommended import::

    from ijpf_drake.sim import (AddModelOScene, AcquireGrasp, CalcPomPoseInCamera,
                                DetectTagPose, HandSimulationConfig, get_object)

See :mod:`ijpf_drake.sim.scene` for the model and its ports,
:mod:`ijpf_drake.sim.grasp` for the grasp sequence, :mod:`ijpf_drake.sim.pom`
for the POM pose, :mod:`ijpf_drake.sim.grasp_report` for the grasp quality
report (``ijpf sim grasp``), :mod:`ijpf_drake.sim.objects` for the objects
(the catalogue and the object file format, for your own objects), and
:mod:`ijpf_drake.sim.model_o_parameters` for every number of the hand.
"""

from ijpf_drake.sim.grasp import (
    AcquireGrasp,
    BuildGraspedScene,
    FindMotorGoalPort,
    FixMotorGoal,
    GraspedScene,
    GraspReport,
)
from ijpf_drake.sim.model_o_parameters import FINGER_NAMES, MODEL_O
from ijpf_drake.sim.objects import OBJECT_NAMES, ObjectSpec, get_object, load_objects
from ijpf_drake.sim.pom import CalcPomPoseInCamera, DetectTagPose, PoseToVector
from ijpf_drake.sim.scene import (
    CAMERA_INTRINSICS,
    MOTOR_GOAL_LOWER,
    MOTOR_GOAL_UPPER,
    MOTOR_MAX_SPEED,
    AddModelOScene,
    CalcTendonTensions,
    CameraIntrinsics,
    ConfigureParser,
    ExportModelOScenePorts,
    HandSimulationConfig,
    ModelOScene,
    MotorServo,
    ObjectPush,
    ObjectSupportForce,
)

__all__ = [
    "AcquireGrasp",
    "AddModelOScene",
    "BuildGraspedScene",
    "CAMERA_INTRINSICS",
    "CalcPomPoseInCamera",
    "CalcTendonTensions",
    "CameraIntrinsics",
    "ConfigureParser",
    "DetectTagPose",
    "ExportModelOScenePorts",
    "FINGER_NAMES",
    "GraspedScene",
    "FindMotorGoalPort",
    "FixMotorGoal",
    "GraspReport",
    "HandSimulationConfig",
    "MODEL_O",
    "MOTOR_GOAL_LOWER",
    "MOTOR_GOAL_UPPER",
    "MOTOR_MAX_SPEED",
    "ModelOScene",
    "MotorServo",
    "ObjectPush",
    "ObjectSupportForce",
    "OBJECT_NAMES",
    "ObjectSpec",
    "PoseToVector",
    "get_object",
    "load_objects",
]
