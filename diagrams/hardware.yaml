# The real Yale Model O: Dynamixel motors on a serial port and the USB palm
# camera, behind the same station ports as the simulation, with the same
# filter and controller. Runs in real time.
#
#   ijpf run diagrams/hardware.yaml
#
# Dry run without a hand: `ijpf hardware emulate` prints the path of an
# emulated bus; pass it, and a video file for the camera, as overrides:
#   ijpf run diagrams/hardware.yaml --scenario_text \
#     "{station: !HardwareStation {dynamixel: {port: /dev/pts/5}, camera: {source: frames.mkv}}}"
# Exit status: 0 done, 1 not complete, 3 fault (docs/guide.md, "What a fault does").
# `ijpf hardware soak --seconds 30 --seed 1` runs this file against emulated faults.

model_o_hardware:
  random_seed: 0
  station: !HardwareStation
    dynamixel:
      port: /dev/ttyUSB0
      baud_rate: 57600
      protocol: 2
      motor_model: XM430-W350
      ids: [1, 2, 3, 4]            # [abduction, right, left, thumb]
      directions: [1, 1, -1, 1]
      operating_mode: 3            # position mode (5: current-based position)
      update_rate_hz: 50.0
      # A motor outside its range at start-up: refuse to start (false) or let the
      # servo move it in at move_in_speed_rad_per_s (true). No goal outside the
      # range is ever written.
      move_into_range: false
      # Every exit (end, fault, Ctrl-C, SIGTERM) retries each torque-off this long (s).
      shutdown_timeout_s: 2.0
    camera:
      source: "0"                  # device index, /dev/videoN, or a video file to replay
      width: 640
      height: 480
      fps: 30.0
      calibration_file: ""         # empty: the packaged Logitech C920 640x480 calibration
      undistort: true
  # The tag on the grasped object: set its id and the edge of its black square (m).
  pom: !CameraPom {tag_id: 0, tag_size: 0.016, period: 0.0333333}
  path: {name: letter_I, size: 0.01}
  # min_tension (rad) holds a motor whose tendon goes slack; it reads the
  # servos' following error, which depends on their gains: measure the lag of
  # a settled grasp (ijpf run logs hand.position_measured) and set about a
  # third of it. 0 leaves it off.
  controller: {min_tension: 0.0}
  simulator_config:
    target_realtime_rate: 1.0
    publish_every_time_step: false
  duration: 120.0
