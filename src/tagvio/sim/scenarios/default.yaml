# tagvio simulator scenario: copy this file, edit it, and run
#   tagvio simulate --scenario my.yaml --out DIR
# Frames: world w gravity-aligned (z up); body b = IMU. Lengths m, angles deg, rates Hz, times s.
name: default
description: >-
  30 s hand-held sweep in front of a tag wall (an AprilGrid and single tag36h11/tag25h9 tags) in a
  textured 8 x 6 x 3 m room with two boxes; stands still for the first second.
duration_s: 30.0
start_time_ns: 1000000000000
gravity: 9.81

trajectory:
  # position of the body: base + sum of [amplitude m, frequency Hz, phase deg] sinusoids, faded in
  # after static_s over ramp_s; view angles steer cam0's optical axis (yaw about z from +x,
  # pitch positive looks down, roll about the view axis).
  static_s: 1.0
  ramp_s: 2.0
  x: {base: 0.0, terms: [[1.1, 0.05, 0], [0.05, 0.9, 30], [0.02, 1.7, 0]]}
  y: {base: 0.9, terms: [[0.4, 0.08, 90], [0.04, 1.1, 0]]}
  z: {base: 1.3, terms: [[0.25, 0.11, 0], [0.04, 0.8, 60]]}
  yaw_deg: {base: 90.0, terms: [[30.0, 0.07, 0], [8.0, 0.31, 45], [2.0, 1.3, 0]]}
  pitch_deg: {base: 8.0, terms: [[10.0, 0.13, 0], [4.0, 0.53, 20]]}
  roll_deg: {base: 0.0, terms: [[8.0, 0.17, 0], [3.0, 0.71, 0]]}

world:
  seed: 0
  texel_size: 0.004        # m per texel of the procedural wall/floor/box texture
  room: {origin: [-4.0, -3.0, 0.0], size: [8.0, 6.0, 3.0], ceiling: true}
  # planes: floor, ceiling, wall_north (y max), wall_south, wall_east (x max), wall_west, and
  # <box>.top/.px/.nx/.py/.ny; plane coordinates [a, b] in m from the plane's origin corner
  # (walls: a along the wall seen from inside, left to right, b = height above the floor).
  boxes:
    - {name: crate, center: [1.5, 2.0, 0.3], size: [0.6, 0.6, 0.6]}
    - {name: block, center: [-1.8, 2.2, 0.4], size: [0.8, 0.5, 0.8], yaw_deg: 20.0}
  grids:
    - {family: tag36h11, rows: 4, cols: 6, size: 0.12, spacing: 0.3, plane: wall_north, corner: [3.3, 0.95],
       first_id: 0}
  tags:
    - {family: tag36h11, id: 100, size: 0.20, plane: wall_north, center: [4.75, 1.2]}
    - {family: tag36h11, id: 101, size: 0.20, plane: wall_north, center: [2.6, 1.5]}
    - {family: tag36h11, id: 102, size: 0.20, plane: wall_north, center: [5.6, 1.8]}
    - {family: tag36h11, id: 103, size: 0.20, plane: wall_north, center: [3.7, 2.2], angle_deg: 15.0}
    - {family: tag25h9, id: 0, size: 0.16, plane: wall_north, center: [6.2, 1.0]}
    - {family: tag25h9, id: 1, size: 0.16, plane: wall_north, center: [1.9, 0.9]}
    - {family: tag25h9, id: 2, size: 0.16, plane: crate.ny, center: [0.3, 0.3]}
    - {family: tag36h11, id: 104, size: 0.16, plane: block.ny, center: [0.4, 0.45]}
    - {family: tag36h11, id: 105, size: 0.20, plane: floor, center: [4.0, 4.6]}
  tag_map_frame: world     # or a plane name: the map frame is then that plane's frame (not gravity-aligned)

imu:
  rate_hz: 200.0
  # EuRoC ADIS16448 (Kalibr units)
  gyroscope_noise_density: 1.6968e-04     # rad/s/sqrt(Hz)
  gyroscope_random_walk: 1.9393e-05       # rad/s^2/sqrt(Hz)
  accelerometer_noise_density: 2.0e-03    # m/s^2/sqrt(Hz)
  accelerometer_random_walk: 3.0e-03      # m/s^3/sqrt(Hz)
  noise: true
  bias_walk: true
  initial_gyro_bias_sigma: 0.003          # rad/s, drawn per seed unless initial_gyro_bias is given
  initial_accel_bias_sigma: 0.03          # m/s^2

cameras:
  # optional per camera: time_offset_s, the true camera-IMU clock offset (t_imu = t_cam + offset,
  # Kalibr's timeshift_cam_imu; the written calibration keeps 0, so an estimator must find it)
  - {name: cam0, preset: euroc_cam0, rate_hz: 20.0}

render:
  noise_sigma: 1.5          # gray levels
  psf_sigma_px: 0.5
  exposure_time_s: 0.004
  blur_samples: 1           # > 1: motion blur from that many sub-frame renders over the exposure
  gain: 1.0
  gain_amplitude: 0.08      # exposure change gain * (1 + A sin(2 pi f t))
  gain_frequency_hz: 0.05
  vignetting: 0.15

detections:                 # tag_detections.csv from the true projections
  enabled: true
  pixel_sigma: 0.3
  min_size_px: 12.0
  margin_px: 2.0
  max_angle_deg: 80.0
