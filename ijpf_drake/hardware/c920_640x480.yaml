# Logitech C920 at 640 x 480, a published calibration (OpenCV/ROS camera_info
# layout). The default of ijpf_drake.hardware.camera.UsbCamera; calibrate your
# own camera with `ijpf hardware calibrate` and set calibration_file.
image_width: 640
image_height: 480
camera_name: logitech_c920
camera_matrix:
  rows: 3
  cols: 3
  data: [622.0, 0.0, 319.8, 0.0, 622.0, 241.3, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1208, -0.2616, 0.0, 0.0, 0.1031]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [622.0, 0.0, 319.8, 0.0, 0.0, 622.0, 241.3, 0.0, 0.0, 0.0, 1.0, 0.0]
