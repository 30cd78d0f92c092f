# Tags only at the start and at moments: visual odometry must carry the rest.
extends: default
name: tags-sparse
description: >-
  40 s: starts facing a small tag cluster on the east wall, then turns away (yaw swings to
  +-150 deg) and back twice, so tags are in view only at the start and around t = 20 s and 40 s.
duration_s: 40.0
trajectory:
  static_s: 1.0
  ramp_s: 2.0
  x: {base: 0.5, terms: [[0.5, 0.06, 0], [0.04, 0.9, 30]]}
  y: {base: 0.0, terms: [[0.6, 0.05, 90], [0.04, 1.1, 0]]}
  z: {base: 1.3, terms: [[0.2, 0.11, 0], [0.03, 0.8, 60]]}
  yaw_deg: {base: 0.0, terms: [[150.0, 0.025, 0], [5.0, 0.31, 45]]}
  pitch_deg: {base: 5.0, terms: [[8.0, 0.13, 0]]}
  roll_deg: {base: 0.0, terms: [[6.0, 0.17, 0]]}
world:
  grids: []
  tags:
    # wall_east: a runs from y = 3 (a = 0) to y = -3 (a = 6)
    - {family: tag36h11, id: 0, size: 0.20, plane: wall_east, center: [2.7, 1.3]}
    - {family: tag36h11, id: 1, size: 0.20, plane: wall_east, center: [3.3, 1.3]}
    - {family: tag25h9, id: 0, size: 0.16, plane: wall_east, center: [3.0, 1.75]}
