# Texture only: visual-inertial odometry without any tag, on a figure-eight.
extends: default
name: no-tags
description: >-
  The default room without tags (texture only). Stands still for the first 2 s (initialization
  from the IMU), then flies a 2 m x 1 m figure-eight (x at f, y at 2f) while looking around.
trajectory:
  static_s: 2.0
  ramp_s: 2.0
  x: {base: 0.0, terms: [[1.0, 0.05, 0], [0.04, 0.9, 30]]}
  y: {base: 0.6, terms: [[0.5, 0.1, 0], [0.03, 1.1, 0]]}
  z: {base: 1.3, terms: [[0.2, 0.07, 0], [0.03, 0.8, 60]]}
  yaw_deg: {base: 90.0, terms: [[35.0, 0.05, 90], [6.0, 0.31, 45]]}
world:
  grids: []
  tags: []
