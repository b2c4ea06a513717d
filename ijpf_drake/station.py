"""The hand station: the simulated Model O or the real one, behind the same ports.

Recommended use::

    from ijpf_drake.station import MakeHandStation
    station = builder.AddNamedSystem("station", MakeHandStation(scenario))

The scenario's ``station`` union picks the path: ``!SimulationStation {...}``
builds the simulated Model O, ``!HardwareStation {...}`` the real hand.

Both paths export the hand-station interface :data:`STATION_PORTS`:

- input ``hand.position``: motor goal angles (rad), one per finger motor,
  ``[right, left, thumb]`` (the abduction motor is held at its set angle);
- output ``hand.position_measured``: measured motor angles (rad), same order;
- output ``camera.rgb_image``: the palm camera's ``ImageRgba8U``.

The simulation also has a ground truth, which hardware cannot have; it is
exported under the ``sim.`` prefix (:data:`SIMULATION_ONLY_PORTS`):
``sim.pom_true_pose``, the POM's true pose in the camera frame, for the
ground-truth POM estimator. ``station.camera_info`` is the camera's
intrinsics in the AprilTag detector's pixel convention on both paths.

The wiring of each path lives in a private helper, side by side:
:func:`_AddSimulatedHand` and :func:`_AddHardwareHand`.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.sensors import CameraInfo

STATION_PORTS = {
    "inputs": {"hand.position": 3},
    "outputs": {"hand.position_measured": 3, "camera.rgb_image": None},
}
SIMULATION_ONLY_PORTS = {"sim.pom_true_pose": 7}


class PomTruthSensor(LeafSystem):
    """The POM frame's true pose in the camera's optical frame, from the plant.

    .. pydrake_system::

        name: PomTruthSensor
        input_ports:
        - body_poses
        output_ports:
        - pom.true_pose

    Args:
        camera_body_index, X_BC: the body carrying the camera and the camera's
            optical frame in it.
        object_body_index, X_OP: the grasped object's body and the POM frame
            in it.
    """

    def __init__(self, *, camera_body_index, X_BC: RigidTransform, object_body_index,
                 X_OP: RigidTransform):
        super().__init__()
        from ijpf_drake.sim.pom import PoseToVector

        self._to_vector = PoseToVector
        self._camera_body = int(camera_body_index)
        self._object_body = int(object_body_index)
        self._X_BC = X_BC
        self._X_OP = X_OP
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("pom.true_pose", 7, self._calc)

    def _calc(self, context, output: BasicVector):
        poses = self.get_input_port(0).Eval(context)
        X_WC = poses[self._camera_body] @ self._X_BC
        X_WP = poses[self._object_body] @ self._X_OP
        output.SetFromVector(self._to_vector(X_WC.inverse() @ X_WP))


class HandStation(Diagram):
    """The station Diagram; see the module docstring for its ports.

    Attributes:
        hardware: which path this is (the scenario's station is a
            :class:`~ijpf_drake.scenario.HardwareStation`).
        camera_info: the palm camera's intrinsics (detector pixel convention).
        scene: the :class:`~ijpf_drake.sim.scene.ModelOScene` (simulation only).
        hardware_parts: what :func:`AddHardwareHand` returned (hardware only).
        motor_lower, motor_upper: the goal limits of ``hand.position`` (rad).
    """

    def __init__(self, scenario, *, meshcat=None):
        from ijpf_drake.scenario import HardwareStation, SimulationStation

        super().__init__()
        builder = DiagramBuilder()
        config = scenario.station
        if not isinstance(config, (SimulationStation, HardwareStation)):
            raise ValueError(f"scenario.station must be a SimulationStation or a "
                             f"HardwareStation, got {config!r}")
        self.hardware = isinstance(config, HardwareStation)
        self.scene = None
        self.hardware_parts = None
        if self.hardware:
            _AddHardwareHand(self, builder, config)
        else:
            _AddSimulatedHand(self, builder, config, meshcat)
        builder.BuildInto(self)
        self.set_name("station")

    def close(self):
        """Releases the hardware (motors hold, then torque off; camera closed)."""
        if self.hardware_parts is not None:
            from ijpf_drake.hardware.station_parts import CloseHardwareHand

            CloseHardwareHand(self.hardware_parts)


def _detector_camera_info(info: CameraInfo, offset: float) -> CameraInfo:
    return CameraInfo(width=info.width(), height=info.height(), focal_x=info.focal_x(),
                      focal_y=info.focal_y(), center_x=info.center_x() + offset,
                      center_y=info.center_y() + offset)


def _AddSimulatedHand(station: HandStation, builder: DiagramBuilder, config, meshcat):
    from ijpf_drake.sim.pom import DRAKE_TO_DETECTOR_PIXEL_OFFSET
    from ijpf_drake.sim.scene import MOTOR_GOAL_LOWER, MOTOR_GOAL_UPPER, AddModelOScene

    if not config.camera_enabled:
        raise ValueError("the hand station needs the palm camera: station.camera_enabled "
                         "must be true (the camera renders only when its image is used)")
    scene = AddModelOScene(builder, config=config, meshcat=meshcat)
    station.scene = scene
    builder.ExportInput(scene.motor_goal_input, "hand.position")
    builder.ExportOutput(scene.motor_measured_output, "hand.position_measured")
    builder.ExportOutput(scene.rgb_image_output, "camera.rgb_image")
    truth = builder.AddNamedSystem("pom_truth", PomTruthSensor(
        camera_body_index=scene.camera_frame.body().index(),
        X_BC=scene.camera_frame.GetFixedPoseInBodyFrame(),
        object_body_index=scene.pom_frame.body().index(),
        X_OP=scene.pom_frame.GetFixedPoseInBodyFrame()))
    builder.Connect(scene.body_poses_output, truth.get_input_port(0))
    builder.ExportOutput(truth.get_output_port(0), "sim.pom_true_pose")
    info = scene.camera.default_color_render_camera().core().intrinsics()
    station.camera_info = _detector_camera_info(info, DRAKE_TO_DETECTOR_PIXEL_OFFSET)
    station.motor_lower = np.array(MOTOR_GOAL_LOWER, dtype=float)
    station.motor_upper = np.array(MOTOR_GOAL_UPPER, dtype=float)


def _AddHardwareHand(station: HandStation, builder: DiagramBuilder, config):
    from ijpf_drake.hardware.station_parts import AddHardwareHand

    parts = AddHardwareHand(builder, dynamixel_config=config.dynamixel,
                            camera_config=config.camera)
    station.hardware_parts = parts
    builder.ExportInput(parts["hand.position"], "hand.position")
    builder.ExportOutput(parts["hand.position_measured"], "hand.position_measured")
    builder.ExportOutput(parts["camera.rgb_image"], "camera.rgb_image")
    station.camera_info = parts["camera_info"]
    station.motor_lower = np.array(config.dynamixel.finger_goal_min, dtype=float)
    station.motor_upper = np.array(config.dynamixel.finger_goal_max, dtype=float)


def MakeHandStation(scenario, meshcat=None) -> HandStation:
    """The hand station of ``scenario.station``: the simulated Model O for a
    ``!SimulationStation``, the real hand for a ``!HardwareStation``."""
    return HandStation(scenario, meshcat=meshcat)


def StationPortSizes(station: Diagram) -> dict:
    """``{"inputs": {name: size}, "outputs": {name: size or None for abstract}}``."""
    def size(port):
        from pydrake.systems.framework import PortDataType

        return port.size() if port.get_data_type() == PortDataType.kVectorValued else None

    return {
        "inputs": {station.get_input_port(i).get_name(): size(station.get_input_port(i))
                   for i in range(station.num_input_ports())},
        "outputs": {station.get_output_port(i).get_name(): size(station.get_output_port(i))
                    for i in range(station.num_output_ports())},
    }
