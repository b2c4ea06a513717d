"""The hardware half of the hand station: the motors and the palm camera.

Recommended use (inside ``MakeHandStation(scenario)`` for ``station: !HardwareStation``)::

    from ijpf_drake.hardware.station_parts import AddHardwareHand

    parts = AddHardwareHand(
        builder, dynamixel_config=scenario.station.dynamixel,
        camera_config=scenario.station.camera
    )
    builder.ExportInput(parts["hand.position"], "hand.position")
    builder.ExportOutput(parts["hand.position_measured"], "hand.position_measured")
    builder.ExportOutput(parts["camera.rgb_image"], "camera.rgb_image")

:func:`AddHardwareHand` adds a :class:`~ijpf_drake.hardware.dynamixel.DynamixelHandDriver`
(named ``dynamixel_hand_driver``) and a :class:`~ijpf_drake.hardware.camera.UsbCamera`
(named ``usb_camera``) to ``builder``; constructing them opens the serial
port and starts the motors, and opens the camera. It returns a dict:

- ``"hand.position"``: the driver's input port (3 finger goals, rad);
- ``"hand.position_measured"``: the driver's output port (3, rad);
- ``"camera.rgb_image"``: the camera's ``ImageRgba8U`` output port;
- ``"camera.frame_valid"``: the camera's 1-vector output port (1.0 valid);
- ``"camera_info"``: the ``CameraInfo`` intrinsics of that image (pinhole,
  undistorted unless the camera config says otherwise);
- ``"driver"``, ``"camera"``: the two systems. Both own a device handle:
  call their ``close()`` when the run ends (or :func:`CloseHardwareHand`).
"""

from pydrake.systems.framework import DiagramBuilder

from ijpf_drake.hardware.camera import UsbCamera, UsbCameraConfig
from ijpf_drake.hardware.dynamixel import DynamixelHandDriver
from ijpf_drake.hardware.dynamixel_bus import DynamixelConfig


def AddHardwareHand(
    builder: DiagramBuilder,
    *,
    dynamixel_config: DynamixelConfig,
    camera_config: UsbCameraConfig,
) -> dict:
    """Add the Model O motors and palm camera to ``builder`` (see the module docstring)."""
    driver = DynamixelHandDriver(config=dynamixel_config)
    try:
        camera = UsbCamera(config=camera_config)
    except BaseException as error:
        torque_on = driver.close()
        if isinstance(error, Exception):  # what the run reports (see DynamixelError)
            error.torque_on_at_exit = torque_on
            error.bus_faults = driver.fault_report()
        raise
    driver.set_name("dynamixel_hand_driver")
    camera.set_name("usb_camera")
    builder.AddSystem(driver)
    builder.AddSystem(camera)
    return {
        "hand.position": driver.GetInputPort("hand.position"),
        "hand.position_measured": driver.GetOutputPort("hand.position_measured"),
        "camera.rgb_image": camera.GetOutputPort("camera.rgb_image"),
        "camera.frame_valid": camera.GetOutputPort("camera.frame_valid"),
        "camera_info": camera.camera_info(),
        "driver": driver,
        "camera": camera,
    }


def CloseHardwareHand(parts: dict) -> None:
    """Close what :func:`AddHardwareHand` opened: the motors first, then the camera."""
    try:
        parts["driver"].close()
    finally:
        parts["camera"].close()
