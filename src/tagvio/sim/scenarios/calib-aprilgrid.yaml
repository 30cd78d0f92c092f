# A calibration recording: a stereo rig with an IMU waved in front of a 6x6 Kalibr AprilGrid
# (tag36h11, 0.088 m, spacing 0.3: Kalibr's aprilgrid.yaml, ids 0..35, the target frame at tag 0's
# bottom-left corner) on the north wall, rotating about all three axes, 0.7 to 1.2 m away.
# Both cameras' clocks are 12 ms behind the IMU's (Kalibr's timeshift_cam_imu = 0.012 s).
extends: stereo
name: calib-aprilgrid
description: >-
  20 s calibration sweep of a stereo rig with IMU in front of a 6x6 AprilGrid (the only tags), all
  three rotation axes and all translation directions excited; camera clocks 12 ms behind the IMU's.
duration_s: 20.0
trajectory:
  static_s: 0.5
  ramp_s: 1.0
  x: {base: 0.0, terms: [[0.25, 0.13, 0], [0.05, 0.9, 30]]}
  y: {base: 2.05, terms: [[0.2, 0.17, 90], [0.04, 1.1, 0]]}
  z: {base: 1.33, terms: [[0.15, 0.21, 0], [0.04, 0.8, 60]]}
  yaw_deg: {base: 90.0, terms: [[14.0, 0.23, 0], [6.0, 0.61, 45]]}
  pitch_deg: {base: 0.0, terms: [[12.0, 0.29, 0], [5.0, 0.73, 20]]}
  roll_deg: {base: 0.0, terms: [[30.0, 0.19, 0], [8.0, 0.67, 0]]}
world:
  boxes: []
  tags: []
  grids:
    # centre of the grid (0.66 m wide) at x = 0, z = 1.33: its bottom-left tag's centre at
    # a = 4 - 0.33 + 0.044, b = 1.33 - 0.33 + 0.044 on the wall
    - {family: tag36h11, rows: 6, cols: 6, size: 0.088, spacing: 0.3, plane: wall_north,
       corner: [3.714, 1.044], first_id: 0}
cameras:
  - {name: cam0, preset: euroc_cam0, rate_hz: 20.0, time_offset_s: 0.012}
  - {name: cam1, preset: euroc_cam1, rate_hz: 20.0, time_offset_s: 0.012}
