"""The real Yale Model O: Dynamixel motors and the palm USB camera.

The hardware path of the hand station, with the ports of the simulated one
(``hand.position`` in, ``hand.position_measured`` and ``camera.rgb_image``
out). Import what you need from the modules (this package imports nothing,
so ``ijpf hardware emulate`` starts without loading Drake):

- :mod:`ijpf_drake.hardware.dynamixel_protocol`: motor models, control
  tables, radians <-> ticks, hardware-error meanings, CRC and packets;
- :mod:`ijpf_drake.hardware.dynamixel`: ``DynamixelConfig``,
  ``DynamixelBus`` and the ``DynamixelHandDriver`` LeafSystem;
- :mod:`ijpf_drake.hardware.camera`: ``UsbCameraConfig``, the ``UsbCamera``
  LeafSystem and the ``camera_info`` calibration YAML;
- :mod:`ijpf_drake.hardware.station_parts`: ``AddHardwareHand``, both systems
  added to a ``DiagramBuilder``;
- :mod:`ijpf_drake.hardware.emulator`: a Dynamixel bus on a pseudo-terminal,
  for tests and dry runs without a hand, with its model of out-of-limit
  goals, a record of every goal and a seeded fault schedule;
- :mod:`ijpf_drake.hardware.signals`: SIGINT and SIGTERM stop a run, and wait
  for a torque-off;
- what the ``ijpf hardware check | calibrate | soak`` commands run
  (:mod:`~ijpf_drake.hardware.check`, :mod:`~ijpf_drake.hardware.calibrate`,
  :mod:`~ijpf_drake.hardware.soak`: the hardware Diagram against an emulated
  bus with faults of every kind); the commands themselves, and ``ijpf
  hardware emulate``, are in :mod:`ijpf_drake.commands`.
"""
