# Aggressive hand-held motion with motion blur.
extends: default
name: fast
description: >-
  20 s of aggressive rotation (up to ~230 deg/s) and shaking (up to ~16 m/s^2) in front of the tag
  wall, rendered with motion blur over a 5 ms exposure.
duration_s: 20.0
trajectory:
  static_s: 1.0
  ramp_s: 1.5
  x: {base: 0.0, terms: [[0.6, 0.12, 0], [0.12, 1.2, 30], [0.03, 2.3, 0]]}
  y: {base: 0.9, terms: [[0.3, 0.15, 90], [0.1, 1.4, 0]]}
  z: {base: 1.3, terms: [[0.2, 0.2, 0], [0.08, 1.6, 60]]}
  yaw_deg: {base: 90.0, terms: [[30.0, 0.5, 0], [8.0, 1.3, 45]]}
  pitch_deg: {base: 8.0, terms: [[14.0, 0.6, 0], [5.0, 1.7, 20]]}
  roll_deg: {base: 0.0, terms: [[20.0, 0.7, 0], [6.0, 1.9, 0]]}
render:
  exposure_time_s: 0.005
  blur_samples: 5
